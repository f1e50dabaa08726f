"""The project's own robot models: iiwa14 against KUKA's published DH table and limits, the probe
holder's frames (T, P, IMU) and contact face, the bed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant

from drake_us.arm import BED_URL, IIWA_URL, PROBE_HOLDER_URL, add_arm, make_parser
from drake_us.resources import model_path, resource_dir
from drake_us.station.station import FACE_AREA_M2

IIWA_URDF = model_path("iiwa14.urdf")
PROBE_HOLDER_URDF = model_path("probe_holder.urdf")
BED_URDF = model_path("bed.urdf")
MODELS = IIWA_URDF.parent

# KUKA LBR iiwa 14 R820: standard DH (alpha, d), a = 0 for all joints.
DH_ALPHA = [-math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2, 0.0]
DH_D = [0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126]
LIMIT_DEG = [170, 120, 170, 120, 170, 120, 175]
VEL_DEG_S = [85, 85, 100, 75, 130, 135, 135]
EFFORT = [320, 320, 176, 176, 110, 40, 40]


def dh_flange(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for qi, a, d in zip(q, DH_ALPHA, DH_D):
        ct, st, ca, sa = math.cos(qi), math.sin(qi), math.cos(a), math.sin(a)
        T = T @ np.array([[ct, -st * ca, st * sa, 0], [st, ct * ca, -ct * sa, 0],
                          [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.fixture(scope="module")
def iiwa_plant():
    plant = MultibodyPlant(0.0)
    make_parser(plant).AddModels(url=IIWA_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0"))
    plant.Finalize()
    return plant


def test_iiwa_forward_kinematics_matches_kuka_dh(iiwa_plant):
    plant = iiwa_plant
    ctx = plant.CreateDefaultContext()
    ee = plant.GetFrameByName("iiwa_link_ee")
    rng = np.random.default_rng(7)
    for q in rng.uniform(-1.6, 1.6, size=(20, 7)):
        plant.SetPositions(ctx, q)
        X = ee.CalcPoseInWorld(ctx)
        T = dh_flange(q)
        np.testing.assert_allclose(X.translation(), T[:3, 3], atol=1e-9)
        # the flange axis (tool z) agrees too
        np.testing.assert_allclose(X.rotation().matrix()[:, 2], T[:3, 2], atol=1e-9)
    plant.SetPositions(ctx, np.zeros(7))
    np.testing.assert_allclose(ee.CalcPoseInWorld(ctx).translation(), [0, 0, 1.306], atol=1e-8)


def test_iiwa_limits_are_the_published_ones(iiwa_plant):
    plant = iiwa_plant
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), np.radians(LIMIT_DEG), atol=1e-6)
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), -np.radians(LIMIT_DEG), atol=1e-6)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), np.radians(VEL_DEG_S), atol=1e-5)
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), EFFORT)
    from pydrake.manipulation import get_iiwa_max_joint_velocities

    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), get_iiwa_max_joint_velocities(),
                               atol=1e-6)
    assert plant.num_actuators() == 7


def test_iiwa_mass_and_inertias_are_physical(iiwa_plant):
    plant = iiwa_plant
    ctx = plant.CreateDefaultContext()
    masses = [plant.GetBodyByName(f"iiwa_link_{i}").default_mass() for i in range(8)]
    assert 29.0 < sum(masses) < 32.0  # LBR iiwa 14 R820: about 30 kg
    for i in range(1, 8):
        M = plant.GetBodyByName(f"iiwa_link_{i}").CalcSpatialInertiaInBodyFrame(ctx)
        assert M.IsPhysicallyValid()


def test_probe_holder_frames_and_face():
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_arm(plant)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    ee = plant.GetFrameByName("iiwa_link_ee")
    T = plant.GetBodyByName("probe").body_frame()
    P = plant.GetFrameByName("probe_face")
    imu = plant.GetFrameByName("imu")
    X_ET = T.CalcPose(ctx, ee)
    X_TP = P.CalcPose(ctx, T)
    # T on the probe axis at the ATI Gamma's tool face, P 0.135 m further, axes parallel.
    np.testing.assert_allclose(X_ET.translation(), [0, 0, 0.015 + 0.0333], atol=1e-12)
    np.testing.assert_allclose(X_TP.translation(), [0, 0, 0.135], atol=1e-12)
    np.testing.assert_allclose(X_TP.rotation().matrix(), np.eye(3), atol=1e-12)
    assert imu.body().name() == "probe"
    # the weld whose reaction the F/T sensor reads joins ft_sensor (parent) and probe (child)
    weld = plant.GetJointByName("ft_sensor_weld")
    assert weld.parent_body().name() == "ft_sensor" and weld.child_body().name() == "probe"
    # the probe body is the only holder body with collision geometry: the face
    for name in ("probe_holder_base", "ft_sensor"):
        assert not plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name))
    assert len(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("probe"))) == 1


def test_probe_face_mesh_is_the_anatomy_footprint():
    verts, faces = [], []
    for line in (MODELS / "probe_face.obj").read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    V, F = np.array(verts), np.array(faces)
    assert np.allclose(V[:, 2], 0.135)  # all in the P plane
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(cross[:, 2] > 0)  # outward normal +z: toward the patient
    area = 0.5 * cross[:, 2].sum()
    assert area == pytest.approx(FACE_AREA_M2, rel=1e-9)
    from drake_us.anatomy import make_patient

    assert area == pytest.approx(make_patient(13).contact_area_m2, rel=1e-6)


def test_bed_and_holder_parse_and_urdfs_need_no_packages():
    for path in (IIWA_URDF, PROBE_HOLDER_URDF, BED_URDF):
        assert "package://" not in Path(path).read_text()
    plant = MultibodyPlant(0.001)
    make_parser(plant).AddModels(url=BED_URL)
    plant.Finalize()
    assert plant.GetBodyByName("bed").default_mass() > 10


def test_package_map_resolves_our_models_for_another_parser():
    """A composing project's own parser finds ``package://drake_us/...`` once our package is
    added to its map; the package is the installed resource folder (importlib.resources)."""
    from pydrake.multibody.parsing import PackageMap

    from drake_us.arm import add_package_paths

    pm = add_package_paths(PackageMap.MakeEmpty())
    assert Path(pm.GetPath("drake_us")) == resource_dir()
    for url in (IIWA_URL, PROBE_HOLDER_URL, BED_URL):
        assert Path(pm.ResolveUrl(url)).is_file()
    plant = MultibodyPlant(0.0)
    parser = make_parser(plant)
    assert not parser.package_map().Contains("drake_models")  # nothing downloads
    parser.AddModels(url=PROBE_HOLDER_URL)
