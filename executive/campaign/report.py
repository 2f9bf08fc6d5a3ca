"""report.md of a campaign: truth outcomes per estimator, per fault kind and magnitude bin, the
executive's outcome against the truth, errors, and the figures (plots.py)."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

from executive.campaign.materialise import BaseMission
from executive.campaign.plots import crash_map, outcome_vs_magnitude
from executive.campaign.spec import Campaign
from executive.campaign.tables import Tally, by_magnitude, confusion, magnitude_unit, tally
from executive.truth_outcome import TRUTH_OUTCOMES

HEAD = ["cases"] + list(TRUTH_OUTCOMES) + ["misreported", "good pose > 10 cm", "window passed"]


def _cells(t: Tally) -> list[str]:
    window = f"{t.window_passed}/{t.window_cases}" if t.window_cases else "n/a"
    return ([str(t.cases)] + [str(t.outcomes.get(o, 0)) for o in TRUTH_OUTCOMES]
            + [str(t.misreported), str(t.confident_wrong_pose), window])


def _table(head: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in body]


def _fault_rows(campaign: Campaign, rows: list[dict], estimator: str) -> list[list[str]]:
    mine = [r for r in rows if r["estimator"] == estimator]
    body = [["none", "", *_cells(tally([r for r in mine if r["fault_kind"] == "none"]))]] if any(
        r["fault_kind"] == "none" for r in mine) else []
    for dist in campaign.faults:
        for lo, hi, t in by_magnitude(mine, dist):
            if t.cases:
                body.append([dist.name, f"{lo:.3g} to {hi:.3g} {magnitude_unit(dist)}", *_cells(t)])
    return body


def _errors(rows: list[dict]) -> list[str]:
    errors = Counter(r["error"] for r in rows if r["error"])
    lines = []
    for message, n in errors.most_common(10):
        ids = [str(r["case_id"]) for r in rows if r["error"] == message][:8]
        lines.append(f"- {n} case(s) (e.g. {', '.join(ids)}): `{message[:200]}`")
    return lines


def write_report(campaign: Campaign, campaign_path: Path, bases: list[BaseMission], rows: list[dict],
                 out_dir: Path, selected: int, throughput: str | None = None) -> Path:
    """Write report.md and its PNG figures into out_dir; returns the report's path."""
    lines = [f"# Campaign `{campaign.name}`", "",
             f"File `{campaign_path}`, seed {campaign.seed}: {len(rows)} of {selected} selected cases flown "
             f"({campaign.count} in the file). Outcomes are judged from the simulator's ground truth "
             "(executive/truth_outcome.py); *misreported* counts cases where the executive's own outcome "
             "claims what the truth contradicts.", ""]
    if throughput:
        lines += [throughput, ""]
    lines += ["## Truth outcomes per estimator", ""]
    estimators = [e.name for e in campaign.estimators if any(r["estimator"] == e.name for r in rows)]
    lines += _table(["estimator"] + HEAD, [[e, *_cells(tally([r for r in rows if r["estimator"] == e]))]
                                           for e in estimators]) + [""]
    for estimator in estimators:
        lines += [f"## Estimator `{estimator}`: per fault kind and magnitude bin", ""]
        lines += _table(["fault", "magnitude"] + HEAD, _fault_rows(campaign, rows, estimator)) + [""]
        figure = outcome_vs_magnitude(campaign, rows, estimator, out_dir / f"outcome_vs_magnitude_{estimator}.png")
        if figure is not None:
            lines += [f"![outcome rate vs magnitude, {estimator}]({figure.name})", ""]
    matrix = confusion(rows)
    lines += ["## Executive outcome (rows) against truth outcome (columns)", ""]
    lines += _table(["executive \\ truth"] + list(TRUTH_OUTCOMES),
                    [[k] + [str(v.get(o, 0)) for o in TRUTH_OUTCOMES] for k, v in sorted(matrix.items())]) + [""]
    figure = crash_map(campaign, bases, rows, out_dir / "crash_map.png")
    lines += ["## Where crashes happened", "", f"![crash map]({figure.name})", ""]
    errors = _errors(rows)
    if errors:
        lines += ["## Errors (an exception escaped the run)", ""] + errors + [""]
    walls = [r["wall_time_s"] for r in rows if r["wall_time_s"]]
    sims = [r["sim_time_s"] for r in rows if r["sim_time_s"]]
    if walls and sims:
        lines += [f"Per case: median {sorted(walls)[len(walls) // 2]:.1f} s wall, "
                  f"{sum(sims) / max(sum(walls), math.ulp(1)):.1f}x real time over all cases.", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
