"""The estimator plugin interface: sensor batches in, timestamped body poses out.

Estimators register under the entry-point group ``executive.estimators`` and are
constructed with ``cls(params, context)``. Only estimators that declare
``needs_evaluation_channel`` (motion capture) receive ground truth in their context.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hal.types import CameraCalibration, SensorBatch
from hal.vehicle import VehicleParams


class TrackingQuality(enum.Enum):
    """PTAM's tracking quality: good, poor (pose usable with care), lost (no pose)."""

    GOOD = "good"
    POOR = "poor"
    LOST = "lost"


class PoseFlag(enum.StrEnum):
    """What an estimate says about itself besides its quality; the executive reads NO_METRIC_SCALE and
    INCONSISTENT_MOTION (not flown on)."""

    NO_METRIC_SCALE = "no_metric_scale"  # the map's scale is not yet known in metres: no mission steps
    BOOTSTRAP = "bootstrap"  # the map is still being initialised
    BOOTSTRAP_DONE = "bootstrap_done"  # this frame initialised the map
    BOOTSTRAP_FAILED = "bootstrap_failed"
    TOO_CLOSE = "too_close"  # the camera is too near the ground to see the map
    INCONSISTENT_MOTION = "inconsistent_motion"  # the visual pose disagrees with the inertial prediction
    KEYFRAME = "keyframe"  # this frame became a keyframe
    RELOCALISING = "relocalising"
    RELOCALISED = "relocalised"
    DEAD_RECKONING = "dead_reckoning"  # relocalised from the dead-reckoned pose hypothesis
    APPEARANCE = "appearance"  # relocalised from keyframe appearance
    STORED_MAP = "stored_map"  # tracking a map loaded from disk
    MAPPING_STOPPED = "mapping_stopped"  # mapping has died: tracking goes on with the last map
    DROPOUT = "dropout"  # motion capture lost the markers


@dataclass(frozen=True)
class PoseEstimate:
    """The body pose in the inertial frame at a capture time; r_I and R_IH are None when lost."""

    t_capture_s: float
    t_available_s: float  # when the estimator delivered it (capture + processing delay)
    quality: TrackingQuality
    r_I: np.ndarray | None = None
    R_IH: np.ndarray | None = None
    keyframes: int = 0
    points: int = 0
    scale: float = 1.0
    flags: frozenset[PoseFlag] = field(default_factory=frozenset)

    @property
    def has_pose(self) -> bool:
        return self.r_I is not None and self.quality is not TrackingQuality.LOST

    @property
    def yaw_rad(self) -> float:
        """Yaw of R_IH (ZYX Tait-Bryan)."""
        R = self.R_IH
        return float(np.arctan2(R[1, 0], R[0, 0]))


@dataclass(frozen=True)
class RealignResult:
    """What a realign to gravity did: the map rotation removed and the jump of the position estimate."""

    applied: bool
    rotation_rad: float
    delta_r_I: np.ndarray
    reason: str = ""


@dataclass(frozen=True)
class EstimatorSnapshot:
    """What the estimator holds now, for visualisation only: tracked features and the map in I."""

    tracked_px: np.ndarray  # (N, 2) pixel positions of the features tracked in the newest frame
    tracked_inlier: np.ndarray  # (N,) bool: used by the pose (inlier) or rejected
    map_points_I: np.ndarray  # (M, 3)
    keyframes_r_I: np.ndarray  # (K, 3) keyframe camera centres
    frame_seq: int = -1  # the camera frame the features belong to
    keyframes_R_IC: np.ndarray | None = None  # (K, 3, 3) keyframe camera orientations (camera to I), if known


@dataclass(frozen=True)
class MapInfo:
    """The size of an estimator's map (a map-building estimator's `map_info()`)."""

    keyframes: int = 0
    points: int = 0


@dataclass(frozen=True)
class ScaleExcitation:
    """An estimator's request to the executive: bob the hover setpoint vertically, `amplitude_m` at
    `frequency_hz`, so the map's scale becomes observable (in a still hover it is not)."""

    amplitude_m: float
    frequency_hz: float


class CapabilityMissing(NotImplementedError):
    """The estimator lacks an optional capability (map storage, fault injection)."""


@dataclass(frozen=True)
class EstimatorContext:
    """What an estimator may know besides the sensor batches it is given."""

    vehicle: VehicleParams
    seed: int
    calibration: CameraCalibration | None
    evaluation: Any = None  # ground truth; only for estimators with needs_evaluation_channel
    live: bool = False  # sensor data arrive in real time: heavy work must not run inline on the tick
    has_imu: bool = True  # the sensor batches carry IMU samples
    starts_on_ground: bool = True  # the vehicle rests on the ground it takes off from (a flight, not a dataset)
    start_xy_m: tuple[float, float] | None = None  # where the vehicle starts in I, when the backend knows
    start_yaw_rad: float | None = None


class Estimator(ABC):
    """A pose source for the executive: `update` is required, every other capability has a safe default."""

    description: ClassVar[str] = ""
    Params: ClassVar[type | None] = None
    needs_evaluation_channel: ClassVar[bool] = False
    builds_maps: ClassVar[bool] = False  # True: `map_info`, `save_map` and `load_map` work
    supported_faults: ClassVar[tuple[str, ...]] = ()  # the names inject_fault accepts

    @abstractmethod
    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        """Consume one sensor batch; return the poses completed since the last call, oldest first."""

    def realign(self) -> RealignResult:
        """Realign the map to gravity (call while hovering). Default: nothing to do."""
        return RealignResult(applied=False, rotation_rad=0.0, delta_r_I=np.zeros(3), reason="not supported")

    def restart_bootstrap(self) -> bool:
        """Throw away a map that never became metric and initialise again; False: nothing to restart."""
        return False

    def scale_excitation(self) -> ScaleExcitation | None:
        """The vertical excitation the estimator asks for while hovering (None: none; motion capture never)."""
        return None

    def map_info(self) -> MapInfo:
        """The size of the map built so far (an empty map for estimators without one)."""
        return MapInfo()

    def save_map(self, path: Path) -> Path:
        """Store the map under `path` (a directory); returns where it went."""
        raise CapabilityMissing(f"{type(self).__name__} builds no map to save")

    def load_map(self, path: Path) -> None:
        """Start from a stored map (before the first update)."""
        raise CapabilityMissing(f"{type(self).__name__} cannot load a stored map")

    def snapshot(self) -> EstimatorSnapshot | None:
        """Tracked features and map for visualisation (read-only; None when there is nothing to show)."""
        return None

    def inject_fault(self, name: str) -> None:
        """Make one of `supported_faults` happen now (fault injection in tests and campaigns). Default: none."""
        raise CapabilityMissing(f"{type(self).__name__} cannot inject the fault {name!r} "
                                f"(it supports: {', '.join(self.supported_faults) or 'none'})")

    def close(self) -> None:
        """Stop background work. Idempotent."""
