"""`executive campaign FILE`: fly a campaign's cases on Ray (resuming what an earlier run left), or one
case in-process with `--case ID`; write results/, report.md and its figures."""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from pathlib import Path


IGNORED_IN_COMPARISON = ("wall_time_s", "run_dir")


def add_parser(sub) -> None:
    p = sub.add_parser("campaign", help="fly a campaign of fault-injected missions on Ray, judged by the sim's truth")
    p.add_argument("file", help="campaign file (missions/campaigns/*.yaml)")
    p.add_argument("--out", help="output folder (default out/campaigns/NAME); rerun the same command to resume")
    p.add_argument("--address", help="a Ray cluster to join (default: a local Ray on this machine's cores)")
    p.add_argument("--workers", type=int, metavar="N", help="cases at once (default: cores, or the cluster's CPUs)")
    p.add_argument("--case", type=int, metavar="ID", help="re-fly this one case in-process (into OUT/debug/ID)")
    p.add_argument("--limit", type=int, metavar="N", help="only the first N selected cases")
    p.add_argument("--estimator", metavar="NAME", help="only the cases of this estimator's block")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from executive.campaign.plan import CampaignPlan

    for name in ("workers", "limit"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ValueError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    plan = CampaignPlan(args.file)
    out = Path(args.out or Path("out") / "campaigns" / plan.campaign.name)
    if args.case is not None:
        return fly_one(plan, args.case, out)
    return fly_all(plan, out, args)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def fly_one(plan, case_id: int, out: Path) -> int:
    """Re-fly one case in-process with a flight log; compare with the campaign's row when there is one."""
    from executive.campaign.case import fly_case
    from executive.campaign.results import ResultStore

    job = plan.job(case_id, out)
    run_dir = out / "debug" / f"{case_id:05d}"
    row = fly_case(plan.campaign.name, job.mission_name, job.case, job.text, run_dir, flight_log=True)
    print(f"case {case_id}: {row['mission']}, estimator {row['estimator']}, backend {row['backend']}, "
          f"fault {row['fault_kind']} {row['fault_magnitude']:g}: executive {row['outcome']}, "
          f"truth {row['truth_outcome']}" + (" (MISREPORTED)" if row["misreported"] else ""))
    if row["error"]:
        print(f"  error: {row['error']}")
    print(f"  wrote {run_dir}/mission.yaml, executive.log, summary.json, flight.mcap")
    if not (out / "campaign.json").exists():
        return 0
    stored = {r["case_id"]: r for r in ResultStore(out, plan.identity).rows()}.get(case_id)
    if stored is None:
        return 0
    differ = [k for k in row if k not in IGNORED_IN_COMPARISON and not _same(row[k], stored[k])]
    print("  identical to the campaign's row" if not differ else f"  DIFFERS from the campaign's row in: {differ}")
    return 0 if not differ else 2


def fly_all(plan, out: Path, args: argparse.Namespace) -> int:
    """Fly every selected case not yet done on Ray (a CampaignPlan's), then write the report."""
    from tqdm import tqdm

    from executive.campaign.results import ResultStore
    from executive.campaign.runner import run_on_ray, start_ray, stop_ray
    from executive.truth_outcome import TRUTH_OUTCOMES

    store = ResultStore(out, plan.identity)
    ids = plan.selected_ids(args.limit, args.estimator)
    done = store.done_ids() & set(ids)
    todo = [i for i in ids if i not in done]
    print(f"campaign {plan.campaign.name}: {len(ids)} cases selected, {len(done)} already done, {len(todo)} to fly")
    counts = Counter(r["truth_outcome"] for r in store.rows() if r["case_id"] in done)
    throughput, status = None, 0
    if todo:
        t_ray = time.perf_counter()
        concurrency = start_ray(args.address, args.workers)
        t0 = time.perf_counter()
        flown = 0
        tty = sys.stderr.isatty()
        bar = tqdm(total=len(ids), initial=len(done), unit="case", smoothing=0.05, dynamic_ncols=True,
                   mininterval=0.5 if tty else 30.0)

        def on_row(row: dict) -> None:
            nonlocal flown
            store.add(row)
            flown += 1
            counts[row["truth_outcome"]] += 1
            bar.set_postfix_str(" ".join(f"{o} {counts[o]}" for o in TRUTH_OUTCOMES if counts[o]), refresh=False)
            bar.update(1)

        try:
            run_on_ray(plan.campaign.name, (plan.job(i, out) for i in todo), concurrency,
                       plan.campaign.flight_logs, on_row)
        except KeyboardInterrupt:
            status = 130
        finally:
            bar.close()
            store.flush()
            stop_ray()
        elapsed = time.perf_counter() - t0
        throughput = (f"This run: {flown} cases in {elapsed:.1f} s wall on {concurrency} workers: "
                      f"{flown / elapsed * 60:.1f} cases per minute (Ray start-up {t0 - t_ray:.1f} s not counted).")
        print(throughput)
    selected = set(ids)
    rows = [r for r in store.rows() if r["case_id"] in selected]
    report = _report(plan, rows, out, len(ids), throughput)
    final = Counter(r["truth_outcome"] for r in rows)
    print("truth outcomes: " + ", ".join(f"{o} {final[o]}" for o in TRUTH_OUTCOMES)
          + f"; misreported {sum(r['misreported'] for r in rows)}")
    print(f"wrote {report}, {store.parts_dir}/")
    if status:
        print(f"interrupted: {len(rows)} of {len(ids)} cases done; the same command resumes")
    return status


def _report(plan, rows: list[dict], out: Path, selected: int, throughput: str | None) -> Path:
    from executive.campaign.report import write_report

    return write_report(plan.campaign, plan.path, plan.bases, rows, out, selected, throughput)
