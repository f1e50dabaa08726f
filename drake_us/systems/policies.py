"""Baseline policies with the skill policy's outputs: what a learned skill is measured against.

``ConstantPolicySystem`` holds one target ``w`` (orientation in S, wrench in T): the hold-still
baseline (the start orientation at 10 N) and the training-mean baseline. It samples at the
image rate like ``SkillPolicySystem`` and stamps its targets with the sample time (the
supervisor's staleness check sees a fresh target), and has the same output ports: ``q_SP_target``
(4), ``wrench_target`` (6), ``w_target`` (10), ``stable`` (1: always), ``log_likelihood`` (NaN),
``component`` (−1), ``image_stamp_s`` (s), ``valid`` (1).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_us.geometry import quat_canonical, quat_normalize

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
