"""The campaign's figures: truth-outcome rate vs fault magnitude per fault kind, and where crashes happened."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from executive.campaign.materialise import BaseMission  # noqa: E402
from executive.campaign.spec import Campaign  # noqa: E402
from executive.campaign.tables import by_magnitude, magnitude_unit  # noqa: E402
from executive.truth_outcome import TRUTH_OUTCOMES  # noqa: E402

COLOURS = {"landed": "tab:green", "crashed": "tab:red", "airborne_at_end": "tab:orange", "flyaway": "tab:purple",
           "timeout": "tab:olive", "error": "black"}


def outcome_vs_magnitude(campaign: Campaign, rows: list[dict], estimator: str, path: Path) -> Path | None:
    """One panel per fault kind flown by `estimator`: the share of each truth outcome per magnitude bin."""
    mine = [r for r in rows if r["estimator"] == estimator]
    dists = [d for d in campaign.faults if any(r["fault_kind"] == d.name for r in mine)]
    if not dists:
        return None
    cols = min(4, len(dists))
    rows_n = math.ceil(len(dists) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.2 * rows_n), squeeze=False)
    for ax, dist in zip(axes.flat, dists):
        bins = by_magnitude(mine, dist)
        centres = [math.sqrt(lo * hi) if dist.log_scale else (lo + hi) / 2 for lo, hi, _ in bins]
        for outcome in TRUTH_OUTCOMES:
            rates = [t.rate(outcome) for _, _, t in bins]
            if any(t.outcomes.get(outcome) for _, _, t in bins):
                ax.plot(centres, rates, "o-", color=COLOURS[outcome], label=outcome)
        ax.set_title(f"{dist.name} (n={sum(t.cases for _, _, t in bins)})", fontsize=9)
        ax.set_xlabel(magnitude_unit(dist), fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        if dist.log_scale:
            ax.set_xscale("log")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(dists):]:
        ax.set_visible(False)
    fig.suptitle(f"{campaign.name}, estimator {estimator}: truth outcome rate vs fault magnitude")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def crash_map(campaign: Campaign, bases: list[BaseMission], rows: list[dict], path: Path) -> Path:
    """Top view of every base mission's walls, boxes and the truth x/y at each crash, by mission and estimator."""
    fig, ax = plt.subplots(figsize=(7, 6))
    markers = {e.name: m for e, m in zip(campaign.estimators, "ox^sv")}
    for i, base in enumerate(bases):
        colour = f"C{i}"
        for wall in base.mission.world.walls:
            ax.plot([wall.start_m[0], wall.end_m[0]], [wall.start_m[1], wall.end_m[1]], color=colour, lw=2, alpha=0.5)
        for box in base.mission.world.boxes:
            (x0, y0), (x1, y1) = box.min_m, box.max_m
            ax.fill([x0, x1, x1, x0], [y0, y0, y1, y1], color=colour, alpha=0.3)
        path_xy = np.asarray(base.path_xy)
        ax.plot(path_xy[:, 0], path_xy[:, 1], ":", color=colour, lw=1, label=f"{base.mission.name} path")
        for estimator, marker in markers.items():
            hits = [(r["crash_x_m"], r["crash_y_m"]) for r in rows if r["mission"] == base.mission.name
                    and r["estimator"] == estimator and r["crash_x_m"] is not None]
            if hits:
                xy = np.asarray(hits)
                ax.scatter(xy[:, 0], xy[:, 1], marker=marker, color=colour,
                           label=f"{base.mission.name} crashes ({estimator}, {len(hits)})")
    ax.set_xlabel("x_I (m)")
    ax.set_ylabel("y_I (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{campaign.name}: where the vehicle crashed (truth)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
