"""Model-predictive hybrid force/orientation controller for a probe held by a 7-DoF arm.

One quadratic program per control tick, built once as a Drake ``MathematicalProgram`` and updated
in place (``UpdateCoefficients`` on the cost and constraint bindings), solved by OSQP with a warm
start. See ``docs/control.md`` for the formulation; in short:

* **Decision variables**: joint-position increments ``X_k = q_k − q`` (rad) at the ends of ``N``
  horizon intervals of lengths ``h = (period, horizon_dt, …, horizon_dt)`` (s), plus one slack
  ``s ≥ 0`` (N) on the force limit. Joint velocities are ``u_k = (X_{k+1} − X_k) / h_k``.
* **Kinematics** at the current ``q`` (held over the horizon): the probe-face spatial Jacobian
  ``J = [J_ω; J_v]`` expressed in the scan frame S (``plant.CalcJacobianSpatialVelocity``).
  Probe axis ``n = z_P``, tangential axes ``x_P, y_P``, all in S.
* **Contact model**: a spring-damper along the probe axis, ``fz_k = f_s + k̂·nᵀJ_v X_k +
  b̂·nᵀJ_v u_k``, with ``f_s`` the spring part of the measured force and ``k̂, b̂`` from the online
  ``ContactStiffnessEstimator``.
* **Costs** (quadratic, each tracking a first-order reference from the current value to the
  target): normal force → ``fz*`` (force mode) or normal velocity → ``v_n*`` (velocity mode, for
  approach/retract/hold); orientation error ``log(R_SP* R_SPᵀ)`` → 0; tangential displacement of
  the probe face from its anchor → 0; plus joint-velocity, smoothness and posture regularisers.
* **Constraints**: joint position limits (box on ``X_k``) and velocity limits, the per-axis
  angular-rate limit of the probe, the normal speed limit, and the predicted normal force
  ``≤ force_limit − force_margin + s`` with ``s`` penalised (L1 + L2) so the limit is exact
  whenever it can be met. ``X = 0`` (stop) satisfies every hard constraint, so the QP is always
  feasible; a solver failure falls back to holding the current position, flagged.

Units SI; quaternions (w, x, y, z); wrench (fx, fy, fz, tx, ty, tz) applied by the probe to the
patient in T (parallel to P), pressing gives fz > 0.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import NDArray
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import MathematicalProgram, OsqpSolver, SolverOptions

from drake_us.control.config import MpcConfig
from drake_us.control.contact import ContactStiffnessEstimator
from drake_us.control.kernels import (
    PLAN_PARAMS,
    axial_step,
    finish_command,
    plan_qp,
    tick_kinematics,
)

FloatArray = NDArray[np.float64]

_STATUS_OK = "ok"
_STATUS_FALLBACK = "solver_failed_hold"
_STATUS_RETREAT = "solver_failed_retreat"
_STATUS_INVALID = "invalid_input_hold"
#: "No bound" in the solvers' bound vectors (DAQP treats |b| ≥ 1e30 as absent).
_INF = 1e30
#: Readings in the force-rise slope, and its least-squares weights (per tick, oldest first).
_RISE_WINDOW = 4
_RISE_WEIGHTS = (np.arange(_RISE_WINDOW) - 0.5 * (_RISE_WINDOW - 1)) / np.sum(
    (np.arange(_RISE_WINDOW) - 0.5 * (_RISE_WINDOW - 1)) ** 2)


@dataclass(slots=True)
class MpcDiagnostics:
    """What one ``step`` did (SI units; errors in S)."""

    #: "ok", "solver_failed_hold", "solver_failed_retreat" (no solution while over the force
    #: cap: backs out along the probe axis) or "invalid_input_hold".
    status: str
    #: "force" or "velocity" (normal direction).
    mode: str
    #: Wall time of the OSQP solve (Drake's ``Solve`` call) and of the whole step (s), and the
    #: solve's CPU time in this thread (s; insensitive to other processes on a loaded machine).
    solve_time_s: float
    step_time_s: float
    solve_cpu_time_s: float
    iterations: int
    #: Normal force the loop used (the reading; less the probe's inertial load with
    #: ``probe_inertia_compensation``) and the target actually used (N).
    fz_measured: float
    fz_target_used: float
    #: True when the requested force target was outside [0, force_cap] and clamped.
    target_clamped: bool
    #: Predicted normal force at the end of each horizon interval (N), shape (N,).
    fz_predicted: FloatArray
    #: Force-limit slack of the solution (N): > 0 means the limit could not be met in the plan.
    force_slack: float
    #: Orientation error angle |log(R_SP* R_SPᵀ)| (rad) and tangential offset from anchor (m).
    orientation_error_rad: float
    tangential_error_m: float
    #: Commanded probe speed along its axis (m/s) and joint velocity of the first interval.
    normal_velocity: float
    joint_velocity: FloatArray
    #: Contact estimate used.
    stiffness: float
    damping: float


class HybridForceOrientationMpc:
    """The QP controller. Plain class: call ``step`` once per ``period_s``.

    Args:
        plant: a finalized ``MultibodyPlant`` containing the arm; only its kinematics are used.
        plant_context: a context of ``plant`` that this controller may overwrite (positions).
        probe_frame: frame P (probe face centre, +z beam axis) on the arm.
        X_WS: pose of the scan frame S in the world (``RigidTransform``), fixed.
        model_instance: the arm's model instance; its joints are the controlled ones.
        config: ``MpcConfig``.
        q_nominal: posture the redundancy is pulled toward (rad); default the first ``q`` seen.
        period_s: control period (s): one ``step`` per period; also the first horizon interval.
        force_limit_N: hard safety limit on the normal force (N).
        force_margin_N: the predicted force is constrained to ``force_limit − force_margin``
          (N, ``force_cap``); targets above it are clamped to it.
    """

    def __init__(
        self,
        plant,
        plant_context,
        probe_frame,
        X_WS,
        model_instance,
        config: MpcConfig | None = None,
        q_nominal: FloatArray | None = None,
        *,
        period_s: float,
        force_limit_N: float,
        force_margin_N: float,
    ) -> None:
        if not (np.isfinite(period_s) and period_s > 0):
            raise ValueError(
                f"HybridForceOrientationMpc: period_s must be positive, got {period_s}")
        if not (np.isfinite(force_limit_N) and 0 <= force_margin_N < force_limit_N):
            raise ValueError(f"HybridForceOrientationMpc: need 0 <= force_margin_N < force_limit_N,"
                             f" got {force_margin_N}, {force_limit_N}")
        self.period = float(period_s)
        self.force_limit = float(force_limit_N)
        self.force_cap = float(force_limit_N) - float(force_margin_N)

        self.config = c = config or MpcConfig()
        c.validate()
        self.plant = plant
        self.context = plant_context
        self.frame_P = probe_frame
        self.X_WS = X_WS
        self.R_SW = X_WS.rotation().inverse().matrix()
        self.instance = model_instance
        self._wrt = JacobianWrtVariable.kV
        self._W = plant.world_frame()

        nq = plant.num_positions(model_instance)
        nv = plant.num_velocities(model_instance)
        if nq != nv or nq < 1:
            raise ValueError(
                f"HybridForceOrientationMpc: model instance needs nq == nv > 0, got {nq}, {nv}"
            )
        self.n = n = nv
        # Columns of the arm's velocities in the plant-wide velocity vector.
        self._vcols = np.asarray(
            plant.GetVelocitiesFromArray(model_instance, np.arange(plant.num_velocities())),
            dtype=int,
        )
        pidx = np.asarray(
            plant.GetPositionsFromArray(model_instance, np.arange(plant.num_positions())),
            dtype=int,
        )
        qlo = plant.GetPositionLowerLimits()[pidx] + c.joint_limit_margin
        qhi = plant.GetPositionUpperLimits()[pidx] - c.joint_limit_margin
        self.q_lower, self.q_upper = qlo, qhi
        vlo = plant.GetVelocityLowerLimits()[self._vcols]
        vlim = np.minimum(-vlo, plant.GetVelocityUpperLimits()[self._vcols])
        vlim = np.where(np.isfinite(vlim), vlim, c.default_velocity_limit)
        self.v_limit = c.velocity_limit_scale * vlim
        #: mass (kg) whose inertial load probe_inertia_compensation removes from the reading
        self.probe_mass = float(probe_frame.body().default_mass())
        if c.probe_inertia_compensation and not (math.isfinite(self.probe_mass)
                                                 and self.probe_mass > 0):
            raise ValueError(
                "HybridForceOrientationMpc: probe_inertia_compensation needs the probe frame's "
                f"body {probe_frame.body().name()!r} to have a positive mass in the arm model, "
                f"got {self.probe_mass}")

        N = c.horizon_steps
        self.h = np.full(N, c.horizon_dt)
        self.h[0] = self.period
        self.t = np.cumsum(self.h)
        Dh = np.diag(1.0 / self.h) - np.diag(1.0 / self.h[1:], -1)
        self._Dh = Dh
        Dd = np.eye(N) - np.eye(N, k=-1)
        eye_n = np.eye(n)
        # Constant parts of the Hessian: joint-velocity, smoothness and posture regularisers.
        A_smooth = np.kron(Dd @ Dh, eye_n)
        # rows multiplying the current velocity v
        self._A_smooth_first = np.ascontiguousarray(A_smooth[:n, :])
        self._H_const = 2.0 * (
            c.w_velocity * np.kron(Dh.T @ Dh, eye_n)
            + c.w_smooth * A_smooth.T @ A_smooth
            + c.w_posture * np.eye(N * n)
        )
        self._c_force = np.exp(-self.t / c.force_time_constant)
        self._c_orient = 1.0 - np.exp(-self.t / c.orientation_time_constant)
        self._c_tang = 1.0 - np.exp(-self.t / c.tangential_time_constant)

        nx = N * n
        self._nx = nx
        self._n_rows = 5 * N  # task rows: angular rate (3N), normal speed (N), force limit (N)
        self._eye_N = np.eye(N)
        self._zero3 = np.zeros(3)
        self._R_WS = X_WS.rotation().matrix()
        self._X_SW = X_WS.inverse()
        self._step_max = self.v_limit * self.period
        self._rise_decay = (float(np.exp(-self.period / c.safety_rate_hold_s))
                            if c.safety_rate_hold_s > 0 else 0.0)
        # QP buffers, written in place every tick (kernels.assemble_qp). A stacks the task
        # rows and the constant joint-velocity rows (Dh ⊗ I: per interval, |u_k| ≤ v_max);
        # lb/ub hold the box on x (nx + 1) followed by the rows' bounds (DAQP's layout).
        nv_rows = N * n
        self._Q = np.zeros((nx + 1, nx + 1))
        self._b = np.zeros(nx + 1)
        self._A = np.zeros((self._n_rows + nv_rows, nx + 1))
        self._A_task = self._A[: self._n_rows]
        self._A[self._n_rows :, :nx] = np.kron(Dh, eye_n)
        vmax = np.tile(self.v_limit, N)
        self._lb = np.concatenate([np.zeros(nx + 1), np.full(3 * N, -c.max_orientation_rate),
                                   np.zeros(N), np.full(N, -_INF), -vmax])
        self._ub = np.concatenate([np.zeros(nx), [_INF], np.full(3 * N, c.max_orientation_rate),
                                   np.zeros(2 * N), vmax])
        # The scalars of kernels.plan_qp (read here, once: like the weights and time constants
        # above, the configuration is the one the controller was built with).
        values = dict(
            period=self.period, rise_decay=self._rise_decay, force_cap=self.force_cap,
            safety_rate_threshold=math.nan if c.safety_rate_threshold is None
            else c.safety_rate_threshold,
            max_normal_acceleration=math.nan if c.max_normal_acceleration is None
            else c.max_normal_acceleration,
        )
        self._prm = np.array([float(values[k]) if k in values else float(getattr(c, k))
                              for k in PLAN_PARAMS])
        self._solver_kind = c.qp_solver
        if c.qp_solver == "osqp":
            self._build_osqp()

        self.estimator = ContactStiffnessEstimator(c.contact)
        self.q_nominal = None if q_nominal is None else np.asarray(q_nominal, float).copy()
        self._anchor: FloatArray | None = None
        self._warm: FloatArray | None = None
        self._last_q_cmd: FloatArray | None = None
        #: the last command's axial speed (m/s, + inward), for max_normal_acceleration
        self._vn_last: float | None = None
        #: the probe's measured axial speed (m/s) at the last two ticks, newest first, for
        #: probe_inertia_compensation
        self._d_dot_hist: tuple[float | None, float | None] = (None, None)
        self._axial: tuple[FloatArray, FloatArray, float] | None = None
        self._axial_d = 0.0
        self._f_pred_next: float | None = None
        # (disturbance rate N/s, held force-rise rate N/s, held force N), updated in place by
        # kernels.plan_qp
        self._carry = np.zeros(3)
        self._fz_hist: FloatArray | None = None

    def _build_osqp(self) -> None:
        """The same QP as a Drake ``MathematicalProgram`` for OSQP (``qp_solver: osqp``)."""
        c, nx = self.config, self._nx
        self.prog = prog = MathematicalProgram()
        X = prog.NewContinuousVariables(nx, "dq")
        xs = np.concatenate([X, prog.NewContinuousVariables(1, "slack")])
        self._cost = prog.AddQuadraticCost(np.eye(nx + 1), np.zeros(nx + 1), xs, is_convex=True)
        m = self._A.shape[0]
        self._con = prog.AddLinearConstraint(np.ones((m, nx + 1)), np.full(m, -np.inf),
                                             np.full(m, np.inf), xs)
        self._box = prog.AddBoundingBoxConstraint(np.zeros(nx + 1), np.zeros(nx + 1), xs)
        self._osqp = OsqpSolver()
        self._options = SolverOptions()
        sid = self._osqp.solver_id()
        self._options.SetOption(sid, "eps_abs", c.osqp_eps_abs)
        self._options.SetOption(sid, "eps_rel", c.osqp_eps_rel)
        self._options.SetOption(sid, "max_iter", int(c.osqp_max_iter))
        self._options.SetOption(sid, "polishing", 0)
        self._options.SetOption(sid, "rho", c.osqp_rho)
        self._options.SetOption(sid, "check_termination", int(c.osqp_check_termination))
        self._options.SetOption(sid, "verbose", 0)

    def _solve_qp(self) -> tuple[FloatArray, bool, int]:
        """Solves the assembled QP: (x, success, iterations)."""
        nx1 = self._nx + 1
        if self._solver_kind == "daqp":
            x, _, flag, info = daqp.solve(self._Q, self._b, self._A, self._ub, self._lb,
                                          iter_limit=self.config.daqp_iter_limit)
            return np.asarray(x), flag >= 1, int(info["iterations"])
        self._cost.evaluator().UpdateCoefficients(self._Q, self._b)
        self._con.evaluator().UpdateCoefficients(self._A, self._lb[nx1:], self._ub[nx1:])
        self._box.evaluator().set_bounds(self._lb[:nx1], self._ub[:nx1])
        result = self._osqp.Solve(self.prog, self._warm, self._options)
        return result.get_x_val(), result.is_success(), int(result.get_solver_details().iter)

    # ------------------------------------------------------------------ state

    @property
    def q_nominal(self) -> FloatArray | None:
        """The posture the redundancy is pulled toward (rad), or None (the next ``q`` seen)."""
        return self._q_nominal

    @q_nominal.setter
    def q_nominal(self, q: FloatArray | None) -> None:
        self._state_vec = None
        self._q_nominal = q

    def reset(self) -> None:
        """Forgets warm start, anchor, last command and the contact estimate."""
        self._state_vec = None
        self._anchor = None
        self._warm = None
        self._last_q_cmd = None
        self._vn_last = None
        self._d_dot_hist = (None, None)
        self._axial = None
        self._axial_d = 0.0
        self._f_pred_next = None
        self._carry = np.zeros(3)
        self._fz_hist = None
        self.estimator.reset()

    def set_anchor(self, p_S: FloatArray | None = None) -> None:
        """Sets the point (m, in S) the probe face is held at tangentially; ``None``: the probe
        face position at the next ``step``."""
        self._state_vec = None
        self._anchor = None if p_S is None else np.asarray(p_S, dtype=float).reshape(3).copy()

    @property
    def state_size(self) -> int:
        """Length of ``get_state()``."""
        return 4 + 8 + 5 + _RISE_WINDOW + 1 + 2 * (self.n + 1) + (self._nx + 2) + 2 + 4 + 20

    def get_state(self) -> FloatArray:
        """Everything ``step`` carries between ticks, as one finite vector (for a Drake context):
        anchor, axial-displacement integrator, disturbance filter, last command, posture target,
        warm start, contact estimator. Restoring it with ``set_state`` reproduces the commands."""

        vec = np.zeros(self.state_size)
        i = 0

        def put(x, size):  # optional block: a presence flag, then the values (zeros if absent)
            nonlocal i
            if x is not None:
                vec[i] = 1.0
                vec[i + 1 : i + 1 + size] = x
            i += 1 + size

        ax = self._axial
        put(self._anchor, 3)
        if ax is None:
            put(None, 6)
        else:
            vec[i], vec[i + 1 : i + 4], vec[i + 4 : i + 7] = 1.0, ax[0], ax[1]
            i += 7
        vec[i] = self._axial_d
        i += 1
        put(self._f_pred_next, 1)
        vec[i : i + 3] = self._carry
        i += 3
        put(self._fz_hist, _RISE_WINDOW)
        put(self._last_q_cmd, self.n)
        put(self._q_nominal, self.n)
        put(self._warm, self._nx + 1)
        put(self._vn_last, 1)
        put(self._d_dot_hist[0], 1)
        put(self._d_dot_hist[1], 1)
        vec[i:] = self.estimator.to_vector()
        self._state_vec = vec.copy()
        return vec

    def set_state(self, x: FloatArray) -> None:
        """Inverse of ``get_state``; ValueError on a wrong size or non-finite values."""
        a = np.asarray(x, dtype=float).reshape(-1)
        if self._state_vec is not None and a.tobytes() == self._state_vec.tobytes():
            # already in this state (the controller restores it every tick); the stored vector
            # is finite, so an identical one is too
            return
        if a.shape != (self.state_size,) or not np.isfinite(a).all():
            raise ValueError(
                f"HybridForceOrientationMpc.set_state: expected {self.state_size} finite values, "
                f"got shape {a.shape}"
            )
        i = 0

        def take(size):
            nonlocal i
            flag, val = a[i] > 0.5, a[i + 1 : i + 1 + size].copy()
            i += 1 + size
            return val if flag else None

        self._anchor = take(3)
        ax = take(6)
        self._axial_d = float(a[i])
        i += 1
        self._axial = None if ax is None else (ax[:3], ax[3:], self._axial_d)
        f = take(1)
        self._f_pred_next = None if f is None else float(f[0])
        self._carry = a[i : i + 3].copy()
        i += 3
        self._fz_hist = take(_RISE_WINDOW)
        self._last_q_cmd = take(self.n)
        self.q_nominal = take(self.n)
        self._warm = take(self._nx + 1)
        vn = take(1)
        self._vn_last = None if vn is None else float(vn[0])
        d0, d1 = take(1), take(1)
        self._d_dot_hist = (None if d0 is None else float(d0[0]),
                            None if d1 is None else float(d1[0]))
        self.estimator.set_from_vector(a[i:])
        self._state_vec = a.copy()

    @property
    def anchor(self) -> FloatArray | None:
        return None if self._anchor is None else self._anchor.copy()

    def probe_pose_S(self, q: FloatArray):
        """X_SP (``RigidTransform``) at arm joint positions q; sets the plant context."""
        self.plant.SetPositions(self.context, self.instance, q)
        return self._X_SW @ self.plant.CalcRelativeTransform(self.context, self._W, self.frame_P)

    # ------------------------------------------------------------------ tick

    def step(
        self,
        q: FloatArray,
        v: FloatArray,
        wrench_T_measured: FloatArray,
        q_SP_target: FloatArray,
        fz_target: float,
        *,
        normal_velocity: float | None = None,
        max_normal_speed: float | None = None,
    ) -> tuple[FloatArray, FloatArray, MpcDiagnostics]:
        """One control tick.

        Args:
            q, v: measured arm joint positions (rad) and velocities (rad/s).
            wrench_T_measured: (fx, fy, fz, tx, ty, tz) applied by the probe to the patient, in T.
            q_SP_target: target probe orientation in S, (w, x, y, z) (normalised here).
            fz_target: target normal force (N); clamped to [0, force_cap] (flagged).
            normal_velocity: if given, the probe-axis direction tracks this speed (m/s, + into
                the body) instead of the force target ("velocity" mode: approach, retract, hold).
            max_normal_speed: lowers ``config.max_normal_speed`` for this tick (m/s).

        Returns:
            (q_command (rad), tau_ff (N·m), diagnostics). Never NaN: on a non-finite input or a
            solver failure the command holds the current (or last valid) position.
        """
        t_start = time.perf_counter()
        self._state_vec = None
        c = self.config
        n, N = self.n, c.horizon_steps
        q = np.asarray(q, dtype=float).reshape(-1)
        v = np.asarray(v, dtype=float).reshape(-1)
        w = np.asarray(wrench_T_measured, dtype=float).reshape(-1)
        qt = np.asarray(q_SP_target, dtype=float).reshape(-1)
        if q.shape != (n,) or v.shape != (n,) or w.shape != (6,) or qt.shape != (4,):
            raise ValueError(
                f"HybridForceOrientationMpc.step: expected q ({n},), v ({n},), wrench (6,), "
                f"q_SP_target (4,); got {q.shape}, {v.shape}, {w.shape}, {qt.shape}"
            )
        mode = "force" if normal_velocity is None else "velocity"
        scalars = [fz_target] + ([] if normal_velocity is None else [normal_velocity])
        scalars += [] if max_normal_speed is None else [max_normal_speed]
        # One sum of squares: NaN or inf anywhere makes it non-finite (so does a value beyond
        # 1e150, equally invalid here).
        qt2 = float(qt @ qt)
        finite = math.isfinite(float(q @ q + v @ v + w @ w) + qt2 + float(sum(scalars)))
        if not finite or qt2 < 1e-18:
            self._d_dot_hist = (None, None)
            return self._hold(q, w, mode, _STATUS_INVALID, t_start)

        # The plan starts from the last command (when it leads the measurement by no more than
        # max_command_lead) and the increments X_k are applied to it.
        X_SP = self.probe_pose_S(q)
        R_SP = X_SP.rotation().matrix()
        p_SP = X_SP.translation()
        J = self.plant.CalcJacobianSpatialVelocity(
            self.context, self._wrt, self.frame_P, self._zero3, self._W, self._W,
        )  # fmt: skip
        # Jw, a = z_Pᵀ·Jv, Tt = [x_P y_P]ᵀ·Jv (Jacobians in S), and the base: the plan starts
        # from the last command when it leads the measurement by no more than
        # max_command_lead, and the increments X_k are applied to it. The part of the lead that
        # presses the face into the skin when the arm catches up (inward along the axis, tilt
        # about x_P/y_P) is bounded: an arm that stopped following (lost commands) would
        # otherwise jump by the whole lead when it resumes (docs/reliability.md). Yaw about the
        # beam and slides are not bounded by this. (kernels.tick_kinematics)
        use_lead = c.integrate_commands and self._last_q_cmd is not None
        Jw, a, Tt, base, d_dot = tick_kinematics(
            J, self._vcols, self.R_SW, R_SP, q, v,
            self._last_q_cmd if use_lead else q, use_lead,
            c.max_command_lead, c.max_axial_lead, c.max_tilt_lead,
        )  # fmt: skip
        X_SB = self.probe_pose_S(base)  # commanded probe pose: drives the stiffness regressor
        p_SB, n_SB = X_SB.translation(), X_SB.rotation().matrix()[:, 2]

        # Contact estimate from this tick's sample. d: the commanded probe face's accumulated
        # displacement along its own axis (m). Rotating about the face centre leaves it
        # unchanged, which is the MPC's model (force changes only with motion along the axis);
        # regressing on the command folds the arm's own compliance into k̂, which is what the
        # plan (made in command space) needs.
        fz = float(w[2])
        d_prev, d_prev2 = self._d_dot_hist
        if c.probe_inertia_compensation and d_prev is not None and d_prev2 is not None:
            fz -= self.probe_mass * (d_prev - d_prev2) / self.period
        self._d_dot_hist = (d_dot, d_prev)
        if self._axial is not None:
            p_prev, n_prev, d_prev = self._axial
            self._axial_d = axial_step(p_prev, n_prev, d_prev, p_SB, n_SB)
        self._axial = (p_SB, n_SB, self._axial_d)
        est = self.estimator.update(self._axial_d, d_dot, fz)
        k_hat, b_hat = est.stiffness, est.damping
        if self._anchor is None:
            self._anchor = p_SP.copy()
        if self.q_nominal is None:
            self.q_nominal = q.copy()
        has_hist = self._fz_hist is not None
        if not has_hist:
            self._fz_hist = np.empty(_RISE_WINDOW)
        # kernels.plan_qp, in order:
        # * the disturbance filter: the force the plan's last prediction missed, as a rate,
        #   low-passed (in contact; reset out of contact); f_dist its ramp over the knots.
        # * the force-rise rate the probe's own motion does not explain (the patient moving
        #   in): the least-squares slope of the last readings, less what the probe's inward
        #   speed makes at the bound's stiffness k_in; counted above a threshold (single-tick
        #   jumps of the reading, the probe's inertia on the sensor, average out of the slope)
        #   and only where the force it would carry to the cap is already high (the probe's
        #   own inertia swings the reading by ±10 N while it backs out fast, and counting those
        #   swings kept a retreat going away from the patient: volunteer 7,
        #   docs/reliability.md), held with a decay; while a rise is held, so is the force it
        #   raised (the retreat's own readings are low).
        # * the force target clamped to [0, force_cap]; the orientation error (capped at
        #   max_orientation_error); the anchor, which constrains only the directions across
        #   the probe axis, slid along the current axis to the probe face (an axial indentation
        #   does not turn into a tangential error when the probe tilts).
        # * the force row: k·a·X_k + b̂·a·u_k − s ≤ the cap minus the current spring force and
        #   the rising part of the disturbance ramp — or, when that is already negative beyond
        #   reach, a funnel that demands backing off at 80 % of the normal speed limit. The
        #   funnel keeps the row feasible so that the slack stays inactive (an exact-penalty
        #   slack that is active slows the solvers down and makes the plan's force jump).
        #   Safety (docs/reliability.md): the bound's stiffness is never below
        #   constraint_stiffness_floor (a low estimate would let the plan push in); the rise
        #   rate counts in the bound only, never the cost, and while it is held the bound
        #   starts from the force held with it. When the bound demands a retreat within the
        #   horizon ("retreat mode"): no interval may move in, the required retreat is spread
        #   linearly over the horizon (a plan cannot put it off to its later knots), the bound
        #   uses the plain estimate k̂ (a smaller k asks for more retreat), the probe may back
        #   out at up to max_retreat_speed, and while the patient is moving in it follows it
        #   out at the speed its force rise implies (rate / k̂, at most 80 % of the retreat
        #   speed), not only as far as the readings ask.
        # * the QP (assemble_qp: force mode tracks fz* through k̂ I + b̂ Dh, velocity mode
        #   the normal speed through Dh) and its bounds (qp_bounds).
        f_dist = np.empty(N)
        f_spring, fz_used, clamped, ang, tang_err, vn_max = plan_qp(
            self._Q, self._b, self._A_task, self._lb, self._ub, self._carry, self._fz_hist,
            has_hist, self._anchor, f_dist,
            self._H_const, self._A_smooth_first, self._Dh, self.t, self._c_force,
            self._c_orient, self._c_tang, _RISE_WEIGHTS, self.v_limit, self.q_lower,
            self.q_upper, Jw, Tt, a, R_SP, p_SP, qt, q, v, base, self.q_nominal,
            fz, d_dot, k_hat, b_hat, est.in_contact,
            math.nan if self._f_pred_next is None else self._f_pred_next, float(fz_target),
            mode == "force", 0.0 if normal_velocity is None else float(normal_velocity),
            math.nan if max_normal_speed is None else float(max_normal_speed), self._prm,
            math.nan if self._vn_last is None else self._vn_last,
        )  # fmt: skip

        t_solve, t_cpu = time.perf_counter(), time.thread_time()
        x, ok, iterations = self._solve_qp()
        solve_time = time.perf_counter() - t_solve
        solve_cpu = time.thread_time() - t_cpu
        if not ok or not math.isfinite(float(x @ x)):
            self._warm = None
            if fz > self.force_cap:
                # Over the cap with no plan: back straight out along the probe axis without
                # rotating (least-norm joint velocity for that twist, scaled into the velocity
                # limits) rather than hold against the patient.
                nrm = R_SP[:, 2]
                Jv = self.R_SW @ J[3:][:, self._vcols]
                twist = np.concatenate([np.zeros(3), -vn_max * nrm])
                u = np.linalg.lstsq(np.vstack([Jw, Jv]), twist, rcond=None)[0]
                u *= min(1.0, float(np.min(self.v_limit / np.maximum(np.abs(u), 1e-12))))
                dq = np.clip(
                    u * self.period, np.minimum(self.q_lower, q) - q,
                    np.maximum(self.q_upper, q) - q,
                )
                return self._hold(
                    q, w, mode, _STATUS_RETREAT, t_start, iterations=iterations, dq=dq,
                    normal_velocity=float(a @ dq) / self.period,
                )  # fmt: skip
            return self._hold(q, w, mode, _STATUS_FALLBACK, t_start, iterations=iterations)
        self._warm = x
        # The solver meets the rows to its tolerance; the command meets the limits exactly
        # (kernels.first_command). The feed-forward torque is Jᵀ of the predicted first-knot
        # force along the probe axis: J_vᵀ R_WS n·f = aᵀ f.
        q_cmd, tau, f_pred, u0, slack = finish_command(
            x, self._lb, self._ub, self._step_max, self._Dh, a, base, self.period, f_spring,
            f_dist, k_hat, b_hat, self.force_cap, c.feedforward_torque,
        )  # fmt: skip
        self._f_pred_next = float(f_pred[0])
        self._last_q_cmd = q_cmd.copy()
        vn0 = float(a @ u0)
        self._vn_last = vn0
        diag = MpcDiagnostics(
            status=_STATUS_OK,
            mode=mode,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - t_start,
            solve_cpu_time_s=solve_cpu,
            iterations=iterations,
            fz_measured=fz,
            fz_target_used=fz_used,
            target_clamped=clamped,
            fz_predicted=f_pred,
            force_slack=slack,
            orientation_error_rad=ang,
            tangential_error_m=tang_err,
            normal_velocity=vn0,
            joint_velocity=u0,
            stiffness=k_hat,
            damping=b_hat,
        )
        return q_cmd, tau, diag

    def _hold(
        self,
        q: FloatArray,
        w: FloatArray,
        mode: str,
        status: str,
        t_start: float,
        iterations: int = 0,
        dq: FloatArray | None = None,
        normal_velocity: float = 0.0,
    ) -> tuple[FloatArray, FloatArray, MpcDiagnostics]:
        if np.isfinite(q).all():
            q_cmd = q.copy() if dq is None else q + dq
        elif self._last_q_cmd is not None:
            q_cmd = self._last_q_cmd.copy()
        else:
            raise ValueError(
                "HybridForceOrientationMpc.step: joint positions are non-finite and no previous "
                "command exists to hold"
            )
        self._last_q_cmd = q_cmd.copy()
        self._f_pred_next = None
        self._vn_last = normal_velocity
        est = self.estimator.estimate
        fz = float(w[2]) if np.isfinite(w[2]) else float("nan")
        diag = MpcDiagnostics(
            status=status,
            mode=mode,
            solve_time_s=0.0,
            step_time_s=time.perf_counter() - t_start,
            solve_cpu_time_s=0.0,
            iterations=int(iterations),
            fz_measured=fz,
            fz_target_used=0.0,
            target_clamped=False,
            fz_predicted=np.zeros(self.config.horizon_steps),
            force_slack=0.0,
            orientation_error_rad=0.0,
            tangential_error_m=0.0,
            normal_velocity=normal_velocity,
            joint_velocity=np.zeros(self.n) if dq is None else dq / self.period,
            stiffness=est.stiffness,
            damping=est.damping,
        )
        return q_cmd, np.zeros(self.n), diag
