"""Hybrid force/orientation MPC on a 7-DoF arm in a kinematic contact-spring loop.

Step responses (force, orientation), constraints held every tick (joint position and velocity
limits, orientation rate, force limit), infeasible targets (force above the limit, unreachable
orientation, starting over the limit), bad input and solver failure handled without NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_us.control import HybridForceOrientationMpc, MpcConfig
from drake_us.geometry import (
    from_drake_rotation,
    quat_from_axis_angle,
    quat_geodesic_deg,
    quat_multiply,
)
from tests.control_fixtures import KinematicContactSim, make_test_arm, solve_probe_pose_ik

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def arm():
    return make_test_arm()


@pytest.fixture(scope="module")
def q_above(arm):
    """Probe vertical, 5 mm above the skin."""
    return solve_probe_pose_ik(arm, np.array([0.0, 0.0, -0.005]))


@pytest.fixture(scope="module")
def q_pressed(arm):
    """Probe vertical, 4 mm into the skin."""
    return solve_probe_pose_ik(arm, np.array([0.0, 0.0, 0.004]))


@dataclass
class Trace:
    force: np.ndarray  # true normal force on the skin (N)
    fz: np.ndarray  # measured fz in T (N)
    q: np.ndarray
    v: np.ndarray
    quat: np.ndarray  # q_SP
    p: np.ndarray  # p_SP (m)
    diags: list


#: The force limit and margin the MPC tests run with (the supervisor's defaults).
LIMITS = dict(period_s=0.01, force_limit_N=25.0, force_margin_N=3.0)


def _make(arm, config=None, **limits):
    return HybridForceOrientationMpc(
        arm.plant, arm.plant.CreateDefaultContext(), arm.frame_P, arm.X_WS, arm.model_instance,
        config=config, **{**LIMITS, **limits},
    )  # fmt: skip


def _run(mpc, sim, ticks, target, fz_target, **step_kwargs) -> Trace:
    q, v, w = sim.q.copy(), sim.v.copy(), sim.measure()
    out = {k: [] for k in ("force", "fz", "q", "v", "quat", "p")}
    diags = []
    for i in range(ticks):
        tgt = target(i) if callable(target) else target
        fz_t = fz_target(i) if callable(fz_target) else fz_target
        q_cmd, tau, diag = mpc.step(q, v, w, tgt, fz_t, **step_kwargs)
        assert np.all(np.isfinite(q_cmd)) and np.all(np.isfinite(tau))
        q, v, w = sim.step(q_cmd)
        X = sim.probe_pose_S()
        out["force"].append(sim.force_S[2])
        out["fz"].append(w[2])
        out["q"].append(q)
        out["v"].append(v)
        out["quat"].append(from_drake_rotation(X.rotation()))
        out["p"].append(X.translation())
        diags.append(diag)
    return Trace(**{k: np.asarray(x) for k, x in out.items()}, diags=diags)


def _assert_limits_held(mpc, tr: Trace):
    tol = 1e-6
    assert np.all(tr.q >= mpc.q_lower - tol) and np.all(tr.q <= mpc.q_upper + tol)
    assert np.all(np.abs(tr.v) <= mpc.v_limit * (1 + 1e-3) + tol)


@pytest.mark.parametrize("k_true", [500.0, 1000.0, 4000.0])
def test_force_step_converges_without_overshooting_the_limit(arm, q_above, k_true):
    """From 5 mm above the skin to 12 N: the prior stiffness (1500 N/m) is wrong by up to 3x."""
    mpc = _make(arm)
    sim = KinematicContactSim(arm, q_above, stiffness=k_true, damping=10.0, noise_std=0.05)
    tr = _run(mpc, sim, 250, IDENTITY, 12.0)
    contact = np.argmax(tr.force > 0.5)
    assert 0 < contact < 100  # descends and touches within 1 s
    settle = tr.force[-50:]
    assert abs(settle.mean() - 12.0) < 0.3 and settle.std() < 0.3
    assert tr.force.max() < 12.0 + 2.0 < mpc.force_limit  # bounded overshoot
    assert np.max(np.linalg.norm(tr.p[:, :2] - tr.p[0, :2], axis=1)) < 1e-3  # tangential hold
    assert np.max(quat_geodesic_deg(tr.quat, IDENTITY)) < 0.5
    # The estimator learns the tissue: k̂ within 25 % of the apparent stiffness.
    assert abs(tr.diags[-1].stiffness - k_true) / k_true < 0.25
    assert all(d.status == "ok" for d in tr.diags)
    _assert_limits_held(mpc, tr)


def test_force_setpoint_changes_track_up_and_down(arm, q_pressed):
    mpc = _make(arm)
    sim = KinematicContactSim(arm, q_pressed, stiffness=1200.0, damping=10.0, noise_std=0.05)
    tr = _run(mpc, sim, 300, IDENTITY, lambda i: 15.0 if i < 150 else 6.0)
    assert abs(tr.force[100:150].mean() - 15.0) < 0.3
    assert abs(tr.force[-40:].mean() - 6.0) < 0.3
    assert tr.force[150:].min() > 6.0 - 1.5  # no undershoot that would lose contact
    _assert_limits_held(mpc, tr)


def test_orientation_step_converges_and_respects_rate_limit(arm, q_pressed):
    cfg = MpcConfig()
    mpc = _make(arm, cfg)
    sim = KinematicContactSim(arm, q_pressed, stiffness=1000.0, damping=10.0, noise_std=0.05)
    _run(mpc, sim, 100, IDENTITY, 8.0)  # settle the force first
    target = quat_from_axis_angle(np.array([1.0, 0.5, 0.2]), np.radians(20.0))
    tr = _run(mpc, sim, 250, target, 8.0)
    err = quat_geodesic_deg(tr.quat, target)
    assert err[-1] < 0.3
    assert np.argmax(err < 1.0) < 200  # within 2 s
    # Per-axis angular rate ≤ limit: total rotation per tick ≤ √3 · ω_max · period.
    step_deg = quat_geodesic_deg(tr.quat[1:], tr.quat[:-1])
    assert np.max(step_deg) <= np.degrees(np.sqrt(3) * cfg.max_orientation_rate * mpc.period) * 1.02
    # Hybrid: force held and contact point held while rotating about the probe face.
    assert np.all(np.abs(tr.force - 8.0) < 1.5)
    assert np.max(np.linalg.norm(tr.p[:, :2] - tr.p[0, :2], axis=1)) < 2e-3
    _assert_limits_held(mpc, tr)


def test_force_target_above_limit_is_clamped_and_limit_never_exceeded(arm, q_pressed):
    mpc = _make(arm)
    sim = KinematicContactSim(arm, q_pressed, stiffness=2500.0, damping=10.0, noise_std=0.05)
    tr = _run(mpc, sim, 250, IDENTITY, 40.0)
    cap = mpc.force_cap
    assert all(d.target_clamped and d.fz_target_used == cap for d in tr.diags)
    assert tr.force.max() <= mpc.force_limit
    assert abs(tr.force[-50:].mean() - cap) < 0.5
    assert max(d.force_slack for d in tr.diags) < 1e-3


def test_stiffer_than_estimated_tissue_does_not_break_the_limit(arm, q_above):
    """Truth 10x stiffer than the prior, target at the cap: the predicted-force constraint with the
    stiffness safety factor and the adapting estimate keep the real force under the limit."""
    mpc = _make(arm)
    sim = KinematicContactSim(arm, q_above, stiffness=15000.0, damping=30.0, noise_std=0.05)
    tr = _run(mpc, sim, 300, IDENTITY, 30.0)
    assert tr.force.max() <= mpc.force_limit
    assert abs(tr.force[-50:].mean() - mpc.force_cap) < 1.0


def test_starting_over_the_limit_retreats_with_slack(arm):
    mpc = _make(arm)
    q_deep = solve_probe_pose_ik(arm, np.array([0.0, 0.0, 0.03]))
    sim = KinematicContactSim(arm, q_deep, stiffness=1000.0, damping=10.0)
    assert sim.measure()[2] > 28.0
    tr = _run(mpc, sim, 150, IDENTITY, 10.0)
    assert tr.diags[0].status == "ok"
    assert tr.diags[0].normal_velocity < -0.02  # backs off at once, near the speed limit
    over = tr.force[:-1] > mpc.force_cap
    assert np.all(np.diff(tr.force)[over] < 0)  # monotone decrease while over the cap
    # over the cap the probe may back out faster than max_normal_speed (max_retreat_speed)
    assert np.argmax(tr.force < mpc.force_cap) <= 10
    assert tr.force[-1] < 12.0
    assert np.all(np.isfinite(tr.q))


def test_unreachable_orientation_is_approached_within_limits(arm, q_pressed):
    mpc = _make(arm)
    sim = KinematicContactSim(arm, q_pressed, stiffness=1000.0, damping=10.0, noise_std=0.05)
    target = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(175.0))  # face-up probe
    tr = _run(mpc, sim, 300, target, 8.0)
    err = quat_geodesic_deg(tr.quat, target)
    assert np.all(np.isfinite(err)) and err[-1] < err[0] - 10.0  # moves toward it ...
    assert tr.force.max() < mpc.force_limit  # ... without exceeding the force limit
    assert all(d.status == "ok" for d in tr.diags)
    assert all(d.orientation_error_rad > np.radians(5) for d in tr.diags[-10:])
    _assert_limits_held(mpc, tr)


def test_velocity_mode_retracts_at_the_commanded_speed(arm, q_pressed):
    mpc = _make(arm)
    sim = KinematicContactSim(arm, q_pressed, stiffness=1000.0, damping=10.0)
    tr = _run(mpc, sim, 100, IDENTITY, 0.0, normal_velocity=-0.02)
    vn = np.array([d.normal_velocity for d in tr.diags])
    assert np.all(vn[20:] < -0.019) and np.all(vn > -0.0201)
    assert tr.force[-1] == 0.0
    assert tr.p[-1, 2] < -0.01  # lifted off by > 1 cm


def test_joint_limit_is_held_when_the_task_pushes_into_it(arm):
    """Joint 7 starts near its limit; a yaw target about the probe axis drives it further."""
    q0 = solve_probe_pose_ik(arm, np.array([0.0, 0.0, 0.004]))
    mpc = _make(arm)
    q_start = q0.copy()
    q_start[6] = mpc.q_upper[6] - 0.15
    sim = KinematicContactSim(arm, q_start, stiffness=1000.0, damping=10.0)
    q_now = from_drake_rotation(sim.probe_pose_S().rotation())
    yaw = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(60.0))
    target = quat_multiply(yaw, q_now)
    tr = _run(mpc, sim, 250, target, 6.0)
    assert tr.q[:, 6].max() <= mpc.q_upper[6] + 1e-9
    assert tr.q[:, 6].max() > mpc.q_upper[6] - 0.02  # it went up to the limit (the task wanted it)
    # ... and the redundant joints take over the rest of the yaw.
    assert quat_geodesic_deg(tr.quat[-1], target) < 10.0  # from 60°
    _assert_limits_held(mpc, tr)


def test_non_finite_input_holds_position(arm, q_pressed):
    mpc = _make(arm)
    v = np.zeros(7)
    w = np.array([0, 0, 5.0, 0, 0, 0])
    for bad in (
        dict(wrench_T_measured=np.array([0, 0, np.nan, 0, 0, 0])),
        dict(q_SP_target=np.array([np.nan, 0, 0, 0])),
        dict(fz_target=float("inf")),
        dict(q_SP_target=np.zeros(4)),
    ):
        kw = dict(wrench_T_measured=w, q_SP_target=IDENTITY, fz_target=5.0) | bad
        q_cmd, tau, diag = mpc.step(q_pressed, v, **kw)
        assert diag.status == "invalid_input_hold"
        np.testing.assert_array_equal(q_cmd, q_pressed)
        assert np.all(tau == 0)
    q_nan = q_pressed.copy()
    q_nan[2] = np.nan
    q_cmd, _, diag = mpc.step(q_nan, v, w, IDENTITY, 5.0)
    np.testing.assert_array_equal(q_cmd, q_pressed)  # last valid command
    with pytest.raises(ValueError, match="expected q"):
        mpc.step(q_pressed[:6], v, w, IDENTITY, 5.0)


#: A solver stopped after one iteration, for each QP solver.
_FAILING_SOLVERS = [dict(qp_solver="daqp", daqp_iter_limit=1),
                    dict(qp_solver="osqp", osqp_max_iter=1)]


@pytest.mark.parametrize("solver", _FAILING_SOLVERS, ids=["daqp", "osqp"])
def test_solver_failure_falls_back_to_hold(arm, q_pressed, solver):
    mpc = _make(arm, MpcConfig(**solver))
    sim = KinematicContactSim(arm, q_pressed, stiffness=1000.0)
    target = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.3)
    q_cmd, tau, diag = mpc.step(sim.q, sim.v, sim.measure(), target, 20.0)
    assert diag.status == "solver_failed_hold"
    np.testing.assert_array_equal(q_cmd, sim.q)
    assert np.all(np.isfinite(tau))


def test_feedforward_torque_is_jacobian_transpose_of_predicted_force(arm, q_pressed):
    from pydrake.multibody.tree import JacobianWrtVariable

    mpc = _make(arm, MpcConfig(feedforward_torque=True))
    sim = KinematicContactSim(arm, q_pressed, stiffness=1000.0)
    q_cmd, tau, diag = mpc.step(sim.q, sim.v, sim.measure(), IDENTITY, 8.0)
    plant, ctx = arm.plant, arm.plant.CreateDefaultContext()
    plant.SetPositions(ctx, sim.q)
    J = plant.CalcJacobianSpatialVelocity(
        ctx, JacobianWrtVariable.kV, arm.frame_P, np.zeros(3), plant.world_frame(),
        plant.world_frame(),
    )  # fmt: skip
    X_WP = plant.CalcRelativeTransform(ctx, plant.world_frame(), arm.frame_P)
    n_W = X_WP.rotation().matrix()[:, 2]
    np.testing.assert_allclose(tau, J[3:].T @ (n_W * diag.fz_predicted[0]), atol=1e-9)
    assert diag.fz_predicted[0] > 0 and np.linalg.norm(tau) > 0.1


def test_breathing_surface_disturbance_is_rejected(arm, q_pressed):
    """The skin moves ±3 mm at 0.25 Hz (breathing): force stays near the target."""
    mpc = _make(arm)
    sim = KinematicContactSim(
        arm, q_pressed, stiffness=1000.0, damping=10.0, noise_std=0.05,
        surface=lambda t: 0.003 * np.sin(2 * np.pi * 0.25 * t),
    )  # fmt: skip
    tr = _run(mpc, sim, 400, IDENTITY, 10.0)
    assert np.max(np.abs(tr.force[100:] - 10.0)) < 1.0  # open loop it would swing ±3 N


def test_config_validation(arm):
    with pytest.raises(ValueError, match="force_margin"):
        _make(arm, force_margin_N=30.0)
    with pytest.raises(ValueError, match="horizon_steps"):
        MpcConfig(horizon_steps=0)
    with pytest.raises(ValueError, match="period"):
        _make(arm, period_s=-0.01)
    cfg = MpcConfig()
    cfg.w_force = -1.0  # a loaded scenario is mutable: validate() is checked again at build
    with pytest.raises(ValueError, match="w_force"):
        _make(arm, cfg)


def test_state_vector_round_trip_reproduces_commands(arm, q_above):
    a, b = _make(arm), _make(arm)
    assert a.get_state().shape == (a.state_size,)
    sim = KinematicContactSim(arm, q_above, stiffness=900.0, damping=10.0, noise_std=0.05)
    _run(a, sim, 60, IDENTITY, 9.0)
    b.set_state(a.get_state())
    np.testing.assert_array_equal(b.get_state(), a.get_state())
    q, v, w = sim.q, sim.v, sim.measure()
    target = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.2)
    for _ in range(10):
        qa, ta, da = a.step(q, v, w, target, 11.0)
        qb, tb, db = b.step(q, v, w, target, 11.0)
        np.testing.assert_array_equal(qa, qb)
        assert da.stiffness == db.stiffness
        q, v, w = sim.step(qa)
    with pytest.raises(ValueError, match="set_state"):
        b.set_state(np.zeros(3))
    # Restoring an earlier state into the same object (after it moved on) replays the same
    # commands; an earlier state with a NaN written into it is rejected, not taken as current.
    x = b.get_state()
    q1, _, _ = b.step(q, v, w, target, 11.0)
    b.step(q, v, w, target, 11.0)
    b.set_state(x)
    np.testing.assert_array_equal(b.step(q, v, w, target, 11.0)[0], q1)
    x_bad = b.get_state()
    x_bad[-1] = np.nan
    with pytest.raises(ValueError, match="set_state"):
        b.set_state(x_bad)


@pytest.mark.parametrize("solver", _FAILING_SOLVERS, ids=["daqp", "osqp"])
def test_solver_failure_over_the_cap_backs_out_along_the_probe_axis(arm, solver):
    mpc = _make(arm, MpcConfig(**solver))
    q_deep = solve_probe_pose_ik(arm, np.array([0.0, 0.0, 0.03]))
    sim = KinematicContactSim(arm, q_deep, stiffness=1000.0)
    f0 = sim.measure()[2]
    q_cmd, _, diag = mpc.step(sim.q, sim.v, sim.measure(), IDENTITY, 10.0)
    assert diag.status == "solver_failed_retreat"
    assert diag.normal_velocity == pytest.approx(-mpc.config.max_normal_speed, rel=1e-6)
    assert np.all(np.abs(diag.joint_velocity) <= mpc.v_limit + 1e-12)
    sim.step(q_cmd)
    assert sim.force_S[2] < f0 - 0.2
    # Pure axial motion: the face centre does not slide.
    assert np.linalg.norm(sim.probe_pose_S().translation()[:2]) < 1e-4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_target_streams_keep_every_invariant(arm, q_pressed, seed):
    """Policy-like streams with infeasible parts (fz up to 40 N, tilts up to 60°), random tissue:
    every tick finite, within joint position/velocity limits, and under the force limit."""
    rng = np.random.default_rng(seed)
    mpc = _make(arm)
    sim = KinematicContactSim(
        arm, q_pressed, stiffness=float(rng.uniform(400, 6000)), damping=10.0, noise_std=0.1,
        surface=lambda t: 0.002 * np.sin(2 * np.pi * 0.3 * t), seed=seed,
    )  # fmt: skip
    targets = [
        (quat_from_axis_angle(rng.normal(size=3), np.radians(rng.uniform(0, 60))),
         float(rng.uniform(0, 40)))
        for _ in range(30)
    ]  # fmt: skip
    tr = _run(mpc, sim, 300, lambda i: targets[i // 10][0], lambda i: targets[i // 10][1])
    assert tr.force.max() <= mpc.force_limit
    assert all(d.status == "ok" for d in tr.diags)
    assert all(0.0 <= d.fz_target_used <= mpc.force_cap for d in tr.diags)
    _assert_limits_held(mpc, tr)


@pytest.mark.parametrize("lag,compliance", [(0.05, 0.0), (0.0, 3e-4), (0.05, 1e-4)])
def test_lagging_and_compliant_position_loop_reaches_the_force(arm, q_pressed, lag, compliance):
    """Command-space integration: a position loop with a 50 ms lag and/or joints that deflect
    under the contact force (servo stiffness 3e3–1e4 N·m/rad) still gives the target force."""
    sim = KinematicContactSim(
        arm, q_pressed, stiffness=2000.0, damping=10.0, noise_std=0.05,
        lag_time_constant=lag, joint_compliance=compliance,
    )  # fmt: skip
    mpc = _make(arm)
    tr = _run(mpc, sim, 200, IDENTITY, 18.0)
    assert abs(tr.force[-40:].mean() - 18.0) < 0.3
    assert tr.force.max() < mpc.force_limit
    # Planning from the measured q instead leaves it far short (the old behaviour).
    sim2 = KinematicContactSim(
        arm, q_pressed, stiffness=2000.0, damping=10.0, noise_std=0.05,
        lag_time_constant=lag, joint_compliance=compliance,
    )  # fmt: skip
    tr2 = _run(_make(arm, MpcConfig(integrate_commands=False)), sim2, 200, IDENTITY, 18.0)
    assert tr2.force[-40:].mean() < 18.0 - 1.0


def test_lagging_position_loop_on_stiff_tissue_stays_under_the_limit(arm, q_above):
    """100 ms position lag, 15 kN/m tissue, target above the limit from 5 mm above the skin:
    the force constraint counts the commanded-but-unreached motion (27 N peak without it)."""
    sim = KinematicContactSim(
        arm, q_above, stiffness=15000.0, damping=10.0, noise_std=0.05, lag_time_constant=0.1
    )
    mpc = _make(arm)
    tr = _run(mpc, sim, 250, IDENTITY, 40.0)
    assert tr.force.max() <= mpc.force_cap + 0.5
    assert abs(tr.force[-30:].mean() - mpc.force_cap) < 0.5


_MPC_CACHE: dict = {}


@settings(max_examples=40, deadline=None)
@given(
    q_frac=st.lists(st.floats(0.02, 0.98), min_size=7, max_size=7),
    v=st.lists(st.floats(-2.0, 2.0), min_size=7, max_size=7),
    fz=st.floats(-5.0, 60.0),
    quat=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
    fz_target=st.floats(-10.0, 100.0),
    vn=st.one_of(st.none(), st.floats(-0.1, 0.1)),
)
def test_any_valid_input_gives_a_finite_command_within_limits(q_frac, v, fz, quat, fz_target, vn):
    """Arbitrary arm configurations (singular ones included), velocities beyond the limits,
    forces beyond the limit, any target: a finite command inside the position and velocity
    limits (relative to the measured q), or a flagged hold."""
    if "mpc" not in _MPC_CACHE:
        arm = make_test_arm()
        _MPC_CACHE["mpc"] = _make(arm, MpcConfig(integrate_commands=False))
    mpc = _MPC_CACHE["mpc"]
    mpc.reset()
    lo, hi = mpc.q_lower, mpc.q_upper
    q = lo + np.asarray(q_frac) * (hi - lo)
    qt = np.asarray(quat)
    if np.linalg.norm(qt) < 1e-3:
        qt = IDENTITY
    w = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])
    q_cmd, tau, diag = mpc.step(q, np.asarray(v), w, qt, fz_target, normal_velocity=vn)
    assert np.all(np.isfinite(q_cmd)) and np.all(np.isfinite(tau))
    assert diag.status in ("ok", "solver_failed_hold", "solver_failed_retreat")
    assert np.all(q_cmd >= lo - 1e-9) and np.all(q_cmd <= hi + 1e-9)
    assert np.all(np.abs(q_cmd - q) <= mpc.v_limit * mpc.period + 1e-9)
    if diag.status == "ok":
        assert np.all(np.isfinite(diag.fz_predicted)) and diag.force_slack >= 0.0


def test_inertial_swings_of_the_reading_do_not_hold_a_retreat(arm, q_pressed):
    """A real rise (15 -> 19 N in 20 ms) starts a retreat; then the reading swings between
    -13 and +5 N (the probe's inertia on the sensor while it backs out: volunteer 7's scan).
    Those swings are not rises toward the cap: the retreat ends within the rise's hold, and
    the plan goes back to pressing (the scan went 0.68 m away from the patient before)."""
    mpc = _make(arm, MpcConfig(feedforward_torque=True))
    sim = KinematicContactSim(arm, q_pressed, stiffness=800.0, damping=10.0)
    q, v, w = sim.q, sim.v, sim.measure()
    for _ in range(100):  # settle at 15 N
        q_cmd, _, d = mpc.step(q, v, w, IDENTITY, 15.0)
        q, v, w = sim.step(q_cmd)
    retreat = []
    swings = [18.5, 21.5, 14.2] + [-13.2, -9.9, -7.7, -6.0, -5.0, -9.0, -8.2, -7.9, -6.7, -5.8,
                             -5.1, -4.6, -4.1, -3.8, -3.5, 4.9, 2.5, -5.3, -12.9, -10.0, -8.0,
                             -6.4, -4.9, -4.0, 5.2, -5.7, -9.8, -8.0, -5.9, -4.6, -3.8, 2.8,
                             -12.7] * 2
    for fz in swings:  # the reading is replaced by the swings; the arm follows the commands
        w = w.copy()
        w[2] = fz
        q_cmd, _, d = mpc.step(q, v, w, IDENTITY, 15.0)
        retreat.append(d.normal_velocity)
        q, v, w = sim.step(q_cmd)
    retreat = np.array(retreat)
    assert retreat[:3].min() < -0.1  # the real rise is followed out
    assert (retreat[-40:] > -0.05).all()  # and the swings do not keep it going


def test_normal_acceleration_limit_bounds_the_axial_speed_change(arm, q_above):
    """``max_normal_acceleration``: in force mode the commanded axial speed moves by at most
    a·period per tick (or to a stop); the force still converges, and the state carries the last
    speed (a restored controller reproduces the commands)."""
    acc, h = 0.2, LIMITS["period_s"]

    def jumps(tr):
        vn = np.array([d.normal_velocity for d in tr.diags])
        return vn, np.abs(np.diff(vn))

    free = _run(_make(arm), KinematicContactSim(arm, q_above, stiffness=2000.0, damping=10.0,
                                                noise_std=0.05), 300, IDENTITY, 12.0)
    assert jumps(free)[1].max() > 3 * acc * h  # the limit is not slack on this step
    cfg = MpcConfig(max_normal_acceleration=acc)
    mpc = _make(arm, cfg)
    sim = KinematicContactSim(arm, q_above, stiffness=2000.0, damping=10.0, noise_std=0.05)
    tr = _run(mpc, sim, 300, IDENTITY, 12.0)
    vn, _ = jumps(tr)
    for k in range(1, len(vn)):
        lo, hi = min(0.0, vn[k - 1] - acc * h), max(0.0, vn[k - 1] + acc * h)
        assert lo - 1e-5 <= vn[k] <= hi + 1e-5, (k, vn[k - 1], vn[k])
    assert abs(tr.force[-50:].mean() - 12.0) < 0.3 and tr.force.max() < 14.0
    assert all(d.status == "ok" for d in tr.diags)
    _assert_limits_held(mpc, tr)
    b = _make(arm, cfg)
    b.set_state(mpc.get_state())
    q, v, w = sim.q, sim.v, sim.measure()
    for fz in (6.0, 6.0, 20.0, 20.0):  # steps that the limit shapes
        qa, _, da = mpc.step(q, v, w, IDENTITY, fz)
        qb, _, db = b.step(q, v, w, IDENTITY, fz)
        np.testing.assert_array_equal(qa, qb)
        q, v, w = sim.step(qa)
    with pytest.raises(ValueError, match="max_normal_acceleration"):
        MpcConfig(max_normal_acceleration=0.0)


class _InertialLoadSim(KinematicContactSim):
    """The kinematic loop whose F/T reading also carries the probe's inertial load m·a (a: the
    probe's axial acceleration over the interval before the last, as the station's sensor
    reports: its sample, taken at a tick over the interval that ended there, is read one tick
    later)."""

    def __init__(self, *args, mass: float, **kwargs):
        super().__init__(*args, **kwargs)
        self.mass = mass
        self._d: list[float] = []
        self._loads = [0.0, 0.0]

    def measure(self):
        w = super().measure()
        X = self.probe_pose_S()
        d_now = float(X.translation() @ X.rotation().matrix()[:, 2])
        self._d += [d_now] * (2 if not self._d else 1)  # at rest before the start
        d = self._d[-3:]
        a = (d[2] - 2.0 * d[1] + d[0]) / self.period**2 if len(d) == 3 else 0.0
        self._loads.append(self.mass * a)
        w[2] += self._loads[-2]
        return w


def test_probe_inertia_compensation_removes_the_inertial_load(arm, q_above):
    """``probe_inertia_compensation``: with a heavy probe (2 kg) whose inertial load reaches the
    reading, the uncompensated force loop falls far behind its 12 N target, the compensated one
    tracks it as a light probe's does; the force it uses is the contact force, and the state
    carries the speed history (a restored controller reproduces the commands)."""
    mass = 2.0

    def run(comp):
        mpc = _make(arm, MpcConfig(probe_inertia_compensation=comp))
        mpc.probe_mass = mass  # the test arm's link 7 carries the probe: make it heavy
        sim = _InertialLoadSim(arm, q_above, stiffness=2000.0, damping=10.0, mass=mass)
        return mpc, sim, _run(mpc, sim, 300, IDENTITY, 12.0)

    _, _, off = run(False)
    assert off.force[100:200].mean() < 8.0  # the load misleads the loop: it falls far behind
    mpc, sim, on = run(True)
    assert abs(on.force[100:200].mean() - 12.0) < 0.3  # as fast as a light probe's loop
    assert abs(on.force[-100:].mean() - 12.0) < 0.1 and on.force[-100:].std() < 0.05
    assert all(d.status == "ok" for d in on.diags)
    _assert_limits_held(mpc, on)
    # the force the loop uses is the contact force, not the reading: through the approach's
    # accelerations the reading is off by the load, the force used by far less
    mpc, sim = run(True)[:2]
    mpc.reset()
    sim = _InertialLoadSim(arm, q_above, stiffness=2000.0, damping=10.0, mass=mass)
    q, v, w = sim.q.copy(), sim.v.copy(), sim.measure()
    off_load, off_used = [], []
    for _ in range(150):
        contact = sim.force_S[2]  # at the reading's instant (measure() set it)
        q_cmd, _, d = mpc.step(q, v, w, IDENTITY, 12.0)
        off_load.append(abs(w[2] - contact))
        off_used.append(abs(d.fz_measured - contact))
        q, v, w = sim.step(q_cmd)
    assert max(off_load) > 1.0
    assert max(off_used[2:]) < 0.05 * max(off_load)
    _assert_limits_held(mpc, on)
    # restoring the state reproduces the commands (the speed history is in it)
    b = _make(arm, MpcConfig(probe_inertia_compensation=True))
    b.probe_mass = mass
    b.set_state(mpc.get_state())
    q, v, w = sim.q, sim.v, sim.measure()
    for fz in (6.0, 6.0, 20.0, 20.0):
        qa, _, da = mpc.step(q, v, w, IDENTITY, fz)
        qb, _, db = b.step(q, v, w, IDENTITY, fz)
        np.testing.assert_array_equal(qa, qb)
        assert da.fz_measured == db.fz_measured
        q, v, w = sim.step(qa)


def test_probe_inertia_compensation_needs_a_probe_mass(arm):
    """A probe frame on a massless body: the compensation has no mass to use, a clear error."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import RevoluteJoint, SpatialInertia

    plant = MultibodyPlant(0.0)
    instance = plant.AddModelInstance("arm")
    body = plant.AddRigidBody("massless_probe", instance, SpatialInertia.Zero())
    plant.AddJoint(RevoluteJoint("j", plant.world_frame(), body.body_frame(), [0.0, 0.0, 1.0]))
    plant.Finalize()
    with pytest.raises(ValueError, match="massless_probe.*positive mass"):
        HybridForceOrientationMpc(plant, plant.CreateDefaultContext(), body.body_frame(),
                                  arm.X_WS, instance,
                                  config=MpcConfig(probe_inertia_compensation=True), **LIMITS)
    HybridForceOrientationMpc(plant, plant.CreateDefaultContext(), body.body_frame(), arm.X_WS,
                              instance, **LIMITS)  # without the compensation the mass is unused
