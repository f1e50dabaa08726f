"""The simulated iiwa driver without continuous state: Drake's ``SimIiwaDriver``, discrete.

Drake's ``SimIiwaDriver`` (``drake/manipulation/kuka_iiwa/sim_iiwa_driver.cc``) carries 14
continuous states: the integral term of its ``InverseDynamicsController`` (a ``PidController``,
ki = 1) and the ``FirstOrderLowPassFilter`` on the external joint torques. On a discrete plant
they are the diagram's only continuous states, and they make the ``Simulator`` run its RK3
integrator with error control between every pair of discrete events (200–300 integration
intervals per simulated second here): 13 % of the closed-loop scan's CPU time
(docs/benchmarks.md, 2026-12-22).

``DiscreteSimIiwaDriver`` is the same diagram built from Drake's discrete primitives with the same
port names, gains and limits:

* the velocity interpolation (``StateInterpolatorWithDiscreteDerivative`` at the driver's
  ``lcm_status_period``), as Drake's;
* the PID law of ``InverseDynamicsController`` as a ``MatrixGain`` on [x_d, x, z]:
  v̇_d = kp (q_d − q) + kd (v_d − v) + ki z, with kp the driver's ``desired_kp_gains`` (default
  Drake's FRI values 2000, 1500, 1500, 1500, 1500, 500, 500), kd = 2 √kp, ki = 1;
* the integral z of q_d − q as a ``DiscreteTimeIntegrator`` at the plant's step h (q and q_d are
  held between the plant's and the interpolator's updates, so the integral is exact at the
  sample instants, as the continuous integral of a piecewise-constant signal);
* ``InverseDynamics`` (τ = M v̇_d + C v − τ_g of the arm+holder model), the feed-forward
  ``torque`` input added, the ``Saturation`` at the effort limits and B⁻¹, as Drake's;
* the external-torque filter as its exact zero-order-hold discretisation at the plant's step
  (x⁺ = a x + (1 − a) u, a = exp(−h/τ)), the generalized contact forces being held between the
  plant's steps.

``tests/test_sim_driver.py`` checks that it reproduces ``SimIiwaDriver``'s arm trajectory.

With ``plant_pd_gains`` (Kp, Kd; the scenario's ``arm_implicit_pd``, ``plant_pd_gains``) the
plant's PD-controlled actuators apply Kp (q_d − q) + Kd (v_d − v) and the driver's actuation is the
law's torque less that part at the present state: the torque at the present state is unchanged,
but the PD part is solved implicitly (at the next step's state) by the SAP-family solvers, as
stiff contact is, so the arm's position loop stays stable and damped at longer plant steps. The
plant clamps the sum to the effort limits (the driver's ``torque_commanded`` output stays the
law's clamped torque at the present state).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.manipulation import IiwaDriver
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    Demultiplexer,
    DiscreteTimeIntegrator,
    LinearSystem,
    MatrixGain,
    Multiplexer,
    PassThrough,
    Saturation,
    SparseMatrixGain,
    StateInterpolatorWithDiscreteDerivative,
)

__all__ = ["DiscreteSimIiwaDriver", "AddDiscreteSimIiwaDriver", "iiwa_driver_gains",
           "plant_pd_gains"]

#: Drake's default position gains of the simulated iiwa driver (from the FRI driver), 1/s².
DEFAULT_KP = (2000.0, 1500.0, 1500.0, 1500.0, 1500.0, 500.0, 500.0)
#: The integral gain of Drake's simulated driver's PID law (1/s³).
KI = 1.0


def iiwa_driver_gains(config: IiwaDriver, n: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kp, ki, kd) of the driver's PID law on acceleration, as Drake's ``SimIiwaDriver``."""
    kp = np.asarray(config.desired_kp_gains if config.desired_kp_gains is not None
                    else DEFAULT_KP, dtype=float)
    if kp.shape != (n,):
        raise ValueError(f"iiwa_driver.desired_kp_gains: {n} values, got {kp.shape}")
    return kp, np.full(n, KI), 2.0 * np.sqrt(kp)


def plant_pd_gains(controller_plant: MultibodyPlant, q0: np.ndarray,
                   config: IiwaDriver) -> tuple[np.ndarray, np.ndarray]:
    """(Kp, Kd) of the plant's PD actuators (N·m/rad, N·m·s/rad): the driver's kp, kd scaled by
    the diagonal of the arm+holder's mass matrix at ``q0``."""
    ctx = controller_plant.CreateDefaultContext()
    controller_plant.SetPositions(ctx, np.asarray(q0, dtype=float))
    m = np.diag(controller_plant.CalcMassMatrix(ctx)).copy()
    kp, _, kd = iiwa_driver_gains(config, controller_plant.num_positions())
    return kp * m, kd * m


def _law_rows(kp: np.ndarray, kd: np.ndarray, ki: np.ndarray) -> np.ndarray:
    """The PID law's matrix on [x_d (2n), x (2n), z (n)]: kp (q_d − q) + kd (v_d − v) + ki z."""
    return np.hstack([np.diag(kp), np.diag(kd), -np.diag(kp), -np.diag(kd), np.diag(ki)])


class DiscreteSimIiwaDriver(Diagram):
    """``SimIiwaDriver``'s ports and law, discrete (see the module docstring).

    Inputs ``state`` (14), ``generalized_contact_forces`` (7), ``position`` (7; position modes),
    ``torque`` (7; torque modes). Outputs ``actuation``, ``position_commanded``,
    ``position_measured``, ``velocity_estimated``, ``state_estimated``, ``velocity_commanded``
    (position modes), ``torque_commanded``, ``torque_measured``, ``torque_external``; with
    ``plant_pd_gains`` also ``desired_state`` (14: q_d, v_d) for the plant's desired-state input.
    """

    def __init__(self, config: IiwaDriver, controller_plant: MultibodyPlant, time_step: float,
                 plant_pd_gains: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__()
        if not time_step > 0:
            raise ValueError(f"DiscreteSimIiwaDriver: time_step must be > 0, got {time_step}")
        mode = config.control_mode
        position = mode in ("position_only", "position_and_torque")
        torque = mode in ("torque_only", "position_and_torque")
        if not position:
            raise ValueError(f"DiscreteSimIiwaDriver: control_mode {mode!r} is not supported")
        n = controller_plant.num_positions()
        h = float(time_step)
        b = DiagramBuilder()

        state_demux = b.AddNamedSystem("demultiplexer", Demultiplexer(2 * n, n))
        b.ExportInput(state_demux.get_input_port(), "state")

        tau_f = float(config.ext_joint_filter_tau)
        a = math.exp(-h / tau_f) if tau_f > 0 else 0.0
        eye = np.eye(n)
        low_pass = b.AddNamedSystem("low_pass_filter", LinearSystem(
            a * eye, (1.0 - a) * eye, eye, np.zeros((n, n)), h))
        b.ExportInput(low_pass.get_input_port(), "generalized_contact_forces")

        interp = b.AddNamedSystem("velocity_interpolator", StateInterpolatorWithDiscreteDerivative(
            n, float(config.lcm_status_period), True))
        b.ExportInput(interp.get_input_port(), "position")
        desired_demux = b.AddNamedSystem("desired_demultiplexer", Demultiplexer(2 * n, n))
        b.Connect(interp.GetOutputPort("state"), desired_demux.get_input_port())
        b.ExportOutput(desired_demux.get_output_port(1), "velocity_commanded")

        kp, ki, kd = iiwa_driver_gains(config, n)
        # [x_d (2n), x (2n), z (n)] -> v̇_d and -> q_d - q
        mux = b.AddNamedSystem("pid_inputs", Multiplexer([2 * n, 2 * n, n]))
        b.Connect(interp.GetOutputPort("state"), mux.get_input_port(0))
        b.ConnectInput("state", mux.get_input_port(1))
        zeros = np.zeros((n, n))
        law = b.AddNamedSystem("pid_law", MatrixGain(_law_rows(kp, kd, ki)))
        b.Connect(mux.get_output_port(), law.get_input_port())
        error = b.AddNamedSystem("position_error", MatrixGain(
            np.hstack([eye, zeros, -eye, zeros, zeros])))
        b.Connect(mux.get_output_port(), error.get_input_port())
        integral = b.AddNamedSystem("position_error_integral", DiscreteTimeIntegrator(n, h))
        b.Connect(error.get_output_port(), integral.get_input_port())
        b.Connect(integral.get_output_port(), mux.get_input_port(2))

        inverse_dynamics = b.AddNamedSystem("inverse_dynamics", InverseDynamics(controller_plant))
        b.ConnectInput("state", inverse_dynamics.get_input_port_estimated_state())
        b.Connect(law.get_output_port(), inverse_dynamics.get_input_port_desired_acceleration())

        if plant_pd_gains is not None:
            # The plant applies Kp (q_d - q) + Kd (v_d - v) implicitly (at the next step's state)
            # on top of the actuation: the actuation is the law's torque less that PD part at
            # the present state, so the two agree at the present state.
            Kp, Kd = (np.asarray(g, dtype=float) for g in plant_pd_gains)
            pd = b.AddNamedSystem("plant_pd_part",
                                  MatrixGain(-_law_rows(Kp, Kd, np.zeros(n))))
            b.Connect(mux.get_output_port(), pd.get_input_port())
            b.ExportOutput(interp.GetOutputPort("state"), "desired_state")

        limits = np.full(n, np.nan)
        for k, index in enumerate(controller_plant.GetJointActuatorIndices()):
            limits[k] = controller_plant.get_joint_actuator(index).effort_limit()
        limiter = b.AddNamedSystem("torque_limiter", Saturation(-limits, limits))
        if torque:
            adder = b.AddNamedSystem("+", Adder(2, n))
            b.Connect(inverse_dynamics.get_output_port_generalized_force(),
                      adder.get_input_port(0))
            b.ExportInput(adder.get_input_port(1), "torque")
            b.Connect(adder.get_output_port(), limiter.get_input_port())
        else:
            b.Connect(inverse_dynamics.get_output_port_generalized_force(),
                      limiter.get_input_port())
        b_inv = b.AddNamedSystem(
            "B⁻¹", SparseMatrixGain(controller_plant.MakeActuationMatrixPseudoinverse()))
        if plant_pd_gains is None:
            b.Connect(limiter.get_output_port(), b_inv.get_input_port())
        else:  # the plant clamps the total to the effort limits
            ff = b.AddNamedSystem("actuation_sum", Adder(2, n))
            b.Connect(adder.get_output_port() if torque
                      else inverse_dynamics.get_output_port_generalized_force(),
                      ff.get_input_port(0))
            b.Connect(pd.get_output_port(), ff.get_input_port(1))
            b.Connect(ff.get_output_port(), b_inv.get_input_port())
        b.ExportOutput(b_inv.get_output_port(), "actuation")

        pass_q = b.AddNamedSystem("position_pass_through", PassThrough(n))
        b.ConnectInput("position", pass_q.get_input_port())
        b.ExportOutput(pass_q.get_output_port(), "position_commanded")
        b.ExportOutput(state_demux.get_output_port(0), "position_measured")
        b.ExportOutput(state_demux.get_output_port(1), "velocity_estimated")
        pass_x = b.AddNamedSystem("state_pass_through", PassThrough(2 * n))
        b.ConnectInput("state", pass_x.get_input_port())
        b.ExportOutput(pass_x.get_output_port(), "state_estimated")
        b.ExportOutput(limiter.get_output_port(), "torque_commanded")
        b.ExportOutput(limiter.get_output_port(), "torque_measured")
        b.ExportOutput(low_pass.get_output_port(), "torque_external")
        b.BuildInto(self)
        # The controller plant must outlive the driver (InverseDynamics keeps a pointer).
        self._controller_plant = controller_plant


def AddDiscreteSimIiwaDriver(builder: DiagramBuilder, plant: MultibodyPlant, iiwa_instance,
                             config: IiwaDriver, controller_plant: MultibodyPlant,
                             time_step: float,
                             plant_pd_gains=None) -> DiscreteSimIiwaDriver:
    """Adds the driver wired to ``plant``'s ``iiwa_instance`` as ``SimIiwaDriver.AddToBuilder``
    does (state and generalized contact forces in, actuation out); with ``plant_pd_gains`` the
    desired state goes to the plant's PD-controlled actuators too."""
    driver = builder.AddNamedSystem(plant.GetModelInstanceName(iiwa_instance),
                                    DiscreteSimIiwaDriver(config, controller_plant, time_step,
                                                          plant_pd_gains))
    if plant_pd_gains is not None:
        builder.Connect(driver.GetOutputPort("desired_state"),
                        plant.get_desired_state_input_port(iiwa_instance))
    builder.Connect(plant.get_state_output_port(iiwa_instance), driver.GetInputPort("state"))
    builder.Connect(plant.get_generalized_contact_forces_output_port(iiwa_instance),
                    driver.GetInputPort("generalized_contact_forces"))
    builder.Connect(driver.GetOutputPort("actuation"),
                    plant.get_actuation_input_port(iiwa_instance))
    return driver
