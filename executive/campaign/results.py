"""Campaign results: one Parquet row per case, written in part files as cases finish, read back to resume.

Layout of a campaign's output folder:
  campaign.json            which campaign (name, file, fingerprint of it and its base missions)
  results/part-NNNNNN.parquet  rows in the order they finished; a case flown twice keeps its last row
  cases/NNNNN/             each case's run folder (mission.yaml, executive.log, summary.json)
Each part file is written to a temporary name and renamed, so an interrupted campaign leaves only
whole part files; everything in them counts as done.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

COLUMNS = [
    ("campaign", pa.string()), ("case_id", pa.int64()), ("mission", pa.string()), ("estimator", pa.string()),
    ("backend", pa.string()), ("seed", pa.int64()), ("ground", pa.string()), ("fault_kind", pa.string()),
    ("fault_magnitude", pa.float64()), ("fault_start_s", pa.float64()), ("fault_duration_s", pa.float64()),
    ("outcome", pa.string()), ("truth_outcome", pa.string()), ("misreported", pa.bool_()),
    ("final_state", pa.string()), ("window_passed", pa.bool_()), ("good_pose_max_error_m", pa.float64()),
    ("confident_wrong_pose", pa.bool_()), ("tracking_rms_m", pa.float64()), ("time_lost_s", pa.float64()),
    ("max_height_m", pa.float64()), ("crash_x_m", pa.float64()), ("crash_y_m", pa.float64()),
    ("sim_time_s", pa.float64()), ("wall_time_s", pa.float64()), ("error", pa.string()), ("run_dir", pa.string()),
]
SCHEMA = pa.schema(COLUMNS)


def fingerprint(paths: list[Path]) -> str:
    """sha256 over the campaign file and its base missions: a changed file makes other cases."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()


class ResultStore:
    """The results folder of one campaign run (created, or reopened to resume)."""

    def __init__(self, out_dir: Path, identity: dict, batch_rows: int = 20, batch_s: float = 30.0) -> None:
        self.out_dir = Path(out_dir)
        self.parts_dir = self.out_dir / "results"
        self.batch_rows = batch_rows
        self.batch_s = batch_s  # a part file at least this often while rows arrive
        self._buffer: list[dict] = []
        self._flushed_at = time.monotonic()
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        marker = self.out_dir / "campaign.json"
        if marker.exists():
            stored = json.loads(marker.read_text())
            if stored.get("fingerprint") != identity["fingerprint"]:
                raise ValueError(f"{self.out_dir} holds results of campaign {stored.get('name')!r} from other files "
                                 "(the campaign or a base mission changed): choose another --out")
        else:
            marker.write_text(json.dumps(identity, indent=2) + "\n")
        self._next_part = len(list(self.parts_dir.glob("part-*.parquet")))

    def rows(self) -> list[dict]:
        """Every stored row (flushed or not), the last row of each case id, sorted by case id."""
        latest: dict[int, dict] = {}
        for part in sorted(self.parts_dir.glob("part-*.parquet")):
            for row in pq.read_table(part).to_pylist():
                latest[row["case_id"]] = row
        for row in self._buffer:
            latest[row["case_id"]] = row
        return [latest[k] for k in sorted(latest)]

    def done_ids(self) -> set[int]:
        return {row["case_id"] for row in self.rows()}

    def add(self, row: dict) -> None:
        if set(row) != set(SCHEMA.names):
            raise ValueError(f"results row keys differ from the schema: {sorted(set(row) ^ set(SCHEMA.names))}")
        self._buffer.append(row)
        if len(self._buffer) >= self.batch_rows or time.monotonic() - self._flushed_at >= self.batch_s:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as one more part file (atomically)."""
        self._flushed_at = time.monotonic()
        if not self._buffer:
            return
        table = pa.Table.from_pylist(self._buffer, schema=SCHEMA)
        while (self.parts_dir / f"part-{self._next_part:06d}.parquet").exists():
            self._next_part += 1
        final = self.parts_dir / f"part-{self._next_part:06d}.parquet"
        temporary = final.with_suffix(".tmp")
        pq.write_table(table, temporary)
        temporary.replace(final)
        self._next_part += 1
        self._buffer = []

    def table(self) -> pa.Table:
        return pa.Table.from_pylist(self.rows(), schema=SCHEMA)
