"""The discrete simulated iiwa driver reproduces Drake's SimIiwaDriver (station.sim_driver)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.manipulation import IiwaDriver, SimIiwaDriver
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Sine

from drake_us.arm import add_arm, make_arm_plant
from drake_us.station.sim_driver import (
    AddDiscreteSimIiwaDriver,
    iiwa_driver_gains,
    plant_pd_gains,
)

Q0 = np.array([0.1, 0.6, -0.1, -1.2, 0.2, 0.9, 0.3])
PORTS = {"position_commanded", "position_measured", "velocity_estimated", "state_estimated",
         "torque_commanded", "torque_measured", "torque_external", "actuation"}


def _arm(discrete: bool, time_step: float = 0.005, mode: str = "position_and_torque",
         implicit_pd: bool = False):
    """The arm alone under gravity, a moving position command and a constant torque."""
    b = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(
        time_step=time_step, discrete_contact_approximation="lagged"), b)
    iiwa, _ = add_arm(plant)
    config = IiwaDriver(control_mode=mode)
    arm_plant = make_arm_plant()
    gains = plant_pd_gains(arm_plant, Q0, config) if implicit_pd else None
    if gains is not None:
        actuators = [plant.get_mutable_joint_actuator(JointActuatorIndex(i))
                     for i in range(plant.num_actuators())]
        for a, kp, kd in zip(actuators, *gains, strict=True):
            a.set_controller_gains(PdControllerGains(p=kp, d=kd))
    plant.Finalize()
    plant.SetDefaultPositions(iiwa, Q0)
    if discrete:
        driver = AddDiscreteSimIiwaDriver(b, plant, iiwa, config, arm_plant, time_step, gains)
    else:
        driver = SimIiwaDriver.AddToBuilder(b, plant, iiwa, config, arm_plant)
    wave = b.AddSystem(Sine(0.05 * np.ones(7), 2.0 * np.ones(7), np.zeros(7), 7))
    offset = b.AddSystem(ConstantVectorSource(Q0))
    from pydrake.systems.primitives import Adder

    add = b.AddSystem(Adder(2, 7))
    b.Connect(wave.get_output_port(0), add.get_input_port(0))
    b.Connect(offset.get_output_port(), add.get_input_port(1))
    b.Connect(add.get_output_port(), driver.GetInputPort("position"))
    if driver.HasInputPort("torque"):
        tau = b.AddSystem(ConstantVectorSource(np.array([0.5, -1.0, 0.2, 0.8, 0.0, 0.1, 0.0])))
        b.Connect(tau.get_output_port(), driver.GetInputPort("torque"))
    diagram = b.Build()
    return diagram, plant, driver


def _run(discrete: bool, **kw):
    diagram, plant, driver = _arm(discrete, **kw)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    out = []
    for t in np.arange(0.1, 1.5001, 0.1):
        try:
            sim.AdvanceTo(t)
        except RuntimeError:  # diverged
            break
        dc = driver.GetMyContextFromRoot(ctx)
        out.append(np.concatenate([plant.GetOutputPort("state").Eval(
            plant.GetMyContextFromRoot(ctx)),
            driver.GetOutputPort("torque_commanded").Eval(dc)]))
    return np.array(out), ctx.num_continuous_states(), driver


@pytest.mark.parametrize("mode", ["position_and_torque", "position_only"])
def test_discrete_driver_reproduces_sim_iiwa_driver(mode):
    new, n_new, driver = _run(True, mode=mode)
    old, n_old, _ = _run(False, mode=mode)
    assert n_old == 14 and n_new == 0  # the point: no continuous state left
    assert PORTS <= {driver.get_output_port(i).get_name()
                     for i in range(driver.num_output_ports())}
    assert driver.HasInputPort("torque") == (mode == "position_and_torque")
    # the arm's trajectory agrees to rounding; the command moved the arm by ~0.05 rad
    assert np.ptp(old[:, 0]) > 0.03
    # (the integral term's sample timing: differences of ~1e-5 of the motion)
    np.testing.assert_allclose(new[:, :7], old[:, :7], atol=1e-6)
    np.testing.assert_allclose(new[:, 7:14], old[:, 7:14], atol=5e-6)
    np.testing.assert_allclose(new[:, 14:], old[:, 14:], atol=1e-4)


def test_driver_gains_follow_the_config():
    kp, ki, kd = iiwa_driver_gains(IiwaDriver())
    np.testing.assert_array_equal(kp, [2000, 1500, 1500, 1500, 1500, 500, 500])
    np.testing.assert_allclose(kd, 2 * np.sqrt(kp))
    np.testing.assert_array_equal(ki, np.ones(7))
    kp, _, _ = iiwa_driver_gains(IiwaDriver(desired_kp_gains=np.full(7, 100.0)))
    np.testing.assert_array_equal(kp, np.full(7, 100.0))
    with pytest.raises(ValueError, match="desired_kp_gains"):
        iiwa_driver_gains(IiwaDriver(desired_kp_gains=np.ones(3)))


def test_implicit_pd_keeps_the_arm_loop_stable_at_long_steps():
    """At a 20 ms step the explicit law diverges (kd h = 1.8); with the PD part in the plant's
    actuators (solved implicitly) the arm follows the command, with some lag (the implicit
    PD's numerical damping: tracking error ~30 % of the 0.05 rad command at 5-10 ms steps,
    where the explicit law tracks to 1-2 %)."""
    reference, _, _ = _run(True, time_step=0.001)
    explicit, _, _ = _run(True, time_step=0.02)
    implicit, _, _ = _run(True, time_step=0.02, implicit_pd=True)
    n = len(reference)
    assert len(explicit) < n or np.abs(explicit[:, :7] - reference[:len(explicit), :7]).max() > 0.3
    assert len(implicit) == n
    assert np.abs(implicit[:, :7] - reference[:, :7]).max() < 0.1
    tracked, _, _ = _run(True, time_step=0.01, implicit_pd=True)
    assert np.abs(tracked[:, :7] - reference[:, :7]).max() < 0.05


def test_implicit_pd_actuation_plus_pd_part_is_the_law_torque():
    diagram, plant, driver = _arm(True, time_step=0.01, implicit_pd=True)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.3)
    dc = driver.GetMyContextFromRoot(sim.get_context())
    x = plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(sim.get_context()))
    xd = driver.GetOutputPort("desired_state").Eval(dc)
    kp, kd = plant_pd_gains(make_arm_plant(), Q0, IiwaDriver())
    pd = kp * (xd[:7] - x[:7]) + kd * (xd[7:] - x[7:])
    tau = driver.GetOutputPort("torque_commanded").Eval(dc)
    assert np.abs(pd).max() > 1e-3
    np.testing.assert_allclose(driver.GetOutputPort("actuation").Eval(dc) + pd, tau, atol=1e-9)
