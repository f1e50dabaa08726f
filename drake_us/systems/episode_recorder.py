"""``EpisodeRecorder``: keeps, per ultrasound frame, what the examination scores read.

At the image rate (just after the probe renders) it stores the frame time (s), the probe pose in
S (7: w, x, y, z, px, py, pz), the normal force the image was rendered with (N, the first entry
of the station's ``ultrasound.contact``), the label map (224×224, ``drake_us.anatomy.Tissue``
ids) and the supervisor's phase. A log of the run (a publish event; never read back by the
simulation): the arrays go to ``drake_us.views.EpisodeRun``.

    probe_pose_S (7) ─────▶ ┌────────────────┐
    contact (3) ──────────▶ │ EpisodeRecorder │
    labels (abstract) ────▶ │                │
    phase (1) ────────────▶ └────────────────┘
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageLabel16I

IMAGE_SIZE = 224


class EpisodeRecorder(LeafSystem):
    """Per-frame log for the scores (see the module docstring).

    Args:
      period_s: the image period (s). offset_s: publish this long after each image (s).
    """

    def __init__(self, period_s: float = 0.1, offset_s: float = 0.002) -> None:
        super().__init__()
        if not (period_s > 0 and offset_s >= 0):
            raise ValueError(f"EpisodeRecorder: period_s {period_s} must be > 0, offset_s "
                             f"{offset_s} >= 0")
        self._pose = self.DeclareVectorInputPort("probe_pose_S", 7)
        self._contact = self.DeclareVectorInputPort("contact", 3)
        self._labels = self.DeclareAbstractInputPort(
            "labels", AbstractValue.Make(ImageLabel16I(IMAGE_SIZE, IMAGE_SIZE)))
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self.DeclarePeriodicPublishEvent(period_s, offset_s, self._publish)
        self.clear()

    def clear(self) -> None:
        """Forgets what was recorded (for a new episode)."""
        self._t: list[float] = []
        self._p: list[np.ndarray] = []
        self._f: list[float] = []
        self._l: list[np.ndarray] = []
        self._ph: list[int] = []

    def _publish(self, context) -> None:
        self._t.append(context.get_time())
        self._p.append(np.array(self._pose.Eval(context), dtype=np.float64))
        self._f.append(float(self._contact.Eval(context)[0]))
        lab = np.asarray(self._labels.Eval(context).data)[:, :, 0]
        self._l.append(lab.astype(np.uint8))
        self._ph.append(int(round(float(self._phase.Eval(context)[0]))))

    def arrays(self) -> dict[str, np.ndarray]:
        """``time_s`` [N], ``pose_S`` [N, 7], ``normal_force_N`` [N], ``labels`` [N, 224, 224]
        uint8, ``phase`` [N] (the keyword arguments of ``EpisodeRun``)."""
        n = len(self._t)
        return {"time_s": np.asarray(self._t, dtype=np.float64),
                "pose_S": np.asarray(self._p, dtype=np.float64).reshape(n, 7),
                "normal_force_N": np.asarray(self._f, dtype=np.float64),
                "labels": np.asarray(self._l, dtype=np.uint8).reshape(n, IMAGE_SIZE, IMAGE_SIZE),
                "phase": np.asarray(self._ph, dtype=np.int64)}
