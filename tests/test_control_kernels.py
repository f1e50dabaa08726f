"""The control tick's compiled kernels (drake_us.control.kernels) against plain-numpy references,
and the two QP solvers against each other on the same MPC step."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_us.control import kernels as K
from drake_us.control.config import MpcConfig, TargetFilterConfig
from drake_us.geometry import quat_canonical, quat_from_axis_angle, quat_normalize


def _reference_qp(H_const, A_sf, Dh, Jw, Tt, a, e_c, e_t, c_o, c_t, v_clip, dq_nom, force_mode,
                  M_F, f_err, v_n, k_row, b_hat, w):
    """The QP of HybridForceOrientationMpc written with Kronecker products (docs/control.md)."""
    N, n = Dh.shape[0], a.shape[0]
    eye_N = np.eye(N)
    H = H_const + np.kron(eye_N, 2.0 * (w["o"] * Jw.T @ Jw + w["t"] * Tt.T @ Tt))
    g = -w["s"] * (A_sf.T @ v_clip) - w["p"] * np.tile(dq_nom, N)
    g -= w["o"] * np.kron(c_o, Jw.T @ e_c) + w["t"] * np.kron(c_t, Tt.T @ e_t)
    aa = np.outer(a, a)
    if force_mode:
        H += 2.0 * w["f"] * np.kron(M_F.T @ M_F, aa)
        g += w["f"] * np.kron(M_F.T @ f_err, a)
    else:
        H += 2.0 * w["nv"] * np.kron(Dh.T @ Dh, aa)
        g -= w["nv"] * np.kron(Dh.T @ np.full(N, v_n), a)
    Q = np.zeros((N * n + 1, N * n + 1))
    Q[:-1, :-1] = H
    Q[-1, -1] = 2.0 * w["l2"]
    b = np.concatenate([2.0 * g, [w["l1"]]])
    A = np.zeros((5 * N, N * n + 1))
    A[: 3 * N, :-1] = np.kron(Dh, Jw)
    A[3 * N : 4 * N, :-1] = np.kron(Dh, a[None, :])
    A[4 * N :, :-1] = np.kron(k_row * eye_N + b_hat * Dh, a[None, :])
    A[4 * N :, -1] = -1.0
    return Q, b, A


@pytest.mark.parametrize("force_mode", [True, False])
def test_assemble_qp_equals_the_kronecker_formulation(force_mode):
    rng = np.random.default_rng(1)
    N, n = 4, 7
    h = np.array([0.01, 0.06, 0.06, 0.06])
    Dh = np.diag(1 / h) - np.diag(1 / h[1:], -1)
    S = rng.normal(size=(N * n, N * n))
    H_const = S @ S.T
    A_sf = rng.normal(size=(n, N * n))
    Jw, Tt, a = rng.normal(size=(3, n)), rng.normal(size=(2, n)), rng.normal(size=n)
    e_c, e_t = rng.normal(size=3), rng.normal(size=2)
    c_o, c_t, v_clip, dq = rng.random(N), rng.random(N), rng.normal(size=n), rng.normal(size=n)
    k, b_hat = 1500.0, 12.0
    M_F = k * np.eye(N) + b_hat * Dh
    f_err = rng.normal(size=N)
    w = dict(o=3e3, t=3e5, f=1.0, nv=2.5e5, s=1e-2, p=1e-2, l1=1e4, l2=1e3)
    Q = np.zeros((N * n + 1, N * n + 1))
    b = np.zeros(N * n + 1)
    A = np.zeros((5 * N, N * n + 1))
    M_n, e_n, w_n = (M_F, f_err, w["f"]) if force_mode else (Dh, np.full(N, -0.02), w["nv"])
    K.assemble_qp(Q, b, A, H_const, A_sf, Dh, Jw, Tt, a, e_c, e_t, c_o, c_t, v_clip, dq,
                  M_n, e_n, w_n, 3750.0, b_hat, w["o"], w["t"], w["s"], w["p"], w["l1"], w["l2"])
    Qr, br, Ar = _reference_qp(H_const, A_sf, Dh, Jw, Tt, a, e_c, e_t, c_o, c_t, v_clip, dq,
                               force_mode, M_F, f_err, 0.02, 3750.0, b_hat, w)
    np.testing.assert_allclose(Q, Qr, rtol=1e-12, atol=1e-9 * np.abs(Qr).max())
    np.testing.assert_allclose(b, br, rtol=1e-12, atol=1e-9 * np.abs(br).max())
    np.testing.assert_allclose(A, Ar, rtol=1e-12, atol=1e-12)


def test_orientation_error_is_the_rotation_log():
    rng = np.random.default_rng(2)
    for angle in [0.0, 1e-7, 0.3, 2.0, np.pi - 1e-4]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R_SP = RotationMatrix(RollPitchYaw(rng.normal(size=3))).matrix()
        R_err = RotationMatrix(quat_to_drake(quat_from_axis_angle(axis, angle))).matrix()
        q_target = RotationMatrix(R_err @ R_SP).ToQuaternion().wxyz() * 2.5  # any norm
        e = K.orientation_error(q_target, np.asfortranarray(R_SP))
        np.testing.assert_allclose(e, axis * angle, atol=1e-7)


def quat_to_drake(q):
    from pydrake.common.eigen_geometry import Quaternion
    return Quaternion(np.asarray(q) / np.linalg.norm(q))


def test_estimator_update_equals_the_information_form():
    rng = np.random.default_rng(3)
    prior = np.diag([1e-6, 2.5e-3, 0.04])
    info, eta = prior.copy(), prior @ np.array([1500.0, 20.0, 0.0])
    theta0, theta = np.array([1500.0, 20.0, 0.5]), np.zeros(3)
    ref_info, ref_eta = info.copy(), eta.copy()
    for _ in range(50):
        d, dd = rng.normal(0, 0.003), rng.normal(0, 0.01)
        f = 2000.0 * d + 10.0 * dd + 3.0 + rng.normal(0, 0.2)
        K.estimator_update(info, eta, theta0, theta, prior, 0.99, 25.0, 100.0, 2e4, 0.0, 300.0,
                           d, dd, f)
        phi = np.array([d, dd, 1.0])
        ref_info = 0.99 * ref_info + 0.01 * prior + 25.0 * np.outer(phi, phi)
        ref_eta = 0.99 * ref_eta + 0.01 * prior @ theta0 + 25.0 * f * phi
        ref = np.linalg.solve(ref_info, ref_eta)
        ref[0], ref[1] = np.clip(ref[0], 100.0, 2e4), np.clip(ref[1], 0.0, 300.0)
        np.testing.assert_allclose(theta, ref, rtol=1e-9, atol=1e-9)
    assert abs(theta[0] - 2000.0) < 400.0  # and it estimates the stiffness


def _slerp_reference(q0, q1, fraction, max_angle):
    """Slerp on the short arc with a capped step, in plain numpy (the kernel's reference)."""
    d = float(q0 @ q1)
    if d < 0.0:
        q1, d = -q1, -d
    half = float(np.arccos(min(d, 1.0)))
    if half < 1e-9:
        return quat_canonical(quat_normalize(q1))
    step = min(fraction * half, 0.5 * max_angle)
    out = (np.sin(half - step) * q0 + np.sin(step) * q1) / np.sin(half)
    return quat_canonical(quat_normalize(out))


def test_target_filter_kernel_equals_the_numpy_slerp():
    rng = np.random.default_rng(4)
    cfg = TargetFilterConfig()
    dt = 0.01
    a_q = 1 - np.exp(-dt / cfg.orientation_time_constant)
    a_f = 1 - np.exp(-dt / cfg.force_time_constant)
    for _ in range(200):
        q0 = quat_canonical(quat_normalize(rng.normal(size=4)))
        q1 = rng.normal(size=4) * rng.uniform(0.1, 3.0)
        x = np.concatenate([q0, [rng.uniform(0, 20)]])
        fz = rng.uniform(0, 25)
        got = K.target_filter_step(x, q1, fz, a_q, cfg.max_orientation_rate * dt, a_f,
                                   cfg.max_force_rate * dt)
        q_ref = _slerp_reference(q0, quat_canonical(quat_normalize(q1)), a_q,
                             cfg.max_orientation_rate * dt)
        f_ref = x[4] + np.clip(a_f * (fz - x[4]), -cfg.max_force_rate * dt,
                               cfg.max_force_rate * dt)
        np.testing.assert_allclose(got[:4], q_ref, atol=1e-12)
        assert got[4] == pytest.approx(f_ref, abs=1e-12)
    # the tie rule at w = 0: first non-zero of x, y, z positive
    np.testing.assert_array_equal(K.unit_canonical(np.array([0.0, -2.0, 1.0, 0.0])),
                                  quat_canonical(np.array([0.0, -1.0, 0.5, 0.0]) / np.sqrt(1.25)))


def test_daqp_and_osqp_plan_the_same_command():
    """From the same controller state, both solvers give the same command: DAQP's exact solution
    and OSQP's (to its 1e-4 tolerances) agree within a milliradian."""
    from drake_us.control.mpc import HybridForceOrientationMpc
    from tests.control_fixtures import KinematicContactSim, load_iiwa14_probe, solve_probe_pose_ik

    arm = load_iiwa14_probe()
    q0 = solve_probe_pose_ik(arm, np.array([0.0, 0.0, 0.006]))
    target = quat_from_axis_angle(np.array([1.0, 0.4, 0.0]), 0.25)
    mpc = {solver: HybridForceOrientationMpc(
        arm.plant, arm.plant.CreateDefaultContext(), arm.frame_P, arm.X_WS, arm.model_instance,
        MpcConfig(qp_solver=solver), period_s=0.01, force_limit_N=25.0, force_margin_N=3.0)
        for solver in ("daqp", "osqp")}  # fmt: skip
    sim = KinematicContactSim(arm, q0, stiffness=1500.0, damping=10.0)
    q, v, w = sim.q, sim.v, sim.measure()
    worst = 0.0
    for _ in range(40):
        mpc["osqp"].set_state(mpc["daqp"].get_state())
        q_d, _, d_d = mpc["daqp"].step(q, v, w, target, 12.0)
        q_o, _, d_o = mpc["osqp"].step(q, v, w, target, 12.0)
        assert d_d.status == d_o.status == "ok"
        worst = max(worst, float(np.abs(q_d - q_o).max()))
        q, v, w = sim.step(q_d)
    assert worst < 1e-3
    assert abs(sim.force_S[2] - 12.0) < 2.0  # and the plan presses toward the target


def _rotation(rng):
    return RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, size=3))).matrix()


def _kinematics_reference(J, vcols, R_SW, R_SP, q, v, last, use_lead, L, L_axial, L_tilt):
    """The tick's kinematics as HybridForceOrientationMpc.step wrote them in NumPy."""
    J = J[:, vcols]
    Jw, Jv = R_SW @ J[:3], R_SW @ J[3:]
    nrm, T_P = R_SP[:, 2], R_SP[:, :2].T
    a, Tt = nrm @ Jv, T_P @ Jv
    base = q
    if use_lead:
        lead = np.minimum(np.maximum(last - q, -L), L)
        axial = float(a @ lead)
        tw = T_P @ (Jw @ lead)
        tilt = np.hypot(tw[0], tw[1])
        scale = min(1.0, L_axial / axial if axial > L_axial else 1.0,
                    L_tilt / tilt if tilt > L_tilt else 1.0)
        base = q + scale * lead
    return Jw, a, Tt, base, float(a @ v)


@pytest.mark.parametrize("use_lead", [False, True])
def test_tick_kinematics_equals_the_numpy_formulas(use_lead):
    rng = np.random.default_rng(5)
    n, nv = 7, 9
    vcols = np.array([2, 0, 1, 4, 3, 8, 6])
    scales = []
    for _ in range(100):
        J = rng.normal(size=(6, nv))
        R_SW, R_SP = _rotation(rng), _rotation(rng)
        q, v = rng.normal(size=n), rng.normal(size=n)
        last = q + rng.normal(scale=0.05, size=n)
        args = (J, vcols, R_SW, R_SP, q, v, last, use_lead, 0.08, 0.004, 0.05)
        got = K.tick_kinematics(*args)
        ref = _kinematics_reference(*args)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-13)
        if use_lead:
            scales.append(np.abs(got[3] - q).max() / np.abs(np.clip(last - q, -0.08, 0.08)).max())
    if use_lead:  # both the unscaled and the scaled lead were exercised
        assert min(scales) < 0.99 and max(scales) == pytest.approx(1.0)


def _plan_reference(m, st, fz, d_dot, k_hat, b_hat, in_contact, f_pred_next, fz_target,
                    normal_velocity, max_normal_speed, Jw, Tt, a, R_SP, p_SP, qt, q, v, base):
    """The MPC tick between the contact estimate and the solve as HybridForceOrientationMpc.step
    wrote it in NumPy (before kernels.plan_qp); ``st`` holds the carried state (updated)."""
    c, N = m.config, m.config.horizon_steps
    f_spring = fz - b_hat * d_dot
    if in_contact and f_pred_next is not None and c.disturbance_gain > 0:
        rate = (fz - f_pred_next) / m.period
        st["dist"] = min(max((1.0 - c.disturbance_gain) * st["dist"] + c.disturbance_gain * rate,
                             -c.max_disturbance_rate), c.max_disturbance_rate)
    elif not in_contact:
        st["dist"] = 0.0
    f_dist = st["dist"] * m.t
    k_in = c.stiffness_safety_factor * max(k_hat, c.constraint_stiffness_floor)
    hist = np.full(4, fz) if st["hist"] is None else st["hist"]
    st["hist"] = hist = np.concatenate([hist[1:], [fz]])
    w_r = (np.arange(4) - 1.5) / np.sum((np.arange(4) - 1.5) ** 2)
    rise = float(w_r @ hist) / m.period - k_in * max(d_dot, 0.0)
    if c.safety_rate_threshold is None or rise < c.safety_rate_threshold \
            or fz < c.safety_rate_min_force:
        rise = 0.0
    st["rise"] = max(rise, m._rise_decay * st["rise"])
    st["held"] = max(fz, m._rise_decay * st["held"]) if st["rise"] > 0 else fz
    cap = m.force_cap
    fz_used = min(max(fz_target, 0.0), cap)
    e_R = K.orientation_error(qt, R_SP)
    ang = np.sqrt(e_R @ e_R)
    e_c = e_R if ang <= c.max_orientation_error else e_R * (c.max_orientation_error / ang)
    nrm, T_P = R_SP[:, 2], R_SP[:, :2].T
    st["anchor"] = st["anchor"] - nrm * float(nrm @ (st["anchor"] - p_SP))
    e_t = T_P @ (st["anchor"] - p_SP)
    vn_max = c.max_normal_speed
    if max_normal_speed is not None:
        vn_max = min(max(max_normal_speed, 0.0), vn_max)
    f_now = max(f_spring, st["held"]) if st["rise"] > 0 else f_spring
    pending = max(0.0, min(float(a @ (base - q)), c.max_position_lag * d_dot))
    f_rise = np.maximum(np.maximum(f_dist, 0.0), st["rise"] * m.t) + k_in * pending
    room = cap - f_now - f_rise
    vn_in, vn_out, k_row = vn_max, vn_max, k_in
    st["retreat"] = room[-1] < 0.0
    if room[-1] < 0.0:
        vn_out = max(vn_max, c.max_retreat_speed)
        vn_in, k_row = 0.0, max(k_hat, 1e-6)
        if st["rise"] > 0.0:
            vn_in = -min(0.8 * vn_out, st["rise"] / k_row)
        room = np.maximum(np.minimum(room, room[-1] * m.t / m.t[-1]),
                          -0.8 * k_row * vn_out * m.t)
    if normal_velocity is None:
        M_n = k_hat * np.eye(N) + b_hat * m._Dh
        e_n = f_spring + f_dist - (fz_used + (f_spring - fz_used) * m._c_force)
        w_n = c.w_force
    else:
        M_n, e_n, w_n = m._Dh, np.full(N, -normal_velocity), c.w_normal_velocity
    Q, b, A = np.zeros_like(m._Q), np.zeros_like(m._b), np.zeros_like(m._A)
    lb, ub = m._lb.copy(), m._ub.copy()
    K.assemble_qp(Q, b, A[: 5 * N], m._H_const, m._A_smooth_first, m._Dh, Jw, Tt, a, e_c, e_t,
                  m._c_orient, m._c_tang, np.clip(v, -m.v_limit, m.v_limit), m.q_nominal - base,
                  M_n, e_n, w_n, k_row, b_hat, c.w_orientation, c.w_tangential, c.w_smooth,
                  c.w_posture, c.slack_l1, c.slack_l2)
    K.qp_bounds(lb, ub, m.q_lower, m.q_upper, base, vn_in, vn_out, room)
    out = (f_spring, fz_used, fz_used != fz_target, ang, np.hypot(*e_t), vn_max)
    return Q, b, A[: 5 * N], lb, ub, f_dist, out


def test_plan_qp_equals_the_numpy_formulation():
    """Force and velocity mode, in and out of contact, with and without a held force rise and
    the retreat mode: the fused kernel writes the QP and the carried state as the NumPy code."""
    from drake_us.control.mpc import HybridForceOrientationMpc
    from tests.control_fixtures import load_iiwa14_probe

    arm = load_iiwa14_probe()
    seen = set()
    for threshold in (40.0, None):  # None: no rise detection
        cfg = MpcConfig(safety_rate_threshold=threshold)
        m = HybridForceOrientationMpc(
            arm.plant, arm.plant.CreateDefaultContext(), arm.frame_P, arm.X_WS, arm.model_instance,
            cfg, q_nominal=np.zeros(7), period_s=0.01, force_limit_N=25.0, force_margin_N=3.0)
        rng = np.random.default_rng(6)
        st = {"dist": 0.0, "rise": 0.0, "held": 0.0, "hist": None, "anchor": rng.normal(size=3)}
        carry, hist, anchor = np.zeros(3), np.empty(4), st["anchor"].copy()
        has_hist = False
        fz = 5.0
        for i in range(300):
            # a force that ramps past the cap and back, noise on top: rises, holds and retreats
            fz = max(0.0, 12.0 + 14.0 * np.sin(i / 15.0) + rng.normal(scale=0.5))
            n, N = 7, cfg.horizon_steps
            Jw, Tt, a = rng.normal(size=(3, n)), rng.normal(size=(2, n)), rng.normal(size=n) * 0.3
            R_SP, p_SP = _rotation(rng), rng.normal(scale=0.01, size=3)
            qt = rng.normal(size=4)
            q, v = rng.normal(size=n), rng.normal(scale=0.2, size=n)
            base = q + rng.normal(scale=0.01, size=n)
            d_dot = float(rng.normal(scale=0.02))
            k_hat, b_hat = rng.uniform(200, 3000), rng.uniform(5, 40)
            in_contact = fz > 0.5
            f_pred_next = None if i % 7 == 0 else fz + rng.normal()
            vel = None if i % 5 else float(rng.normal(scale=0.01))
            vmax = None if i % 3 else float(rng.uniform(0.0, 0.05))
            fz_target = float(rng.uniform(-2, 30))
            ref = _plan_reference(m, st, fz, d_dot, k_hat, b_hat, in_contact, f_pred_next,
                                  fz_target, vel, vmax, Jw, Tt, a, R_SP, p_SP, qt, q, v, base)
            Q, b, A = np.zeros_like(m._Q), np.zeros_like(m._b), np.zeros((5 * N, m._nx + 1))
            lb, ub, f_dist = m._lb.copy(), m._ub.copy(), np.empty(N)
            out = K.plan_qp(
                Q, b, A, lb, ub, carry, hist, has_hist, anchor, f_dist, m._H_const,
                m._A_smooth_first, m._Dh, m.t, m._c_force, m._c_orient, m._c_tang,
                (np.arange(4) - 1.5) / 5.0, m.v_limit, m.q_lower, m.q_upper, Jw, Tt, a, R_SP, p_SP,
                qt, q, v, base, m.q_nominal, fz, d_dot, k_hat, b_hat, in_contact,
                np.nan if f_pred_next is None else f_pred_next, fz_target, vel is None,
                0.0 if vel is None else vel, np.nan if vmax is None else vmax, m._prm)
            has_hist = True
            for g, r in zip((Q, b, A, lb, ub, f_dist), ref[:6]):
                np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(out, ref[6], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(carry, [st["dist"], st["rise"], st["held"]], rtol=1e-12)
            np.testing.assert_allclose(hist, st["hist"], rtol=1e-15)
            np.testing.assert_allclose(anchor, st["anchor"], rtol=1e-12, atol=1e-15)
            seen.add(("rise" if carry[1] > 0 else "-", "retreat" if st["retreat"] else "-"))
    assert {("rise", "retreat"), ("-", "-"), ("-", "retreat")} <= seen


def test_finish_command_equals_the_numpy_formulas():
    rng = np.random.default_rng(7)
    N, n = 4, 7
    h = np.array([0.01, 0.06, 0.06, 0.06])
    Dh = np.diag(1 / h) - np.diag(1 / h[1:], -1)
    for feedforward in (True, False):
        x = rng.normal(scale=0.02, size=N * n + 1)
        lb, ub = -np.abs(rng.normal(scale=0.02, size=x.size)), np.abs(rng.normal(size=x.size))
        step_max, a, base = np.full(n, 0.012), rng.normal(size=n), rng.normal(size=n)
        f_dist = rng.normal(size=N)
        q_cmd, tau, f_pred, u0, slack = K.finish_command(
            x, lb, ub, step_max, Dh, a, base, 0.01, 9.0, f_dist, 1500.0, 12.0, 22.0, feedforward)
        dq1, plan = K.first_command(x, lb, ub, step_max, Dh, a)
        np.testing.assert_allclose(q_cmd, base + dq1, rtol=1e-15)
        np.testing.assert_allclose(u0, dq1 / 0.01, rtol=1e-15)
        f_ref = 9.0 + f_dist + 1500.0 * plan[:N] + 12.0 * plan[N:]
        np.testing.assert_allclose(f_pred, f_ref, rtol=1e-13)
        np.testing.assert_allclose(tau, a * np.clip(f_ref[0], 0, 22.0) * feedforward, rtol=1e-13)
        assert slack == max(x[-1], 0.0)
