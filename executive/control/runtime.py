"""Runtime of one axis of the LQG/LTR controller: numpy only, one call pair per control period.

The arithmetic is that of design._controller_matrices (the exported state-space), plus what a linear
system cannot express: a missing measurement (predict only), the force actually applied after the
input limits fed to the observer, conditional integration (anti-windup) and the reference model's clips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AxisGains:
    """Everything one axis needs at runtime (arrays are 1-D where the design has a single row/column)."""

    dt_s: float
    F: np.ndarray
    G: np.ndarray
    C: np.ndarray
    psi: np.ndarray
    lam: float
    n_plant: int
    K_x: np.ndarray
    K_i: float
    L: np.ndarray
    M: np.ndarray
    filter_form: bool
    setpoint_weight: float = 1.0
    K_ref: np.ndarray | None = None
    ref_max_error_m: float = math.inf
    u_ref_limits: tuple[float, float] | None = None


class AxisController:
    """One axis: observer, output-error integrator, feed-forward or reference model, state feedback."""

    def __init__(self, gains: AxisGains) -> None:
        self.g = gains
        n = gains.F.shape[0]
        self._FG = np.hstack([gains.F, gains.G[:, None]])  # [F | G] for one matmul per update
        self.x_hat = np.zeros(n)
        self.xi = 0.0
        self.x_ref = np.zeros(n)
        self.u_ref = 0.0
        self.hold = False
        self.integrating = True
        self._x_bar = self.x_hat
        self._innovation: float | None = None
        self._y_err = 0.0
        self._r = 0.0
        self._u_demand = 0.0

    def reset(self, position: float) -> None:
        """At rest at `position`: estimate and reference model there, integrator zero."""
        g = self.g
        self.x_hat = g.psi * position
        self.x_ref = g.psi * position
        self.u_ref = g.lam * position
        self.xi = 0.0
        self._r = position
        self._x_bar = self.x_hat
        self._innovation = None

    def resync(self, position: float) -> None:
        """As `reset` at `position`, keeping the integrator: the trim and wind it learnt still hold."""
        xi = self.xi
        self.reset(position)
        self.xi = xi

    def shift(self, delta: float) -> None:
        """Frame jump new = old + delta: move every position-like state so the command is unchanged.

        With a set-point weight b < 1 the static feed-forward alone would change u by (b - 1) K_x Psi delta
        (plus b Lambda delta); the integrator absorbs that, as in bumpless transfer.
        """
        g = self.g
        self.x_hat = self.x_hat + g.psi * delta
        self.x_ref = self.x_ref + g.psi * delta
        self.u_ref += g.lam * delta
        self._r += delta
        if g.K_ref is None and g.K_i != 0.0:
            b = g.setpoint_weight
            du = ((b - 1.0) * float(g.K_x @ g.psi) + b * g.lam) * delta
            self.xi += du / g.K_i

    def demand(self, y: float | None, r: float) -> float:
        """Force demand u[k] from the measurement y[k] (None: predict only) and the reference r[k]."""
        g = self.g
        self._r = r
        x_hat = self.x_hat
        if g.K_ref is None:
            x_ref = g.psi * (g.setpoint_weight * r)
            u_ref = g.lam * g.setpoint_weight * r
            y_ref = r
        else:
            x_ref = self.x_ref
            u_ref = self.u_ref
            y_ref = float(g.C @ x_ref)
        if y is None:
            self._innovation = None
            x_bar = x_hat
            y_now = float(g.C @ x_hat)
        else:
            innovation = y - float(g.C @ x_hat)
            self._innovation = innovation
            x_bar = x_hat + g.M * innovation if g.filter_form else x_hat
            y_now = y
        self._x_bar = x_bar
        self._y_err = y_now - y_ref
        u = u_ref - float(g.K_x @ (x_bar - x_ref)) - g.K_i * self.xi
        self._u_demand = u
        return u

    def commit(self, u_applied: float) -> None:
        """Advance one period with the force actually applied (after limits): integrator, observer, reference."""
        g = self.g
        step = g.dt_s * self._y_err
        saturated = self._u_demand - u_applied
        pushes_further = abs(saturated) > 1e-9 and saturated * (-g.K_i * step) > 0.0
        self.integrating = not (self.hold or pushes_further)
        if self.integrating:
            self.xi += step
        if g.filter_form:
            base = self._x_bar
        else:
            base = self.x_hat
        self.x_hat = self._FG @ np.append(base, u_applied)
        if not g.filter_form and self._innovation is not None:
            self.x_hat += g.L * self._innovation
        if g.K_ref is not None:
            self._advance_reference()

    def actual_force(self) -> float | None:
        """The model's actual force over the period just committed (mean of its start and end), on an axis whose
        plant has the attitude loop's force states (x, y); None on the others (z)."""
        if self.g.n_plant < 4:
            return None
        return 0.5 * (float(self._x_bar[2]) + float(self.x_hat[2]))

    def _advance_reference(self) -> None:
        """Reference model: x_ref[k+1] = F x_ref + G u_ref, u_ref[k+1] = u_ref + dt w, w = -K_ref e (clipped)."""
        g = self.g
        n_p = g.n_plant
        err = self.x_ref[:n_p] - g.psi[:n_p] * self._r
        err[0] = min(max(err[0], -g.ref_max_error_m), g.ref_max_error_m)
        w = -(float(g.K_ref[:n_p] @ err) + g.K_ref[n_p] * (self.u_ref - g.lam * self._r))
        self.x_ref = self._FG @ np.append(self.x_ref, self.u_ref)
        u_next = self.u_ref + g.dt_s * w
        if g.u_ref_limits is not None:
            u_next = min(max(u_next, g.u_ref_limits[0]), g.u_ref_limits[1])
        self.u_ref = u_next
