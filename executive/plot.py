"""`executive plot LOG [--out DIR]`: PNG figures of a flight in the style of the paper's Figures 12 and 16.

trajectory.png  top and side view: estimate and ground truth, waypoints, walls and the window
error.png       position error to the setpoint per axis, with its RMS
states.png      the state timeline
thrust.png      commanded thrust, with the safe-thrust and blind-landing periods shaded
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from executive.flightlog import load_steps  # noqa: E402
from executive.mission.model import load_mission_text  # noqa: E402
from executive.vocabulary import State  # noqa: E402

STATE_NAMES = [str(s) for s in State if s is not State.FLIGHT]  # the leaf states, in the table's order


def _poses(steps: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    rows = [(p["t_capture_s"], *p["r_I"]) for s in steps for p in s["poses"] if p["r_I"] is not None]
    a = np.array(rows) if rows else np.zeros((0, 4))
    return a[:, 0], a[:, 1:]


def plot_log(path: Path, out_dir: Path, progress=None) -> list[Path]:
    """Write the four figures; returns their paths."""
    info, steps, truth = load_steps(path)
    if not steps:
        raise ValueError(f"{path}: no steps in this flight log")
    out_dir.mkdir(parents=True, exist_ok=True)
    mission = None
    if info.get("mission_text"):
        mission = load_mission_text(info["mission_text"], info["mission_path"], Path(info["mission_path"]).parent)
    written = []
    for i, draw in enumerate((_trajectory, _error, _states, _thrust)):
        written.append(draw(steps, truth, mission, out_dir))
        if progress is not None:
            progress(i + 1, 4)
    return written


def _trajectory(steps, truth, mission, out_dir: Path) -> Path:
    _, est = _poses(steps)
    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 5.5))
    if truth:
        gt = np.array([t["r_I"] for t in truth])
        top.plot(gt[:, 0], gt[:, 1], color="tab:red", lw=1.2, label="ground truth")
        side.plot(gt[:, 0], -gt[:, 2], color="tab:red", lw=1.2, label="ground truth")
    if len(est):
        top.plot(est[:, 0], est[:, 1], color="tab:green", lw=1.0, label="estimate")
        side.plot(est[:, 0], -est[:, 2], color="tab:green", lw=1.0, label="estimate")
    if mission is not None:
        wps = [(w.xy_m[0], w.xy_m[1], w.height_m) for w in mission.mission.waypoints]
        if wps:
            w = np.array(wps)
            top.plot(w[:, 0], w[:, 1], "o", color="tab:blue", ms=5, label="waypoints")
            side.plot(w[:, 0], w[:, 2], "o", color="tab:blue", ms=5, label="waypoints")
        for wall in mission.world.walls:
            (x0, y0), (x1, y1) = wall.start_m, wall.end_m
            top.plot([x0, x1], [y0, y1], color="0.3", lw=3)
            for j, o in enumerate(wall.openings):
                c = wall.center_of(j)
                top.plot([c[0]], [c[1]], "s", color="gold", ms=8)
                a = np.linspace(0, 2 * np.pi, 60)
                side.plot(c[0] + 0 * a, -c[2] + o.radius_m * np.sin(a), color="gold")
                side.plot([c[0], c[0]], [0, wall.height_m], color="0.3", lw=1, ls=":")
    top.set(xlabel="x [m]", ylabel="y [m]", title="top view", aspect="equal")
    side.set(xlabel="x [m]", ylabel="height [m]", title="side view")
    top.invert_yaxis()  # y to the right when looking along +x from above with z down
    for ax in (top, side):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out_dir / "trajectory.png")


def _error(steps, truth, mission, out_dir: Path) -> Path:
    rows = [(s["t_s"], *(np.array(s["poses"][-1]["r_I"]) - np.array(s["setpoint_r_I"])))
            for s in steps if s["poses"] and s["poses"][-1]["r_I"] is not None and s["setpoint_r_I"] is not None
            and s["state"].startswith("flight")]
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    a = np.array(rows) if rows else np.zeros((0, 4))
    for i, (ax, name) in enumerate(zip(axes, "xyz")):
        if len(a):
            rms = float(np.sqrt(np.mean(a[:, i + 1] ** 2)))
            ax.plot(a[:, 0], a[:, i + 1] * 100, lw=0.8, label=f"RMS {rms * 100:.2f} cm")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_ylabel(f"{name} error [cm]")
        ax.grid(alpha=0.3)
    axes[0].set_title("position error to the setpoint (estimate, flight phases)")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir / "error.png")


def _states(steps, truth, mission, out_dir: Path) -> Path:
    fig, ax = plt.subplots(figsize=(11, 4))
    t = np.array([s["t_s"] for s in steps])
    names = STATE_NAMES + list(dict.fromkeys(s["state"] for s in steps if s["state"] not in STATE_NAMES))
    level = np.array([names.index(s["state"]) for s in steps])
    ax.step(t, level, where="post", color="tab:blue")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set(xlabel="time [s]", title="state timeline")
    ax.grid(alpha=0.3)
    return _save(fig, out_dir / "states.png")


def _thrust(steps, truth, mission, out_dir: Path) -> Path:
    fig, ax = plt.subplots(figsize=(11, 4))
    rows = [(s["t_s"], s["command"][3]) for s in steps if s["command"] is not None]
    if rows:
        a = np.array(rows)
        ax.plot(a[:, 0], a[:, 1], lw=0.8, color="tab:blue", label="commanded thrust")
    colours = {State.SAFETHRUST: "orange", State.BLINDLAND: "red"}
    labelled = set()
    run_start, run_state = None, None
    for s in steps + [{"t_s": steps[-1]["t_s"], "state": None}]:
        if s["state"] != run_state:
            if run_state in colours:
                ax.axvspan(run_start, s["t_s"], color=colours[run_state], alpha=0.2,
                           label=None if run_state in labelled else run_state)
                labelled.add(run_state)
            run_start, run_state = s["t_s"], s["state"]
    ax.set(xlabel="time [s]", ylabel="thrust [N]", title="thrust and safe-thrust periods")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, out_dir / "thrust.png")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
