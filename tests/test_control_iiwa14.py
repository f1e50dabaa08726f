"""The MPC on the project's own arm model: iiwa14.urdf + probe_holder.urdf (drake_us.arm)."""

from __future__ import annotations

import numpy as np
import pytest

from drake_us.geometry import quat_from_axis_angle, quat_geodesic_deg
from drake_us.resources import model_path
from tests.control_fixtures import KinematicContactSim, load_iiwa14_probe, solve_probe_pose_ik
from tests.test_control_mpc import IDENTITY, _assert_limits_held, _make, _run


@pytest.fixture(scope="module")
def iiwa():
    for name in ("iiwa14.urdf", "probe_holder.urdf"):
        assert "package://drake_models" not in model_path(name).read_text()
    return load_iiwa14_probe()


def test_iiwa14_probe_frames_and_limits(iiwa):
    plant = iiwa.plant
    assert plant.num_positions(iiwa.model_instance) == 7
    mpc = _make(iiwa)
    np.testing.assert_allclose(
        mpc.q_upper + mpc.config.joint_limit_margin,
        np.radians([170, 120, 170, 120, 170, 120, 175]),
        atol=1e-5,
    )
    np.testing.assert_allclose(
        mpc.v_limit / mpc.config.velocity_limit_scale,
        np.radians([85, 85, 100, 75, 130, 135, 135]),
        atol=1e-5,
    )


def test_iiwa14_force_then_orientation_step(iiwa):
    q0 = solve_probe_pose_ik(iiwa, np.array([0.0, 0.0, -0.003]))
    mpc = _make(iiwa)
    sim = KinematicContactSim(iiwa, q0, stiffness=1200.0, damping=10.0, noise_std=0.05)
    tr = _run(mpc, sim, 150, IDENTITY, 10.0)
    assert abs(tr.force[-30:].mean() - 10.0) < 0.3 and tr.force.max() < 11.5
    target = quat_from_axis_angle(np.array([0.3, 1.0, 0.0]), np.radians(15.0))
    tr2 = _run(mpc, sim, 200, target, 10.0)
    assert quat_geodesic_deg(tr2.quat[-1], target) < 0.3
    assert np.all(np.abs(tr2.force - 10.0) < 1.5)
    _assert_limits_held(mpc, tr)
    _assert_limits_held(mpc, tr2)
