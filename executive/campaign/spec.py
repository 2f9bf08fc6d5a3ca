"""The campaign file's model: base missions, estimators with their case counts, backends, grounds, faults.

Loaded with the missions' typed loader, so a bad key is one line naming file, line, column and key, and
every number is in a stated range (a fault's magnitude in the range of the field it becomes).
Paths are relative to the campaign file. Each fault distribution names a campaign fault kind
(`FAULT_KINDS`: what its `magnitude` means, and whether it is a simulator or an estimator fault).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from executive import plugins
from executive.estimator_faults import ESTIMATOR_FAULT_RANGES
from executive.mission.model import MISSION_RANGES
from executive.mission.schema import load_file
from hal.ranges import Interval, above, check_range, check_ranges, closed
from hal.simparams import FAULT_RANGES
from hal.world import SKIMAGE_TEXTURES


@dataclass(frozen=True)
class FaultKind:
    """A campaign fault kind: the fault it becomes and what its scalar magnitude is."""

    target: str  # "sim" (backend.params.faults) or "estimator" (estimator_faults)
    fault: str  # the simulator's or the executive's fault kind
    magnitude: str  # what the report's magnitude axis is, with its unit


FAULT_KINDS = {
    "camera_blackout": FaultKind("sim", "camera_blackout", "duration_s"),
    "occlusion": FaultKind("sim", "occlusion", "fraction"),
    "brightness": FaultKind("sim", "brightness", "gain"),
    "imu_accel_bias": FaultKind("sim", "imu_bias_step", "accel_bias_m_s2"),
    "imu_gyro_bias": FaultKind("sim", "imu_bias_step", "gyro_bias_rad_s"),
    "link_drop": FaultKind("sim", "link_drop", "duration_s"),
    "gusts": FaultKind("sim", "gusts", "gust_std_m_s"),
    "textureless_region": FaultKind("sim", "textureless_region", "side_m"),
    "checker_region": FaultKind("sim", "checker_region", "side_m"),
    "pose_delay": FaultKind("estimator", "pose_delay", "delay_s"),
    "estimator_exception": FaultKind("estimator", "estimator_exception", "duration_s"),
    "mapper_death": FaultKind("estimator", "mapper_death", "start_s"),
}
AXES = ("x", "y", "z", "random")
START_S = closed(0.0, 86400.0)
DURATION_S = closed(1e-3, 86400.0)
MAGNITUDE_RANGES = {
    "fraction": FAULT_RANGES["fraction"], "gain": FAULT_RANGES["gain"],
    "accel_bias_m_s2": closed(0.0, FAULT_RANGES["accel_bias_m_s2"].hi),  # the length of the bias vector
    "gyro_bias_rad_s": closed(0.0, FAULT_RANGES["gyro_bias_rad_s"].hi),
    "gust_std_m_s": FAULT_RANGES["gust_std_m_s"], "side_m": above(0.0, 100.0),
    "delay_s": ESTIMATOR_FAULT_RANGES["delay_s"],
}
"""The range of a fault's `magnitude` bounds, by what it becomes; kinds whose magnitude is a time ignore it."""
UNUSED_MAGNITUDE = closed(0.0, 86400.0)


def _check_bounds(name: str, value: tuple[float, float] | None, interval: Interval) -> None:
    """A [low, high] range to sample from: both ends inside the interval, low <= high."""
    if value is None:
        return
    check_range(name, value, interval)
    if not value[0] <= value[1]:
        raise ValueError(f"{name}: needs low <= high, got {list(value)}")


@dataclass(frozen=True)
class FaultDistribution:
    """One fault kind with ranges to sample from (uniform; `log_scale` samples the magnitude log-uniformly)."""

    kind: str
    label: str = ""  # its name in the results and the report (default: the kind)
    start_s: tuple[float, float] | None = (5.0, 25.0)  # null: from the start (a ground region: whole flight)
    duration_s: tuple[float, float] | None = None  # null: until the end of the flight
    magnitude: tuple[float, float] | None = None  # FAULT_KINDS[kind].magnitude; duration kinds use duration_s
    log_scale: bool = False
    axis: str = "random"  # IMU biases: along x, y, z or a random direction, random sign
    cell_m: float = 0.1  # checker_region cell size
    estimators: tuple[str, ...] = ()  # only in cases of these estimators (empty: every estimator)

    @property
    def name(self) -> str:
        return self.label or self.kind

    @property
    def magnitude_range(self) -> tuple[float, float]:
        """The range of the scalar the report bins by."""
        what = FAULT_KINDS[self.kind].magnitude
        if what == "duration_s":
            return self.duration_s
        return self.start_s if what == "start_s" else self.magnitude

    def validate(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"kind: unknown campaign fault {self.kind!r}; known: {', '.join(FAULT_KINDS)}")
        what = FAULT_KINDS[self.kind].magnitude
        _check_bounds("start_s", self.start_s, START_S)
        _check_bounds("duration_s", self.duration_s, DURATION_S)
        _check_bounds("magnitude", self.magnitude, MAGNITUDE_RANGES.get(what, UNUSED_MAGNITUDE))
        check_ranges(self, {"cell_m": FAULT_RANGES["cell_m"]})
        if what == "duration_s" and self.duration_s is None:
            raise ValueError(f"duration_s: {self.kind} needs a duration range (its magnitude)")
        if what == "start_s" and (self.start_s is None or self.duration_s is not None):
            raise ValueError(f"start_s: {self.kind} needs a start range and no duration")
        if what not in ("duration_s", "start_s") and self.magnitude is None:
            raise ValueError(f"magnitude: {self.kind} needs a range of {what}")
        if self.log_scale and self.magnitude_range[0] <= 0:
            raise ValueError("log_scale: needs a magnitude range above 0")
        if self.axis not in AXES:
            raise ValueError(f"axis: must be one of {', '.join(AXES)}, got {self.axis!r}")


@dataclass(frozen=True)
class MissionChoice:
    """A base mission file; cases fly the base missions in turn."""

    path: str = field(metadata={"file": True})


@dataclass(frozen=True)
class EstimatorChoice:
    """An estimator plugin and how many cases fly it (case ids run in blocks, in file order)."""

    name: str
    cases: int
    params: Any = None  # merged into the base mission's estimator params when it names the same estimator

    def validate(self) -> None:
        _check_plugin("estimator", self.name)
        check_ranges(self, {"cases": closed(0, 1_000_000)})
        if self.params is not None and not isinstance(self.params, dict):
            raise ValueError("params: expected a mapping of keys")


@dataclass(frozen=True)
class BackendChoice:
    """A backend plugin and its weight in the draw; protocol backends fly the sim mission on their emulator."""

    name: str
    weight: float = 1.0

    def validate(self) -> None:
        _check_plugin("backend", self.name)
        check_ranges(self, {"weight": above(0.0, 1e6)})


def _check_plugin(kind: str, name: str) -> None:
    try:
        plugins.load(kind, name)
    except plugins.PluginError as exc:
        raise ValueError(f"name: {exc}") from None


@dataclass(frozen=True)
class Campaign:
    """A whole campaign file."""

    name: str
    seed: int
    missions: tuple[MissionChoice, ...]
    estimators: tuple[EstimatorChoice, ...]
    backends: tuple[BackendChoice, ...] = (BackendChoice("sim"),)
    grounds: tuple[str, ...] = ()  # ground textures to draw from (empty: each mission's own ground)
    faults: tuple[FaultDistribution, ...] = ()  # one per case, in turn (empty: nominal flights)
    max_time_s: float | None = None  # overrides the missions' time limit
    flight_logs: bool = False  # also write each case's flight.mcap (about 2 MB a case)

    @property
    def count(self) -> int:
        return sum(e.cases for e in self.estimators)

    def validate(self) -> None:
        for key in ("missions", "estimators", "backends"):
            if not getattr(self, key):
                raise ValueError(f"{key}: needs at least one entry")
        check_ranges(self, {"seed": MISSION_RANGES["seed"], "max_time_s": MISSION_RANGES["max_time_s"]})
        for i, ground in enumerate(self.grounds):
            if ground not in ("mosaic",) + SKIMAGE_TEXTURES:
                raise ValueError(f"grounds[{i}]: unknown texture {ground!r}; known: mosaic, "
                                 + ", ".join(SKIMAGE_TEXTURES))
        names = [f.name for f in self.faults]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"faults[{i}]: the label {name!r} is used twice (give each a `label`)")
        for e in self.estimators:
            applicable = [f for f in self.faults if not f.estimators or e.name in f.estimators]
            if e.cases and self.faults and not applicable:
                raise ValueError(f"faults: none applies to estimator {e.name!r}")
            supported = plugins.load("estimator", e.name).supported_faults
            for f in applicable:
                if f.kind == "mapper_death" and f.kind not in supported:
                    raise ValueError(f"faults: estimator {e.name!r} cannot inject mapper_death "
                                     "(limit the fault with `estimators:`)")


def load_campaign(path: str | Path) -> Campaign:
    """Parse and validate a campaign file; raises MissionError naming file, line, column and key."""
    return load_file(path, Campaign)
