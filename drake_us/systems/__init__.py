"""Drake LeafSystems of the scan station and ``AddX(builder, ...)`` helpers.

Station-side systems (issue 7):

* ``FtSensor`` — ATI-Gamma-like F/T sensor on the probe weld (``drake_us.systems.ft_sensor``).
* ``UltrasoundProbe`` — B-mode images from the plant's probe pose and contact force
  (``drake_us.systems.ultrasound_probe``).
* ``RelativeFramePose`` — pose of a frame in another as (w, x, y, z, px, py, pz)
  (``drake_us.systems.frame_pose``).

Skill and control systems (issue 8):

* ``MaeEncoderSystem``, ``SkillPolicySystem``, ``SkillStateFromSensors`` — image -> 40-D feature
  -> (q_SP*, wrench target, stability, log-likelihood, component) at the image rate
  (``drake_us.systems.skills``).
* ``ScanController`` — supervisor phases, target smoothing and the hybrid force/orientation MPC at
  100 Hz (``drake_us.systems.controller``).
* ``AddSkillScanController(builder, station, model, ...)`` — wires encoder -> policy ->
  controller onto a station: the composition API (``drake_us.systems.scan``, docs/scan.md).

The expert (issue 12):

* ``ExpertSonographerSystem`` — the synthetic sonographer's strategy reading the station's label
  map, with ``SkillPolicySystem``'s outputs; ``AddExpertScanController(builder, station,
  habits, ...)`` wires expert -> controller (``drake_us.systems.expert``, docs/examination.md).

Import them from their modules (this package imports nothing heavy on its own).
"""
