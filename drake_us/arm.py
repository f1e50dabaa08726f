"""The arm model: our URDFs through a package map, the arm + probe-holder plant, inverse kinematics.

Everything that needs the KUKA LBR iiwa 14 with the probe holder on its flange (the controller's
kinematic model, the stations, IK of start poses and placements, retraction) builds it here, so
one parser factory, one IK and one damped-least-squares step serve them all.

Model files are Drake package URLs, ``package://drake_us/urdf/<file>`` (``drake_us.resources``).
A composing project adds our package to its own parser with ``add_package_paths``::

    parser = Parser(plant)                       # or drake_us.arm.make_parser(plant)
    add_package_paths(parser.package_map())
    parser.AddModels(url="package://drake_us/urdf/iiwa14.urdf")

Frames of the probe holder: ``probe_face`` (P, the centre of the probe face; +z along the beam),
``ft_sensor`` (T), ``imu``; SI units (m, rad).
"""

from __future__ import annotations

import os

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from drake_us import resources

IIWA_URL = "package://drake_us/urdf/iiwa14.urdf"
PROBE_HOLDER_URL = "package://drake_us/urdf/probe_holder.urdf"
BED_URL = "package://drake_us/urdf/bed.urdf"
#: The arm's model instance name (from iiwa14.urdf).
ARM_INSTANCE = "iiwa14"
#: Joint-space seed for IK: elbow up, probe pointing down in front of the robot (rad).
IK_SEED = np.array([0.0, 0.6, 0.0, -1.5, 0.0, 1.05, 0.0])


def add_package_paths(package_map: PackageMap) -> PackageMap:
    """Registers the package ``drake_us`` (our model files) in ``package_map``; returns it."""
    if not package_map.Contains(resources.PACKAGE_NAME):
        package_map.AddPackageXml(str(resources.package_xml()))
    return package_map


def make_parser(plant: MultibodyPlant) -> Parser:
    """A Parser for ``plant`` that knows ``package://drake_us`` and never reaches the network.

    With ``DRAKE_ALLOW_NETWORK`` set without ``package_map`` (tests, CI), Drake 1.51's Parser
    constructor fails because its default package map registers the remote ``drake_models``
    package. It is allowed for the construction only, then ``drake_models`` is removed, so a stray
    ``package://drake_models/...`` fails at once as an unknown package instead of downloading.
    """
    old = os.environ.get("DRAKE_ALLOW_NETWORK")
    if old is not None and "package_map" not in old.split(":"):
        os.environ["DRAKE_ALLOW_NETWORK"] = f"{old}:package_map" if old else "package_map"
    try:
        parser = Parser(plant)
    finally:
        if old is not None:
            os.environ["DRAKE_ALLOW_NETWORK"] = old
    if parser.package_map().Contains("drake_models"):
        parser.package_map().Remove("drake_models")
    add_package_paths(parser.package_map())
    return parser


def add_arm(plant: MultibodyPlant) -> tuple:
    """Adds the iiwa (base welded at the world origin) and the probe holder (welded to the flange).

    Returns (iiwa ModelInstanceIndex, probe-holder ModelInstanceIndex).
    """
    parser = make_parser(plant)
    (iiwa,) = parser.AddModels(url=IIWA_URL)
    (holder,) = parser.AddModels(url=PROBE_HOLDER_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa))
    plant.WeldFrames(
        plant.GetFrameByName("iiwa_link_ee", iiwa),
        plant.GetFrameByName("probe_holder_base", holder),
    )
    return iiwa, holder


def make_arm_plant() -> MultibodyPlant:
    """A finalized continuous plant with only the arm and the probe holder (control, IK)."""
    plant = MultibodyPlant(0.0)
    add_arm(plant)
    plant.Finalize()
    return plant


def default_arm_positions(plant: MultibodyPlant) -> np.ndarray:
    """The arm's default joint positions (rad) in a plant holding our iiwa (a station's start
    pose). RuntimeError if ``plant`` has no ``iiwa14`` model instance."""
    return plant.GetDefaultPositions(plant.GetModelInstanceByName(ARM_INSTANCE))


def solve_pose_ik(
    plant: MultibodyPlant,
    X_WP: RigidTransform,
    q_seed: np.ndarray = IK_SEED,
    position_tol_m: float = 1e-4,
    angle_tol_rad: float = 1e-3,
    frame_name: str = "probe_face",
) -> tuple[np.ndarray, bool]:
    """Joint positions placing frame ``frame_name`` (P) at ``X_WP`` within the joint limits.

    Returns (q, success). Drake's InverseKinematics with a quadratic pull toward ``q_seed`` (which
    keeps the elbow up) and the seed as the initial guess.
    """
    ik = InverseKinematics(plant, with_joint_limits=True)
    P = plant.GetFrameByName(frame_name)
    tol = np.full(3, position_tol_m)
    p = X_WP.translation()
    ik.AddPositionConstraint(P, np.zeros(3), plant.world_frame(), p - tol, p + tol)
    ik.AddOrientationConstraint(plant.world_frame(), X_WP.rotation(), P, RotationMatrix(),
                                angle_tol_rad)
    q = ik.q()
    prog = ik.get_mutable_prog()
    prog.AddQuadraticErrorCost(np.eye(len(q)), q_seed, q)
    prog.SetInitialGuess(q, q_seed)
    result = Solve(prog)
    return result.GetSolution(q), bool(result.is_success())


def solve_start_pose(
    arm_plant: MultibodyPlant,
    X_WP: RigidTransform,
    q_seed: np.ndarray = IK_SEED,
    position_tol_m: float = 1e-4,
    angle_tol_rad: float = 1e-3,
) -> tuple[np.ndarray, bool]:
    """Joint positions placing the probe face P at ``X_WP`` (``solve_pose_ik`` on P)."""
    return solve_pose_ik(arm_plant, X_WP, q_seed, position_tol_m, angle_tol_rad)


def pose_error(X_target: RigidTransform, X: RigidTransform) -> np.ndarray:
    """(6,) [rotation vector, translation] taking X to X_target, both in W (rad, m)."""
    R_err = X_target.rotation().multiply(X.rotation().inverse())
    aa = R_err.ToAngleAxis()
    rot = np.asarray(aa.axis()) * aa.angle()
    return np.concatenate([rot, X_target.translation() - X.translation()])


def dls_ik(
    plant: MultibodyPlant,
    context,
    q: np.ndarray,
    X_target: RigidTransform,
    *,
    iterations: int = 1,
    damping: float = 1e-6,
    tolerance: float = 0.0,
    clip_to_limits: bool = False,
    frame_name: str = "probe_face",
) -> np.ndarray:
    """Damped-least-squares steps ``q ← q + Jᵀ(J Jᵀ + λI)⁻¹ e`` moving frame P toward
    ``X_target`` (W); stops early when ``|e| < tolerance``. ``context`` is scratch (overwritten).
    With ``clip_to_limits`` every step is clipped to the joint position limits."""
    q = np.asarray(q, dtype=np.float64).copy()
    P = plant.GetFrameByName(frame_name)
    W = plant.world_frame()
    if clip_to_limits:
        lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for _ in range(int(iterations)):
        plant.SetPositions(context, q)
        e = pose_error(X_target, P.CalcPoseInWorld(context))
        if tolerance > 0 and np.linalg.norm(e) < tolerance:
            break
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kQDot, P,
                                              np.zeros(3), W, W)
        q = q + J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
        if clip_to_limits:
            q = np.clip(q, lo, hi)
    return q
