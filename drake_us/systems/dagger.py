"""DAgger in the Drake loop: a shadow expert beside the learned skill, and a recorder of its labels.

``AddShadowExpert(builder, station, systems, habits)`` adds an ``ExpertSonographerSystem`` fed
like the closed-loop expert (the station's label map, the measured probe pose, the controller's
phase, the image age) whose outputs go nowhere but to a ``DaggerRecorder``: the learned skill
keeps driving the controller, the expert only says what it would command (its plan starts from
the measured angles when the supervisor enters SCAN; ``drake_us.skills.dagger``).

``DaggerRecorder`` stores, per policy tick (a publish event just after the policy's and the
expert's updates; never read back by the simulation)::

    feature (40) ───────────▶ ┌────────────────┐   time (s), feature, probe_pose_S (7: w x y z
    probe_pose_S (7) ───────▶ │ DaggerRecorder │   px py pz, in S), expert w_target (10: q_SP
    expert_w (10) ──────────▶ │                │   wxyz + wrench in T, N), controller phase,
    phase (1) ──────────────▶ │                │   expert phase (demos.strategy.Phase),
    expert_phase (1) ───────▶ │                │   skill valid (1/0)
    valid (1) ──────────────▶ └────────────────┘
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem, System

from drake_us.demos.strategy import Habits
from drake_us.systems.expert import ExpertSonographerSystem


class DaggerRecorder(LeafSystem):
    """Per-tick log of the learner's feature, the measured pose and the shadow expert's command.

    Args:
      dim: feature dimension (the encoder's, 40).
      period_s: the policy period (s). offset_s: publish this long after each tick (s); after
        the policy's and the expert's updates (4 ms by default).
    """

    def __init__(self, dim: int, period_s: float = 0.1, offset_s: float = 0.008) -> None:
        super().__init__()
        if not (dim >= 1 and period_s > 0 and offset_s >= 0):
            raise ValueError(f"DaggerRecorder: dim {dim} >= 1, period_s {period_s} > 0, "
                             f"offset_s {offset_s} >= 0 required")
        self.dim = int(dim)
        self._feature = self.DeclareVectorInputPort("feature", self.dim)
        self._pose = self.DeclareVectorInputPort("probe_pose_S", 7)
        self._w = self.DeclareVectorInputPort("expert_w", 10)
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self._ephase = self.DeclareVectorInputPort("expert_phase", 1)
        self._valid = self.DeclareVectorInputPort("valid", 1)
        self.DeclarePeriodicPublishEvent(period_s, offset_s, self._publish)
        self.clear()

    def clear(self) -> None:
        """Forgets what was recorded (for a new episode)."""
        self._rows: list[np.ndarray] = []

    def _publish(self, context) -> None:
        self._rows.append(np.concatenate([
            [context.get_time()], self._feature.Eval(context), self._pose.Eval(context),
            self._w.Eval(context), self._phase.Eval(context), self._ephase.Eval(context),
            self._valid.Eval(context)]).astype(np.float64))

    def arrays(self) -> dict[str, np.ndarray]:
        """``time [N]``, ``feature [N, dim]``, ``pose [N, 7]``, ``expert_w [N, 10]``,
        ``phase [N]``, ``expert_phase [N]``, ``valid [N]`` (bool)."""
        d = self.dim
        a = np.asarray(self._rows, dtype=np.float64).reshape(-1, 1 + d + 7 + 10 + 3)
        return {"time": a[:, 0], "feature": a[:, 1:1 + d], "pose": a[:, 1 + d:8 + d],
                "expert_w": a[:, 8 + d:18 + d], "phase": a[:, 18 + d].astype(np.int64),
                "expert_phase": a[:, 19 + d].astype(np.int64), "valid": a[:, 20 + d] > 0.5}


def AddShadowExpert(builder: DiagramBuilder, station: System, systems, habits: Habits, *,
                    seed: int = 0, period_s: float | None = None, offset_s: float = 0.004,
                    prefix: str = "") -> tuple[ExpertSonographerSystem, DaggerRecorder]:
    """Adds a shadow expert and a ``DaggerRecorder`` beside a learned skill's systems.

    ``systems`` is what ``AddSkillScanController`` returned (``.encoder``, ``.policy``,
    ``.controller``). The station must have ``ultrasound.labels`` and ``probe.pose_S`` (the
    simulator's ground truth: collecting DAgger labels is simulation only).
    """
    for name in ("ultrasound.labels", "probe.pose_S"):
        if not station.HasOutputPort(name):
            raise ValueError(f"AddShadowExpert: the station has no {name} output")
    if getattr(systems, "encoder", None) is None:
        raise ValueError("AddShadowExpert: the systems have no encoder (a learned skill's "
                         "AddSkillScanController result is needed)")
    period = float(period_s if period_s is not None else systems.policy.period_s)
    expert = builder.AddSystem(ExpertSonographerSystem(habits, period, offset_s, seed))
    expert.set_name(f"{prefix}shadow_expert")
    builder.Connect(station.GetOutputPort("ultrasound.labels"), expert.GetInputPort("labels"))
    builder.Connect(station.GetOutputPort("probe.pose_S"), expert.GetInputPort("probe_pose_S"))
    builder.Connect(systems.controller.GetOutputPort("phase"),
                    expert.GetInputPort("controller_phase"))
    if station.HasOutputPort("ultrasound.age_s"):
        builder.Connect(station.GetOutputPort("ultrasound.age_s"),
                        expert.GetInputPort("image_age_s"))
    dim = systems.encoder.GetOutputPort("feature").size()
    rec = builder.AddSystem(DaggerRecorder(dim, period, offset_s + 0.004))
    rec.set_name(f"{prefix}dagger_recorder")
    builder.Connect(systems.encoder.GetOutputPort("feature"), rec.GetInputPort("feature"))
    builder.Connect(station.GetOutputPort("probe.pose_S"), rec.GetInputPort("probe_pose_S"))
    builder.Connect(expert.GetOutputPort("w_target"), rec.GetInputPort("expert_w"))
    builder.Connect(systems.controller.GetOutputPort("phase"), rec.GetInputPort("phase"))
    builder.Connect(expert.GetOutputPort("expert_phase"), rec.GetInputPort("expert_phase"))
    builder.Connect(systems.policy.GetOutputPort("valid"), rec.GetInputPort("valid"))
    return expert, rec
