"""Safety supervisor: phase transitions, faults (over-force → retract, stale sensor → hold, ...),
state vector round trip, determinism, and a closed loop with the MPC where no fault response
pushes the force over the limit."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_us.control import (
    Fault,
    HybridForceOrientationMpc,
    Phase,
    SafetySupervisor,
    SupervisorConfig,
    SupervisorInputs,
    SupervisorState,
    supervisor_step,
)
from drake_us.geometry import from_drake_rotation, quat_from_axis_angle

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
DT = 0.01


def _wrench(fz):
    return np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])


def _inp(t, fz, *, ft_age=0.0, img_age=0.05, policy_q=IDENTITY, policy_fz=8.0, q=IDENTITY):
    return SupervisorInputs(
        t=t,
        wrench_T=_wrench(fz),
        wrench_stamp_s=t - ft_age,
        q_SP_measured=q,
        image_stamp_s=t - img_age,
        policy_quat=policy_q,
        policy_fz=policy_fz,
    )


def _drive(sup, t0, t1, fz, **kw):
    """Ticks the supervisor from t0 to t1 with a constant force; returns (t, last command)."""
    t, cmd = t0, None
    while t < t1 - 1e-9:
        cmd = sup.update(_inp(t, fz(t) if callable(fz) else fz, **kw))
        t += DT
    return t, cmd


def _to_scan(cfg=None):
    sup = SafetySupervisor(cfg or SupervisorConfig(align_duration=3.0))
    t, cmd = _drive(sup, 0.0, 0.5, 0.0)
    assert sup.state.phase == Phase.APPROACH
    assert cmd.normal_velocity == sup.config.approach_speed  # free space: full speed
    assert cmd.max_normal_speed == sup.config.approach_speed
    cmd = sup.update(_inp(t, 1.5))
    assert sup.state.phase == Phase.APPROACH
    assert cmd.normal_velocity == pytest.approx(sup.config.approach_speed * 0.5)  # slowing
    t, cmd = _drive(sup, t + DT, t + 0.02, 2.5)
    assert sup.state.phase == Phase.ALIGN
    np.testing.assert_array_equal(cmd.q_SP_target, IDENTITY)
    assert cmd.fz_target == sup.config.align_force
    t, _ = _drive(sup, t, t + 2.9, 5.0)
    assert sup.state.phase == Phase.ALIGN  # 3 s not yet elapsed
    t, cmd = _drive(sup, t, t + 0.2, 5.0)
    assert sup.state.phase == Phase.SCAN
    return sup, t


def test_nominal_sequence_approach_align_scan_retract_done():
    sup, t = _to_scan()
    tilt = quat_from_axis_angle(np.array([1.0, 0, 0]), 0.2)
    cmd = sup.update(_inp(t, 8.0, policy_q=-tilt, policy_fz=40.0))
    np.testing.assert_allclose(cmd.q_SP_target, tilt)  # canonical hemisphere
    assert cmd.fz_target == sup.config.force_limit - sup.config.force_margin  # clipped
    assert cmd.normal_velocity is None
    sup.request_stop()
    cmd = sup.update(_inp(t + DT, 8.0, q=tilt))
    assert sup.state.phase == Phase.RETRACT and sup.state.fault == Fault.NONE
    assert cmd.normal_velocity == -sup.config.retract_speed
    np.testing.assert_allclose(cmd.q_SP_target, tilt)  # orientation frozen where it was
    t, _ = _drive(sup, t + 2 * DT, t + 0.3, 0.0)
    assert sup.state.phase == Phase.RETRACT  # not yet clear long enough
    t, cmd = _drive(sup, t, t + 0.3, 0.0)
    assert sup.state.phase == Phase.DONE and cmd.normal_velocity == 0.0
    phases = [(e.from_phase, e.to_phase) for e in sup.events]
    assert phases == [
        (Phase.APPROACH, Phase.ALIGN),
        (Phase.ALIGN, Phase.SCAN),
        (Phase.SCAN, Phase.RETRACT),
        (Phase.RETRACT, Phase.DONE),
    ]


def test_scan_duration_ends_the_scan():
    sup, t = _to_scan(SupervisorConfig(align_duration=3.0, scan_duration=1.0))
    t0 = sup.state.phase_start_s
    t, _ = _drive(sup, t, t0 + 0.95, 8.0)
    assert sup.state.phase == Phase.SCAN
    t, _ = _drive(sup, t, t0 + 1.05, 8.0)
    assert sup.state.phase == Phase.RETRACT and sup.events[-1].message == "scan complete"


@pytest.mark.parametrize("phase_at", ["approach", "align", "scan"])
def test_over_force_retracts_immediately(phase_at, caplog):
    sup = SafetySupervisor(SupervisorConfig(align_duration=3.0))
    if phase_at != "approach":
        sup, t = _to_scan()
        if phase_at == "align":
            sup.state = replace(sup.state, phase=Phase.ALIGN, phase_start_s=t)
    else:
        t = 0.0
    with caplog.at_level(logging.WARNING, logger="drake_us.control.supervisor"):
        cmd = sup.update(_inp(t, 25.5))
    assert sup.state.phase == Phase.RETRACT and sup.state.fault == Fault.OVER_FORCE
    assert cmd.normal_velocity < 0
    assert "OVER_FORCE" in caplog.text and "25.50 N" in sup.events[-1].message
    # Still over the limit next tick: keeps retracting, fault stays latched.
    sup.update(_inp(t + DT, 26.0))
    assert sup.state.phase == Phase.RETRACT and sup.state.fault == Fault.OVER_FORCE


def test_force_at_the_limit_is_not_a_fault():
    sup, t = _to_scan()
    sup.update(_inp(t, 25.0))
    assert sup.state.phase == Phase.SCAN


def test_stale_ft_holds_then_retracts():
    sup, t = _to_scan()
    t, _ = _drive(sup, t, t + 0.1, 8.0, ft_age=0.04)  # within timeout
    assert sup.state.phase == Phase.SCAN
    tilt = quat_from_axis_angle(np.array([0, 1.0, 0]), 0.1)
    cmd = sup.update(_inp(t, 8.0, ft_age=0.06, q=tilt))
    assert sup.state.phase == Phase.HOLD and sup.state.fault == Fault.STALE_FT
    assert cmd.normal_velocity == 0.0 and cmd.fz_target == 0.0
    np.testing.assert_allclose(cmd.q_SP_target, tilt)
    t, cmd = _drive(sup, t + DT, t + 0.45, 8.0, ft_age=1.0)
    assert sup.state.phase == Phase.HOLD
    t, cmd = _drive(sup, t, t + 0.1, 8.0, ft_age=1.0)
    assert sup.state.phase == Phase.RETRACT and sup.state.fault == Fault.STALE_FT
    np.testing.assert_allclose(cmd.q_SP_target, tilt)  # still frozen


def test_stale_ft_in_approach_and_align_holds():
    sup = SafetySupervisor()
    sup.update(_inp(0.0, 0.0, ft_age=0.2))
    assert sup.state.phase == Phase.HOLD and sup.state.fault == Fault.STALE_FT


def test_stale_image_faults_only_in_scan():
    sup = SafetySupervisor(SupervisorConfig(align_duration=3.0))
    _drive(sup, 0.0, 0.1, 0.0, img_age=5.0)
    assert sup.state.phase == Phase.APPROACH  # images are not needed yet
    sup, t = _to_scan()
    sup.update(_inp(t, 8.0, img_age=0.31))
    assert sup.state.phase == Phase.HOLD and sup.state.fault == Fault.STALE_IMAGE


@pytest.mark.parametrize(
    "bad",
    [
        dict(policy_q=np.array([np.nan, 0, 0, 0])),
        dict(policy_fz=float("nan")),
        dict(q=np.array([1.0, np.inf, 0, 0])),
        dict(policy_q=np.zeros(4)),
    ],
)
def test_non_finite_anything_holds(bad):
    sup, t = _to_scan()
    sup.update(_inp(t, 8.0, **bad))
    assert sup.state.phase == Phase.HOLD and sup.state.fault == Fault.NON_FINITE


def test_nan_wrench_and_extra_fields_hold():
    sup, t = _to_scan()
    inp = replace(_inp(t, 8.0), wrench_T=np.array([0, 0, np.nan, 0, 0, 0]))
    sup.update(inp)
    assert sup.state.fault == Fault.NON_FINITE
    sup2, t2 = _to_scan()
    sup2.update(replace(_inp(t2, 8.0), extra=np.array([0.1, np.nan])))
    assert sup2.state.fault == Fault.NON_FINITE


def test_contact_lost_after_debounce_time():
    sup, t = _to_scan()
    t, _ = _drive(sup, t, t + 0.15, 0.2)
    assert sup.state.phase == Phase.SCAN  # a short dip is tolerated
    t, _ = _drive(sup, t, t + 0.05, 8.0)
    t, _ = _drive(sup, t, t + 0.25, 0.2)
    assert sup.state.phase == Phase.HOLD and sup.state.fault == Fault.CONTACT_LOST


def test_approach_timeout():
    sup = SafetySupervisor(SupervisorConfig(approach_timeout=1.0))
    _drive(sup, 0.0, 1.05, 0.0)
    assert sup.state.phase == Phase.HOLD and sup.state.fault == Fault.APPROACH_TIMEOUT


def test_state_vector_round_trip_and_determinism():
    cfg = SupervisorConfig(align_duration=3.0)
    sup_a, t = _to_scan(cfg)
    sup_a.update(_inp(t, 8.0, ft_age=1.0))
    x = sup_a.state.to_vector()
    assert x.shape == (SupervisorState.SIZE,)
    restored = SupervisorState.from_vector(x)
    assert restored.phase == sup_a.state.phase and restored.fault == sup_a.state.fault
    np.testing.assert_array_equal(restored.to_vector(), x)
    # Same inputs from the same (restored) state → identical outputs.
    inp = _inp(t + 0.6, 8.0)
    s1, c1, e1 = supervisor_step(sup_a.state, inp, cfg)
    s2, c2, e2 = supervisor_step(restored, inp, cfg)
    np.testing.assert_array_equal(s1.to_vector(), s2.to_vector())
    assert e1 == e2 and c1.phase == c2.phase and c1.normal_velocity == c2.normal_velocity
    with pytest.raises(ValueError, match="phase/fault"):
        SupervisorState.from_vector(np.array([9.0] + [0.0] * (SupervisorState.SIZE - 1)))
    with pytest.raises(ValueError, match=f"expected {SupervisorState.SIZE}"):
        SupervisorState.from_vector(np.zeros(3))


def test_state_vector_decodes_to_enum_members_and_rejects_bad_codes():
    x = SupervisorState(phase=Phase.SCAN, fault=Fault.STALE_FT, phase_start_s=1.5,
                        hold_quat=(0.0, 1.0, 0.0, 0.0), stop_requested=True).to_vector()
    s = SupervisorState.from_vector(x)
    assert s.phase is Phase.SCAN and s.fault is Fault.STALE_FT and s.stop_requested is True
    assert s.hold_quat == (0.0, 1.0, 0.0, 0.0) and type(s.phase_start_s) is float
    for i, bad in ((0, -1.0), (0, float(len(Phase))), (1, float(len(Fault))), (0, np.nan)):
        y = x.copy()
        y[i] = bad
        with pytest.raises(ValueError, match="bad phase/fault code"):
            SupervisorState.from_vector(y)


def test_config_validation():
    with pytest.raises(ValueError, match="align_force"):
        SupervisorConfig(align_force=24.0)
    with pytest.raises(ValueError, match="hold_duration"):
        SupervisorConfig(hold_duration=-1.0)


# ------------------------------------------------------------------ closed loop with the MPC


@pytest.fixture(scope="module")
def arm():
    from tests.control_fixtures import make_test_arm

    return make_test_arm()


@pytest.fixture(scope="module")
def q_above(arm):
    from tests.control_fixtures import solve_probe_pose_ik

    return solve_probe_pose_ik(arm, np.array([0.0, 0.0, -0.004]))


def _closed_loop(arm, q0, ticks, fault_at=None, fault=None, surface=None, policy_fz=20.0):
    """Supervisor + MPC + kinematic contact sim. ``fault`` injects a sensor problem from tick
    ``fault_at``: 'stale_ft', 'stale_image', 'nan_policy'. Returns forces, phases, supervisor."""
    from tests.control_fixtures import KinematicContactSim

    cfg = SupervisorConfig(align_duration=0.5, hold_duration=0.3, approach_timeout=5.0)
    sup = SafetySupervisor(cfg)
    mpc = HybridForceOrientationMpc(
        arm.plant, arm.plant.CreateDefaultContext(), arm.frame_P, arm.X_WS, arm.model_instance,
        period_s=DT, force_limit_N=cfg.force_limit, force_margin_N=cfg.force_margin,
    )
    sim = KinematicContactSim(
        arm, q0, stiffness=1500.0, damping=10.0, noise_std=0.05, surface=surface
    )
    q, v, w = sim.q, sim.v, sim.measure()
    ft_stamp, w_ft = 0.0, w
    forces, phases, statuses = [], [], set()
    policy_q = quat_from_axis_angle(np.array([1.0, 0.3, 0.0]), np.radians(12.0))
    for i in range(ticks):
        t = i * DT
        bad = fault_at is not None and i >= fault_at
        if not (bad and fault == "stale_ft"):
            ft_stamp, w_ft = t, w  # a stale sensor keeps repeating its last reading
        inp = SupervisorInputs(
            t=t,
            wrench_T=w_ft,
            wrench_stamp_s=ft_stamp,
            q_SP_measured=from_drake_rotation(sim.probe_pose_S().rotation()),
            image_stamp_s=t - 0.05 - (1.0 if bad and fault == "stale_image" else 0.0),
            policy_quat=np.array([np.nan, 0, 0, 0]) if bad and fault == "nan_policy" else policy_q,
            policy_fz=policy_fz,
            extra=np.concatenate([q, v]),
        )
        cmd = sup.update(inp)
        q_cmd, _, diag = mpc.step(
            q, v, w_ft, cmd.q_SP_target, cmd.fz_target,
            normal_velocity=cmd.normal_velocity, max_normal_speed=cmd.max_normal_speed,
        )  # fmt: skip
        q, v, w = sim.step(q_cmd)
        forces.append(sim.force_S[2])
        phases.append(sup.state.phase)
        statuses.add(diag.status)
    # The MPC solved every tick (bad inputs never reach it: the supervisor screens them).
    assert statuses == {"ok"}
    return np.array(forces), phases, sup


def test_closed_loop_nominal_scan_reaches_policy_force(arm, q_above):
    forces, phases, sup = _closed_loop(arm, q_above, 260)
    assert Phase.SCAN in phases and sup.state.fault == Fault.NONE
    assert abs(forces[-30:].mean() - 20.0) < 1.0
    assert forces.max() <= sup.config.force_limit


@pytest.mark.parametrize("fault", ["stale_ft", "stale_image", "nan_policy"])
def test_closed_loop_fault_holds_then_retracts_without_exceeding_the_limit(arm, q_above, fault):
    forces, phases, sup = _closed_loop(arm, q_above, 230, fault_at=130, fault=fault)
    i_fault = phases.index(Phase.HOLD)
    assert 130 <= i_fault <= 130 + (6 if fault == "stale_ft" else 1)  # F/T timeout 50 ms
    assert Phase.RETRACT in phases[i_fault:]
    assert forces.max() <= sup.config.force_limit
    assert forces[i_fault:].max() <= forces[i_fault - 1] + 0.5  # the response never pushes in
    assert forces[-1] < forces[i_fault - 1] - 3.0  # and it is backing off


def test_closed_loop_patient_motion_is_absorbed_below_the_limit(arm, q_above):
    """The patient heaves 1.5 cm toward the probe in 1 s during a scan at 22 N: the MPC backs
    off along the probe axis and the force never reaches the limit (no fault)."""

    def surface(t):
        return -0.015 * float(np.clip((t - 1.6) / 1.0, 0.0, 1.0))

    forces, phases, sup = _closed_loop(arm, q_above, 300, surface=surface, policy_fz=22.0)
    assert phases[-1] == Phase.SCAN and sup.state.fault == Fault.NONE
    assert forces.max() < sup.config.force_limit
    assert abs(forces[-20:].mean() - 22.0) < 1.0


def test_closed_loop_patient_heave_faster_than_the_normal_speed_limit_is_followed_out(
        arm, q_above):
    """A 3 cm heave in 0.5 s (6 cm/s, twice the normal speed limit) during a 20 N scan: the
    MPC's force bound sees the force rise and backs the probe out faster than the normal speed
    limit (up to ``max_retreat_speed``), so the force stays below the limit (no fault)."""

    def surface(t):
        return -0.03 * float(np.clip((t - 1.6) / 0.5, 0.0, 1.0))

    forces, phases, sup = _closed_loop(arm, q_above, 300, surface=surface, policy_fz=20.0)
    assert sup.state.fault == Fault.NONE and phases[-1] == Phase.SCAN
    assert forces.max() < sup.config.force_limit


def test_closed_loop_over_force_from_a_heave_beyond_the_retreat_speed_retracts(arm, q_above):
    """A 3 cm heave in 0.06 s (0.5 m/s, beyond ``max_retreat_speed``) pushes the force over the
    limit: the supervisor retracts on the first tick the measured fz crosses it, and once the
    heave stops the force falls."""

    def surface(t):
        return -0.03 * float(np.clip((t - 1.6) / 0.06, 0.0, 1.0))

    forces, phases, sup = _closed_loop(arm, q_above, 300, surface=surface, policy_fz=20.0)
    assert sup.state.fault == Fault.OVER_FORCE
    i = phases.index(Phase.RETRACT)
    # fz ≈ normal force · cos 12° tilt, measured one tick earlier.
    cos_tilt = np.cos(np.radians(12.0))
    assert forces[i - 2] * cos_tilt <= sup.config.force_limit + 0.2 < forces[i - 1] * cos_tilt + 0.4
    stop = int(round(1.7 / DT))  # the heave has ended
    assert np.all(np.diff(forces[stop + 1 :]) <= 1e-9)
    assert forces[-1] < sup.config.force_limit - 10.0


# ------------------------------------------------------------------ properties

_tick = st.tuples(
    st.floats(-1.0, 40.0),  # fz
    st.sampled_from([0.0, 0.0, 0.0, 0.2]),  # F/T age
    st.sampled_from([0.05, 0.05, 1.0]),  # image age
    st.booleans(),  # NaN in the policy output
    st.booleans(),  # stop request
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_tick, min_size=1, max_size=120))
def test_commands_are_always_safe_and_faults_latch(ticks):
    cfg = SupervisorConfig(align_duration=0.1, hold_duration=0.05, contact_lost_time=0.02)
    sup = SafetySupervisor(cfg)
    faulted = False
    for i, (fz, ft_age, img_age, nan_policy, stop) in enumerate(ticks):
        if stop and i % 7 == 0:
            sup.request_stop()
        pol = np.array([np.nan, 0, 0, 0]) if nan_policy and i % 3 == 0 else IDENTITY
        cmd = sup.update(_inp(i * DT, fz, ft_age=ft_age, img_age=img_age, policy_q=pol))
        assert np.all(np.isfinite(cmd.q_SP_target))
        assert abs(np.linalg.norm(cmd.q_SP_target) - 1.0) < 1e-9 and cmd.q_SP_target[0] >= 0
        assert 0.0 <= cmd.fz_target <= cfg.force_limit - cfg.force_margin
        if cmd.normal_velocity is not None:
            assert cmd.normal_velocity <= cfg.approach_speed
        if sup.state.phase in (Phase.HOLD, Phase.RETRACT, Phase.DONE):
            assert cmd.normal_velocity is not None and cmd.normal_velocity <= 0.0
        if fz > cfg.force_limit:  # over-force always ends in RETRACT, never held
            assert sup.state.phase == Phase.RETRACT
        faulted = faulted or sup.state.fault != Fault.NONE
        if faulted:
            assert sup.state.fault != Fault.NONE
            assert sup.state.phase in (Phase.HOLD, Phase.RETRACT, Phase.DONE)


def _beam_tilt_deg(q):
    from drake_us.geometry import quat_to_matrix

    return float(np.degrees(np.arccos(np.clip(quat_to_matrix(q)[2, 2], -1.0, 1.0))))


def test_limit_tilt_shortens_the_swing_and_keeps_the_turn_about_the_beam():
    from drake_us.control.supervisor import limit_tilt
    from drake_us.geometry import quat_multiply, quat_to_matrix

    rng = np.random.default_rng(3)
    lim = np.radians(40.0)
    for _ in range(200):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        r = limit_tilt(q, lim)
        assert abs(np.linalg.norm(r) - 1.0) < 1e-12 and r[0] >= 0
        t_q, t_r = _beam_tilt_deg(q), _beam_tilt_deg(r)
        if t_q <= 40.0:
            assert np.allclose(r, q if q[0] >= 0 else -q, atol=1e-12)  # within: unchanged
            continue
        assert t_r == pytest.approx(40.0, abs=1e-6)
        zq, zr = quat_to_matrix(q)[:, 2], quat_to_matrix(r)[:, 2]  # same tilt direction
        assert np.degrees(np.arctan2(zq[1], zq[0])) == pytest.approx(
            np.degrees(np.arctan2(zr[1], zr[0])), abs=1e-6)
    # a pure turn about the beam composed with a 70 deg swing: the turn survives
    turn = quat_from_axis_angle([0.0, 0.0, 1.0], 1.2)
    swing = quat_from_axis_angle([np.cos(0.4), np.sin(0.4), 0.0], np.radians(70.0))
    r = limit_tilt(quat_multiply(swing, turn), lim)
    want = quat_multiply(quat_from_axis_angle([np.cos(0.4), np.sin(0.4), 0.0], lim), turn)
    assert np.allclose(r, want if want[0] >= 0 else -want, atol=1e-12)


def test_max_tilt_limits_the_policy_target_in_scan_only_when_set():
    tilted = quat_from_axis_angle([1.0, 0.0, 0.0], np.radians(60.0))
    for lim, want in ((None, 60.0), (40.0, 40.0)):
        sup, t = _to_scan(SupervisorConfig(align_duration=3.0, max_tilt_deg=lim))
        cmd = sup.update(_inp(t, 5.0, policy_q=tilted))
        assert sup.state.phase == Phase.SCAN
        assert _beam_tilt_deg(cmd.q_SP_target) == pytest.approx(want, abs=1e-6)
    for bad in (0.0, 90.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="max_tilt_deg"):
            SupervisorConfig(max_tilt_deg=bad)
