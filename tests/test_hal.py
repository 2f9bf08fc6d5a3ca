"""The HAL contract run against every backend that exists; the frame helpers; the HAL's place in the layout."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hal import frames
from hal.sim.backend import SimBackend
from tests.hal_contract import HalContract


class TestSimBackendContract(HalContract):
    def make_backend(self):
        return SimBackend(seed=3)


def test_a_backend_without_vision_input_sends_no_vision_pose():
    """An optional capability with a safe default (as AP_HAL has): the sim takes no external pose."""
    sim = SimBackend(seed=1)
    assert sim.send_vision_pose(0.5, np.array([1.0, -2.0, -1.5]), np.eye(3), reset=False) is False


# -- frame helpers, against scipy's Rotation as the independent reference -------------------------------------------
def test_wrap_angle_lands_in_minus_pi_to_pi_and_keeps_the_direction():
    angles = np.random.default_rng(1).uniform(-30.0, 30.0, 500)
    wrapped = np.array([frames.wrap_angle(float(a)) for a in angles])
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))
    assert np.allclose(np.cos(wrapped), np.cos(angles)) and np.allclose(np.sin(wrapped), np.sin(angles))
    assert frames.wrap_angle(math.pi) == -math.pi


def test_R_IH_is_zyx_tait_bryan():
    for roll, pitch, yaw in np.random.default_rng(2).uniform(-1.5, 1.5, (50, 3)):
        expected = Rotation.from_euler("ZYX", (yaw, pitch, roll)).as_matrix()
        assert frames.R_IH(roll, pitch, yaw) == pytest.approx(expected, abs=1e-14)
    assert frames.R_z(0.7) == pytest.approx(frames.R_IH(0.0, 0.0, 0.7), abs=1e-15)


def test_so3_exp_log_and_angle_match_rotation_vectors():
    rng = np.random.default_rng(3)
    for w in np.concatenate([rng.normal(0.0, 1.0, (50, 3)), [[1e-14, 0.0, 0.0], [0.0, math.pi - 1e-8, 0.0]]]):
        R = frames.so3_exp(w)
        assert R == pytest.approx(Rotation.from_rotvec(w).as_matrix(), abs=1e-12)
        assert frames.rotation_angle(R) == pytest.approx(Rotation.from_matrix(R).magnitude(), abs=1e-7)
        w_back = frames.so3_log(R)
        assert frames.so3_exp(w_back) == pytest.approx(R, abs=1e-7)
    assert frames.skew(np.array([1.0, 2.0, 3.0])) @ np.array([4.0, 5.0, 6.0]) == pytest.approx(
        np.cross([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]))
    axis = np.array([0.0, 0.6, 0.8])
    assert frames.rotation_about(axis, 0.3) == pytest.approx(frames.so3_exp(0.3 * axis), abs=1e-15)


def test_rotation_between_takes_a_onto_b_also_when_opposite():
    rng = np.random.default_rng(4)
    for a, b in list(rng.normal(size=(30, 2, 3))) + [(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -2.0]))]:
        R = frames.rotation_between(a, b)
        assert R @ (a / np.linalg.norm(a)) == pytest.approx(b / np.linalg.norm(b), abs=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_orthonormalize_returns_the_nearest_rotation():
    R = frames.so3_exp(np.array([0.1, -0.2, 0.3]))
    noisy = R + np.random.default_rng(5).normal(0.0, 1e-6, (3, 3))
    fixed = frames.orthonormalize(noisy)
    assert fixed @ fixed.T == pytest.approx(np.eye(3), abs=1e-14) and fixed == pytest.approx(R, abs=1e-5)


# -- the HAL's place in the layout (its imports: tests/test_layout.py) -------------------------------------------
HAL = Path(__file__).resolve().parents[1] / "hal"


def test_the_protocol_backends_on_a_real_link_never_load_the_simulator():
    """Imported, and constructed for a real port / link (which fails here: nothing is attached), the AscTec
    and MAVLink backends load neither hal.sim nor their emulators."""
    script = textwrap.dedent("""
        import sys
        from hal.asctec.backend import AscTecBackend
        from hal.asctec.params import AscTecParams
        from hal.backend import HalError
        from hal.mavlink.backend import MavlinkBackend
        from hal.mavlink.params import MavlinkParams
        for make in (lambda: AscTecBackend(AscTecParams(port="/dev/ttyASCTEC_MISSING")),
                     lambda: MavlinkBackend(MavlinkParams(url="udpin:127.0.0.1:0", connect_timeout_s=0.2))):
            try:
                make()
            except HalError as exc:
                print("refused:", exc)
        simulator = ("hal.sim", "hal.asctec.emulator", "hal.asctec.firmware", "hal.mavlink.vehicle_sim",
                     "hal.mavlink.firmware", "hal.emulated")
        print("loaded:", sorted(m for m in sys.modules if m in simulator or m.startswith("hal.sim.")))
    """)
    out = subprocess.run([sys.executable, "-c", script], cwd=HAL.parent, capture_output=True, text=True, timeout=60,
                         check=True).stdout
    assert out.count("refused:") == 2 and "cannot open serial port /dev/ttyASCTEC_MISSING" in out
    assert out.strip().endswith("loaded: []")
