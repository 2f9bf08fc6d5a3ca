"""The executive's own sensing each step, beside the estimator: the vertical filter, the tilt seen since
lift-off and the horizontal dead reckoning, each fed the IMU and the good poses."""

from __future__ import annotations

from estimators.base import PoseEstimate, TrackingQuality
from executive.context import MissionContext
from hal.types import SensorBatch


def update_sensing(ctx: MissionContext, batch: SensorBatch, poses: list[PoseEstimate], at_rest: bool) -> None:
    """IMU, barometer and the good poses into the vertical filter, the liftoff tilt and the dead reckoning;
    `at_rest` on the ground before takeoff (the vertical speed is zero, the pad levels the gyro)."""
    vertical = ctx.vertical
    vertical.predict(batch.imu, batch.attitude)
    vertical.update_baro(batch.baro)
    good = [p for p in poses if p.has_pose and p.quality is TrackingQuality.GOOD]
    for pose in good:
        vertical.update_height(float(pose.r_I[2]))
    if at_rest and batch.imu:
        vertical.update_at_rest()
        ctx.liftoff_tilt.at_rest(batch)
    else:
        ctx.liftoff_tilt.update(batch)
    with_attitude = [p for p in good if p.R_IH is not None]
    ctx.ins.step(batch, with_attitude[-1].R_IH if with_attitude else None, ctx.poses.velocity_sample(ctx.now_s),
                 ctx.now_s)
