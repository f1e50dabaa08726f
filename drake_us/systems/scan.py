"""``AddSkillScanController(builder, station, model, ...)``: the public composition API.

Wires the learned skill and the controller onto a scan station (simulated or hardware) that has
the station's port names (docs/station.md)::

    station ultrasound.image ─▶ MaeEncoderSystem ─▶ SkillPolicySystem ─▶ ScanController ─▶
        station iiwa.position, iiwa.feedforward_torque (and probe.commanded_pose_S, if present)
    station iiwa.position_measured, iiwa.velocity_estimated, ft.wrench_T, probe.pose_S
        ─▶ ScanController (and SkillPolicySystem's w_measured for a state-conditioned model,
           its probe_pose_S for a relative-target model: q_SP_target = q_SP_measured ⊗ q_rel)

The station ports used (inputs of the station are connected here, outputs are read):

=================================  ==========================================================
``ultrasound.image``               ImageGrey8U 224×224 → encoder ``image``
``iiwa.position_measured`` (7)     → controller ``position_measured`` (rad)
``iiwa.velocity_estimated`` (7)    → controller ``velocity_estimated`` (rad/s)
``ft.wrench_T`` (6)                → controller ``wrench_T`` (N, N·m in T)
``probe.pose_S`` (7, optional)     → controller ``probe_pose_S`` (wxyz + m); required by a
                                   relative-target model (→ policy ``probe_pose_S``)
``iiwa.position`` (7)              ← controller ``iiwa_position`` (rad)
``iiwa.feedforward_torque`` (7)    ← controller ``iiwa_feedforward_torque`` (N·m), if present
``probe.commanded_pose_S`` (7)     ← controller ``commanded_pose_S``, if present
``ft.age_s`` (1, s)                → controller ``wrench_age_s``, if the station has it
``ultrasound.age_s`` (1, s)        → encoder ``image_age_s``, if the station has it
=================================  ==========================================================

(The last two are the hardware station's reading ages, ``drake_us.station.hardware``; the
simulated station has none, and the systems then treat their readings as fresh.)

Settings: the scenario's ``skill:`` and ``controller:`` sections (``scenario=``, the same object
``MakeScanStation`` was built from), so a composing project behaves as ``sims/run_scan.py`` does;
or the sections given one by one (``skill=``, ``controller=``); else their defaults.

The controller's ``stop`` input (1; > 0.5 ends the scan: retract) stays free for the caller:
export it, connect a button or a watchdog, or leave it unconnected.

Everything else about the systems is in ``drake_us.systems.skills`` and
``drake_us.systems.controller``; the example of composing into another diagram is in
docs/scan.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, System
from pydrake.systems.primitives import Demultiplexer

from drake_us.arm import default_arm_positions, make_arm_plant
from drake_us.control.config import ScanControllerConfig
from drake_us.geometry import matrix_to_quat, quat_geodesic_deg
from drake_us.resources import SHIPPED_MODELS, default_model_dir, shipped_model_dir
from drake_us.skills import SkillModel
from drake_us.systems.config import SkillConfig
from drake_us.systems.controller import ScanController
from drake_us.systems.skills import MaeEncoderSystem, SkillPolicySystem, SkillStateFromSensors


@dataclass
class SkillScanSystems:
    """What ``AddSkillScanController`` added (all already in the builder)."""

    encoder: MaeEncoderSystem
    policy: SkillPolicySystem
    controller: ScanController
    fz_target: Demultiplexer
    measured_w: SkillStateFromSensors | None


def station_scan_frame(station: System) -> RigidTransform:
    """X_WS at the station's default context: the scan frame ``S`` of its ``plant``."""
    try:
        plant = station.GetSubsystemByName("plant")
        ctx = plant.CreateDefaultContext()
        return plant.GetFrameByName("S").CalcPoseInWorld(ctx)
    except (RuntimeError, AttributeError) as e:
        raise ValueError(f"AddSkillScanController: cannot find the scan frame S in the "
                         f"station's 'plant' ({e}); pass X_WS") from None


def _port(system: System, name: str, kind: str):
    has = system.HasInputPort(name) if kind == "in" else system.HasOutputPort(name)
    return (system.GetInputPort(name) if kind == "in" else system.GetOutputPort(name)) \
        if has else None


def resolve_model_dir(model: str) -> Path:
    """A ``skill.model`` value as a directory: empty is the shipped ``default`` model, a name
    of ``drake_us.resources.SHIPPED_MODELS`` that shipped model, anything else a path."""
    if not model:
        return default_model_dir()
    if model in SHIPPED_MODELS:
        return shipped_model_dir(model)
    return Path(model)


def load_skill_model(skill: SkillConfig, mc: bool = True) -> SkillModel:
    """The model the ``skill:`` section names (``resolve_model_dir``: empty is the shipped
    default, ``examination`` the shipped examination skill, else a directory).
    ``mc=False``: without its MC baseline (a torch module; the GMM policy loads without torch)."""
    return SkillModel.load(resolve_model_dir(skill.model), num_threads=skill.torch_threads,
                           mc=mc)


def station_image_period(station: System, image_period_s: float | None = None) -> float:
    """The image period (s): ``image_period_s`` if given, else the station's ``ultrasound_probe``
    rate, else 0.1 s (10 Hz, the data set's rate)."""
    period = image_period_s
    if period is None:
        try:
            period = 1.0 / station.GetSubsystemByName("ultrasound_probe").rate_hz
        except (RuntimeError, AttributeError):
            period = 0.1
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"image period {period} s must be positive")
    return float(period)


#: Start orientations within this angle of vertical (rad) are the vertical start pose: the start
#: IK meets its orientation to 1e-3 rad (``drake_us.arm.solve_start_pose``).
VERTICAL_TOLERANCE_RAD = 2e-3


def start_orientation(arm_plant, X_WS: RigidTransform, q_initial) -> np.ndarray | None:
    """q_SP (w, x, y, z) of the probe at joint positions ``q_initial``, or None (identity) when it
    is vertical within ``VERTICAL_TOLERANCE_RAD``."""
    ctx = arm_plant.CreateDefaultContext()
    arm_plant.SetPositions(ctx, np.asarray(q_initial, dtype=np.float64))
    X_WP = arm_plant.GetFrameByName("probe_face").CalcPoseInWorld(ctx)
    q = matrix_to_quat(X_WS.inverse().multiply(X_WP).rotation().matrix())
    return None if quat_geodesic_deg(q, [1.0, 0, 0, 0]) < np.degrees(VERTICAL_TOLERANCE_RAD) \
        else q


def AddScanController(
    builder: DiagramBuilder,
    station: System,
    policy: System,
    *,
    controller: ScanControllerConfig | None = None,
    arm_plant=None,
    X_WS: RigidTransform | None = None,
    q_initial=None,
    q_SP_start=None,
    prefix: str = "",
) -> tuple[ScanController, Demultiplexer]:
    """Adds a ``ScanController`` driven by ``policy`` and wires both to ``station``.

    ``policy`` is any system with the skill policy's outputs: ``q_SP_target`` (4),
    ``wrench_target`` (6; its fz is the force target) and ``image_stamp_s`` (1) — the learned skill
    (``SkillPolicySystem``), the expert (``ExpertSonographerSystem``) or a constant policy. The
    station ports used are listed in the module docstring. ``q_SP_start``: the orientation held
    while approaching and aligning; default: the orientation of the start pose ``q_initial``
    (the scenario's placement), identity when that is vertical within the start IK's tolerance.
    Returns the controller and the demultiplexer of the wrench target.
    """
    controller = controller or ScanControllerConfig()
    if arm_plant is None:
        arm_plant = make_arm_plant()
    if X_WS is None:
        X_WS = station_scan_frame(station)
    if q_initial is None:
        try:
            q_initial = default_arm_positions(station.GetSubsystemByName("plant"))
        except (RuntimeError, AttributeError) as e:
            raise ValueError(f"the station has no 'plant' with the iiwa14's default positions "
                             f"({e}); pass q_initial") from None
    if q_SP_start is None:
        q_SP_start = start_orientation(arm_plant, X_WS, q_initial)
    ctl = builder.AddSystem(ScanController(arm_plant, X_WS, q_initial, controller,
                                           q_SP_start=q_SP_start))
    ctl.set_name(f"{prefix}scan_controller")
    demux = builder.AddSystem(Demultiplexer([2, 1, 3]))  # (fx fy) (fz) (tx ty tz)
    demux.set_name(f"{prefix}fz_target")
    ft_age = _port(station, "ft.age_s", "out")
    if ft_age is not None:
        builder.Connect(ft_age, ctl.GetInputPort("wrench_age_s"))
    builder.Connect(policy.GetOutputPort("q_SP_target"), ctl.GetInputPort("q_SP_target"))
    builder.Connect(policy.GetOutputPort("wrench_target"), demux.get_input_port(0))
    builder.Connect(demux.get_output_port(1), ctl.GetInputPort("fz_target"))
    builder.Connect(policy.GetOutputPort("image_stamp_s"), ctl.GetInputPort("target_stamp_s"))
    builder.Connect(station.GetOutputPort("iiwa.position_measured"),
                    ctl.GetInputPort("position_measured"))
    builder.Connect(station.GetOutputPort("iiwa.velocity_estimated"),
                    ctl.GetInputPort("velocity_estimated"))
    builder.Connect(station.GetOutputPort("ft.wrench_T"), ctl.GetInputPort("wrench_T"))
    pose = _port(station, "probe.pose_S", "out")
    if pose is not None:
        builder.Connect(pose, ctl.GetInputPort("probe_pose_S"))
    builder.Connect(ctl.GetOutputPort("iiwa_position"), station.GetInputPort("iiwa.position"))
    tau = _port(station, "iiwa.feedforward_torque", "in")
    if tau is not None:
        builder.Connect(ctl.GetOutputPort("iiwa_feedforward_torque"), tau)
    triad = _port(station, "probe.commanded_pose_S", "in")
    if triad is not None:
        builder.Connect(ctl.GetOutputPort("commanded_pose_S"), triad)
    return ctl, demux


def AddSkillScanController(
    builder: DiagramBuilder,
    station: System,
    model: SkillModel | None = None,
    *,
    scenario=None,
    skill: SkillConfig | None = None,
    controller: ScanControllerConfig | None = None,
    arm_plant=None,
    X_WS: RigidTransform | None = None,
    q_initial=None,
    q_SP_start=None,
    prefix: str = "",
) -> SkillScanSystems:
    """Adds encoder → policy → controller and connects them to ``station``.

    Args:
      builder: the builder ``station`` was added to.
      station: a system with the scan station's ports (``MakeScanStation`` or a hardware
        station with the same names).
      model: a ``drake_us.skills.SkillModel`` (``.encoder``, ``.policy``); default: the one the
        ``skill`` section names (``load_skill_model``).
      scenario: a ``drake_us.station.Scenario`` (anything with ``.skill`` and ``.controller``):
        its ``skill:`` and ``controller:`` sections are the settings.
      skill, controller: the sections themselves (override ``scenario``'s); default: defaults.
      arm_plant: the controller's kinematic model (arm + probe holder only); default
        ``drake_us.arm.make_arm_plant()``.
      X_WS: the scan frame in the world; default: frame ``S`` of the station's ``plant``.
      q_initial: the command before the first tick (rad); default: the station plant's default
        arm positions (the start pose).
      q_SP_start: the start orientation (default: the station's start pose, see
        ``AddScanController``).
      prefix: prepended to the added systems' names (to add several).

    Returns the added systems (``SkillScanSystems``).
    """
    skill = skill or (scenario.skill if scenario is not None else SkillConfig())
    controller = controller or (scenario.controller if scenario is not None
                                else ScanControllerConfig())
    skill.validate()
    if model is None:
        model = load_skill_model(skill)
    period = station_image_period(station, skill.image_period_s)
    enc = builder.AddSystem(MaeEncoderSystem(model.encoder, period, skill.encoder_offset_s))
    enc.set_name(f"{prefix}mae_encoder")
    target = getattr(model, "target", "absolute")
    pol = builder.AddSystem(SkillPolicySystem(model.policy, period, skill.policy_offset_s,
                                              target=target))
    pol.set_name(f"{prefix}skill_policy")
    builder.Connect(station.GetOutputPort("ultrasound.image"), enc.GetInputPort("image"))
    image_age = _port(station, "ultrasound.age_s", "out")
    if image_age is not None:
        builder.Connect(image_age, enc.GetInputPort("image_age_s"))
    builder.Connect(enc.GetOutputPort("feature"), pol.GetInputPort("feature"))
    builder.Connect(enc.GetOutputPort("image_stamp_s"), pol.GetInputPort("image_stamp_s"))
    measured_w = None
    pose = _port(station, "probe.pose_S", "out")
    if pol.relative:
        if pose is None:
            raise ValueError("AddSkillScanController: a relative-target model needs the "
                             "station's probe.pose_S output (the measured pose it composes with)")
        builder.Connect(pose, pol.GetInputPort("probe_pose_S"))
    if pol.conditioned:
        if pose is None:
            raise ValueError("AddSkillScanController: a state-conditioned model needs the "
                             "station's probe.pose_S output")
        measured_w = builder.AddSystem(SkillStateFromSensors())
        measured_w.set_name(f"{prefix}skill_state")
        builder.Connect(pose, measured_w.GetInputPort("probe_pose_S"))
        builder.Connect(station.GetOutputPort("ft.wrench_T"), measured_w.GetInputPort("wrench_T"))
        builder.Connect(measured_w.GetOutputPort("w_measured"), pol.GetInputPort("w_measured"))
    try:
        ctl, demux = AddScanController(builder, station, pol, controller=controller,
                                       arm_plant=arm_plant, X_WS=X_WS, q_initial=q_initial,
                                       q_SP_start=q_SP_start, prefix=prefix)
    except ValueError as e:
        raise ValueError(f"AddSkillScanController: {e}") from None
    return SkillScanSystems(enc, pol, ctl, demux, measured_w)

