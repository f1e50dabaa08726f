"""The scan-station scenario: typed dataclasses loaded from YAML with pydrake's typed loader.

Follows Drake's ``examples/hardware_sim`` pattern: one ``Scenario`` dataclass whose fields are
either our own dataclasses or Drake's serialisable config structs (``MultibodyPlantConfig``,
``IiwaDriver``, ``DrakeLcmParams``), loaded with ``yaml_load_typed`` and overridable by a second
YAML snippet (the ``--scenario_text`` of hardware_sim) or by dotted ``key=value`` pairs from the
command line.

The shipped scenario files (``sim.yaml``, ``ci.yaml``, ``hardware.yaml``) are package data
(``drake_us.resources.scenario_dir()``; their source is the repository's top-level ``systems/``);
a bare name such as ``"ci"`` loads one of them.

Sections: the station (plant, arm driver, patient, probe, F/T sensor, Meshcat, LCM buses), the
``hardware:`` drivers (absent: simulation), ``controller:`` (the MPC, the supervisor with its force
and staleness limits, the target filter: ``drake_us.control.config``) and ``skill:`` (model and
rates: ``drake_us.systems.config``), and ``faults:`` (injected faults, empty for a normal run:
``drake_us.control.faults``). Each limit has one home here, and everything that needs it reads it
from the scenario.

All quantities are SI (m, s, N, N·m, Pa, Hz). This module deliberately does not use
``from __future__ import annotations``: pydrake's loader reads the dataclass field types.
"""

import argparse
import dataclasses as dc
import math
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.lcm import DrakeLcmParams
from pydrake.manipulation import IiwaDriver
from pydrake.multibody.plant import MultibodyPlantConfig

from drake_us.checks import (
    MAX_RATE_HZ,
    MAX_SCAN_DURATION_S,
    MIN_TIME_STEP_S,
    check_range,
)
from drake_us.cohort import CohortError, check_volunteer_id
from drake_us.control.config import ScanControllerConfig
from drake_us.control.faults import FaultConfig, validate_faults
from drake_us.demos.sensors import FTSensorModel
from drake_us.hardware.config import (
    HardwareConfig,
    HardwareConfigError,
    load_calibration,
    validate_hardware_config,
)
from drake_us.hardware.gravity import CalibrationError
from drake_us.hardware.network import lcm_url_ttl
from drake_us.resources import scenario_dir, scenario_names
from drake_us.systems.config import SkillConfig


class ScenarioError(ValueError):
    """A scenario file or override is malformed; the message names the file/key."""


class StationError(RuntimeError):
    """The station cannot be built (e.g. the start pose is unreachable); the message says why."""


def _default_plant_config() -> MultibodyPlantConfig:
    return MultibodyPlantConfig(
        time_step=0.002,
        contact_model="hydroelastic_with_fallback",
        discrete_contact_approximation="lagged",
    )


def _default_iiwa_driver() -> IiwaDriver:
    return IiwaDriver(
        hand_model_name="",
        control_mode="position_and_torque",
        ext_joint_filter_tau=0.01,
        lcm_bus="default",
        # the simulated driver differentiates the position command at this period: the
        # controller's (ScanControllerConfig.period_s), see validate_scenario
        lcm_status_period=0.01,
    )


@dc.dataclass
class BreathingConfig:
    """Breathing: a driven rise and fall of the torso along the outward skin normal at the site.

    Displacement (m, outward) ``amplitude_m · (1 − cos(2π t / period_s)) / 2``; ``enabled: false``
    or ``amplitude_m: 0`` welds the torso (one fewer degree of freedom).
    """

    enabled: bool = True
    amplitude_m: float = 0.004
    period_s: float = 4.0
    #: PD gains (N/m, N·s/m) of the actuator that drives the torso along the breathing trajectory.
    stiffness_n_per_m: float = 2.0e5
    damping_n_s_per_m: float = 2.0e3
    #: Moving mass of the chest/flank wall (kg).
    torso_mass_kg: float = 8.0


@dc.dataclass
class PatientConfig:
    """The compliant torso around the scan site (hydroelastic cylinder) and the breathing motion."""

    #: Length (m) of the torso cylinder along S x (cranial), centred on the scan site.
    torso_length_m: float = 0.40
    #: Mesh resolution hint (m) of the compliant cylinder's tessellation: its chords sit up to
    #: hint²/(8R) inside the true skin (0.09 mm at 0.01 m, R = 0.14 m).
    resolution_hint_m: float = 0.01
    #: Hunt–Crossley dissipation (s/m) of the tissue; SAP uses it as a near-critical damping.
    hunt_crossley_dissipation_s_per_m: float = 5.0
    #: Coulomb friction between the gel-covered skin and the probe face.
    friction: float = 0.2
    breathing: BreathingConfig = dc.field(default_factory=BreathingConfig)


@dc.dataclass
class ProbeConfig:
    """The probe's imaging side (its contact face is in models/urdf/probe_holder.urdf)."""

    #: Image rate (Hz) of the ultrasound LeafSystem (the data set records at 10 Hz).
    image_rate_hz: float = 10.0


@dc.dataclass
class FtSensorConfig:
    """Simulated ATI Gamma F/T sensor (paper, Supplementary #2). Vectors are (fx fy fz tx ty tz)."""

    rate_hz: float = 100.0
    #: Quantisation step: ATI Gamma SI-130-10 resolution, 1/80 N (x, y), 1/40 N (z), 1/1333 N·m.
    #: The defaults of all three are the one ATI Gamma model's (``drake_us.demos.sensors``).
    resolution: list[float] = dc.field(default_factory=lambda: list(FTSensorModel.resolution))
    #: White noise standard deviation per sample (N, N·m).
    noise_std: list[float] = dc.field(default_factory=lambda: list(FTSensorModel.noise_std))
    #: Bias random walk, standard deviation per sqrt(second) (N/√s, N·m/√s).
    bias_drift_std: list[float] = dc.field(
        default_factory=lambda: list(FTSensorModel.bias_drift_std))
    #: Report the mean of the true wrench over each sample period, taken at the plant's steps
    #: (the Net F/T's filtering), instead of the instantaneous value. Off, a 5 ms plant read at
    #: 10 ms aliases the arm's step-rate oscillation into a constant offset (docs/station.md).
    average: bool = True


@dc.dataclass
class PlacementConfig:
    """Where the probe starts: a placement on the skin near the scan site (angles rad, lengths m).

    All zero (the default): the vertical start pose P = S of the demonstrations. Otherwise the
    face centre stands on the skin at ``offset_x_m`` (cranial, along S x) and ``offset_s_m`` (arc
    length around the torso toward +y_S), the probe turned by ``yaw_rad`` about the skin normal,
    then ``tilt_rad`` about its array axis x_P (the fan) and ``rock_rad`` about its elevation axis
    y_P, and lifted along its axis until no face corner is below the skin; the controller
    approaches from there and holds this orientation until the scan starts.
    ``drake_us.examination.placements`` draws them from a seed.
    """

    yaw_rad: float = 0.0
    tilt_rad: float = 0.0
    rock_rad: float = 0.0
    offset_x_m: float = 0.0
    offset_s_m: float = 0.0


@dc.dataclass
class MeshcatConfig:
    """Meshcat (always bound to localhost). ``html_path`` set: record, save standalone HTML."""

    enabled: bool = False
    port: int | None = None
    publish_period_s: float = 0.04
    show_contact_forces: bool = True
    show_image: bool = True
    #: The image is drawn as a vertex-coloured grid of this many cells per side.
    image_grid: int = 56
    html_path: str = ""
    #: Open the view (live and the saved HTML) on the probe and the monitor: the camera is placed
    #: when the station is built, looking at the midpoint of the probe face's start position and
    #: the monitor's centre (the probe face alone without a monitor).
    camera_on_probe: bool = True
    #: Camera position minus that view centre (world frame, m).
    camera_offset_m: list[float] = dc.field(default_factory=lambda: [0.9, -0.3, 0.4])
    #: A scanner monitor: the live image drawn flat and large, fixed beside the patient, facing
    #: the camera (besides the image plane in its true place under the probe).
    monitor: bool = True
    #: Monitor image side (m).
    monitor_width_m: float = 0.36
    #: Monitor centre minus the probe face's start position (world frame, m).
    monitor_offset_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.38, 0.2])
    #: The monitor's image is a vertex-coloured grid of this many cells per side.
    monitor_grid: int = 112
    #: The monitor follows the image while the probe presses at least this normal force (N);
    #: below it (lifting off, retracted) it keeps the last such image, like a scanner's freeze.
    #: The renderer's images are fully coupled from about 2 N.
    monitor_min_force_N: float = 2.0


@dc.dataclass
class Scenario:
    """Everything that defines one scan-station run."""

    volunteer: int = 13
    random_seed: int = 0
    simulation_duration_s: float = 10.0
    plant_config: MultibodyPlantConfig = dc.field(default_factory=_default_plant_config)
    #: Whether the arm's links may collide with the patient and the bed (point contact). Off,
    #: only the probe face touches the patient; it saves the per-step narrow phase.
    arm_collisions: bool = True
    iiwa_driver: IiwaDriver = dc.field(default_factory=_default_iiwa_driver)
    #: Whether the plant's PD-controlled actuators apply the simulated driver's PD part
    #: (Kp = kp·diag M(q0), Kd = kd·diag M(q0): Drake's driver gains on the arm+holder's mass
    #: matrix at the start pose), solved implicitly by the SAP-family contact solvers, with the
    #: rest of the driver's law as feed-forward (drake_us.station.sim_driver). Needs
    #: ``sap``/``similar``/``lagged``; the simulation only.
    arm_implicit_pd: bool = False
    patient: PatientConfig = dc.field(default_factory=PatientConfig)
    probe: ProbeConfig = dc.field(default_factory=ProbeConfig)
    ft_sensor: FtSensorConfig = dc.field(default_factory=FtSensorConfig)
    meshcat: MeshcatConfig = dc.field(default_factory=MeshcatConfig)
    #: LCM buses for the hardware station (memq:// in tests, udpm:// between processes).
    lcm_buses: dict[str, DrakeLcmParams] = dc.field(
        default_factory=lambda: {"default": DrakeLcmParams(lcm_url="memq://")}
    )
    #: Hardware drivers (``systems/hardware.yaml``); present: ``MakeScanStation`` builds the
    #: hardware station (drake_us.station.hardware), absent (null): the simulation.
    hardware: typing.Optional[HardwareConfig] = None  # noqa: UP045 - read by pydrake's loader
    #: The scan controller: MPC, supervisor (force limit, F/T and image staleness), target filter.
    controller: ScanControllerConfig = dc.field(default_factory=ScanControllerConfig)
    #: The learned skill in the loop: model directory and sampling.
    skill: SkillConfig = dc.field(default_factory=SkillConfig)
    #: The probe's start placement on the skin (default: the vertical start pose at the site).
    placement: PlacementConfig = dc.field(default_factory=PlacementConfig)
    #: Injected faults (``drake_us.control.faults``; docs/reliability.md): empty for a normal run.
    faults: list[FaultConfig] = dc.field(default_factory=list)


#: The arm's control modes of Drake's iiwa driver (``pydrake.manipulation.ParseIiwaControlMode``).
IIWA_CONTROL_MODES = ("position_only", "position_and_torque", "torque_only")


def validate_scenario(s: Scenario, where: str = "scenario") -> Scenario:
    """Checks ranges; raises ScenarioError naming ``where`` and the key. Returns ``s``."""

    def bad(key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{where}: {key}: {msg}")

    try:
        check_volunteer_id(s.volunteer, f"{where}: volunteer")
    except CohortError as e:
        raise ScenarioError(str(e)) from None
    if not 0 <= s.random_seed < 2**32:
        raise bad("random_seed", f"must be in 0..2**32-1, got {s.random_seed}")

    def positive(key: str, v: float) -> None:
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise bad(key, f"must be a positive finite number, got {v!r}")

    def nonneg(key: str, v: float) -> None:
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise bad(key, f"must be a non-negative finite number, got {v!r}")

    def in_range(key: str, v: float, lo: float, hi: float, unit: str = "", **kw) -> float:
        return check_range(v, f"{where}: {key}", lo, hi, unit=unit, error=ScenarioError, **kw)

    in_range("simulation_duration_s", s.simulation_duration_s, 0.0, MAX_SCAN_DURATION_S * 2,
             "s", lo_open=True)
    positive("plant_config.time_step", s.plant_config.time_step)
    if s.plant_config.time_step < MIN_TIME_STEP_S:
        raise bad("plant_config.time_step",
                  f"{s.plant_config.time_step:g} s is below the {MIN_TIME_STEP_S:g} s minimum "
                  "(a simulated second would take hours)")
    if s.plant_config.time_step > 0.02:
        raise bad("plant_config.time_step", "above 0.02 s the arm's position loop is unstable")
    if s.plant_config.contact_model not in ("hydroelastic", "hydroelastic_with_fallback"):
        raise bad("plant_config.contact_model", "the probe/patient contact must be hydroelastic")
    if s.arm_implicit_pd and s.plant_config.discrete_contact_approximation not in (
            "sap", "similar", "lagged"):
        raise bad("arm_implicit_pd", "the plant's PD actuators need the sap, similar or lagged "
                  "discrete_contact_approximation")
    positive("iiwa_driver.lcm_status_period", s.iiwa_driver.lcm_status_period)
    if s.hardware is None and s.iiwa_driver.lcm_status_period < s.controller.period_s - 1e-12:
        raise bad("iiwa_driver.lcm_status_period",
                  f"{s.iiwa_driver.lcm_status_period:g} s is shorter than controller.period_s "
                  f"({s.controller.period_s:g} s): the simulated driver would differentiate the "
                  "command staircase into alternating zero and doubled velocities, a step-rate "
                  "ringing of the arm (about 1 N at the F/T sensor); set it to "
                  "controller.period_s")
    if s.iiwa_driver.control_mode not in IIWA_CONTROL_MODES:
        raise bad("iiwa_driver.control_mode",
                  f"{s.iiwa_driver.control_mode!r} is not one of {', '.join(IIWA_CONTROL_MODES)}")
    positive("patient.torso_length_m", s.patient.torso_length_m)
    positive("patient.resolution_hint_m", s.patient.resolution_hint_m)
    if s.patient.resolution_hint_m > 0.05:
        raise bad("patient.resolution_hint_m", "above 0.05 m the torso's chords cut the skin")
    nonneg("patient.hunt_crossley_dissipation_s_per_m", s.patient.hunt_crossley_dissipation_s_per_m)
    nonneg("patient.friction", s.patient.friction)
    b = s.patient.breathing
    nonneg("patient.breathing.amplitude_m", b.amplitude_m)
    if b.amplitude_m > 0.03:
        raise bad("patient.breathing.amplitude_m", f"{b.amplitude_m} m is beyond flank breathing")
    positive("patient.breathing.period_s", b.period_s)
    positive("patient.breathing.stiffness_n_per_m", b.stiffness_n_per_m)
    nonneg("patient.breathing.damping_n_s_per_m", b.damping_n_s_per_m)
    positive("patient.breathing.torso_mass_kg", b.torso_mass_kg)
    in_range("probe.image_rate_hz", s.probe.image_rate_hz, 0.0, MAX_RATE_HZ, "Hz", lo_open=True)
    in_range("ft_sensor.rate_hz", s.ft_sensor.rate_hz, 0.0, MAX_RATE_HZ, "Hz", lo_open=True)
    for key in ("resolution", "noise_std", "bias_drift_std"):
        vec = getattr(s.ft_sensor, key)
        if len(vec) != 6:
            raise bad(f"ft_sensor.{key}", f"expected 6 values (fx fy fz tx ty tz), got {len(vec)}")
        for i, v in enumerate(vec):
            nonneg(f"ft_sensor.{key}[{i}]", v)
    positive("meshcat.publish_period_s", s.meshcat.publish_period_s)
    for key in ("image_grid", "monitor_grid"):
        if not 2 <= getattr(s.meshcat, key) <= 224:
            raise bad(f"meshcat.{key}", f"must be in 2..224, got {getattr(s.meshcat, key)}")
    positive("meshcat.monitor_width_m", s.meshcat.monitor_width_m)
    nonneg("meshcat.monitor_min_force_N", s.meshcat.monitor_min_force_N)
    for key in ("camera_offset_m", "monitor_offset_m"):
        vec = getattr(s.meshcat, key)
        if len(vec) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vec):
            raise bad(f"meshcat.{key}", f"expected 3 finite values (x y z, m), got {vec!r}")
    if math.hypot(*s.meshcat.camera_offset_m) < 0.05:
        raise bad("meshcat.camera_offset_m", "the camera must be at least 0.05 m from its target")
    if s.hardware is not None:
        try:
            validate_hardware_config(s.hardware, where="hardware")
        except HardwareConfigError as e:
            raise ScenarioError(f"{where}: {e}") from None
        _check_hardware_buses(s, where)
        _check_calibration_file(s, where)
    for key, section in (("controller", s.controller), ("skill", s.skill)):
        try:
            section.validate()
        except ValueError as e:
            raise bad(key, str(e)) from None
    pl = s.placement
    for key in ("yaw_rad", "tilt_rad", "rock_rad", "offset_x_m", "offset_s_m"):
        v = getattr(pl, key)
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise bad(f"placement.{key}", f"must be a finite number, got {v!r}")
    if abs(pl.yaw_rad) > math.pi:
        raise bad("placement.yaw_rad", f"must be within ±π, got {pl.yaw_rad}")
    for key in ("tilt_rad", "rock_rad"):
        if abs(getattr(pl, key)) > math.radians(45.0):
            raise bad(f"placement.{key}", f"beyond ±45° the face leaves the skin, got "
                      f"{getattr(pl, key)} rad")
    if math.hypot(pl.offset_x_m, pl.offset_s_m) > 0.05:
        raise bad("placement", "the contact point must be within 50 mm of the scan site")
    if s.hardware is not None and any(getattr(pl, k) for k in (
            "yaw_rad", "tilt_rad", "rock_rad", "offset_x_m", "offset_s_m")):
        raise bad("placement", "the hardware station starts where the arm is: place the probe "
                  "by hand (a placement is for the simulation)")
    try:
        validate_faults(s.faults)
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    for i, f in enumerate(s.faults):
        if f.group == "patient" and not b.enabled:
            raise bad(f"faults[{i}].kind", f"{f.kind} moves the torso on its breathing joint: "
                      "needs patient.breathing.enabled: true")
        if f.kind == "breathing_amplitude" and b.amplitude_m * f.value > 0.03:
            raise bad(f"faults[{i}].magnitude", f"breathing {b.amplitude_m} m x {f.value} is "
                      "beyond flank breathing (0.03 m)")
    rate = s.hardware.video.rate_hz if s.hardware is not None else s.probe.image_rate_hz
    period = s.skill.image_period_s or 1.0 / rate
    if s.skill.policy_offset_s >= period:
        raise bad("skill.policy_offset_s", f"{s.skill.policy_offset_s} s must be below the image "
                  f"period {period} s")
    return s


def _check_hardware_buses(s: Scenario, where: str) -> None:
    """The LCM buses the hardware uses exist and stay on this host: a ``udpm://`` URL with
    ``ttl`` > 0 sends the arm's traffic to the network, refused unless ``hardware.lcm_scope``
    is "network" (the route of the group is checked when the station starts)."""
    used = {s.iiwa_driver.lcm_bus}
    if s.hardware.ft.protocol == "lcm":
        used.add(s.hardware.ft.lcm.lcm_bus)
    for name in sorted(used):
        params = s.lcm_buses.get(name)
        if params is None:
            raise ScenarioError(f"{where}: lcm_buses: no bus {name!r} (iiwa_driver.lcm_bus or "
                                f"hardware.ft.lcm.lcm_bus names it; have {', '.join(s.lcm_buses)})")
        try:
            ttl = lcm_url_ttl(params.lcm_url)
        except ValueError as e:
            raise ScenarioError(f"{where}: lcm_buses.{name}.lcm_url: {e}") from None
        if ttl and s.hardware.lcm_scope != "network":
            raise ScenarioError(
                f"{where}: lcm_buses.{name}.lcm_url: ttl={ttl} sends the arm's LCM traffic off "
                "this host; use ttl=0 (or hardware.lcm_scope: network, docs/hardware.md)"
            )


def _check_calibration_file(s: Scenario, where: str) -> None:
    """``hardware.ft.calibration_path`` (relative to the working directory, as the station reads
    it) names a readable, valid calibration: checked before anything is built or written."""
    if not s.hardware.ft.calibration_path:
        return
    try:
        load_calibration(s.hardware.ft, Path.cwd())
    except CalibrationError as e:
        raise ScenarioError(f"{where}: hardware.ft.calibration_path: {e}") from None


def load_scenario(
    filename: str | Path | None = None,
    *,
    scenario_text: str = "{}",
    overrides: typing.Sequence[str] = (),
) -> Scenario:
    """Loads a scenario: defaults, then ``filename`` (YAML), then ``scenario_text`` (YAML), then
    dotted ``key=value`` overrides (``patient.breathing.amplitude_m=0``; values parsed as YAML).

    A bare name such as ``"ci"`` means the shipped ``ci.yaml`` (``drake_us.resources``).
    """
    scenario = Scenario()
    if filename is not None:
        path = Path(filename)
        if not path.suffix and not path.exists():
            path = scenario_dir() / f"{path}.yaml"
        if not path.exists():
            raise ScenarioError(f"scenario file {path} does not exist (shipped scenarios: "
                                f"{', '.join(scenario_names())})")
        scenario = _load(filename=str(path), defaults=scenario, where=str(path))
    if scenario_text.strip() not in ("", "{}"):
        scenario = _load(data=scenario_text, defaults=scenario, where="scenario_text")
    if overrides:
        scenario = _load(data=overrides_to_yaml(overrides), defaults=scenario, where="overrides")
    return validate_scenario(scenario, where=str(filename) if filename else "scenario")


def _load(*, defaults: Scenario, where: str, **kw) -> Scenario:
    # The typed loader asserts (a bare ``AssertionError: [1, 2]``) or fails deep inside when a
    # section is given a scalar or a list: check the shape first, naming the key.
    try:
        if "filename" in kw:
            with open(kw["filename"], encoding="utf-8") as f:
                tree = yaml.safe_load(f)
        else:
            tree = yaml.safe_load(kw["data"])
    except OSError as e:
        raise ScenarioError(f"{where}: cannot be read: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{where}: not UTF-8 text (byte {e.start})") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: not YAML: {' '.join(str(e).split())}") from None
    if tree is not None:
        _check_shape(tree, Scenario, "", where)
    try:
        return yaml_load_typed(schema=Scenario, defaults=defaults, **kw)
    except (RuntimeError, TypeError, ValueError, AssertionError, AttributeError, KeyError,
            yaml.YAMLError) as e:
        raise ScenarioError(f"{where}: {' '.join(str(e).split())}") from None


def _check_shape(node: object, schema: object, key: str, where: str) -> None:
    """Raises ScenarioError where a YAML value is not the kind of node its schema field is (a
    mapping for a section or a dict field, a list for a list field); scalars are the loader's."""
    origin = typing.get_origin(schema)
    if origin is typing.Union:
        args = [a for a in typing.get_args(schema) if a is not type(None)]
        if node is None or len(args) != 1:
            return
        schema, origin = args[0], typing.get_origin(args[0])
    label = key or "the scenario"

    def expected(kind: str) -> ScenarioError:
        got = "a list" if isinstance(node, list) else f"{node!r}"
        return ScenarioError(f"{where}: {label}: expected {kind}, got {got}")

    if dc.is_dataclass(schema) or hasattr(schema, "__fields__"):
        if not isinstance(node, dict):
            raise expected(f"a mapping of {getattr(schema, '__name__', 'fields')} fields")
        if dc.is_dataclass(schema):
            fields = typing.get_type_hints(schema)
        else:
            fields = {f.name: f.type for f in schema.__fields__}
        for k, v in node.items():
            if k in fields:
                _check_shape(v, fields[k], f"{key}.{k}" if key else str(k), where)
    elif origin is dict:
        if not isinstance(node, dict):
            raise expected("a mapping")
        value_type = typing.get_args(schema)[1]
        for k, v in node.items():
            _check_shape(v, value_type, f"{key}.{k}", where)
    elif origin is list and not isinstance(node, list):
        raise expected("a list")


def overrides_to_yaml(overrides: typing.Sequence[str]) -> str:
    """``["a.b=1", "c=[1, 2]"]`` -> the nested YAML mapping ``{a: {b: 1}, c: [1, 2]}``."""
    tree: dict = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ScenarioError(f"override {item!r}: expected key.path=value")
        parts = key.strip().split(".")
        node = tree
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ScenarioError(f"override {item!r}: {p} is set twice")
        try:
            node[parts[-1]] = yaml.safe_load(value)
        except yaml.YAMLError as e:
            raise ScenarioError(f"override {item!r}: value is not YAML: {e}") from None
    return yaml.safe_dump(tree)


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML (round-trips through ``load_scenario(scenario_text=...)``)."""
    return yaml_dump_typed(scenario)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--scenario FILE|NAME``, ``--scenario_text YAML`` and ``--set key=value``."""
    parser.add_argument(
        "--scenario", default="sim",
        help="scenario YAML file, or the name of a shipped one: sim, ci, hardware (default: sim)"
    )
    parser.add_argument(
        "--scenario_text", default="{}", help="YAML snippet merged over the scenario file"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one scenario field, e.g. --set patient.breathing.amplitude_m=0",
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario named by the arguments ``add_scenario_arguments`` added."""
    return load_scenario(args.scenario, scenario_text=args.scenario_text, overrides=args.overrides)
