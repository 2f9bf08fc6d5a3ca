"""PNG plots of a design: Nyquist and Bode of the loop at the plant input, 1 m step, closed-loop pole-zero map."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import control as ct
import numpy as np

from executive.control.analysis import frequency_grid, step_figures
from executive.control.design import AxisDesign


def _families(designs: dict[str, AxisDesign]) -> list[tuple[str, AxisDesign]]:
    """x and y are the same design; plot them once, labelled together."""
    return [("x, y", designs["x"]), ("z", designs["z"])]


def write_plots(designs: dict[str, AxisDesign], directory: str | Path) -> list[Path]:
    """Write nyquist.png, bode.png, step.png and pzmap.png into directory (created if needed)."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    profile = designs["x"].profile
    families = _families(designs)
    return [_nyquist(families, profile, out / "nyquist.png"), _bode(families, profile, out / "bode.png"),
            _step(families, profile, out / "step.png"),
            _pzmap(families, profile, designs["x"].plant.dt_s, out / "pzmap.png")]


def _unit_circle() -> np.ndarray:
    t = np.linspace(0, 2 * math.pi, 200)
    return np.cos(t) + 1j * np.sin(t)


def _nyquist(families: list[tuple[str, AxisDesign]], profile: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 6))
    for label, d in families:
        omega = frequency_grid(d.plant.dt_s)
        resp = ct.frequency_response(d.loop_ss(), omega)
        L = np.asarray(resp.magnitude) * np.exp(1j * np.asarray(resp.phase))
        line, = ax.plot(L.real, L.imag, label=f"{label}: PM {d.figures.phase_margin_deg:.1f} deg, "
                                               f"GM {d.figures.gain_margin_db:.2f} dB")
        ax.plot(L.real, -L.imag, "--", color=line.get_color(), linewidth=0.8)
    circle = _unit_circle()
    ax.plot(circle.real, circle.imag, ":", color="grey", linewidth=0.8)
    ax.plot([-1], [0], "r+", markersize=12)
    ax.set_xlim(-3, 1.5)
    ax.set_ylim(-2.5, 2.5)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("Re L(jw) [-]")
    ax.set_ylabel("Im L(jw) [-]")
    ax.set_title(f"Nyquist, loop at the plant input ({profile})")
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def _bode(families: list[tuple[str, AxisDesign]], profile: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    for label, d in families:
        omega = frequency_grid(d.plant.dt_s)
        resp = ct.frequency_response(d.loop_ss(), omega)
        mag_db = 20 * np.log10(np.asarray(resp.magnitude))
        phase = np.degrees(np.unwrap(np.asarray(resp.phase)))
        i_c = int(np.argmin(np.abs(np.log(omega / d.figures.gain_crossover_rad_s))))
        phase -= 360.0 * math.ceil(phase[i_c] / 360.0)  # phase at the gain crossover in (-360, 0]
        line, = ax_m.semilogx(omega, mag_db)
        margins = _margin_markers(ax_m, ax_p, d, omega, mag_db, phase, line.get_color())
        line.set_label(f"{label}: {margins}")
        ax_p.semilogx(omega, phase, label=label, color=line.get_color())
    ax_m.axhline(0, color="grey", linewidth=0.8)
    ax_p.axhline(-180, color="grey", linewidth=0.8)
    ax_m.set_ylabel("|L(jw)| [dB]")
    ax_p.set_ylabel("phase of L(jw) [deg]")
    ax_p.set_xlabel("frequency w [rad/s] (up to Nyquist)")
    ax_m.set_ylim(-40, 60)
    ax_p.set_ylim(-360, -90)  # around the -180 deg crossing; the delay's phase runs on below it near Nyquist
    for a in (ax_m, ax_p):
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8, loc="lower left")
    ax_m.set_title(f"Bode, loop at the plant input ({profile}); arrows: gain and phase margins")
    return _save(fig, path)


def _margin_markers(ax_m, ax_p, d: AxisDesign, omega: np.ndarray, mag_db: np.ndarray, phase: np.ndarray,
                    colour: str) -> str:
    """Arrows: the phase margin from -180 deg to the phase at the gain crossover, the gain margin from |L| at the
    phase crossover to 0 dB; returns their legend text."""
    f = d.figures
    log_w = np.log(omega)
    text = []
    if math.isfinite(f.gain_crossover_rad_s) and f.gain_crossover_rad_s > 0:
        wc = f.gain_crossover_rad_s
        at = float(np.interp(math.log(wc), log_w, phase))
        ax_p.annotate("", xy=(wc, at), xytext=(wc, -180.0), arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.5})
        ax_m.plot([wc], [0.0], "o", color=colour, ms=4)
        text.append(f"PM {f.phase_margin_deg:.1f} deg at {wc:.2f} rad/s")
    if math.isfinite(f.phase_crossover_rad_s) and f.phase_crossover_rad_s > 0 and math.isfinite(f.gain_margin_db):
        w180 = f.phase_crossover_rad_s
        at = float(np.interp(math.log(w180), log_w, mag_db))
        ax_m.annotate("", xy=(w180, at), xytext=(w180, 0.0), arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.5})
        ax_p.plot([w180], [-180.0], "o", color=colour, ms=4)
        text.append(f"GM {f.gain_margin_db:.2f} dB at {w180:.2f} rad/s")
    return ", ".join(text)


def _step(families: list[tuple[str, AxisDesign]], profile: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, (ax_y, ax_u) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for label, d in families:
        step = step_figures(d.closed_loop_ss(), d.plant.dt_s)
        ax_y.step(step["t"], step["y"], where="post",
                  label=f"{label}: T90 {d.figures.t90_s:.2f} s, overshoot {d.figures.overshoot_pct:.1f} %")
        ax_u.step(step["t"], step["u"], where="post", label=label)
    ax_y.axhline(0.9, color="grey", linewidth=0.8, linestyle=":")
    ax_y.axhline(1.0, color="grey", linewidth=0.8)
    ax_y.set_ylabel("measured position [m]")
    ax_u.set_ylabel("net force command [N]")
    ax_u.set_xlabel("time [s]")
    ax_u.set_xlim(0, 6)
    for a in (ax_y, ax_u):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax_y.set_title(f"1 m reference step on the design model ({profile})")
    return _save(fig, path)


def _pzmap(families: list[tuple[str, AxisDesign]], profile: str, dt: float, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 6))
    circle = _unit_circle()
    ax.plot(circle.real, circle.imag, color="grey", linewidth=0.8)
    for wn in (1.0, 32.0):
        s = wn * np.exp(1j * np.linspace(math.pi / 2, 3 * math.pi / 2, 200))
        z = np.exp(s * dt)
        ax.plot(z.real, z.imag, ":", color="grey", linewidth=0.8)
    for label, d in families:
        poles = np.array([p.z for p in d.figures.poles])
        sc = ax.plot(poles.real, poles.imag, "x", label=f"{label} poles")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            zeros = np.asarray(ct.zeros(d.closed_loop_ss()[0, 0]))
        zeros = zeros[np.abs(zeros) < 3]
        ax.plot(zeros.real, zeros.imag, "o", mfc="none", color=sc[0].get_color(), label=f"{label} zeros (r to y)")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlim(-1.2, 1.2)
    ax.set_ylim(-1.2, 1.2)
    ax.set_xlabel("Re z [-]")
    ax.set_ylabel("Im z [-]")
    ax.set_title(f"closed-loop poles and zeros; dotted: 1 and 32 rad/s ({profile})")
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
