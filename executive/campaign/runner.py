"""Cases on Ray: one task per case, each writing its own run folder; rows stream back as tasks finish.

Local by default (a new Ray instance on this machine's cores, or `workers`, even when a `ray start`
cluster runs here), a cluster with `address`.
Ray's usage statistics are off and it runs no dashboard; locally every Ray server listens on the
loopback interface only (Ray's single-machine mode) and the workers import this very source tree.
At most two tasks per worker are in flight, so a Ctrl-C cancels little and loses nothing finished.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable, Iterable, Iterator

from executive.campaign.case import case_row, fly_case
from executive.campaign.plan import CaseJob

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def start_ray(address: str | None, workers: int | None) -> int:
    """Start (or join) Ray; returns how many cases run at once."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # read at import and by every Ray process it starts
    if address is None:
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # single-machine mode: servers on loopback only
    import ray

    if address is not None:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        return workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    workers = workers or os.cpu_count() or 1
    path = os.pathsep.join(p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
             logging_level=logging.WARNING, _node_ip_address="127.0.0.1",
             runtime_env={"env_vars": {"PYTHONPATH": path, "RAY_USAGE_STATS_ENABLED": "0"}})
    return workers


def stop_ray() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()


def run_on_ray(campaign_name: str, jobs: Iterable[CaseJob], concurrency: int, flight_logs: bool,
               on_row: Callable[[dict], None]) -> None:
    """Fly the jobs as Ray tasks, calling `on_row` with each row as its case finishes (in the driver).

    A task that dies (its worker process crashed) is an `error` row; Ctrl-C cancels the tasks in
    flight and re-raises, leaving every finished row delivered.
    """
    import ray
    from ray.exceptions import RayError

    remote = ray.remote(num_cpus=1, max_retries=0)(fly_case)
    queue: Iterator[CaseJob] = iter(jobs)
    pending: dict = {}

    def top_up() -> None:
        while len(pending) < 2 * concurrency:
            job = next(queue, None)
            if job is None:
                return
            ref = remote.remote(campaign_name, job.mission_name, job.case, job.text, job.run_dir, flight_logs)
            pending[ref] = job

    try:
        top_up()
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except RayError as exc:
                    reason = " ".join(str(exc).split())[:300]
                    row = case_row(campaign_name, job.mission_name, job.case, None,
                                   f"{type(exc).__name__}: {reason}", 0.0, job.run_dir)
                on_row(row)
            top_up()
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
