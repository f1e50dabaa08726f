"""Baseline policies with the skill policy's outputs: what a learned skill is measured against.

``ConstantPolicySystem`` holds one target ``w`` (orientation in S, wrench in T): the hold-still
baseline (the start orientation at 10 N) and the training-mean baseline. It samples at the
image rate like ``SkillPolicySystem`` and stamps its targets with the sample time (the
supervisor's staleness check sees a fresh target), and has the same output ports: ``q_SP_target``
(4), ``wrench_target`` (6), ``w_target`` (10), ``stable`` (1: always), ``log_likelihood`` (NaN),
``component`` (−1), ``image_stamp_s`` (s), ``valid`` (1).

``McPolicySystem`` is the paper's Monte-Carlo baseline in the loop: for each image feature it
draws N (default 50) candidate ``w`` from the training pool of the model's ``McBaseline`` and
asks for the best-scoring one (``McBaseline.predict``). The draw of tick k comes from
``default_rng([seed, k])`` (k in the context's state), so a context reproduces its run.
``AddMcScanController`` wires MAE encoder → MC policy → ``ScanController`` onto a station as
``AddSkillScanController`` wires the GMM skill.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem, System

from drake_us.control.config import ScanControllerConfig
from drake_us.geometry import quat_canonical, quat_normalize
from drake_us.systems.config import SkillConfig
from drake_us.systems.controller import ScanController
from drake_us.systems.scan import AddScanController, station_image_period
from drake_us.systems.skills import MaeEncoderSystem

W_DIM = 10


def _constant(value: np.ndarray):
    def calc(context, output: BasicVector) -> None:
        output.SetFromVector(value)

    return calc


class ConstantPolicySystem(LeafSystem):
    """A policy that always asks for ``w = (q_SP (w, x, y, z), wrench (N, N·m))``."""

    def __init__(self, w, period_s: float = 0.1, offset_s: float = 0.004) -> None:
        super().__init__()
        w = np.asarray(w, dtype=np.float64).reshape(W_DIM)
        if not np.isfinite(w).all():
            raise ValueError(f"ConstantPolicySystem: w must be 10 finite values, got {w}")
        if not (period_s > 0 and offset_s >= 0):
            raise ValueError(f"ConstantPolicySystem: period_s {period_s} must be > 0, offset_s "
                             f"{offset_s} >= 0")
        w[:4] = quat_canonical(quat_normalize(w[:4]))
        self.w = w
        self.period_s = float(period_s)
        self._stamp = self.DeclareDiscreteState([np.nan])
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        deps = {self.xd_ticket()}
        for name, value in (("q_SP_target", w[:4]), ("wrench_target", w[4:]), ("w_target", w),
                            ("stable", [1.0]), ("log_likelihood", [np.nan]),
                            ("component", [-1.0]), ("valid", [1.0])):
            self.DeclareVectorOutputPort(name, len(value), _constant(np.array(value)))
        self.DeclareVectorOutputPort("image_stamp_s", 1, self._out_stamp,
                                     prerequisites_of_calc=deps)

    def _update(self, context, discrete_state) -> None:
        discrete_state.get_mutable_vector(self._stamp).SetFromVector([context.get_time()])

    def _out_stamp(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._stamp).get_value())


# Layout of McPolicySystem's state.
_MC_W = slice(0, W_DIM)
_MC_SCORE, _MC_STAMP, _MC_VALID, _MC_COUNT = range(W_DIM, W_DIM + 4)


class McPolicySystem(LeafSystem):
    """The Monte-Carlo baseline (``drake_us.skills.McBaseline``) as a periodic policy system.

    Inputs: ``feature`` (the encoder's, ``mc.v_dim_``), ``image_stamp_s`` (1, s). Outputs those of
    ``SkillPolicySystem``: ``q_SP_target`` (4, canonical), ``wrench_target`` (6, N and N·m in T),
    ``w_target`` (10), ``stable`` (1: always), ``log_likelihood`` (the best candidate's score;
    not a likelihood), ``component`` (−1), ``image_stamp_s``, ``valid``.

    Args:
      mc: a fitted ``McBaseline``. n_candidates: N (the paper's in-the-loop N is 50).
      period_s, offset_s: sample period and first sample (s), after the encoder.
      seed: the candidates of tick k are drawn from ``default_rng([seed, k])``.
      initial_w: the outputs before the first image (default vertical, zero wrench).
    """

    def __init__(self, mc, n_candidates: int = 50, period_s: float = 0.1,
                 offset_s: float = 0.004, seed: int = 0, initial_w=None) -> None:
        super().__init__()
        if not (period_s > 0 and offset_s >= 0):
            raise ValueError(f"McPolicySystem: period_s {period_s} must be > 0, offset_s "
                             f"{offset_s} >= 0")
        if int(n_candidates) < 1:
            raise ValueError(f"McPolicySystem: n_candidates must be >= 1, got {n_candidates}")
        self._mc = mc
        self.n_candidates = int(n_candidates)
        self.seed = int(seed)
        self.dim = int(mc.v_dim_)
        self.period_s = float(period_s)
        self.step_times_s: list[float] = []
        w0 = np.array([1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]) if initial_w is None else \
            np.asarray(initial_w, dtype=np.float64).reshape(W_DIM)
        self._feature = self.DeclareVectorInputPort("feature", self.dim)
        self._stamp_in = self.DeclareVectorInputPort("image_stamp_s", 1)
        self._state = self.DeclareDiscreteState(np.concatenate([w0, [np.nan, np.nan, 0, 0]]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        deps = {self.xd_ticket()}
        for name, a, b in (("q_SP_target", 0, 4), ("wrench_target", 4, W_DIM),
                           ("w_target", 0, W_DIM), ("log_likelihood", _MC_SCORE, _MC_SCORE + 1),
                           ("image_stamp_s", _MC_STAMP, _MC_STAMP + 1),
                           ("valid", _MC_VALID, _MC_VALID + 1)):
            self.DeclareVectorOutputPort(name, b - a, lambda c, o, a=a, b=b: self._out(c, o, a, b),
                                         prerequisites_of_calc=deps)
        for name, value in (("stable", 1.0), ("component", -1.0)):
            self.DeclareVectorOutputPort(name, 1, _constant(np.array([value])),
                                         prerequisites_of_calc={self.nothing_ticket()})

    def _update(self, context, discrete_state) -> None:
        t0 = time.perf_counter()
        x = context.get_discrete_state(self._state).get_value().copy()
        v = np.asarray(self._feature.Eval(context), dtype=np.float64)
        stamp = float(self._stamp_in.Eval(context)[0]) if self._stamp_in.HasValue(context) \
            else context.get_time()
        if not (np.all(np.isfinite(v)) and np.isfinite(stamp)):
            x[_MC_VALID] = 0.0
        else:
            rng = np.random.default_rng([self.seed, int(x[_MC_COUNT])])
            w, score = self._mc.predict(v[None], self.n_candidates, rng)
            w = np.asarray(w[0], dtype=np.float64)
            w[:4] = quat_canonical(quat_normalize(w[:4]))
            x[_MC_W] = w
            x[_MC_SCORE] = float(score[0])
            x[_MC_STAMP] = stamp
            x[_MC_VALID] = 1.0
            x[_MC_COUNT] += 1.0
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
        self.step_times_s.append(time.perf_counter() - t0)

    def _out(self, context, output: BasicVector, a: int, b: int) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])


@dataclass
class McScanSystems:
    """What ``AddMcScanController`` added (all already in the builder)."""

    encoder: MaeEncoderSystem
    policy: McPolicySystem
    controller: ScanController
    fz_target: System


def AddMcScanController(builder: DiagramBuilder, station: System, model, *, scenario=None,
                        skill: SkillConfig | None = None,
                        controller: ScanControllerConfig | None = None,
                        n_candidates: int = 50, seed: int = 0, prefix: str = "",
                        **scan_controller_kwargs) -> McScanSystems:
    """Adds MAE encoder → ``McPolicySystem`` → ``ScanController`` onto ``station``.

    ``model`` is a ``drake_us.skills.SkillModel`` with an MC baseline (``model.mc``); the
    settings come from ``scenario`` (its ``skill:`` and ``controller:`` sections) or the sections
    given; ``scan_controller_kwargs`` go to ``AddScanController`` (arm_plant, X_WS, q_initial,
    q_SP_start).
    """
    if getattr(model, "mc", None) is None:
        raise ValueError("AddMcScanController: the skill model has no MC baseline (mc.npz)")
    if getattr(model, "target", "absolute") != "absolute":
        raise ValueError(f"AddMcScanController: the MC baseline drives absolute targets; this "
                         f"model's target is {model.target!r}")
    skill = skill or (scenario.skill if scenario is not None else SkillConfig())
    controller = controller or (scenario.controller if scenario is not None
                                else ScanControllerConfig())
    skill.validate()
    period = station_image_period(station, skill.image_period_s)
    enc = builder.AddSystem(MaeEncoderSystem(model.encoder, period, skill.encoder_offset_s))
    enc.set_name(f"{prefix}mae_encoder")
    pol = builder.AddSystem(McPolicySystem(model.mc, n_candidates, period, skill.policy_offset_s,
                                           seed))
    pol.set_name(f"{prefix}mc_policy")
    builder.Connect(station.GetOutputPort("ultrasound.image"), enc.GetInputPort("image"))
    if station.HasOutputPort("ultrasound.age_s"):
        builder.Connect(station.GetOutputPort("ultrasound.age_s"),
                        enc.GetInputPort("image_age_s"))
    builder.Connect(enc.GetOutputPort("feature"), pol.GetInputPort("feature"))
    builder.Connect(enc.GetOutputPort("image_stamp_s"), pol.GetInputPort("image_stamp_s"))
    ctl, demux = AddScanController(builder, station, pol, controller=controller, prefix=prefix,
                                   **scan_controller_kwargs)
    return McScanSystems(enc, pol, ctl, demux)
