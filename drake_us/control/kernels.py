"""Compiled (numba) numerics of the MPC tick: the QP's assembly and the contact estimator's update.

``HybridForceOrientationMpc.step`` (``mpc.py``) used to build its quadratic program with some sixty
NumPy operations on 29×29 and 20×29 arrays per tick; at these sizes each operation costs its
call overhead (1–5 µs), not its arithmetic, and the assembly took more of the 10 ms period's
budget than the QP solve. These kernels do the same arithmetic in a few loops, writing into
arrays that the controller allocates once. The formulation is ``docs/control.md``'s and the
docstring of ``mpc.py``; the decision vector is ``x = (X_1, …, X_N, s)`` with ``X_k`` the joint
increments (rad) at the end of interval k (row-major, ``X_k[j]`` at ``k·n + j``) and ``s`` the
force-limit slack (N). Units SI.

numba is a dependency (the ultrasound renderer's kernels need it too); ``cache=True`` keeps the
compiled code on disk, so only the first process on a machine compiles (a few seconds).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis·angle, rad, angle in [0, π]) of a 3×3 rotation matrix.

    Via the unit quaternion (Shepperd's branch on the largest diagonal term, as Drake's
    ``RotationMatrix.ToQuaternion``), canonicalised to w ≥ 0."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr >= R[0, 0] and tr >= R[1, 1] and tr >= R[2, 2]:
        s = math.sqrt(1.0 + tr) * 2.0
        w = 0.25 * s
        x = (R[2, 1] - R[1, 2]) / s
        y = (R[0, 2] - R[2, 0]) / s
        z = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        w = (R[2, 1] - R[1, 2]) / s
        x = 0.25 * s
        y = (R[0, 1] + R[1, 0]) / s
        z = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] >= R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        w = (R[0, 2] - R[2, 0]) / s
        x = (R[0, 1] + R[1, 0]) / s
        y = 0.25 * s
        z = (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        w = (R[1, 0] - R[0, 1]) / s
        x = (R[0, 2] + R[2, 0]) / s
        y = (R[1, 2] + R[2, 1]) / s
        z = 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    out = np.empty(3)
    sn = math.sqrt(x * x + y * y + z * z)
    f = 2.0 if sn < 1e-12 else 2.0 * math.atan2(sn, w) / sn
    out[0], out[1], out[2] = f * x, f * y, f * z
    return out


@njit(**_JIT)
def orientation_error(q_target: np.ndarray, R_SP: np.ndarray) -> np.ndarray:
    """``log(R(q*) R_SPᵀ)`` (rad, in S): the rotation vector from the probe's orientation to the
    target's. ``q_target`` (w, x, y, z), any non-zero norm."""
    w, x, y, z = q_target[0], q_target[1], q_target[2], q_target[3]
    s = 1.0 / (w * w + x * x + y * y + z * z)
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - 2.0 * s * (y * y + z * z)
    R[0, 1] = 2.0 * s * (x * y - w * z)
    R[0, 2] = 2.0 * s * (x * z + w * y)
    R[1, 0] = 2.0 * s * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * s * (x * x + z * z)
    R[1, 2] = 2.0 * s * (y * z - w * x)
    R[2, 0] = 2.0 * s * (x * z - w * y)
    R[2, 1] = 2.0 * s * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * s * (x * x + y * y)
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = R[i, 0] * R_SP[j, 0] + R[i, 1] * R_SP[j, 1] + R[i, 2] * R_SP[j, 2]
    return rotation_log(E)


@njit(**_JIT)
def estimator_update(info: np.ndarray, eta: np.ndarray, theta0: np.ndarray, theta: np.ndarray,
                     prior_info: np.ndarray, lam: float, w: float,
                     k_lo: float, k_hi: float, b_lo: float, b_hi: float,
                     d: float, dd: float, f: float) -> None:
    """One in-contact sample of ``ContactStiffnessEstimator`` (``contact.py``), in place:
    ``Λ ← λΛ + (1−λ)Λ₀ + wφφᵀ``, ``η ← λη + (1−λ)Λ₀θ₀ + w f φ``, ``θ = Λ⁻¹η`` (Cholesky;
    Λ ≥ (1−λ)Λ₀ is positive definite), k and b projected onto their bounds. ``w = 1/σ²``;
    φ = (d, ḋ, 1)."""
    phi = (d, dd, 1.0)
    for i in range(3):
        p0 = 0.0
        for j in range(3):
            info[i, j] = lam * info[i, j] + (1.0 - lam) * prior_info[i, j] + w * phi[i] * phi[j]
            p0 += prior_info[i, j] * theta0[j]
        eta[i] = lam * eta[i] + (1.0 - lam) * p0 + w * f * phi[i]
    # Cholesky by hand (3x3): numba's np.linalg would import scipy's LAPACK at start-up.
    L = np.zeros((3, 3))
    for i in range(3):
        for j in range(i + 1):
            acc = info[i, j]
            for m in range(j):
                acc -= L[i, m] * L[j, m]
            L[i, j] = math.sqrt(acc) if i == j else acc / L[j, j]
    y = np.empty(3)
    for i in range(3):
        acc = eta[i]
        for j in range(i):
            acc -= L[i, j] * y[j]
        y[i] = acc / L[i, i]
    for i in range(2, -1, -1):
        acc = y[i]
        for j in range(i + 1, 3):
            acc -= L[j, i] * theta[j]
        theta[i] = acc / L[i, i]
    theta[0] = min(max(theta[0], k_lo), k_hi)
    theta[1] = min(max(theta[1], b_lo), b_hi)


@njit(**_JIT)
def assemble_qp(Q: np.ndarray, b: np.ndarray, A: np.ndarray,
                H_const: np.ndarray, A_smooth_first: np.ndarray, Dh: np.ndarray,
                Jw: np.ndarray, Tt: np.ndarray, a: np.ndarray,
                e_c: np.ndarray, e_t: np.ndarray, c_orient: np.ndarray, c_tang: np.ndarray,
                v_clip: np.ndarray, dq_nominal: np.ndarray,
                M_n: np.ndarray, e_n: np.ndarray, w_n: float, k_row: float, b_hat: float,
                w_orientation: float, w_tangential: float, w_smooth: float, w_posture: float,
                slack_l1: float, slack_l2: float) -> None:
    """Writes the cost ``0.5 xᵀQx + bᵀx`` and the task rows ``A`` (5N × (Nn+1)) of the MPC's QP.

    Cost (what ``mpc.py`` documents): joint-velocity/smoothness/posture regularisers
    (``H_const``, constant); orientation ``w_o |Jw X_k − c_o,k e_c|²`` and tangential
    ``w_t |Tt X_k − c_t,k e_t|²`` per knot; the normal direction ``w_n |M_n (a·X) + e_n|²``:
    force mode ``M_n = k̂ I + b̂ Dh``, ``e_n = f_s + f_dist − f_ref``, ``w_n = w_force``;
    velocity mode ``M_n = Dh``, ``e_n = −v_n``, ``w_n = w_normal_velocity``; slack
    ``slack_l2 s² + slack_l1 s``.
    Rows: angular rate ``Dh ⊗ Jw`` (3N), normal speed ``Dh ⊗ a`` (N), predicted force
    ``(k_row I + b̂ Dh) ⊗ a`` and −s (N).
    """
    N = Dh.shape[0]
    n = a.shape[0]
    nx = N * n
    Q[:, :] = 0.0
    Q[:nx, :nx] = H_const
    # Per-knot orientation and tangential blocks: W = 2(w_o JwᵀJw + w_t TtᵀTt).
    W = np.empty((n, n))
    gw = np.empty(n)
    gt = np.empty(n)
    for i in range(n):
        s_w = 0.0
        s_t = 0.0
        for r in range(3):
            s_w += Jw[r, i] * e_c[r]
        for r in range(2):
            s_t += Tt[r, i] * e_t[r]
        gw[i] = s_w
        gt[i] = s_t
        for j in range(n):
            acc_w = 0.0
            for r in range(3):
                acc_w += Jw[r, i] * Jw[r, j]
            acc_t = Tt[0, i] * Tt[0, j] + Tt[1, i] * Tt[1, j]
            W[i, j] = 2.0 * (w_orientation * acc_w + w_tangential * acc_t)
    # Normal-direction term: an N×N matrix G on the knots and a vector h, times a aᵀ / a.
    G = np.empty((N, N))
    h = np.empty(N)
    for k in range(N):
        for m in range(N):
            acc = 0.0
            for r in range(N):
                acc += M_n[r, k] * M_n[r, m]
            G[k, m] = 2.0 * w_n * acc
        acc = 0.0
        for r in range(N):
            acc += M_n[r, k] * e_n[r]
        h[k] = w_n * acc
    for k in range(N):
        for m in range(N):
            gkm = G[k, m]
            for i in range(n):
                for j in range(n):
                    Q[k * n + i, m * n + j] += gkm * a[i] * a[j]
        for i in range(n):
            for j in range(n):
                Q[k * n + i, k * n + j] += W[i, j]
    Q[nx, nx] = 2.0 * slack_l2
    # Linear term, b = 2g.
    for k in range(N):
        for i in range(n):
            g = -w_posture * dq_nominal[i]
            acc = 0.0
            for r in range(n):
                acc += A_smooth_first[r, k * n + i] * v_clip[r]
            g -= w_smooth * acc
            g -= w_orientation * c_orient[k] * gw[i]
            g -= w_tangential * c_tang[k] * gt[i]
            g += h[k] * a[i]
            b[k * n + i] = 2.0 * g
    b[nx] = slack_l1
    # Task rows.
    A[:, :] = 0.0
    for k in range(N):
        for m in range(N):
            d = Dh[k, m]
            f = k_row * (1.0 if k == m else 0.0) + b_hat * d
            for j in range(n):
                for r in range(3):
                    A[3 * k + r, m * n + j] = d * Jw[r, j]
                A[3 * N + k, m * n + j] = d * a[j]
                A[4 * N + k, m * n + j] = f * a[j]
        A[4 * N + k, nx] = -1.0


@njit(**_JIT)
def unit_canonical(q: np.ndarray) -> np.ndarray:
    """q/‖q‖ with the sign of ``drake_us.geometry.quat_canonical`` (w ≥ 0; at w = 0 the first
    non-zero of x, y, z positive). ‖q‖ > 0 is the caller's."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    out = np.empty(4)
    sign = 1.0
    for i in range(4):
        if abs(q[i] / n) > 1e-15:
            sign = -1.0 if q[i] < 0.0 else 1.0
            break
    for i in range(4):
        out[i] = sign * q[i] / n
    out[0] = abs(out[0])
    return out


@njit(**_JIT)
def slerp_toward(q0: np.ndarray, q1: np.ndarray, fraction: float,
                 max_angle: float) -> np.ndarray:
    """Unit quaternion ``fraction`` of the way
    from unit ``q0`` to unit ``q1`` on the shorter arc, the step's angle capped at ``max_angle``
    (rad); canonical sign."""
    d = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    sgn = 1.0
    if d < 0.0:
        sgn, d = -1.0, -d
    d = min(d, 1.0)
    half = math.acos(d)
    if half < 1e-9:
        return unit_canonical(sgn * q1)
    step_half = min(fraction * half, 0.5 * max_angle)
    s = math.sin(half)
    a0 = math.sin(half - step_half) / s
    a1 = sgn * math.sin(step_half) / s
    out = np.empty(4)
    for i in range(4):
        out[i] = a0 * q0[i] + a1 * q1[i]
    return unit_canonical(out)


@njit(**_JIT)
def target_filter_step(x: np.ndarray, q_target: np.ndarray, fz_target: float,
                       alpha_q: float, max_angle: float, alpha_f: float,
                       max_df: float) -> np.ndarray:
    """One tick of ``drake_us.control.targets.target_filter_step`` for a finite, non-zero target:
    state ``[qw, qx, qy, qz, fz]``; orientation slerped by ``alpha_q`` (step capped at
    ``max_angle`` rad), force low-passed by ``alpha_f`` (step capped at ``max_df`` N)."""
    q = slerp_toward(unit_canonical(x[:4]), unit_canonical(q_target), alpha_q, max_angle)
    df = min(max(alpha_f * (fz_target - x[4]), -max_df), max_df)
    out = np.empty(5)
    out[:4] = q
    out[4] = x[4] + df
    return out


@njit(**_JIT)
def qp_bounds(lb: np.ndarray, ub: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray,
              base: np.ndarray, vn_in: float, vn_out: float, room: np.ndarray,
              first_lo: float = -math.inf, first_hi: float = math.inf) -> None:
    """Writes the tick's bounds into ``lb``/``ub`` (layout: the box on x, then the task rows):
    joint limits for every knot, never tighter than "stay where you are" so that X = 0 stays
    feasible (rad, relative to ``base``); the normal-speed rows in [−vn_out, vn_in] (m/s), the
    first interval's also within [``first_lo``, ``first_hi``] (the acceleration limit); the
    force rows' upper bounds ``room`` (N). The slack's box and the other rows are constant."""
    n = base.shape[0]
    N = room.shape[0]
    for k in range(N):
        for j in range(n):
            lb[k * n + j] = min(q_lower[j], base[j]) - base[j]
            ub[k * n + j] = max(q_upper[j], base[j]) - base[j]
    r = N * n + 1
    for k in range(N):
        lb[r + 3 * N + k] = -vn_out
        ub[r + 3 * N + k] = vn_in
        ub[r + 4 * N + k] = room[k]
    lb[r + 3 * N] = max(lb[r + 3 * N], first_lo)
    ub[r + 3 * N] = min(ub[r + 3 * N], first_hi)


@njit(**_JIT)
def first_command(x: np.ndarray, lb: np.ndarray, ub: np.ndarray, step_max: np.ndarray,
                  Dh: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """From the QP's solution ``x``: the first increment ``X_1`` clipped exactly into the
    velocity limits (``step_max`` = v_max · period, rad) and the joint limits (the box in
    ``lb``/``ub``), and the plan's normal displacement and speed per knot, ``(a·X_k, a·u_k)``
    (m, m/s; ``u = Dh X``)."""
    n = a.shape[0]
    N = Dh.shape[0]
    dq1 = np.empty(n)
    for j in range(n):
        dq1[j] = min(max(min(max(x[j], -step_max[j]), step_max[j]), lb[j]), ub[j])
    ax = np.empty(N)
    for k in range(N):
        acc = 0.0
        for j in range(n):
            acc += a[j] * x[k * n + j]
        ax[k] = acc
    au = np.empty(N)
    for k in range(N):
        acc = 0.0
        for m in range(N):
            acc += Dh[k, m] * ax[m]
        au[k] = acc
    out = np.empty(2 * N)
    out[:N] = ax
    out[N:] = au
    return dq1, out


@njit(**_JIT)
def tick_kinematics(J: np.ndarray, vcols: np.ndarray, R_SW: np.ndarray, R_SP: np.ndarray,
                    q: np.ndarray, v: np.ndarray, last_q_cmd: np.ndarray, use_lead: bool,
                    max_command_lead: float, max_axial_lead: float, max_tilt_lead: float):
    """The tick's kinematics and the plan's base (``HybridForceOrientationMpc.step``).

    ``J``: the probe face's spatial Jacobian ``[J_ω; J_v]`` in the world (6 × plant velocities),
    ``vcols`` the arm's columns; ``R_SW`` the world in S; ``R_SP`` the probe's orientation in S.
    Returns ``(Jw, a, Tt, base, d_dot)``: ``Jw = R_SW J_ω`` (3 × n), ``a = z_Pᵀ R_SW J_v``
    (probe-axis speed per joint velocity, m/rad), ``Tt = [x_P y_P]ᵀ R_SW J_v`` (2 × n), the
    base the increments are applied to (rad: ``q``, or with ``use_lead`` ``q`` plus the last
    command's lead, clipped per joint to ``max_command_lead`` and scaled so that its inward
    axial part ≤ ``max_axial_lead`` (m) and its tilt about x_P/y_P ≤ ``max_tilt_lead`` (rad)),
    and ``d_dot = a·v`` (m/s)."""
    n = vcols.shape[0]
    Jw = np.empty((3, n))
    Jv = np.empty((3, n))
    for j in range(n):
        c = vcols[j]
        for r in range(3):
            sw = 0.0
            sv = 0.0
            for m in range(3):
                sw += R_SW[r, m] * J[m, c]
                sv += R_SW[r, m] * J[3 + m, c]
            Jw[r, j] = sw
            Jv[r, j] = sv
    a = np.empty(n)
    Tt = np.empty((2, n))
    for j in range(n):
        a[j] = R_SP[0, 2] * Jv[0, j] + R_SP[1, 2] * Jv[1, j] + R_SP[2, 2] * Jv[2, j]
        for r in range(2):
            Tt[r, j] = R_SP[0, r] * Jv[0, j] + R_SP[1, r] * Jv[1, j] + R_SP[2, r] * Jv[2, j]
    base = q.copy()
    if use_lead:
        lead = np.empty(n)
        axial = 0.0
        w0 = 0.0
        w1 = 0.0
        w2 = 0.0
        for j in range(n):
            lead[j] = min(max(last_q_cmd[j] - q[j], -max_command_lead), max_command_lead)
            axial += a[j] * lead[j]
            w0 += Jw[0, j] * lead[j]
            w1 += Jw[1, j] * lead[j]
            w2 += Jw[2, j] * lead[j]
        tw0 = R_SP[0, 0] * w0 + R_SP[1, 0] * w1 + R_SP[2, 0] * w2
        tw1 = R_SP[0, 1] * w0 + R_SP[1, 1] * w1 + R_SP[2, 1] * w2
        tilt = math.hypot(tw0, tw1)
        scale = min(1.0, max_axial_lead / axial if axial > max_axial_lead else 1.0,
                    max_tilt_lead / tilt if tilt > max_tilt_lead else 1.0)
        for j in range(n):
            base[j] = q[j] + scale * lead[j]
    d_dot = 0.0
    for j in range(n):
        d_dot += a[j] * v[j]
    return Jw, a, Tt, base, d_dot


@njit(**_JIT)
def axial_step(p_prev: np.ndarray, n_prev: np.ndarray, d_prev: float, p: np.ndarray,
               n_axis: np.ndarray) -> float:
    """The commanded probe face's accumulated displacement along its own axis (m): ``d_prev``
    plus the step ``p − p_prev`` projected on the mean of the two axes (trapezoidal)."""
    acc = 0.0
    for i in range(3):
        acc += (n_prev[i] + n_axis[i]) * (p[i] - p_prev[i])
    return d_prev + 0.5 * acc


#: Entries of ``plan_qp``'s ``prm`` (``HybridForceOrientationMpc`` packs its configuration once).
PLAN_PARAMS = (
    "period", "disturbance_gain", "max_disturbance_rate", "stiffness_safety_factor",
    "constraint_stiffness_floor", "safety_rate_threshold", "safety_rate_min_force", "rise_decay",
    "force_cap", "max_orientation_error", "max_normal_speed", "max_position_lag",
    "max_retreat_speed", "w_force", "w_normal_velocity", "w_orientation", "w_tangential",
    "w_smooth", "w_posture", "slack_l1", "slack_l2", "max_normal_acceleration",
)


@njit(**_JIT)
def plan_qp(Q: np.ndarray, b: np.ndarray, A: np.ndarray, lb: np.ndarray, ub: np.ndarray,
            carry: np.ndarray, hist: np.ndarray, has_hist: bool, anchor: np.ndarray,
            f_dist: np.ndarray,
            H_const: np.ndarray, A_smooth_first: np.ndarray, Dh: np.ndarray, t: np.ndarray,
            c_force: np.ndarray, c_orient: np.ndarray, c_tang: np.ndarray,
            rise_weights: np.ndarray, v_limit: np.ndarray, q_lower: np.ndarray,
            q_upper: np.ndarray,
            Jw: np.ndarray, Tt: np.ndarray, a: np.ndarray, R_SP: np.ndarray, p_SP: np.ndarray,
            q_target: np.ndarray, q: np.ndarray, v: np.ndarray, base: np.ndarray,
            q_nominal: np.ndarray,
            fz: float, d_dot: float, k_hat: float, b_hat: float, in_contact: bool,
            f_pred_next: float, fz_target: float, force_mode: bool, normal_velocity: float,
            max_normal_speed: float, prm: np.ndarray, vn_last: float = math.nan):
    """The MPC tick between the contact estimate and the solve (``HybridForceOrientationMpc.step``,
    whose comments explain each term): the disturbance and force-rise filters, the force target,
    the orientation and tangential errors, the force row's bound (with the retreat mode), then
    ``assemble_qp`` and ``qp_bounds``.

    In place: the QP buffers ``Q, b, A`` (task rows), ``lb, ub``; ``carry`` = (disturbance rate
    N/s, held rise rate N/s, held force N); ``hist`` the last readings of fz (N; filled with
    ``fz`` first when ``has_hist`` is false); ``anchor`` (m, in S; slid along the probe axis to
    the face); ``f_dist`` the predicted disturbance force per knot (N). ``f_pred_next`` NaN:
    none; ``max_normal_speed`` NaN: the configured one; ``prm`` the ``PLAN_PARAMS`` (a NaN
    ``safety_rate_threshold``: no rise detection; a NaN ``max_normal_acceleration``: no limit
    on the axial speed's change); ``vn_last`` the last command's axial speed (m/s, + inward;
    NaN: none). Returns
    ``(f_spring, fz_used, clamped, ang, tangential_error, vn_max)`` (N, N, bool, rad, m, m/s).
    """
    N = Dh.shape[0]
    n = a.shape[0]
    period = prm[0]
    gain = prm[1]
    max_dr = prm[2]
    cap = prm[8]
    f_spring = fz - b_hat * d_dot
    if in_contact and not math.isnan(f_pred_next) and gain > 0:
        rate = (fz - f_pred_next) / period
        carry[0] = min(max((1.0 - gain) * carry[0] + gain * rate, -max_dr), max_dr)
    elif not in_contact:
        carry[0] = 0.0
    for k in range(N):
        f_dist[k] = carry[0] * t[k]
    k_in = prm[3] * max(k_hat, prm[4])
    W = hist.shape[0]
    if not has_hist:
        for i in range(W):
            hist[i] = fz
    for i in range(W - 1):
        hist[i] = hist[i + 1]
    hist[W - 1] = fz
    acc = 0.0
    for i in range(W):
        acc += rise_weights[i] * hist[i]
    rise = acc / period - k_in * max(d_dot, 0.0)
    thr = prm[5]
    if math.isnan(thr) or rise < thr or fz < prm[6]:
        rise = 0.0
    decay = prm[7]
    carry[1] = max(rise, decay * carry[1])
    carry[2] = max(fz, decay * carry[2]) if carry[1] > 0 else fz

    fz_used = min(max(fz_target, 0.0), cap)
    clamped = fz_used != fz_target

    e_R = orientation_error(q_target, R_SP)
    ang = math.sqrt(e_R[0] * e_R[0] + e_R[1] * e_R[1] + e_R[2] * e_R[2])
    max_err = prm[9]
    e_c = e_R if ang <= max_err else e_R * (max_err / ang)
    proj = 0.0
    for i in range(3):
        proj += R_SP[i, 2] * (anchor[i] - p_SP[i])
    for i in range(3):
        anchor[i] = anchor[i] - R_SP[i, 2] * proj
    e_t = np.empty(2)
    for r in range(2):
        e_t[r] = (R_SP[0, r] * (anchor[0] - p_SP[0]) + R_SP[1, r] * (anchor[1] - p_SP[1])
                  + R_SP[2, r] * (anchor[2] - p_SP[2]))

    vn_max = prm[10]
    if not math.isnan(max_normal_speed):
        vn_max = min(max(max_normal_speed, 0.0), vn_max)
    f_now = max(f_spring, carry[2]) if carry[1] > 0 else f_spring
    lag = 0.0
    for j in range(n):
        lag += a[j] * (base[j] - q[j])
    pending = max(0.0, min(lag, prm[11] * d_dot))
    room = np.empty(N)
    for k in range(N):
        f_rise = max(max(f_dist[k], 0.0), carry[1] * t[k]) + k_in * pending
        room[k] = cap - f_now - f_rise
    vn_in, vn_out, k_row = vn_max, vn_max, k_in
    if room[N - 1] < 0.0:
        vn_out = max(vn_max, prm[12])
        vn_in, k_row = 0.0, max(k_hat, 1e-6)
        if carry[1] > 0.0:
            vn_in = -min(0.8 * vn_out, carry[1] / k_row)
        last = room[N - 1]
        for k in range(N):
            room[k] = max(min(room[k], last * t[k] / t[N - 1]), -0.8 * k_row * vn_out * t[k])

    M_n = np.empty((N, N))
    e_n = np.empty(N)
    if force_mode:
        for k in range(N):
            for m in range(N):
                M_n[k, m] = k_hat * (1.0 if k == m else 0.0) + b_hat * Dh[k, m]
            e_n[k] = f_spring + f_dist[k] - (fz_used + (f_spring - fz_used) * c_force[k])
        w_n = prm[13]
    else:
        M_n[:, :] = Dh
        e_n[:] = -normal_velocity
        w_n = prm[14]
    v_clip = np.empty(n)
    dq_nominal = np.empty(n)
    for j in range(n):
        v_clip[j] = min(max(v[j], -v_limit[j]), v_limit[j])
        dq_nominal[j] = q_nominal[j] - base[j]
    assemble_qp(Q, b, A, H_const, A_smooth_first, Dh, Jw, Tt, a, e_c, e_t, c_orient, c_tang,
                v_clip, dq_nominal, M_n, e_n, w_n, k_row, b_hat, prm[15], prm[16], prm[17],
                prm[18], prm[19], prm[20])
    acc_max = prm[21]
    first_lo, first_hi = -math.inf, math.inf
    if force_mode and room[N - 1] >= 0.0 and not math.isnan(acc_max) \
            and not math.isnan(vn_last):
        # the first interval's axial speed within the last command's ± acc_max·period, and
        # never excluding a stop (X = 0 stays feasible)
        dv = acc_max * period
        first_lo, first_hi = min(0.0, vn_last - dv), max(0.0, vn_last + dv)
    qp_bounds(lb, ub, q_lower, q_upper, base, vn_in, vn_out, room, first_lo, first_hi)
    return f_spring, fz_used, clamped, ang, math.hypot(e_t[0], e_t[1]), vn_max


@njit(**_JIT)
def finish_command(x: np.ndarray, lb: np.ndarray, ub: np.ndarray, step_max: np.ndarray,
                   Dh: np.ndarray, a: np.ndarray, base: np.ndarray, period: float,
                   f_spring: float, f_dist: np.ndarray, k_hat: float, b_hat: float,
                   cap: float, feedforward: bool):
    """From the QP's solution ``x``: ``(q_cmd, tau, f_pred, u0, slack)`` — the command
    ``base + X_1`` (``first_command``'s exact clipping, rad), the feed-forward torque of the
    predicted first-knot force along the probe axis (``aᵀ·clip(f_pred[0], 0, cap)``, N·m; zeros
    without ``feedforward``), the predicted normal force per knot (N), the first interval's
    joint velocity (rad/s) and the force slack (N, ≥ 0)."""
    n = a.shape[0]
    N = Dh.shape[0]
    dq1, plan = first_command(x, lb, ub, step_max, Dh, a)
    q_cmd = np.empty(n)
    u0 = np.empty(n)
    for j in range(n):
        q_cmd[j] = base[j] + dq1[j]
        u0[j] = dq1[j] / period
    f_pred = np.empty(N)
    for k in range(N):
        f_pred[k] = f_spring + f_dist[k] + k_hat * plan[k] + b_hat * plan[N + k]
    tau = np.zeros(n)
    if feedforward:
        f0 = min(max(f_pred[0], 0.0), cap)
        for j in range(n):
            tau[j] = a[j] * f0
    return q_cmd, tau, f_pred, u0, max(x[x.shape[0] - 1], 0.0)
