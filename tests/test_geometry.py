import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from drake_us import geometry as g

finite = st.floats(-1.0, 1.0, allow_nan=False, width=64)
quat_raw = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
vec3 = arrays(np.float64, (3,), elements=st.floats(-2.0, 2.0, width=64))
wrench6 = arrays(np.float64, (6,), elements=st.floats(-50.0, 50.0, width=64))


@given(quat_raw)
def test_normalize_and_canonical(q):
    n = g.quat_canonical(g.quat_normalize(q))
    assert np.isclose(np.linalg.norm(n), 1.0)
    assert n[0] >= 0
    assert g.quat_geodesic_deg(n, q) < 1e-5


@given(quat_raw)
@settings(max_examples=50, deadline=None)
def test_drake_round_trip(q):
    q = g.quat_canonical(g.quat_normalize(q))
    back = g.from_drake_rotation(g.to_drake_rotation(q))
    assert g.quat_geodesic_deg(back, q) < 1e-6
    R = g.to_drake_rotation(q).matrix()
    assert np.allclose(R, g.quat_to_matrix(q), atol=1e-12)


@given(quat_raw, vec3)
@settings(max_examples=50, deadline=None)
def test_drake_transform_round_trip(q, p):
    q = g.quat_normalize(q)
    q2, p2 = g.from_drake_transform(g.to_drake_transform(q, p))
    assert g.quat_geodesic_deg(q2, q) < 1e-6
    assert np.allclose(p2, p)


@given(quat_raw)
def test_scipy_round_trip_and_order(q):
    q = g.quat_canonical(g.quat_normalize(q))
    back = g.from_scipy_rotation(g.to_scipy_rotation(q))
    assert np.allclose(back, q, atol=1e-9)
    assert np.allclose(g.to_scipy_rotation(q).as_matrix(), g.quat_to_matrix(q), atol=1e-12)


@given(quat_raw)
def test_matrix_round_trip(q):
    q = g.quat_canonical(g.quat_normalize(q))
    assert np.allclose(g.matrix_to_quat(g.quat_to_matrix(q)), q, atol=1e-9)


@given(quat_raw, quat_raw)
def test_geodesic_is_sign_invariant_and_symmetric(a, b):
    d = g.quat_geodesic_deg(a, b)
    assert np.isclose(d, g.quat_geodesic_deg(-a, b), atol=1e-6)
    assert np.isclose(d, g.quat_geodesic_deg(b, a), atol=1e-6)
    assert 0 <= d <= 180 + 1e-9


@given(quat_raw, quat_raw)
def test_multiply_matches_matrices(a, b):
    ab = g.quat_multiply(g.quat_normalize(a), g.quat_normalize(b))
    assert np.allclose(g.quat_to_matrix(ab), g.quat_to_matrix(a) @ g.quat_to_matrix(b), atol=1e-9)


def test_known_angles_and_batch():
    qz90 = g.quat_from_axis_angle([0, 0, 1], np.pi / 2)
    assert np.isclose(g.quat_geodesic_deg([1, 0, 0, 0], qz90), 90.0)
    assert np.allclose(g.quat_rotate(qz90, [1, 0, 0]), [0, 1, 0])
    batch = np.stack([qz90, -qz90, [1, 0, 0, 0]])
    canon = g.quat_canonical(batch)
    assert canon.shape == (3, 4) and np.all(canon[:, 0] >= 0)
    d = g.quat_geodesic_deg(batch, np.array([1.0, 0, 0, 0]))
    assert np.allclose(d, [90, 90, 0])
    # w == 0 tie: sign fixed by the first non-zero of x, y, z
    assert np.allclose(g.quat_canonical([0, -1, 0, 0]), [0, 1, 0, 0])
    rel = g.quat_relative(qz90, qz90)
    assert np.allclose(g.quat_canonical(rel), [1, 0, 0, 0])


def test_bad_quaternions():
    with pytest.raises(g.GeometryError, match="shape"):
        g.quat_normalize([1, 0, 0])
    with pytest.raises(g.GeometryError, match="NaN"):
        g.quat_normalize([np.nan, 0, 0, 1])
    with pytest.raises(g.GeometryError, match="zero norm"):
        g.quat_normalize([0, 0, 0, 0])
    assert list(g.check_unit_quaternion([[1, 0, 0, 0], [2, 0, 0, 0]])) == [True, False]


@given(wrench6, quat_raw)
def test_wrench_express_round_trip_and_norms(f, q):
    q = g.quat_normalize(q)
    fb = g.wrench_express(f, q)
    assert np.isclose(np.linalg.norm(fb[:3]), np.linalg.norm(f[:3]))
    back = g.wrench_express(fb, g.quat_conjugate(q))
    assert np.allclose(back, f, atol=1e-9)
    assert np.allclose(g.wrench_express(f, g.quat_to_matrix(q)), fb)


@given(wrench6, vec3, vec3)
def test_wrench_shift_composes_and_matches_drake(f, a, b):
    there_and_back = g.wrench_shift(g.wrench_shift(f, a), -a)
    assert np.allclose(there_and_back, f, atol=1e-9)
    assert np.allclose(g.wrench_shift(g.wrench_shift(f, a), b), g.wrench_shift(f, a + b), atol=1e-9)
    drake = g.wrench_from_drake(g.wrench_to_drake(f).Shift(a))
    assert np.allclose(g.wrench_shift(f, a), drake, atol=1e-9)


def test_wrench_shift_lever_arm():
    # 10 N pushing along +z applied at P; about a point 0.1 m along +x from P the torque is +1 N·m
    # about y (r_QP = -x, r × f = (-0.1, 0, 0) × (0, 0, 10) = (0, 1, 0)).
    f = np.array([0, 0, 10.0, 0, 0, 0])
    assert np.allclose(g.wrench_shift(f, [0.1, 0, 0]), [0, 0, 10, 0, 1, 0])
    with pytest.raises(g.GeometryError, match="NaN"):
        g.wrench_shift([0, 0, np.nan, 0, 0, 0], [0, 0, 0])


def test_matrix_to_quat_equals_scipy_for_random_rotations():
    from scipy.spatial.transform import Rotation

    from drake_us.geometry import from_scipy_quat, matrix_to_quat, quat_canonical

    rots = Rotation.random(2000, random_state=3)
    near_pi = Rotation.from_rotvec(np.pi * np.eye(3) * (1 - 1e-12))  # the w ≈ 0 branch
    for r in (rots, near_pi):
        np.testing.assert_allclose(matrix_to_quat(r.as_matrix()),
                                   quat_canonical(from_scipy_quat(r.as_quat())), atol=1e-12)
    assert matrix_to_quat(np.eye(3)).tolist() == [1.0, 0.0, 0.0, 0.0]


def test_pose_vector_equals_from_drake_transform_exactly():
    """The probe-pose system's fast path gives from_drake_transform's values bit for bit,
    including the sign rule's tie at w = 0 and a Drake quaternion with w < 0."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform, RotationMatrix

    from drake_us.geometry import from_drake_transform
    from drake_us.systems.frame_pose import pose_vector

    rng = np.random.default_rng(3)
    quats = [rng.normal(size=4) for _ in range(200)]
    quats += [np.array([0.0, -1.0, 0.0, 0.0]), np.array([0.0, 0.0, -0.6, 0.8]),
              np.array([-0.5, 0.5, -0.5, 0.5])]
    for wxyz in quats:
        X = RigidTransform(RotationMatrix(Quaternion(wxyz / np.linalg.norm(wxyz))),
                           rng.normal(size=3))
        q, p = from_drake_transform(X)
        got = pose_vector(X)
        assert got.shape == (7,) and got[0] >= 0
        np.testing.assert_array_equal(got, np.concatenate([q, p]))
