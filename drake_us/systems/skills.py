"""Drake LeafSystems of the skill model: the MAE encoder and the GMM skill policy.

Both run at the image rate (10 Hz by default) as periodic discrete updates; everything they
carry between ticks is in the context's discrete state, so a new context (or a simulator reset)
starts from "no image seen yet".

``MaeEncoderSystem`` — image in, 40-D feature out::

    image (abstract ImageGrey8U 224×224) ──▶ ┌──────────────────┐ ──▶ feature (40)
    image_age_s (1, optional) ─────────────▶ │ MaeEncoderSystem │ ──▶ image_stamp_s (1)
                                             └──────────────────┘

``SkillPolicySystem`` — feature (and, for a state-conditioned model, the measured ``w``; for a
relative-target model, the measured pose ``probe_pose_S``, composed with the predicted rotation)
in, the paper's prediction step out (GMR, m-sigma evaluation, adaptation)::

    feature (40) ──────────▶ ┌───────────────────┐ ──▶ q_SP_target (4)   (w, x, y, z), canonical
    image_stamp_s (1) ─────▶ │ SkillPolicySystem │ ──▶ wrench_target (6) (fx fy fz tx ty tz) in T,
    w_measured (10, only     │                   │                       N and N·m
      conditioned models) ─▶ └───────────────────┘ ──▶ w_target (10), stable (1: 1/0),
                                                       log_likelihood (1), component (1),
                                                       image_stamp_s (1), valid (1: 1/0)

``image_stamp_s`` is the time (s, simulation clock) at which the image used was acquired:
the encoder's sample time minus ``image_age_s`` (the age a hardware video driver reports;
unconnected: 0, the simulated probe's image is fresh when sampled). Before the first image the
stamp is NaN and ``valid`` is 0, so a supervisor that checks image age sees a stale image.

``SkillStateFromSensors`` builds the measured ``w = (q_SP, wrench_T)`` (10) from the probe pose
(7: w x y z px py pz) and the F/T wrench (6), for state-conditioned policies.

Timing: each system appends the wall time of its computation to ``step_times_s`` (a profile
only; never read back).
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.geometry import quat_canonical
from drake_us.skills.targets import COMPOSED, TARGETS, compose_target

IMAGE_SIZE = 224
W_DIM = 10


def _image_array(value) -> np.ndarray:
    """uint8 [224, 224] from an ``ImageGrey8U`` (or a plain array)."""
    data = getattr(value, "data", value)
    a = np.asarray(data)
    if a.ndim == 3:
        a = a[:, :, 0]
    if a.shape != (IMAGE_SIZE, IMAGE_SIZE):
        raise ValueError(f"MaeEncoderSystem: image is {a.shape}, expected (224, 224)")
    return np.array(a, dtype=np.uint8)  # writable copy (torch warns on read-only arrays)


class MaeEncoderSystem(LeafSystem):
    """The MAE encoder (``drake_us.skills.MaeEncoder``) as a periodic system.

    Args:
      encoder: object with ``feature_one(image uint8 [224,224]) -> (dim,)`` and ``dim``.
      period_s: sample period (s), the image period (0.1 s for 10 Hz).
      offset_s: first sample time (s). The simulated probe renders at multiples of its period;
        sampling slightly later (default 2 ms) uses the frame just rendered instead of the
        previous one (Drake evaluates all events at one time from the state before any of them).

    State (discrete): ``[feature (dim), image_stamp_s, frame_count]``.
    """

    def __init__(self, encoder, period_s: float = 0.1, offset_s: float = 0.002) -> None:
        super().__init__()
        if not (period_s > 0 and offset_s >= 0):
            raise ValueError(f"MaeEncoderSystem: period_s {period_s} must be > 0, offset_s "
                             f"{offset_s} >= 0")
        self._encoder = encoder
        self.dim = int(encoder.dim)
        self.period_s = float(period_s)
        self.step_times_s: list[float] = []
        self._image = self.DeclareAbstractInputPort(
            "image", AbstractValue.Make(ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE))
        )
        self._age = self.DeclareVectorInputPort("image_age_s", 1)
        x0 = np.concatenate([np.zeros(self.dim), [np.nan, 0.0]])
        self._state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        deps = {self.xd_ticket()}
        d = self.dim
        self.DeclareVectorOutputPort("feature", d, lambda c, o: self._out(c, o, 0, d),
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("image_stamp_s", 1, lambda c, o: self._out(c, o, d, d + 1),
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("frame_count", 1, lambda c, o: self._out(c, o, d + 1, d + 2),
                                     prerequisites_of_calc=deps)

    def _update(self, context, discrete_state) -> None:
        t0 = time.perf_counter()
        x = context.get_discrete_state(self._state).get_value()
        image = _image_array(self._image.Eval(context))
        age = float(self._age.Eval(context)[0]) if self._age.HasValue(context) else 0.0
        v = np.asarray(self._encoder.feature_one(image), dtype=np.float64).reshape(self.dim)
        stamp = context.get_time() - age
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([v, [stamp, x[-1] + 1.0]])
        )
        self.step_times_s.append(time.perf_counter() - t0)

    def _out(self, context, output: BasicVector, a: int, b: int) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])


# Layout of SkillPolicySystem's state.
_W = slice(0, W_DIM)
_STABLE, _LOGLIK, _COMP, _STAMP, _VALID, _COUNT = range(W_DIM, W_DIM + 6)
_PRED = slice(W_DIM + 6, 2 * W_DIM + 6)  # the model's own output (relative: q_rel + wrench)
_POLICY_STATE = 2 * W_DIM + 6


class SkillPolicySystem(LeafSystem):
    """The GMM skill policy (``drake_us.skills.GmmSkillPolicy``) as a periodic system.

    Args:
      policy: a fitted policy with ``predict(V [1, dim], W_prev [1, 10] | None)`` returning a
        ``SkillPrediction``, ``v_dim_`` and ``condition_on_state``.
      period_s, offset_s: sample period and first sample (s); sample after the encoder
        (default offset 4 ms, the encoder's default is 2 ms).
      initial_w: the outputs before the first prediction (default: vertical, zero wrench).
      target: what the policy predicts (``drake_us.skills.targets``; a model's ``.target``):
        ``absolute`` (the paper's ``w``: the outputs) or ``relative`` (``(q_rel, wrench at
        t + H)``): then the ``probe_pose_S`` input (7: w x y z px py pz, the measured pose) is
        declared and must be connected, and each tick commands
        ``q_SP_target = q_SP_measured ⊗ q_rel`` (normalised, canonical) with the predicted
        wrench.

    For a ``condition_on_state`` policy the ``w_measured`` input (10: q_SP wxyz + wrench in T)
    must be connected: it is the ``w_t`` of ``ŵ_{t+1} = f(x_t, w_t)``.

    Outputs ``q_SP_target``/``wrench_target``/``w_target`` are the command (composed for a
    relative policy); ``w_predicted`` (10) is the model's own output (equal to ``w_target`` for
    an absolute policy).

    State (discrete, 26): ``[w (10), stable, log_likelihood, component, image_stamp_s, valid,
    count, w_predicted (10)]``. A feature (or, relative, a measured pose) that is not finite
    yields no prediction (outputs unchanged, ``valid`` 0), and a policy error is raised with the
    time in the message.
    """

    def __init__(self, policy, period_s: float = 0.1, offset_s: float = 0.004,
                 initial_w=None, target: str = "absolute") -> None:
        super().__init__()
        if not (period_s > 0 and offset_s >= 0):
            raise ValueError(f"SkillPolicySystem: period_s {period_s} must be > 0, offset_s "
                             f"{offset_s} >= 0")
        if target not in TARGETS:
            raise ValueError(f"SkillPolicySystem: target {target!r}: choose from "
                             f"{', '.join(TARGETS)}")
        self.target = target
        self.relative = target in COMPOSED  # composed with the measured pose
        self._policy = policy
        self.dim = int(policy.v_dim_)
        self.conditioned = bool(getattr(policy, "condition_on_state", False))
        self.period_s = float(period_s)
        self.step_times_s: list[float] = []
        w0 = np.array([1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]) if initial_w is None else \
            np.asarray(initial_w, dtype=np.float64).reshape(W_DIM)
        w_pred0 = np.array([1.0, 0, 0, 0, *w0[4:]]) if self.relative else w0
        x0 = np.concatenate([w0, [0.0, np.nan, -1.0, np.nan, 0.0, 0.0], w_pred0])
        self._feature = self.DeclareVectorInputPort("feature", self.dim)
        self._stamp_in = self.DeclareVectorInputPort("image_stamp_s", 1)
        self._w_meas = (self.DeclareVectorInputPort("w_measured", W_DIM)
                        if self.conditioned else None)
        self._pose = (self.DeclareVectorInputPort("probe_pose_S", 7)
                      if self.relative else None)
        self._state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        deps = {self.xd_ticket()}
        for name, a, b in (("q_SP_target", 0, 4), ("wrench_target", 4, 10), ("w_target", 0, 10),
                           ("stable", _STABLE, _STABLE + 1),
                           ("log_likelihood", _LOGLIK, _LOGLIK + 1),
                           ("component", _COMP, _COMP + 1), ("image_stamp_s", _STAMP, _STAMP + 1),
                           ("valid", _VALID, _VALID + 1),
                           ("w_predicted", _PRED.start, _PRED.stop)):
            self.DeclareVectorOutputPort(
                name, b - a, lambda c, o, a=a, b=b: self._out(c, o, a, b),
                prerequisites_of_calc=deps,
            )

    def _update(self, context, discrete_state) -> None:
        t0 = time.perf_counter()
        x = context.get_discrete_state(self._state).get_value().copy()
        v = np.asarray(self._feature.Eval(context), dtype=np.float64)
        stamp = float(self._stamp_in.Eval(context)[0]) if self._stamp_in.HasValue(context) \
            else context.get_time()
        w_prev = None
        if self.conditioned:
            if not self._w_meas.HasValue(context):
                raise RuntimeError("SkillPolicySystem: the policy is state-conditioned; connect "
                                   "its w_measured input (q_SP + wrench_T, 10)")
            w_prev = np.asarray(self._w_meas.Eval(context), dtype=np.float64)[None]
        q_meas = None
        if self.relative:
            if not self._pose.HasValue(context):
                raise RuntimeError("SkillPolicySystem: the policy's target is relative; connect "
                                   "its probe_pose_S input (the measured pose, 7)")
            q_meas = np.asarray(self._pose.Eval(context)[:4], dtype=np.float64)
        ok = np.all(np.isfinite(v)) and np.isfinite(stamp) and (
            w_prev is None or np.all(np.isfinite(w_prev))) and (
            q_meas is None or (np.all(np.isfinite(q_meas)) and np.linalg.norm(q_meas) > 1e-9))
        if not ok:
            x[_VALID] = 0.0
        else:
            pred = self._policy.predict(v[None], w_prev)
            x[_PRED] = pred.w[0]
            x[_W] = pred.w[0]
            if self.relative:
                x[0:4] = compose_target(q_meas, pred.w[0, :4])
            x[_STABLE] = float(bool(pred.stable[0]))
            x[_LOGLIK] = float(pred.log_likelihood[0])
            x[_COMP] = float(pred.component[0])
            x[_STAMP] = stamp
            x[_VALID] = 1.0
            x[_COUNT] += 1.0
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
        self.step_times_s.append(time.perf_counter() - t0)

    def _out(self, context, output: BasicVector, a: int, b: int) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])


class SkillStateFromSensors(LeafSystem):
    """``w = (q_SP, wrench_T)`` (10) from ``probe_pose_S`` (7: w x y z px py pz) and ``wrench_T``
    (6, N and N·m in T); the quaternion is made canonical (w >= 0). Direct feedthrough, no state.
    """

    def __init__(self) -> None:
        super().__init__()
        self._pose = self.DeclareVectorInputPort("probe_pose_S", 7)
        self._wrench = self.DeclareVectorInputPort("wrench_T", 6)
        self.DeclareVectorOutputPort("w_measured", W_DIM, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        q = np.asarray(self._pose.Eval(context)[:4], dtype=np.float64)
        n = np.linalg.norm(q)
        q = quat_canonical(q / n) if n > 1e-12 else np.array([1.0, 0, 0, 0])
        output.SetFromVector(np.concatenate([q, self._wrench.Eval(context)]))
