"""The rerun adapter: every rerun call of the project lives here; nothing else imports rerun.

An observer of the executive's step records that logs, on the `sim_time` timeline: the camera (a Pinhole under a
Transform3D at the estimated camera pose, so its image stands in the 3D view) with tracked features, map points
and keyframes (frusta where the estimator gives their orientation), estimate and ground truth, setpoint and
waypoints, walls and the window, the state as a text log, and scalar plots. Every recording carries the
blueprint below (`blueprint()`): a large 3D view, the camera image, one error plot with x, y and z together, the
state log. A served stream (`--rerun serve`) listens on 127.0.0.1:9876 unless given another HOST:PORT
(`--rerun-bind`), and keeps serving after the flight until `shutdown()` (the CLI waits for Ctrl-C).
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from executive.records import StepRecord
from hal.types import CameraCalibration
from hal.world import World

QUALITY_LEVEL = {"good": 2.0, "poor": 1.0, "lost": 0.0}
SERVE_ADDRESS = "127.0.0.1:9876"  # loopback: a viewer on another machine needs an explicit --rerun-bind
CAMERA = "world/camera"
KEYFRAME_PLANE_M = 0.12  # image-plane distance of a keyframe's frustum


def blueprint() -> rrb.Blueprint:
    """The layout every recording opens with: the 3D world large, camera, error plot and state log beside it."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world (I, z down): camera, keyframes, paths, walls"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{CAMERA}/image", name="camera and tracked features"),
                rrb.TimeSeriesView(origin="plots/error", name="position error to the setpoint x, y, z [m]"),
                rrb.TextLogView(origin="log", name="state log"),
                row_shares=[3, 2, 2]),
            column_shares=[3, 2]),
        collapse_panels=True)


class RerunObserver:
    """Logs each step to a rerun recording (a file, a spawned viewer or a served stream). `target` is the
    .rrd file to save, or the HOST:PORT to serve on (default SERVE_ADDRESS); `url` is the served stream's."""

    def __init__(self, mode: str, target: str | None = None, world: World | None = None,
                 waypoints: list[np.ndarray] | None = None, truth=None, image_every: int = 15,
                 recording_id: str | None = None, calibration: CameraCalibration | None = None) -> None:
        self.rec = rr.RecordingStream("mav_executive", recording_id=recording_id)
        self.url: str | None = None
        self.serving = mode == "serve"
        if mode == "save":
            self.rec.save(target, default_blueprint=blueprint())
        elif mode == "spawn":
            self.rec.spawn(default_blueprint=blueprint())
        elif mode == "serve":
            host, _, port = (target or SERVE_ADDRESS).rpartition(":")
            sink = rr.GrpcServerSink(bind_ip=host.strip("[]"), port=int(port))
            self.rec.set_sinks(sink, default_blueprint=blueprint())
            self.url = sink.uri
        else:
            raise ValueError(f"rerun mode must be save, spawn or serve, got {mode!r}")
        self.calibration = calibration
        self.truth = truth
        self.image_every = image_every
        self.live = mode != "save"
        self._scalars: dict[str, tuple[list, list]] = {}
        self._points: dict[str, tuple[list, list]] = {}
        self._text: list[tuple[float, str]] = []
        self._frames = 0
        self._estimate: list[np.ndarray] = []
        self._truth_path: list[np.ndarray] = []
        self._log_static(world or World(), waypoints or [])

    def _log_static(self, world: World, waypoints: list[np.ndarray]) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        cal = self.calibration
        if cal is not None:
            rec.log(f"{CAMERA}/image", rr.Pinhole(image_from_camera=cal.K, resolution=[cal.width, cal.height],
                                                  camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.4),
                    static=True)
        for i, wall in enumerate(world.walls):
            (x0, y0), (x1, y1) = wall.start_m, wall.end_m
            yaw = math.atan2(y1 - y0, x1 - x0)
            rec.log(f"world/walls/{i}", rr.Boxes3D(
                centers=[((x0 + x1) / 2, (y0 + y1) / 2, -wall.height_m / 2)],
                half_sizes=[(wall.length_m / 2, wall.thickness_m / 2, wall.height_m / 2)],
                rotation_axis_angles=[rr.RotationAxisAngle(axis=(0, 0, 1), radians=yaw)],
                colors=[(150, 150, 160)]), static=True)
            for j, o in enumerate(wall.openings):
                c = wall.center_of(j)
                ux, uy = math.cos(yaw), math.sin(yaw)
                ring = [(c[0] + o.radius_m * math.cos(a) * ux, c[1] + o.radius_m * math.cos(a) * uy,
                         c[2] - o.radius_m * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 49)]
                rec.log(f"world/walls/{i}/opening_{j}", rr.LineStrips3D([ring], colors=[(255, 200, 0)]), static=True)
        for i, box in enumerate(world.boxes):
            (x0, y0), (x1, y1) = box.min_m, box.max_m
            rec.log(f"world/boxes/{i}", rr.Boxes3D(centers=[((x0 + x1) / 2, (y0 + y1) / 2, -box.height_m / 2)],
                                                  half_sizes=[((x1 - x0) / 2, (y1 - y0) / 2, box.height_m / 2)],
                                                  colors=[(170, 140, 100)]), static=True)
        if waypoints:
            rec.log("world/waypoints", rr.Points3D(np.array(waypoints), radii=0.04, colors=[(0, 200, 255)]),
                    static=True)

    def __call__(self, r: StepRecord) -> None:
        """Collect the step; a live viewer gets it at once, a file gets it in columns at close()."""
        for t in r.transitions:
            self._text.append((r.t_s, f"{t.source} -> {t.dest} ({t.trigger}: {t.reason})"))
        if r.setpoint_r_I is not None:
            self._series("world/setpoint", r.t_s, r.setpoint_r_I)
        if r.pose is not None:
            self._scalar("plots/quality", r.t_s, QUALITY_LEVEL[r.pose.quality.value])
            self._scalar("plots/keyframes", r.t_s, float(r.pose.keyframes))
            if r.pose.has_pose:
                self._estimate.append(np.asarray(r.pose.r_I, float))
                self._series("world/estimate", r.t_s, r.pose.r_I)
                if r.setpoint_r_I is not None:
                    for axis, value in zip("xyz", np.asarray(r.pose.r_I) - np.asarray(r.setpoint_r_I)):
                        self._scalar(f"plots/error/{axis}_m", r.t_s, float(value))
        if r.command is not None:
            self._scalar("plots/thrust_n", r.t_s, r.command.thrust_n)
        if self.truth is not None:
            truth = self.truth.latest()
            self._truth_path.append(truth.r_I)
            self._series("world/truth", r.t_s, truth.r_I)
        self._camera(r)
        if self.live:
            self._flush_columns()

    def _scalar(self, entity: str, t: float, value: float) -> None:
        self._scalars.setdefault(entity, ([], []))
        self._scalars[entity][0].append(t)
        self._scalars[entity][1].append(value)

    def _series(self, entity: str, t: float, position) -> None:
        self._points.setdefault(entity, ([], []))
        self._points[entity][0].append(t)
        self._points[entity][1].append(np.asarray(position, float))

    def _camera(self, r: StepRecord) -> None:
        """Every `image_every`-th frame as JPEG in the camera placed at the estimated pose, with the tracked
        features and the map of that step."""
        snap = r.snapshot
        for frame in r.batch.frames:
            self._frames += 1
            if self._frames % self.image_every:
                continue
            self.rec.set_time("sim_time", duration=frame.t_capture_s)
            self._camera_pose(r)
            self.rec.log(f"{CAMERA}/image", rr.Image(frame.image).compress(jpeg_quality=75))
            if snap is not None and len(snap.tracked_px):
                colours = np.where(snap.tracked_inlier[:, None], [[0, 255, 0]], [[255, 0, 0]])
                self.rec.log(f"{CAMERA}/image/features", rr.Points2D(snap.tracked_px, radii=2.0, colors=colours))
            if snap is not None and len(snap.map_points_I):
                self.rec.log("world/map/points", rr.Points3D(snap.map_points_I, radii=0.005, colors=[(200, 200, 200)]))
            if snap is not None and len(snap.keyframes_r_I):
                self._keyframes(snap)

    def _camera_pose(self, r: StepRecord) -> None:
        """The camera's Transform3D from the estimated body pose and the mount (R_IC = R_IH R_HC)."""
        pose, cal = r.pose, self.calibration
        if cal is None or pose is None or not pose.has_pose or pose.R_IH is None:
            return
        R_IH = np.asarray(pose.R_IH, float).reshape(3, 3)
        centre = np.asarray(pose.r_I, float) + R_IH @ np.asarray(cal.t_H_cam_m, float)
        self.rec.log(CAMERA, rr.Transform3D(translation=centre, mat3x3=R_IH @ np.asarray(cal.R_HC, float)))

    def _keyframes(self, snap) -> None:
        """Keyframe centres as points; with their orientations (and a calibration) each one as a frustum."""
        self.rec.log("world/map/keyframes", rr.Points3D(snap.keyframes_r_I, radii=0.02, colors=[(255, 255, 0)]))
        cal, rotations = self.calibration, snap.keyframes_R_IC
        if cal is None or rotations is None or len(rotations) != len(snap.keyframes_r_I):
            return
        for i, (centre, R_IC) in enumerate(zip(snap.keyframes_r_I, rotations)):
            self.rec.log(f"world/map/keyframes/{i}", rr.Transform3D(translation=centre, mat3x3=R_IC),
                         rr.Pinhole(image_from_camera=cal.K, resolution=[cal.width, cal.height],
                                    camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=KEYFRAME_PLANE_M,
                                    color=[255, 220, 0], line_width=0.003))

    def _flush_columns(self) -> None:
        """Send what was collected as columns (one call per entity, not one per step)."""
        rec = self.rec
        colours = {"world/setpoint": (255, 0, 255), "world/estimate": (0, 255, 0), "world/truth": (255, 80, 80)}
        for entity, (times, values) in self._scalars.items():
            if times:
                rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=times)],
                                 columns=rr.Scalars.columns(scalars=values))
        for entity, (times, positions) in self._points.items():
            if times:
                rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=times)],
                                 columns=rr.Points3D.columns(positions=np.array(positions)))
                rec.log(entity, rr.Points3D.from_fields(radii=0.03, colors=[colours.get(entity, (255, 255, 255))]),
                        static=True)
        if self._text:
            times, texts = zip(*self._text)
            rec.send_columns("log/state", indexes=[rr.TimeColumn("sim_time", duration=list(times))],
                             columns=rr.TextLog.columns(text=list(texts), level=["INFO"] * len(texts)))
        self._scalars = {}
        self._points = {}
        self._text = []

    def close(self) -> None:
        """Send the collected columns and the whole trajectories as lines, then flush the recording."""
        self._flush_columns()
        if len(self._estimate) > 1:
            self.rec.log("world/estimate_path", rr.LineStrips3D([np.array(self._estimate)], colors=[(0, 255, 0)]),
                         static=True)
        if len(self._truth_path) > 1:
            self.rec.log("world/truth_path", rr.LineStrips3D([np.array(self._truth_path)], colors=[(255, 80, 80)]),
                         static=True)
        self.rec.flush()
        if not self.serving:
            self.rec.disconnect()

    def shutdown(self) -> None:
        """Stop a served stream (the viewer keeps what it received); a no-op for the other modes."""
        if self.serving:
            self.rec.flush()
            self.rec.disconnect()
            self.serving = False
