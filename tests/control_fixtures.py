"""Test-only fixtures (not part of the package) for the controller numerics: a 7-DoF arm and a
contact-spring plant.

``make_test_arm`` builds a kinematic stand-in for the KUKA LBR iiwa 14 (published link offsets,
joint position and velocity limits; coarse inertias) with a rigid probe holder: frame
``probe_face`` (P) sits 0.20 m beyond the flange on the flange axis, ``ft_sensor`` (T) 0.16 m
behind the face. ``load_iiwa14_probe`` is the project's real arm model
(``drake_us.arm.make_arm_plant``).

``KinematicContactSim`` closes the loop without a Drake simulator: the arm tracks the commanded
joint positions (perfectly or through a first-order lag), the patient is a flat linear
spring-damper skin at the scan frame's ``z = surface(t)`` plane (force along the surface normal
``+z_S``, frictionless), and the F/T sensor reports that force as a wrench in T with optional
Gaussian noise. It is deliberately not the MPC's own model (force along the surface normal, not
the probe axis; true stiffness unknown to the controller).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# (z offset of the joint from the previous link frame (m), axis, ±position limit (deg),
#  velocity limit (deg/s), mass (kg)) — KUKA LBR iiwa 14 R820 published values.
_IIWA14_JOINTS = [
    (0.1575, "0 0 1", 170.0, 85.0, 4.0),
    (0.2025, "0 1 0", 120.0, 85.0, 4.0),
    (0.2045, "0 0 1", 170.0, 100.0, 3.0),
    (0.2155, "0 -1 0", 120.0, 75.0, 2.7),
    (0.1845, "0 0 1", 170.0, 130.0, 1.7),
    (0.2155, "0 1 0", 120.0, 135.0, 1.8),
    (0.0810, "0 0 1", 175.0, 135.0, 0.3),
]

#: Joint 7 frame to probe face P along its z axis (m): flange 0.045 + probe holder 0.20.
PROBE_FACE_OFFSET = 0.045 + 0.20
#: Probe face P to F/T sensor T along -z_P (m).
SENSOR_OFFSET = 0.16


@dataclass
class TestArm:
    """A finalized plant with the arm welded to the world, and the scan frame pose."""

    plant: object
    context: object
    model_instance: object
    frame_P: object
    X_WS: object


def _scan_pose(scan_origin_W):
    from pydrake.math import RigidTransform, RollPitchYaw

    return RigidTransform(RollPitchYaw(0.0, np.pi, 0.0), np.asarray(scan_origin_W, dtype=float))


def make_test_arm(scan_origin_W: tuple[float, float, float] = (0.6, 0.0, 0.25)) -> TestArm:
    """Builds the stand-in arm (base at the world origin) directly through the MultibodyPlant API
    (no parser: it needs no package map, so it works with ``DRAKE_ALLOW_NETWORK`` restricted), and
    a scan frame S at ``scan_origin_W`` with ``+z_S`` pointing down (into a patient lying below)
    and ``+x_S`` along ``-x_W`` (toward the arm base)."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import (
        FixedOffsetFrame,
        RevoluteJoint,
        SpatialInertia,
        UnitInertia,
    )

    plant = MultibodyPlant(time_step=0.0)
    instance = plant.AddModelInstance("iiwa_like")
    parent = plant.world_frame()
    body = None
    for i, (z, axis, lim, vel, mass) in enumerate(_IIWA14_JOINTS, start=1):
        inertia = SpatialInertia(
            mass, np.array([0.0, 0.0, 0.05]), UnitInertia(0.02, 0.02, 0.01)
        )
        body = plant.AddRigidBody(f"link{i}", instance, inertia)
        on_parent = plant.AddFrame(
            FixedOffsetFrame(f"joint{i}_parent", parent, RigidTransform([0.0, 0.0, z]))
        )
        joint = plant.AddJoint(
            RevoluteJoint(
                f"joint{i}", on_parent, body.body_frame(),
                np.array([float(a) for a in axis.split()]),
            )
        )  # fmt: skip
        joint.set_position_limits([-np.radians(lim)], [np.radians(lim)])
        joint.set_velocity_limits([-np.radians(vel)], [np.radians(vel)])
        parent = body.body_frame()
    frame_P = plant.AddFrame(
        FixedOffsetFrame("probe_face", body.body_frame(), RigidTransform([0, 0, PROBE_FACE_OFFSET]))
    )
    plant.AddFrame(FixedOffsetFrame("ft_sensor", frame_P, RigidTransform([0, 0, -SENSOR_OFFSET])))
    plant.Finalize()
    X_WS = _scan_pose(scan_origin_W)
    return TestArm(plant, plant.CreateDefaultContext(), instance, frame_P, X_WS)


def load_iiwa14_probe(scan_origin_W: tuple[float, float, float] = (0.6, 0.0, 0.25)) -> TestArm:
    """The project's iiwa 14 with the probe holder on its flange (``drake_us.arm``), frame
    ``probe_face`` = P, and a scan frame at ``scan_origin_W``."""
    from drake_us.arm import ARM_INSTANCE, make_arm_plant

    plant = make_arm_plant()
    return TestArm(plant, plant.CreateDefaultContext(), plant.GetModelInstanceByName(ARM_INSTANCE),
                   plant.GetFrameByName("probe_face"), _scan_pose(scan_origin_W))


def solve_probe_pose_ik(
    arm: TestArm,
    p_SP: FloatArray,
    q_SP: FloatArray | None = None,
    q_seed: FloatArray | None = None,
) -> FloatArray:
    """Joint positions (rad) putting the probe face at ``p_SP`` (m, in S) with orientation
    ``q_SP`` (wxyz; default identity = vertical). RuntimeError if IK fails."""
    from pydrake.math import RigidTransform

    from drake_us.arm import solve_pose_ik
    from drake_us.geometry import to_drake_rotation

    q_SP = np.array([1.0, 0, 0, 0]) if q_SP is None else np.asarray(q_SP, dtype=float)
    X_WP = arm.X_WS @ RigidTransform(to_drake_rotation(q_SP), np.asarray(p_SP, dtype=float))
    seed = np.array([0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]) if q_seed is None else q_seed
    q, ok = solve_pose_ik(arm.plant, X_WP, seed, position_tol_m=1e-9, angle_tol_rad=1e-4,
                          frame_name=arm.frame_P.name())
    if not ok:
        raise RuntimeError(f"solve_probe_pose_ik: no solution for p_SP={p_SP}, q_SP={q_SP}")
    return q


class KinematicContactSim:
    """Arm tracking joint position commands + flat spring-damper skin; measures the wrench in T.

    State: joint positions ``q`` (rad) and velocities ``v`` (rad/s). ``step(q_command)`` advances
    one ``period`` (s): the position loop tracks the command exactly or with a first-order lag
    (``lag_time_constant``, s), and the joints deflect quasi-statically under the contact force
    by ``joint_compliance · Jᵀ F`` (rad/(N·m): a position-controlled arm's finite servo
    stiffness; keep ``k_skin · compliance · |J|²`` well below 1 or the quasi-static iteration
    oscillates). The skin plane is ``z_S = surface(t)`` (m, default 0); penetration depth
    ``δ = p_SP,z − surface(t)``; normal force ``f = max(0, k δ + b δ̇)`` for ``δ > 0`` along
    ``+z_S`` (the force the probe applies to the patient).
    """

    def __init__(
        self,
        arm: TestArm,
        q0: FloatArray,
        stiffness: float = 1000.0,
        damping: float = 15.0,
        period: float = 0.01,
        noise_std: float = 0.0,
        lag_time_constant: float = 0.0,
        joint_compliance: float = 0.0,
        surface: Callable[[float], float] | None = None,
        seed: int = 0,
    ) -> None:
        self.arm = arm
        self.k = float(stiffness)
        self.b = float(damping)
        self.period = float(period)
        self.noise_std = float(noise_std)
        self.lag = float(lag_time_constant)
        self.compliance = float(joint_compliance)
        self.surface = surface or (lambda t: 0.0)
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self.q = np.asarray(q0, dtype=float).copy()
        self._q_track = self.q.copy()
        self.v = np.zeros_like(self.q)
        self._context = arm.plant.CreateDefaultContext()
        self._prev_depth: float | None = None
        self.force_S = np.zeros(3)

    def probe_pose_S(self, q: FloatArray | None = None):
        """X_SP (RigidTransform) at joint positions q (default current)."""
        plant = self.arm.plant
        plant.SetPositions(self._context, self.arm.model_instance, self.q if q is None else q)
        X_WP = plant.CalcRelativeTransform(self._context, plant.world_frame(), self.arm.frame_P)
        return self.arm.X_WS.inverse() @ X_WP

    def measure(self) -> FloatArray:
        """Wrench (fx, fy, fz, tx, ty, tz) applied by the probe to the patient, in T about T's
        origin (N, N·m), at the current state, plus noise on the forces."""
        X_SP = self.probe_pose_S()
        depth = X_SP.translation()[2] - self.surface(self.t)
        rate = 0.0 if self._prev_depth is None else (depth - self._prev_depth) / self.period
        f = max(0.0, self.k * depth + self.b * rate) if depth > 0 else 0.0
        self.force_S = np.array([0.0, 0.0, f])
        F_P = X_SP.rotation().matrix().T @ self.force_S
        # Force acts at the face centre, SENSOR_OFFSET in front of T along +z_P.
        torque_T = np.cross(np.array([0.0, 0.0, SENSOR_OFFSET]), F_P)
        wrench = np.concatenate([F_P, torque_T])
        if self.noise_std > 0:
            wrench[:3] += self.rng.normal(0.0, self.noise_std, 3)
        return wrench

    def step(self, q_command: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Applies a joint position command for one period; returns (q, v, wrench_T)."""
        X_SP = self.probe_pose_S()
        self._prev_depth = X_SP.translation()[2] - self.surface(self.t)
        q_cmd = np.asarray(q_command, dtype=float)
        if self.lag > 0:
            alpha = 1.0 - np.exp(-self.period / self.lag)
            self._q_track = self._q_track + alpha * (q_cmd - self._q_track)
        else:
            self._q_track = q_cmd.copy()
        q_new = self._q_track.copy()
        if self.compliance > 0 and self.force_S[2] > 0:
            # Quasi-static deflection of the joints under the contact reaction (last force).
            from pydrake.multibody.tree import JacobianWrtVariable

            plant = self.arm.plant
            plant.SetPositions(self._context, self.arm.model_instance, self._q_track)
            J = plant.CalcJacobianTranslationalVelocity(
                self._context, JacobianWrtVariable.kV, self.arm.frame_P, np.zeros(3),
                plant.world_frame(), plant.world_frame(),
            )  # fmt: skip
            F_W = self.arm.X_WS.rotation().matrix() @ self.force_S
            q_new = self._q_track - self.compliance * (J.T @ F_W)
        self.v = (q_new - self.q) / self.period
        self.q = q_new
        self.t += self.period
        return self.q.copy(), self.v.copy(), self.measure()
