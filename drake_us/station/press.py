"""A simple normal-force admittance loop for the station (checks and benchmarks).

Not the project's controller (that is ``drake_us.control``'s hybrid force/orientation MPC): it holds
the probe's orientation at the vertical start pose and moves the face along the scan frame's +z
until the F/T sensor's ``fz`` equals the commanded force. Per tick (period ``dt``)::

    d   ← clip(d + dt · gain · (f_des − fz), 0, d_max)        (d: face depth along S z, m)
    q   ← q + J⁺(q) · e(X_WS0 · Tz(d), X_WP(q))                (damped least squares)

``gain`` (m/(N·s)) is ``1 / (time_constant · k)`` for an estimated contact stiffness ``k`` (N/m);
the integral action makes the steady-state force error zero whatever the arm's tracking error.
Output ``iiwa_position`` (7) feeds the station's ``iiwa.position``.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from drake_us.arm import dls_ik, make_arm_plant
from drake_us.station.patient import default_patient, start_pose_world
from drake_us.station.station import MakeScanStation, station_start_positions


class NormalForceAdmittance(LeafSystem):
    """Admittance control of the normal force along S z at a fixed vertical orientation.

    Input ``wrench_T`` (6, the station's ``ft.wrench_T``), output ``iiwa_position`` (7).
    State (discrete, 8): depth d (m) then the commanded joint positions (rad).
    """

    def __init__(
        self,
        arm_plant,
        X_WS: RigidTransform,
        q0: np.ndarray,
        force_N: float,
        stiffness_estimate_n_per_m: float,
        period_s: float = 0.005,
        time_constant_s: float = 0.25,
        max_depth_m: float = 0.03,
        ik_iterations: int = 1,
    ) -> None:
        super().__init__()
        if stiffness_estimate_n_per_m <= 0 or time_constant_s <= 0 or period_s <= 0:
            raise ValueError("NormalForceAdmittance: stiffness, time constant, period must be > 0")
        self._plant = arm_plant
        self._ctx = arm_plant.CreateDefaultContext()  # scratch for kinematics only
        self._X_WS = X_WS
        self._f = float(force_N)
        self._gain = 1.0 / (time_constant_s * stiffness_estimate_n_per_m)
        self._dt = float(period_s)
        self._dmax = float(max_depth_m)
        self._iterations = int(ik_iterations)
        self._wrench = self.DeclareVectorInputPort("wrench_T", 6)
        self._state = self.DeclareDiscreteState(np.concatenate([[0.0], np.asarray(q0, float)]))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareStateOutputPort("state", self._state)
        self.DeclareVectorOutputPort(
            "iiwa_position", 7, self._out, prerequisites_of_calc={self.xd_ticket()}
        )

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._state).get_value()
        fz = float(self._wrench.Eval(context)[2])
        d = float(np.clip(x[0] + self._dt * self._gain * (self._f - fz), 0.0, self._dmax))
        X_target = self._X_WS.multiply(RigidTransform([0.0, 0.0, d]))
        q = dls_ik(self._plant, self._ctx, x[1:], X_target, iterations=self._iterations)
        discrete_state.get_mutable_vector(self._state).SetFromVector(np.concatenate([[d], q]))

    def _out(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[1:])


def build_press_diagram(scenario, force_N: float = 10.0, *, patient=None, renderer=None,
                        meshcat=None, period_s: float = 0.01):
    """A diagram: the scan station plus ``NormalForceAdmittance`` pressing ``force_N`` (N).

    Returns (diagram, station, controller). The controller's stiffness estimate is the anatomy
    patient's ``contact_stiffness_n_per_m``; the feed-forward torque is fixed to zero.
    """
    if patient is None:
        patient = default_patient(scenario.volunteer)
    builder = DiagramBuilder()
    station = builder.AddSystem(
        MakeScanStation(scenario, meshcat, patient=patient, renderer=renderer)
    )
    q0 = station_start_positions(station)
    k = float(getattr(patient, "contact_stiffness_n_per_m", 0.0)) or (
        patient.effective_modulus_pa * patient.contact_area_m2 / patient.compliant_thickness_m
    )
    controller = builder.AddSystem(NormalForceAdmittance(
        make_arm_plant(), start_pose_world(scenario.volunteer, patient), q0, force_N, k,
        period_s=period_s,
    ))
    controller.set_name("press_controller")
    builder.Connect(station.GetOutputPort("ft.wrench_T"), controller.GetInputPort("wrench_T"))
    builder.Connect(
        controller.GetOutputPort("iiwa_position"), station.GetInputPort("iiwa.position")
    )
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
    builder.Connect(zero.get_output_port(), station.GetInputPort("iiwa.feedforward_torque"))
    diagram = builder.Build()
    return diagram, station, controller
