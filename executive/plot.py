"""`executive plot LOG [--out DIR]`: PNG figures of a flight in the style of the paper's Figures 12 and 16.

position.png    the paper's main figure: x, y and height against time, setpoint, estimate and ground truth, the
                states shaded, RMS to the setpoint (tracked flight) in the legend
trajectory.png  top and side view (equal scale): truth over the estimate, the setpoint path, waypoints, walls, the
                window, the geofence
error.png       position error to the setpoint per axis (estimate, and truth in simulation), with its RMS
states.png      the state timeline
thrust.png      commanded thrust, the Eq. (7) safe-thrust value, the hover periods it averages, and the periods
                flown on it (safe thrust, blind landing) shaded
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from executive.flightlog import load_steps  # noqa: E402
from executive.mission.model import load_mission_text  # noqa: E402
from executive.vocabulary import State  # noqa: E402

STATE_NAMES = [str(s) for s in State if s is not State.FLIGHT]  # the leaf states, in the table's order
STATE_COLOURS = dict(zip(STATE_NAMES, plt.get_cmap("tab20").colors[::2] + plt.get_cmap("tab20").colors[1::2]))
TRUTH, ESTIMATE, SETPOINT = "tab:red", "tab:green", "tab:purple"


def _poses(steps: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    rows = [(p["t_capture_s"], *p["r_I"]) for s in steps for p in s["poses"] if p["r_I"] is not None]
    a = np.array(rows) if rows else np.zeros((0, 4))
    return a[:, 0], a[:, 1:]


def _setpoints(steps: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    rows = [(s["t_s"], *s["setpoint_r_I"]) for s in steps if s["setpoint_r_I"] is not None]
    a = np.array(rows) if rows else np.zeros((0, 4))
    return a[:, 0], a[:, 1:]


def _truth(truth: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([(t["t_s"], *t["r_I"]) for t in truth]) if truth else np.zeros((0, 4))
    return a[:, 0], a[:, 1:]


def state_runs(steps: list[dict]) -> list[tuple[str, float, float]]:
    """(state, start, end) of every stay in a state, in time order."""
    runs: list[tuple[str, float, float]] = []
    for s in steps:
        if runs and runs[-1][0] == s["state"]:
            runs[-1] = (s["state"], runs[-1][1], s["t_s"])
        else:
            if runs:
                runs[-1] = (runs[-1][0], runs[-1][1], s["t_s"])
            runs.append((s["state"], s["t_s"], s["t_s"]))
    return runs


def tracked_errors(steps: list[dict], truth: list[dict]) -> tuple[np.ndarray, np.ndarray | None]:
    """(estimate - setpoint, truth - setpoint) at the steps of tracked flight (the `flight` superstate) with a pose:
    the samples of the paper's RMS figures. Truth is None without a simulator."""
    picked = [i for i, s in enumerate(steps) if s["state"].startswith(State.FLIGHT) and s["poses"]
              and s["poses"][-1]["r_I"] is not None and s["setpoint_r_I"] is not None]
    est = np.array([np.subtract(steps[i]["poses"][-1]["r_I"], steps[i]["setpoint_r_I"]) for i in picked])
    est = est.reshape(-1, 3)
    if len(truth) != len(steps):
        return est, None
    gt = np.array([np.subtract(truth[i]["r_I"], steps[i]["setpoint_r_I"]) for i in picked]).reshape(-1, 3)
    return est, gt


def _rms_cm(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(e ** 2, axis=0)) * 100 if len(e) else np.full(3, np.nan)


def plot_log(path: Path, out_dir: Path, progress=None) -> list[Path]:
    """Write the five figures; returns their paths."""
    info, steps, truth = load_steps(path)
    if not steps:
        raise ValueError(f"{path}: no steps in this flight log")
    out_dir.mkdir(parents=True, exist_ok=True)
    mission = None
    if info.get("mission_text"):
        mission = load_mission_text(info["mission_text"], info["mission_path"], Path(info["mission_path"]).parent)
    written = []
    figures = (_position, _trajectory, _error, _states, _thrust)
    for i, draw in enumerate(figures):
        written.append(draw(steps, truth, mission, out_dir))
        if progress is not None:
            progress(i + 1, len(figures))
    return written


def _shade_states(ax, runs: list[tuple[str, float, float]]) -> None:
    for state, start, end in runs:
        ax.axvspan(start, end, color=STATE_COLOURS.get(state, "0.9"), alpha=0.18, lw=0)


def _state_legend(fig, runs: list[tuple[str, float, float]]) -> None:
    shown = list(dict.fromkeys(state for state, _, _ in runs))
    fig.legend([Patch(color=STATE_COLOURS.get(s, "0.9"), alpha=0.35) for s in shown], shown, loc="lower center",
               ncol=min(len(shown), 6), fontsize=8, frameon=False, title="state (shaded)", title_fontsize=8)


def _position(steps, truth, mission, out_dir: Path) -> Path:
    """Figs. 12 and 16 of the paper: each axis against time, setpoint, estimate and truth."""
    t_est, est = _poses(steps)
    t_sp, sp = _setpoints(steps)
    t_gt, gt = _truth(truth)
    e_est, e_gt = tracked_errors(steps, truth)
    rms_est, rms_gt = _rms_cm(e_est), _rms_cm(e_gt) if e_gt is not None else None
    runs = state_runs(steps)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True)
    sign = (1, 1, -1)  # height = -z
    for i, (ax, name) in enumerate(zip(axes, ("x [m]", "y [m]", "height -z [m]"))):
        _shade_states(ax, runs)
        if len(sp):
            ax.step(t_sp, sign[i] * sp[:, i], where="post", color=SETPOINT, lw=1.0, ls="--", label="setpoint")
        if len(est):
            ax.plot(t_est, sign[i] * est[:, i], color=ESTIMATE, lw=1.0,
                    label=f"estimate: RMS {rms_est[i]:.2f} cm to the setpoint")
        if len(gt):
            label = "ground truth" + (f": RMS {rms_gt[i]:.2f} cm to the setpoint" if rms_gt is not None else "")
            ax.plot(t_gt, sign[i] * gt[:, i], color=TRUTH, lw=1.0, label=label, zorder=3)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    abs_est = float(np.sqrt(np.mean(np.sum(e_est ** 2, axis=1)))) * 100 if len(e_est) else float("nan")
    axes[0].set_title(f"position against time (RMS over tracked flight, {len(e_est)} steps: estimate "
                      f"{abs_est:.2f} cm absolute)")
    axes[-1].set_xlabel("time [s]")
    _state_legend(fig, runs)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(fig, out_dir / "position.png", tight=False)


def _walls(top, side, mission) -> None:
    """Walls, window rims and the geofence, each labelled once per view."""
    labelled: set[tuple[int, str]] = set()

    def once(ax, name: str) -> str | None:
        if (id(ax), name) in labelled:
            return None
        labelled.add((id(ax), name))
        return name

    for box in mission.world.boxes:
        (x0, y0), (x1, y1) = box.min_m, box.max_m
        top.fill([x0, x1, x1, x0], [y0, y0, y1, y1], color="tan", ec="0.35", label=once(top, "boxes"), zorder=1)
        side.fill([x0, x1, x1, x0], [0.0, 0.0, box.height_m, box.height_m], color="tan", ec="0.35", zorder=1)
    for wall in mission.world.walls:
        (x0, y0), (x1, y1) = wall.start_m, wall.end_m
        top.plot([x0, x1], [y0, y1], color="0.35", lw=3, label=once(top, "walls"), zorder=1)
        across_x = abs(x1 - x0) < 1e-9  # seen edge-on in the side view: the wall's section, broken by its openings
        edges = [0.0]
        for j, o in enumerate(wall.openings):
            c = wall.center_of(j)
            top.plot([c[0]], [c[1]], "s", color="gold", mec="0.2", ms=8, label=once(top, "window"), zorder=4)
            if across_x:
                side.plot([c[0], c[0]], [-c[2] - o.radius_m, -c[2] + o.radius_m], color="gold", lw=5, zorder=4,
                          label=once(side, "window"))
                edges += [-c[2] - o.radius_m, -c[2] + o.radius_m]
        if across_x:
            edges.append(wall.height_m)
            for lo, hi in zip(edges[::2], edges[1::2]):
                side.plot([x0, x0], [lo, hi], color="0.35", lw=3, label=once(side, "walls"), zorder=1)
    g = mission.geofence
    x0, x1 = top.get_xlim()
    beyond = "" if g.x_m[0] >= x0 and g.x_m[1] <= x1 else " (beyond this view)"
    label = f"geofence x {g.x_m[0]:g}..{g.x_m[1]:g}, y {g.y_m[0]:g}..{g.y_m[1]:g} m, ceiling {g.max_height_m:g} m" \
        + beyond
    box = [(g.x_m[0], g.y_m[0]), (g.x_m[1], g.y_m[0]), (g.x_m[1], g.y_m[1]), (g.x_m[0], g.y_m[1]), (g.x_m[0], g.y_m[0])]
    top.plot(*zip(*box), color="tab:red", lw=1, ls="-.", label=label)
    side.plot([g.x_m[0], g.x_m[0], g.x_m[1], g.x_m[1]], [0, g.max_height_m, g.max_height_m, 0], color="tab:red",
              lw=1, ls="-.", label="geofence" + beyond)


def _view_limits(points: np.ndarray, margin: float = 0.5) -> tuple[tuple[float, float], ...]:
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    return tuple(zip(lo, hi))


def _trajectory(steps, truth, mission, out_dir: Path) -> Path:
    _, est = _poses(steps)
    _, sp = _setpoints(steps)
    _, gt = _truth(truth)
    fig, (top, side) = plt.subplots(2, 1, figsize=(11, 10), height_ratios=(3, 2))
    seen = [a for a in (est, gt, sp) if len(a)]
    if len(sp):
        top.plot(sp[:, 0], sp[:, 1], color=SETPOINT, lw=1.0, ls="--", label="setpoint path", zorder=2)
        side.plot(sp[:, 0], -sp[:, 2], color=SETPOINT, lw=1.0, ls="--", label="setpoint path", zorder=2)
    if len(est):
        top.plot(est[:, 0], est[:, 1], color=ESTIMATE, lw=1.6, label="estimate", zorder=2)
        side.plot(est[:, 0], -est[:, 2], color=ESTIMATE, lw=1.6, label="estimate", zorder=2)
    if len(gt):
        top.plot(gt[:, 0], gt[:, 1], color=TRUTH, lw=0.9, label="ground truth", zorder=3)
        side.plot(gt[:, 0], -gt[:, 2], color=TRUTH, lw=0.9, label="ground truth", zorder=3)
    if mission is not None:
        wps = np.array([(w.xy_m[0], w.xy_m[1], w.height_m) for w in mission.mission.waypoints]).reshape(-1, 3)
        if len(wps):
            top.plot(wps[:, 0], wps[:, 1], "o", color="tab:blue", ms=5, label="waypoints", zorder=4)
            side.plot(wps[:, 0], wps[:, 2], "o", color="tab:blue", ms=5, label="waypoints", zorder=4)
            seen.append(np.column_stack([wps[:, :2], -wps[:, 2]]))
        seen += [np.array([(x, y, -w.height_m) for x, y in (w.start_m, w.end_m)]) for w in mission.world.walls]
        seen += [np.array([(*b.min_m, -b.height_m), (*b.max_m, 0.0)]) for b in mission.world.boxes]
    if seen:
        (x0, x1), (y0, y1), (z0, z1) = _view_limits(np.vstack(seen))
        top.set_xlim(x0, x1)
        top.set_ylim(y1, y0)  # y to the right when looking along +x from above with z down
        side.set_xlim(x0, x1)
        side.set_ylim(-0.2, -z0)
    if mission is not None:
        _walls(top, side, mission)
    top.set(xlabel="x [m]", ylabel="y [m]", title="top view")
    side.set(xlabel="x [m]", ylabel="height -z [m]", title="side view (same scale)")
    for ax in (top, side):
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out_dir / "trajectory.png")


def _error(steps, truth, mission, out_dir: Path) -> Path:
    picked = [i for i, s in enumerate(steps) if s["state"].startswith(State.FLIGHT) and s["poses"]
              and s["poses"][-1]["r_I"] is not None and s["setpoint_r_I"] is not None]
    t = np.array([steps[i]["t_s"] for i in picked])
    e_est, e_gt = tracked_errors(steps, truth)
    rms_est = _rms_cm(e_est)
    rms_gt = _rms_cm(e_gt) if e_gt is not None else None
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz")):
        _shade_states(ax, state_runs(steps))
        if len(t):
            ax.plot(t, e_est[:, i] * 100, ".", ms=2, color=ESTIMATE, label=f"estimate: RMS {rms_est[i]:.2f} cm")
            if e_gt is not None:
                ax.plot(t, e_gt[:, i] * 100, ".", ms=2, color=TRUTH, label=f"ground truth: RMS {rms_gt[i]:.2f} cm")
            ax.legend(loc="upper right", fontsize=8, markerscale=4)
        ax.set_ylabel(f"{name} error [cm]")
        ax.grid(alpha=0.3)
    axes[0].set_title("position error to the setpoint over tracked flight (states shaded as in position.png)")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir / "error.png")


def _states(steps, truth, mission, out_dir: Path) -> Path:
    fig, ax = plt.subplots(figsize=(11, 4))
    t = np.array([s["t_s"] for s in steps])
    names = STATE_NAMES + list(dict.fromkeys(s["state"] for s in steps if s["state"] not in STATE_NAMES))
    level = np.array([names.index(s["state"]) for s in steps])
    ax.step(t, level, where="post", color="tab:blue")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set(xlabel="time [s]", ylabel="state", title="state timeline")
    ax.grid(alpha=0.3)
    return _save(fig, out_dir / "states.png")


def _thrust(steps, truth, mission, out_dir: Path) -> Path:
    fig, ax = plt.subplots(figsize=(11, 4.5))
    rows = np.array([(s["t_s"], s["command"][3]) for s in steps if s["command"] is not None]).reshape(-1, 2)
    ax.plot(rows[:, 0], rows[:, 1], lw=0.8, color="tab:blue", label="commanded thrust")
    safe = np.array([(s["t_s"], s["safe_thrust_n"]) for s in steps if s.get("safe_thrust_n") is not None])
    if len(safe):
        ax.step(safe[:, 0], safe[:, 1], where="post", color="black", lw=1.2, ls="--",
                label="safe thrust, Eq. (7): mean thrust of the hover samples (before any: of the last 2 s)")
    samples = [(s["t_s"], s["command"][3]) for s in steps if s["command"] is not None
               and any(tr[1] == State.HOVER and tr[3] == "converged" for tr in s["transitions"])]
    if samples:
        ax.plot(*zip(*samples), "kv", ms=6, label="hover converged: a sample of Eq. (7)")
    runs = state_runs(steps)
    for state, start, end in runs:
        if state == State.HOVER:
            ax.axvspan(start, end, color="tab:green", alpha=0.12, lw=0)
    flown = {State.SAFETHRUST: "tab:orange", State.BLINDLAND: "tab:red"}
    for state, start, end in runs:
        if state in flown:
            ax.axvspan(start, end, color=flown[state], alpha=0.3, lw=0)
    handles, labels = ax.get_legend_handles_labels()
    handles.append(Patch(color="tab:green", alpha=0.25))
    labels.append("hover periods")
    for state, colour in flown.items():
        periods = sum(1 for s, _, _ in runs if s == state)
        handles.append(Patch(color=colour, alpha=0.4))
        labels.append(f"{state}: {periods} period{'s' * (periods != 1)}")
    ax.legend(handles, labels, loc="lower right", fontsize=8)
    ax.set(xlabel="time [s]", ylabel="thrust [N]", title="thrust and the safe-thrust periods")
    ax.grid(alpha=0.3)
    return _save(fig, out_dir / "thrust.png")


def _save(fig, path: Path, tight: bool = True) -> Path:
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
