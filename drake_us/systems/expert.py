"""The synthetic sonographer as a Drake system: the expert that drives the station in closed loop.

``ExpertSonographerSystem`` reads the station's label map (as the data-set sonographer reads the
screen) and runs the data set's own decision logic, ``drake_us.demos.strategy.strategy_step``,
at the image rate; the controller is its hand. Its outputs are those of
``drake_us.systems.skills.SkillPolicySystem``, so it takes the skill policy's place in front of
the ``ScanController``::

    labels (abstract ImageLabel16I 224×224) ──▶ ┌────────────────────────┐ ──▶ q_SP_target (4)
    probe_pose_S (7; optional) ───────────────▶ │ ExpertSonographerSystem │ ──▶ wrench_target (6)
    controller_phase (1; optional) ───────────▶ │                        │ ──▶ w_target (10)
    image_age_s (1; optional) ────────────────▶ └────────────────────────┘ ──▶ stable, valid,
                                                  log_likelihood, component, image_stamp_s (1),
                                                  w_predicted (10, = w_target),
                                                  expert_phase (1: demos.strategy.Phase)

* ``controller_phase``: the supervisor's phase (``drake_us.control.Phase``). The expert aligns
  (its ALIGN, targets unchanged) until it reads SCAN, then examines. Unconnected: it examines
  after ``habits.align_T`` frames.
* ``probe_pose_S``: the measured probe pose in S (w, x, y, z, px, py, pz). When the examination
  starts the expert takes its angles from it (so it starts where the probe is, e.g. from a
  placement) and its search fans around the measured tilt; the long-axis search remembers the
  measured yaw of the largest view (the controller's target filter lags the command). Unconnected:
  the commanded angles stand in for both.
* ``wrench_target`` is ``(0, 0, f_cmd, 0, 0, 0)`` (N); ``stable`` is 1, ``component`` -1 and
  ``log_likelihood`` NaN (no model). ``habits.total_T`` is the examination's planned length in
  frames from the scan start (it times the optional short-axis turn).

State (discrete): ``[strategy (demos.strategy.STATE_SIZE), exam frame, image_stamp_s, valid,
count, w (10)]``. The search's small yaw jitter is drawn from ``default_rng([seed, count])``: the
context holds everything, and a context reproduces its run.

``AddExpertScanController(builder, station, ...)`` wires expert → controller onto a simulated
station (as ``AddSkillScanController`` wires encoder → policy → controller).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem, System
from pydrake.systems.primitives import Demultiplexer
from pydrake.systems.sensors import ImageLabel16I

from drake_us.anatomy.tissues import KIDNEY_LABELS
from drake_us.control import Phase as ControllerPhase
from drake_us.demos.sonographer import SonographerConfig
from drake_us.demos.strategy import (
    STATE_SIZE,
    Habits,
    Phase,
    StrategyState,
    initial_state,
    orientation_angles,
    sample_habits,
    strategy_step,
    view_stats,
)
from drake_us.geometry import quat_canonical
from drake_us.systems.controller import ScanController, ScanControllerConfig
from drake_us.systems.scan import AddScanController, station_image_period

IMAGE_SIZE = 224
#: The supervisor's SCAN phase.
CONTROLLER_SCAN = int(ControllerPhase.SCAN)
W_DIM = 10

# State layout after the strategy's entries.
_EXAM_T, _STAMP, _VALID, _COUNT = range(STATE_SIZE, STATE_SIZE + 4)
_W = slice(STATE_SIZE + 4, STATE_SIZE + 4 + W_DIM)
_SIZE = STATE_SIZE + 4 + W_DIM


#: s of the expert's fan-centring scan (``SonographerConfig.fan_centre_s``): the closed-loop
#: expert fans through the kidney to its central plane before it sweeps (docs/examination.md).
EXPERT_FAN_CENTRE_S = 5.0


def expert_habits(bmi: float, seed: int = 0, scan_duration_s: float = 60.0,
                  config: SonographerConfig | None = None, **overrides) -> Habits:
    """Habits of the expert: drawn as a demonstration's (``sample_habits``) from ``seed``, with
    ``total_T`` the scan's planned frames and any field replaced by ``overrides`` (e.g.
    ``short_axis=True``). Frame counts are at ``config.rate_hz`` (10 Hz): run the expert at that
    image rate."""
    cfg = config or SonographerConfig(fan_centre_s=EXPERT_FAN_CENTRE_S)
    if not (np.isfinite(scan_duration_s) and scan_duration_s > 0):
        raise ValueError(f"expert_habits: scan_duration_s must be > 0, got {scan_duration_s}")
    h = sample_habits(cfg, np.random.default_rng(int(seed)), float(bmi), float(scan_duration_s))
    h = replace(h, total_T=int(round(scan_duration_s * cfg.rate_hz)))
    return replace(h, **overrides) if overrides else h


def _labels_array(value) -> np.ndarray:
    a = np.asarray(getattr(value, "data", value))
    if a.ndim == 3:
        a = a[:, :, 0]
    if a.shape != (IMAGE_SIZE, IMAGE_SIZE):
        raise ValueError(f"ExpertSonographerSystem: labels are {a.shape}, expected (224, 224)")
    return a


class ExpertSonographerSystem(LeafSystem):
    """The synthetic sonographer's strategy as a periodic system (see the module docstring).

    Args:
      habits: the sonographer's habits (``expert_habits``); its frame counts are in periods.
      period_s: sample period (s), the image period (0.1 s for 10 Hz).
      offset_s: first sample (s); after the probe renders (default 4 ms, the skill policy's).
      seed: seed of the search's yaw jitter.
      kidney_labels: the label ids that are kidney (``drake_us.anatomy.KIDNEY_LABELS``).
      search_dir: +1/-1, which way the search fans first.
    """

    def __init__(self, habits: Habits, period_s: float = 0.1, offset_s: float = 0.004,
                 seed: int = 0, kidney_labels=KIDNEY_LABELS, search_dir: float = 1.0) -> None:
        super().__init__()
        if not (period_s > 0 and offset_s >= 0):
            raise ValueError(f"ExpertSonographerSystem: period_s {period_s} must be > 0, "
                             f"offset_s {offset_s} >= 0")
        if search_dir not in (1.0, -1.0):
            raise ValueError(f"ExpertSonographerSystem: search_dir must be +1 or -1, got "
                             f"{search_dir}")
        self.habits = habits
        self.period_s = float(period_s)
        self.seed = int(seed)
        self.kidney_labels = np.asarray([int(k) for k in kidney_labels])
        self.step_times_s: list[float] = []
        #: The strategy's phase after each tick (a log, like ``step_times_s``; never read back).
        self.phase_log: list[int] = []
        s0 = initial_state(habits, search_dir=search_dir)
        x0 = np.zeros(_SIZE)
        x0[:STATE_SIZE] = s0.to_vector()
        x0[_STAMP] = np.nan
        x0[_W] = np.concatenate([s0.q_SP, [0, 0, s0.f_cmd, 0, 0, 0]])
        self._labels = self.DeclareAbstractInputPort(
            "labels", AbstractValue.Make(ImageLabel16I(IMAGE_SIZE, IMAGE_SIZE)))
        self._pose = self.DeclareVectorInputPort("probe_pose_S", 7)
        self._phase_in = self.DeclareVectorInputPort("controller_phase", 1)
        self._age = self.DeclareVectorInputPort("image_age_s", 1)
        self._state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        deps = {self.xd_ticket()}
        self._const = {"stable": 1.0, "log_likelihood": np.nan, "component": -1.0}
        w = _W.start
        for name, a, b in (("q_SP_target", w, w + 4), ("wrench_target", w + 4, _W.stop),
                           ("w_target", w, _W.stop), ("w_predicted", w, _W.stop),
                           ("image_stamp_s", _STAMP, _STAMP + 1),
                           ("valid", _VALID, _VALID + 1), ("expert_phase", 0, 1)):
            self.DeclareVectorOutputPort(name, b - a,
                                         lambda c, o, a=a, b=b: self._out(c, o, a, b),
                                         prerequisites_of_calc=deps)
        for name, value in self._const.items():
            self.DeclareVectorOutputPort(name, 1, lambda c, o, v=value: o.SetFromVector([v]),
                                         prerequisites_of_calc={self.nothing_ticket()})

    # ------------------------------------------------------------------ helpers
    def strategy_state(self, context) -> StrategyState:
        """The strategy's state in ``context`` (this system's context)."""
        x = context.get_discrete_state(self._state).get_value()
        return StrategyState.from_vector(x[:STATE_SIZE])

    def _out(self, context, output: BasicVector, a: int, b: int) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])

    # ------------------------------------------------------------------ tick
    def _update(self, context, discrete_state) -> None:
        t0 = time.perf_counter()
        h = self.habits
        x = context.get_discrete_state(self._state).get_value().copy()
        s = StrategyState.from_vector(x[:STATE_SIZE])
        labels = _labels_array(self._labels.Eval(context))
        view = view_stats(labels, self.kidney_labels)
        q_meas = None
        if self._pose.HasValue(context):
            q = np.asarray(self._pose.Eval(context)[:4], dtype=np.float64)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-9:
                q_meas = q / np.linalg.norm(q)
        if self._phase_in.HasValue(context):
            align_done = int(round(float(self._phase_in.Eval(context)[0]))) == CONTROLLER_SCAN
        else:
            align_done = x[_COUNT] >= h.align_T
        rendered_yaw = rendered_fan = None
        if q_meas is not None:
            yaw_m, fan_m, rock_m = orientation_angles(q_meas)
            rendered_yaw, rendered_fan = yaw_m, fan_m
            if s.phase == Phase.ALIGN and align_done:
                # Examine from where the probe is: its angles, the search around its tilt.
                s = replace(s, yaw=yaw_m, fan=fan_m, rock=rock_m, fan_centre=fan_m)
        exam_t = int(x[_EXAM_T])
        if s.phase != Phase.ALIGN or align_done:
            rng = np.random.default_rng([self.seed, int(x[_COUNT])])
            s = strategy_step(s, view, exam_t, align_done, h, self.period_s, rng, rendered_yaw,
                              rendered_fan)
            exam_t += 1
        x[:STATE_SIZE] = s.to_vector()
        x[_EXAM_T] = exam_t
        age = float(self._age.Eval(context)[0]) if self._age.HasValue(context) else 0.0
        x[_STAMP] = context.get_time() - age
        x[_VALID] = 1.0
        x[_COUNT] += 1.0
        x[_W] = np.concatenate([quat_canonical(s.q_SP), [0.0, 0.0, s.f_cmd, 0.0, 0.0, 0.0]])
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
        self.phase_log.append(int(s.phase))
        self.step_times_s.append(time.perf_counter() - t0)


# --------------------------------------------------------------------------- wiring


@dataclass
class ExpertScanSystems:
    """What ``AddExpertScanController`` added. ``policy`` is the expert (the name the scan
    loggers look for); there is no encoder."""

    policy: ExpertSonographerSystem
    controller: ScanController
    fz_target: Demultiplexer
    encoder: object | None = None

    @property
    def expert(self) -> ExpertSonographerSystem:
        return self.policy


def AddExpertScanController(
    builder: DiagramBuilder,
    station: System,
    habits: Habits,
    *,
    controller_config: ScanControllerConfig | None = None,
    image_period_s: float | None = None,
    offset_s: float = 0.004,
    seed: int = 0,
    arm_plant=None,
    X_WS=None,
    q_initial=None,
    q_SP_start=None,
    prefix: str = "",
) -> ExpertScanSystems:
    """Adds expert → controller and connects them to a simulated ``station``.

    The station must have ``ultrasound.labels`` (the simulator's ground truth: the expert is a
    simulation-only upper bound), ``iiwa.position_measured``, ``iiwa.velocity_estimated``,
    ``ft.wrench_T``, ``probe.pose_S`` and ``iiwa.position``; ``iiwa.feedforward_torque``,
    ``probe.commanded_pose_S``, ``ultrasound.age_s`` and ``ft.age_s`` are connected when present.
    The controller's ``phase`` goes back to the expert's ``controller_phase``.

    Args:
      habits: ``expert_habits(bmi, seed, scan_duration_s)`` of the volunteer.
      controller_config: the ``ScanController``'s (default ``ScanControllerConfig()``).
      image_period_s: default: the station's ``ultrasound_probe`` rate, else 0.1 s.
      offset_s: the expert samples this long after each image (s).
      seed: the expert's jitter seed. arm_plant, X_WS, q_initial, q_SP_start, prefix: as for
        ``drake_us.systems.scan.AddScanController`` (the same wiring as the learned skill's).
    """
    for name in ("ultrasound.labels", "probe.pose_S"):
        if not station.HasOutputPort(name):
            raise ValueError(f"AddExpertScanController: the station has no {name} output (the "
                             "expert needs the simulator's ground truth)")
    try:
        period = station_image_period(station, image_period_s)
    except ValueError as e:
        raise ValueError(f"AddExpertScanController: {e}") from None
    expert = builder.AddSystem(ExpertSonographerSystem(habits, period, offset_s, seed))
    expert.set_name(f"{prefix}expert_sonographer")
    try:
        ctl, demux = AddScanController(
            builder, station, expert, controller=controller_config, arm_plant=arm_plant,
            X_WS=X_WS, q_initial=q_initial, q_SP_start=q_SP_start, prefix=prefix)
    except ValueError as e:
        raise ValueError(f"AddExpertScanController: {e}") from None
    builder.Connect(station.GetOutputPort("ultrasound.labels"), expert.GetInputPort("labels"))
    builder.Connect(station.GetOutputPort("probe.pose_S"), expert.GetInputPort("probe_pose_S"))
    builder.Connect(ctl.GetOutputPort("phase"), expert.GetInputPort("controller_phase"))
    if station.HasOutputPort("ultrasound.age_s"):
        builder.Connect(station.GetOutputPort("ultrasound.age_s"),
                        expert.GetInputPort("image_age_s"))
    return ExpertScanSystems(expert, ctl, demux)
