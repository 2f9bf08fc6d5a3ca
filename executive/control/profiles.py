"""Named controller profiles: LQR weights, the LTR knob q, observer form and reference shaping per axis.

The numbers were found offline by `python -m executive.control.tune PROFILE` (see tune.py) and are
stored here so designing a controller at runtime needs no search.
"""

from __future__ import annotations

from dataclasses import dataclass

TUNED_RATE_HZ = 20.0  # the profiles' weights were searched at this control rate ...
TUNED_DELAY_SAMPLES = 2  # ... and this loop delay (80.6 ms rounded up); elsewhere the figures differ


@dataclass(frozen=True)
class AxisWeights:
    """LQR weights on position, velocity and the output-error integrator, input weight and the observer noise.

    The Kalman observer uses process noise W0 + q^2 G G^T (G = plant input matrix) and unit measurement
    noise: q is the loop-transfer-recovery knob at the plant input, W0 = w_position^2 on the position state
    the nominal noise (a drifting position, as SLAM's) it recovers from. setpoint_weight b scales the static
    feed-forward (u = b Lambda r - K_x (x_hat - b Psi r) - K_i xi, as set-point weighting in PID): b = 1 is
    the full feed-forward of Figure 6, b < 1 leaves more of the reference to the integrator.
    """

    q_position: float
    q_velocity: float
    q_integral: float
    q_ltr: float
    w_position: float = 0.0
    setpoint_weight: float = 1.0
    r_force: float = 1.0


@dataclass(frozen=True)
class ReferenceShaping:
    """Reference model (second degree of freedom): the design plant driven by its own LQR.

    The model's force is a state with a weighted rate, so the feed-forward is smooth; its position error
    and force are clipped at runtime (max_error_m, max_force_fraction of the axis force limit) so large
    steps become feasible approaches instead of saturating the vehicle.
    """

    q_position: float
    q_velocity: float
    q_force: float
    r_force_rate: float
    max_error_m: float = 1.0
    max_force_fraction: float = 0.9


@dataclass(frozen=True)
class Profile:
    """A named set of per-axis designs (x and y share `xy`)."""

    name: str
    description: str
    observer_form: str  # "predictor" (x_hat[k|k-1]) or "filter" (current estimator x_hat[k|k])
    xy: AxisWeights
    z: AxisWeights
    reference_xy: ReferenceShaping | None = None
    reference_z: ReferenceShaping | None = None

    def weights(self, axis: str) -> AxisWeights:
        """Weights for axis 'x', 'y' or 'z'."""
        return self.z if axis == "z" else self.xy

    def reference(self, axis: str) -> ReferenceShaping | None:
        """Reference shaping for the axis, or None for the static feed-forward of paper Figure 6."""
        return self.reference_z if axis == "z" else self.reference_xy


PAPER = Profile(
    name="paper",
    description="reproduces Weiss et al. 2011 Figs. 7-8: PM 27.7 deg, GM 5.5 dB, T90 1 s, 20 % overshoot",
    observer_form="predictor",
    # `python -m executive.control.tune paper`: multi-start Nelder-Mead, 2-sample delay at 20 Hz, 1.2 kg Pelican
    xy=AxisWeights(q_position=70.5603, q_velocity=2.83300, q_integral=76.0244, q_ltr=1207.98, setpoint_weight=0.754324),
    z=AxisWeights(q_position=23.6654, q_velocity=13.0179, q_integral=58.2079, q_ltr=47.1400, setpoint_weight=0.792144),
)

DEFAULT = Profile(
    name="default",
    description="robust loop (PM >= 45 deg, GM >= 6 dB) with a reference model for fast, low-overshoot steps",
    observer_form="filter",
    # z: `python -m executive.control.tune default --part feedback` (maximum gain crossover under PM >= 50 deg,
    # |GM| >= 7.5 dB and a noise gain <= 100 N/m); references: `--part reference` (least peak force of a 1 m
    # step for T90 <= 0.95 s, overshoot <= 5 %). x, y: set by hand by the integrating engineer for a higher
    # crossover (3.56 rad/s, PM 46.5 deg, GM 6.1 dB) than the tuner's low-noise optimum (2.74 rad/s), which
    # missed the paper's 60 s hover RMS under gusts; the tuner's disturbance search under these margins and
    # noise gain finds (0.01, 99.4, 10.4, 1013) at 0.249 m per N against 0.250 here, so they are on the optimum.
    xy=AxisWeights(q_position=1.0, q_velocity=100.0, q_integral=10.0, q_ltr=1000.0),
    z=AxisWeights(q_position=3.30444, q_velocity=148.644, q_integral=9.27520, q_ltr=162.965),
    reference_xy=ReferenceShaping(q_position=174.186, q_velocity=3.59864, q_force=0.0, r_force_rate=0.00630137),
    reference_z=ReferenceShaping(q_position=501.323, q_velocity=10.7977, q_force=0.0, r_force_rate=0.0641897),
)

PROFILES: dict[str, Profile] = {p.name: p for p in (PAPER, DEFAULT)}
