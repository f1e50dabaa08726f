"""ScanController (supervisor + target filter + MPC as a LeafSystem), driven tick by tick.

The arm is the project's iiwa 14 + probe holder, closed through ``KinematicContactSim`` (joint
command tracking, a flat spring skin, F/T in T) outside Drake: each test fixes the system's
inputs from the kinematic plant, advances the system's own simulator by one control period, and
applies the command. Fault inputs (stale age, over-force, NaN) are injected on the ports.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_us.control import Fault, Phase, SupervisorConfig
from drake_us.control.targets import TargetFilterConfig
from drake_us.geometry import quat_from_axis_angle, quat_geodesic_deg
from drake_us.station import make_arm_plant, solve_start_pose
from drake_us.systems.controller import DIAGNOSTICS, ScanController, ScanControllerConfig
from tests import control_fixtures as ctl_testing
from tests.control_fixtures import KinematicContactSim

#: A scan frame like the station's: x_S = +y_W, y_S = +x_W, z_S = -z_W (into a patient below).
X_WS = RigidTransform(RotationMatrix(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])),
                      [0.58, 0.0, 0.12])
SUP = SupervisorConfig(align_duration=0.5)


@pytest.fixture(scope="module")
def arm():
    plant = make_arm_plant()
    return ctl_testing.TestArm(plant, plant.CreateDefaultContext(),
                               plant.GetModelInstanceByName("iiwa14"),
                               plant.GetFrameByName("probe_face"), X_WS)


@pytest.fixture(scope="module")
def q_start(arm):
    q, ok = solve_start_pose(arm.plant, X_WS.multiply(RigidTransform([0, 0, -0.002])))
    assert ok
    return q


class Loop:
    """The controller system against the kinematic contact plant, one tick per ``step``."""

    def __init__(self, arm, q0, config=None, stiffness=1500.0):
        self.cfg = config or ScanControllerConfig(supervisor=SUP)
        self.sys = ScanController(arm.plant, X_WS, q0, self.cfg)
        self.plant = KinematicContactSim(arm, q0, stiffness=stiffness, damping=10.0,
                                         period=self.cfg.period_s, noise_std=0.02)
        self.sim = Simulator(self.sys)
        self.ctx = self.sim.get_mutable_context()
        self.target_q = np.array([1.0, 0, 0, 0])
        self.target_fz = 8.0
        self.wrench_override = None
        self.fix("wrench_age_s", [0.0])
        self.w = self.plant.measure()
        self.log = {k: [] for k in ("phase", "fault", "fz", "tfz", "quat", "tq", "q_cmd")}

    def fix(self, name, value):
        self.sys.GetInputPort(name).FixValue(self.ctx, np.asarray(value, dtype=float))

    def out(self, name):
        return np.asarray(self.sys.GetOutputPort(name).Eval(self.ctx)).copy()

    def step(self, n=1):
        for _ in range(n):
            t = self.ctx.get_time()
            w = self.w if self.wrench_override is None else self.wrench_override
            self.fix("position_measured", self.plant.q)
            self.fix("velocity_estimated", self.plant.v)
            self.fix("wrench_T", w)
            self.fix("q_SP_target", self.target_q)
            self.fix("fz_target", [self.target_fz])
            self.fix("target_stamp_s", [t])
            self.sim.AdvanceTo(t + self.cfg.period_s)
            q_cmd = self.out("iiwa_position")
            _, _, self.w = self.plant.step(q_cmd)
            X = self.plant.probe_pose_S()
            from drake_us.geometry import from_drake_rotation

            self.log["phase"].append(int(self.out("phase")[0]))
            self.log["fault"].append(int(self.out("fault")[0]))
            self.log["fz"].append(self.plant.force_S[2])
            self.log["tfz"].append(float(self.out("target_fz")[0]))
            self.log["quat"].append(from_drake_rotation(X.rotation()))
            self.log["tq"].append(self.out("target_q_SP"))
            self.log["q_cmd"].append(q_cmd)
        return self

    def phase(self):
        return Phase(int(self.out("phase")[0]))


def test_phases_and_tracking(arm, q_start):
    loop = Loop(arm, q_start)
    target = quat_from_axis_angle(np.array([1.0, 0.3, 0.0]), np.radians(8.0))
    loop.target_q = target
    loop.step(60)
    assert loop.phase() == Phase.ALIGN  # contact found during approach
    loop.step(80)
    assert loop.phase() == Phase.SCAN
    loop.step(400)
    ph = np.array(loop.log["phase"])
    assert set(ph) == {Phase.APPROACH, Phase.ALIGN, Phase.SCAN}
    assert np.all(np.diff(ph) >= 0)  # phases only advance
    fz, tfz = np.array(loop.log["fz"]), np.array(loop.log["tfz"])
    assert abs(fz[-50:].mean() - 8.0) < 0.3
    assert np.sqrt(np.mean((fz[-300:] - tfz[-300:]) ** 2)) < 0.5
    assert quat_geodesic_deg(loop.log["quat"][-1], target) < 0.5
    assert fz.max() < 25.0
    diag = loop.out("diagnostics")
    assert diag[DIAGNOSTICS.index("status")] == 0
    assert len(loop.sys.events) == 2 and loop.sys.events[-1].to_phase == Phase.SCAN


def test_target_filter_rate_limits_the_policy(arm, q_start):
    cfg = ScanControllerConfig(supervisor=SUP, target_filter=TargetFilterConfig(
        max_force_rate=2.0, max_orientation_rate=0.2))
    loop = Loop(arm, q_start, cfg)
    loop.step(140)
    assert loop.phase() == Phase.SCAN
    loop.target_fz = 15.0  # a 10 N step from the align force
    loop.target_q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(20.0))
    loop.step(150)
    ph = np.array(loop.log["phase"])
    tfz = np.array(loop.log["tfz"])[ph == Phase.SCAN]
    tq = np.array(loop.log["tq"])[ph == Phase.SCAN]
    assert np.max(np.abs(np.diff(tfz))) <= 2.0 * 0.01 + 1e-9
    step_deg = quat_geodesic_deg(tq[1:], tq[:-1])
    assert np.max(step_deg) <= np.degrees(0.2 * 0.01) + 1e-6
    assert tfz[-1] < 15.0 - 5.0  # still ramping after 1.5 s at 2 N/s from 5 N


def test_over_force_retracts(arm, q_start):
    loop = Loop(arm, q_start)
    loop.step(200)
    assert loop.phase() == Phase.SCAN
    w = loop.w.copy()
    w[2] = 30.0
    loop.wrench_override = w
    loop.step(1)
    assert loop.phase() == Phase.RETRACT
    assert Fault(int(loop.out("fault")[0])) == Fault.OVER_FORCE
    assert loop.out("diagnostics")[DIAGNOSTICS.index("velocity_mode")] == 1.0
    loop.wrench_override = None
    loop.step(100)
    fz = np.array(loop.log["fz"])
    assert fz[-1] < 0.5 and fz.max() < 25.0  # backed off the patient
    assert loop.phase() in (Phase.RETRACT, Phase.DONE)


def test_stale_ft_holds_then_retracts(arm, q_start):
    loop = Loop(arm, q_start)
    loop.step(200)
    assert loop.phase() == Phase.SCAN
    f_before = loop.log["fz"][-1]
    loop.fix("wrench_age_s", [0.2])
    loop.step(1)
    assert loop.phase() == Phase.HOLD
    assert Fault(int(loop.out("fault")[0])) == Fault.STALE_FT
    loop.step(30)
    fz = np.array(loop.log["fz"][-30:])
    assert loop.phase() == Phase.HOLD and np.all(fz <= f_before + 0.5)  # holding: no push
    loop.step(30)
    assert loop.phase() == Phase.RETRACT  # after hold_duration (0.5 s)
    assert loop.sys.events[-1].fault == Fault.STALE_FT


def test_stale_image_and_nan_policy_hold(arm, q_start):
    # An image stamp 0.5 s old (the video stopped): HOLD.
    stale = Loop(arm, q_start)
    stale.step(200)
    assert stale.phase() == Phase.SCAN
    t = stale.ctx.get_time()
    stale.fix("target_stamp_s", [t - 0.5])
    stale.fix("position_measured", stale.plant.q)
    stale.sim.AdvanceTo(t + 0.01)
    assert stale.phase() == Phase.HOLD
    assert Fault(int(stale.out("fault")[0])) == Fault.STALE_IMAGE
    # A NaN policy target: HOLD, the command stays finite.
    loop = Loop(arm, q_start)
    loop.step(200)
    loop.target_q = np.array([np.nan, 0, 0, 0])
    loop.step(5)
    assert loop.phase() == Phase.HOLD
    assert Fault(int(loop.out("fault")[0])) == Fault.NON_FINITE
    assert np.all(np.isfinite(loop.out("iiwa_position")))
    assert np.all(np.isfinite(loop.out("commanded_pose_S")))


def test_state_lives_in_the_context(arm, q_start):
    """Restoring a saved context reproduces the commands exactly; a new context starts over."""
    loop = Loop(arm, q_start)
    loop.plant.noise_std = 0.0
    loop.step(120)
    saved = loop.ctx.Clone()
    plant_q, plant_v, plant_w = loop.plant.q.copy(), loop.plant.v.copy(), loop.w.copy()
    plant_prev = loop.plant._prev_depth
    loop.step(40)
    first = np.array(loop.log["q_cmd"][-40:])
    # Replay from the saved context with the same plant state.
    loop.ctx.SetTimeStateAndParametersFrom(saved)
    loop.plant.q, loop.plant.v, loop.w = plant_q, plant_v, plant_w
    loop.plant._q_track = plant_q.copy()
    loop.plant._prev_depth = plant_prev
    loop.sim.Initialize()
    loop.step(40)
    second = np.array(loop.log["q_cmd"][-40:])
    np.testing.assert_array_equal(first, second)
    assert np.ptp(first, axis=0).max() > 1e-4  # the arm was moving: a real replay
    fresh = loop.sys.CreateDefaultContext()
    assert Phase(int(loop.sys.GetOutputPort("phase").Eval(fresh)[0])) == Phase.APPROACH
    np.testing.assert_allclose(loop.sys.GetOutputPort("iiwa_position").Eval(fresh), q_start)


def test_config_checks():
    from drake_us.control import SupervisorConfig

    with pytest.raises(ValueError, match="offset_s"):
        ScanControllerConfig(period_s=0.02, offset_s=0.03)
    with pytest.raises(ValueError, match="force_margin"):
        ScanControllerConfig(supervisor=SupervisorConfig(force_limit=8.0, force_margin=8.0,
                                                         align_force=1.0, contact_force=0.8,
                                                         approach_force=0.9))


def test_force_limit_and_period_have_one_home(arm, q_start):
    """The MPC's force cap and period are the supervisor's limit and the controller's period."""
    from drake_us.control import SupervisorConfig

    cfg = ScanControllerConfig(period_s=0.02, supervisor=SupervisorConfig(force_limit=20.0))
    ctl = ScanController(arm.plant, X_WS, q_start, cfg)
    assert ctl.mpc.force_limit == 20.0 and ctl.mpc.force_cap == 20.0 - cfg.supervisor.force_margin
    assert ctl.mpc.period == 0.02 and ctl.mpc.h[0] == 0.02


def test_start_orientation_is_held_while_approaching_and_aligning(arm, q_start):
    """An episode from another placement: APPROACH and ALIGN hold that orientation, not vertical."""
    from drake_us.control.scan_tick import ScanControllerCore, TickInputs

    q_tilt = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(10.0))
    core = ScanControllerCore(arm.plant, X_WS, q_start, ScanControllerConfig(), q_SP_start=q_tilt)
    x = core.initial_state()
    inp = TickInputs(t=0.01, q=q_start, v=np.zeros(7), wrench_T=np.zeros(6),
                     q_SP_target=[1.0, 0, 0, 0], fz_target=5.0, target_stamp_s=0.0)
    x, _ = core.tick(x, inp)
    assert core.phase(x) == Phase.APPROACH
    np.testing.assert_allclose(x[core.layout["tq"]], q_tilt, atol=1e-12)
    pressed = TickInputs(t=0.02, q=q_start, v=np.zeros(7), wrench_T=[0, 0, 4.0, 0, 0, 0],
                         q_SP_target=[1.0, 0, 0, 0], fz_target=5.0, target_stamp_s=0.0)
    x, event = core.tick(x, pressed)
    assert core.phase(x) == Phase.ALIGN and event is not None
    np.testing.assert_allclose(x[core.layout["tq"]], q_tilt, atol=1e-12)
    # the vertical default is unchanged
    plain = ScanControllerCore(arm.plant, X_WS, q_start, ScanControllerConfig())
    np.testing.assert_array_equal(plain.initial_state()[plain.layout["tq"]], [1.0, 0, 0, 0])


def test_outputs_are_the_state_vector_slices(arm, q_start):
    """Each output (a state group of its own, served by Drake) equals its slice of the
    controller's state vector after every tick, in every phase, and before the first."""
    loop = Loop(arm, q_start)
    sl = loop.sys._sl
    s0 = sl["sup"].start
    ports = {"iiwa_position": sl["q_cmd"], "iiwa_feedforward_torque": sl["tau"],
             "phase": slice(s0, s0 + 1), "fault": slice(s0 + 1, s0 + 2),
             "target_q_SP": sl["tq"], "target_fz": sl["tfz"], "commanded_pose_S": sl["pose"],
             "diagnostics": sl["diag"]}
    seen = set()
    for i in range(160):
        if i:
            loop.step()
        x = loop.ctx.get_discrete_state(loop.sys._state).get_value()
        for name, s in ports.items():
            np.testing.assert_array_equal(loop.out(name), x[s], err_msg=name)
        seen.add(loop.phase())
    assert {Phase.APPROACH, Phase.ALIGN, Phase.SCAN} <= seen
    assert np.abs(loop.out("iiwa_feedforward_torque")).max() > 0  # a pressing command
