"""The guards and effects the transition table names: plain functions of the mission context.

Guards only look; effects change the context or the vehicle. Entering a phase also runs that
phase's `enter` (executive.phases); an effect here belongs to one transition, not to a state.
"""

from __future__ import annotations

import logging

import numpy as np

from executive.context import MissionContext
from executive.excitation import requested_excitation
from hal.backend import HalError

log = logging.getLogger("executive")


# -- guards -------------------------------------------------------------------------------------------
def preflight_ok(ctx: MissionContext) -> bool:
    """A link, a battery above the low mark and a running estimator; the refusal says what is missing."""
    batch, health = ctx.batch, ctx.params.failsafe.health
    problems = []
    if batch is None or not batch.link.connected:
        problems.append("no link to the vehicle")
    elif batch.battery_v is not None and batch.battery_v < health.battery_low_v:
        problems.append(f"battery {batch.battery_v:.2f} V below {health.battery_low_v} V")
    if ctx.poses.failed:
        problems.append("the estimator failed to start")
    ctx.progress.refusal = "; ".join(problems)
    return not problems


def pose_good(ctx: MissionContext) -> bool:
    return ctx.pose_good()


def map_metric(ctx: MissionContext) -> bool:
    return ctx.map_metric()


def metric_pose_above_blind_height(ctx: MissionContext) -> bool:
    """A metric pose where the camera still sees the map: a landing can be flown on it."""
    return ctx.map_metric() and ctx.estimated_height_m() > ctx.params.land.blind_below_m


def acquire_retry_left(ctx: MissionContext) -> bool:
    return ctx.progress.acquire_attempts < ctx.params.takeoff.acquire_retries


def realign_due(ctx: MissionContext) -> bool:
    realign = ctx.params.realign
    return realign.enabled and ctx.poses.distance_since_realign_m >= realign.distance_m


def excitation_wanted(ctx: MissionContext) -> bool:
    """The estimator asks for a scale excitation the vehicle may fly: the hover flies it before the plan goes on."""
    return requested_excitation(ctx) is not None


def realign_retry_left(ctx: MissionContext) -> bool:
    return ctx.progress.realign_attempts < ctx.params.realign.retries


def waypoints_left(ctx: MissionContext) -> bool:
    return ctx.progress.waypoint_index < len(ctx.waypoints)


def more_waypoints(ctx: MissionContext) -> bool:
    return ctx.progress.waypoint_index + 1 < len(ctx.waypoints)


def plan_lands(ctx: MissionContext) -> bool:
    return ctx.params.land_at_end and not waypoints_left(ctx)


# -- effects ------------------------------------------------------------------------------------------
def begin_takeoff(ctx: MissionContext) -> None:
    """Calibrate g from the resting accelerometer (touchdown detection needs it), then arm."""
    if ctx.preflight_imu:
        ctx.g_cal = ctx.vertical.g = float(np.linalg.norm(np.mean(np.array(ctx.preflight_imu), axis=0)))
    try:
        ctx.backend.arm()
    except HalError as exc:
        ctx.progress.refusal = f"the vehicle refused to arm: {exc}"
        log.error("t=%.2f %s", ctx.now_s, ctx.progress.refusal)


def refuse_takeoff(ctx: MissionContext) -> None:
    log.error("t=%.2f takeoff refused: %s", ctx.now_s, ctx.progress.refusal)


def engage_controller(ctx: MissionContext) -> None:
    """Hand over to closed-loop control at the current pose, holding position there."""
    pose = ctx.poses.good
    ctx.controller.reset(pose.r_I, pose.yaw_rad)
    ctx.setpoint.yaw_rad = pose.yaw_rad
    ctx.hold_here()


def hover_at_takeoff(ctx: MissionContext) -> None:
    """Climb (at the cruise speed) to the takeoff height above where tracking began."""
    pose = ctx.poses.good
    ctx.setpoint.target_r_I = np.array([pose.r_I[0], pose.r_I[1], -ctx.params.takeoff_height_m])
    ctx.progress.leg_losses = 0  # losses while acquiring the map are not the first leg's


def retry_acquire(ctx: MissionContext) -> None:
    ctx.progress.acquire_attempts += 1
    ctx.estimator.restart_bootstrap()


def fly_to_waypoint(ctx: MissionContext) -> None:
    """Start a leg: the setpoint travels from where it is to the waypoint at the cruise speed."""
    ctx.setpoint.target_r_I = ctx.waypoints[ctx.progress.waypoint_index].r_I.copy()


def realign_failed(ctx: MissionContext) -> None:
    ctx.progress.realign_attempts += 1


def waypoint_done(ctx: MissionContext) -> None:
    ctx.progress.waypoint_index += 1
    ctx.progress.leg_losses = 0


def pose_good_on_a_leg_lost_too_often(ctx: MissionContext) -> bool:
    """Tracking is back, but it was lost `max_losses_per_leg` times on this leg (a texture-less stretch, a hole in
    the map): retried again, the vehicle flies into the same loss, each a blind coast nearer a wall (campaign case
    1012 crashed after the fourth)."""
    return (ctx.pose_good() and ctx.map_metric()
            and ctx.progress.leg_losses >= ctx.params.safe_thrust.max_losses_per_leg)


def hold_here(ctx: MissionContext) -> None:
    ctx.hold_here()


def note_degraded(ctx: MissionContext) -> None:
    ctx.progress.degraded = True


def cut_motors(ctx: MissionContext) -> None:
    """On the ground (touchdown) or before takeoff: the autopilot's normal disarm, through its landed check."""
    ctx.backend.disarm()


def emergency_stop(ctx: MissionContext) -> None:
    """A tumbling vehicle: the motors stop now, in the air (the autopilot's forced disarm)."""
    log.error("t=%.2f EMERGENCY: motors stopped in the air", ctx.now_s)
    ctx.backend.emergency_disarm()
