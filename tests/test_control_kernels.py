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
