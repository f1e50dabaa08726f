"""Drake LeafSystems of the scan station and ``AddX(builder, ...)`` helpers.

Station-side systems:

* ``FtSensor`` — ATI-Gamma-like F/T sensor on the probe weld (``drake_us.systems.ft_sensor``).
* ``UltrasoundProbe`` — B-mode images from the plant's probe pose and contact force
  (``drake_us.systems.ultrasound_probe``).
* ``RelativeFramePose`` — pose of a frame in another as (w, x, y, z, px, py, pz)
  (``drake_us.systems.frame_pose``).

Skill and control systems:

* ``MaeEncoderSystem``, ``SkillPolicySystem``, ``SkillStateFromSensors`` — image -> 40-D feature
  -> (q_SP*, wrench target, stability, log-likelihood, component) at the image rate
  (``drake_us.systems.skills``).
* ``ScanController`` — supervisor phases, target smoothing and the hybrid force/orientation MPC at
  100 Hz (``drake_us.systems.controller``).
* ``AddSkillScanController(builder, station, model, ...)`` — wires encoder -> policy ->
  controller onto a station: the composition API (``drake_us.systems.scan``, docs/scan.md).

The expert:

* ``ExpertSonographerSystem`` — the synthetic sonographer's strategy reading the station's label
  map, with ``SkillPolicySystem``'s outputs; ``AddExpertScanController(builder, station,
  habits, ...)`` wires expert -> controller (``drake_us.systems.expert``, docs/examination.md).

Settings: ``SkillConfig`` (the scenario's ``skill:`` section, ``drake_us.systems.config``) and
``ScanControllerConfig`` (``controller:``, ``drake_us.control.config``).

Everything above is importable from here: ``from drake_us.systems import AddSkillScanController``.
"""

from drake_us.control.config import ScanControllerConfig
from drake_us.systems.config import SkillConfig
from drake_us.systems.controller import DIAGNOSTICS, ScanController
from drake_us.systems.expert import AddExpertScanController, ExpertSonographerSystem
from drake_us.systems.frame_pose import RelativeFramePose
from drake_us.systems.ft_sensor import FtSensor
from drake_us.systems.scan import (
    AddSkillScanController,
    SkillScanSystems,
    load_skill_model,
    resolve_model_dir,
    station_scan_frame,
)
from drake_us.systems.skills import MaeEncoderSystem, SkillPolicySystem, SkillStateFromSensors
from drake_us.systems.ultrasound_probe import UltrasoundProbe

__all__ = [
    "AddExpertScanController", "AddSkillScanController", "DIAGNOSTICS",
    "ExpertSonographerSystem", "FtSensor", "MaeEncoderSystem", "RelativeFramePose",
    "ScanController", "ScanControllerConfig", "SkillConfig", "SkillPolicySystem",
    "SkillScanSystems", "SkillStateFromSensors", "UltrasoundProbe", "load_skill_model",
    "resolve_model_dir", "station_scan_frame",
]
