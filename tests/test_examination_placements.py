"""Examination placements: bounds, reproducibility, on the skin, and the arm's reach (IK)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drake_us.anatomy import make_patient
from drake_us.examination.placements import (
    Placement,
    PlacementError,
    PlacementRanges,
    Reachability,
    sample_placement,
    sample_placements,
)
from drake_us.geometry import quat_geodesic_deg, quat_to_matrix


def test_case_zero_is_nominal_and_the_rest_within_bounds():
    pls = sample_placements(200, seed=3)
    assert pls[0].is_nominal and pls[0].index == 0
    q, p = pls[0].pose_S(0.12)
    assert np.allclose(q, [1, 0, 0, 0]) and np.allclose(p, 0)
    r = PlacementRanges()
    yaw = np.array([pl.yaw_rad for pl in pls[1:]])
    tilt = np.array([pl.tilt_rad for pl in pls[1:]])
    rock = np.array([pl.rock_rad for pl in pls[1:]])
    off = np.array([pl.offset_m for pl in pls[1:]])
    assert np.abs(yaw).max() <= r.max_yaw_rad and np.abs(yaw).max() > 0.8 * r.max_yaw_rad
    assert np.abs(tilt).max() <= r.max_tilt_rad and np.abs(rock).max() <= r.max_rock_rad
    assert off.max() <= r.max_offset_m and off.max() > 0.9 * r.max_offset_m
    assert (yaw > 0).mean() == pytest.approx(0.5, abs=0.12)  # both ways
    # uniform on the disc: about a quarter of the points within half the radius
    assert (off < 0.5 * r.max_offset_m).mean() == pytest.approx(0.25, abs=0.08)
    assert [pl.index for pl in pls] == list(range(200))


def test_reproducible_from_the_seed_and_independent_of_the_count():
    a, b = sample_placements(20, seed=7), sample_placements(40, seed=7)
    assert a == b[:20]
    c = sample_placements(20, seed=8)
    assert all(x != y for x, y in zip(a[1:], c[1:]))
    assert sample_placement(7, 5, attempt=1) != a[5] and sample_placement(7, 5, 1).attempt == 1


def test_pose_has_the_face_on_the_skin_and_the_sampled_angles():
    patient = make_patient(13)
    R = patient.torso_radius_m
    for pl in sample_placements(50, seed=1)[1:]:
        q, p = pl.pose_S(R)
        assert abs(float(patient.depth_below_skin_m(p))) < 1e-12  # on the skin
        # arc length along the skin = the sampled offset (the cylinder is developable)
        assert math.hypot(p[0], R * math.atan2(p[1], R - p[2])) == pytest.approx(pl.offset_m)
        # relative to the skin-normal pose at the contact point: exactly yaw, tilt, rock
        q_n, p_n = patient.skin_normal_pose(float(p[0]), float(p[1]))
        assert np.allclose(p_n, p)
        R_NP = quat_to_matrix(q_n).T @ quat_to_matrix(q)
        assert math.atan2(-R_NP[0, 1], R_NP[1, 1]) == pytest.approx(pl.yaw_rad)
        assert math.asin(R_NP[2, 1]) == pytest.approx(pl.tilt_rad)
        assert math.atan2(-R_NP[2, 0], R_NP[2, 2]) == pytest.approx(pl.rock_rad)
        # the beam leaves the inward normal by at most the combined tilt and rock
        assert pl.beam_angle_rad(R) <= math.hypot(pl.tilt_rad, pl.rock_rad) + 1e-9
        assert np.degrees(pl.beam_angle_rad(R)) <= 17.0
        assert quat_geodesic_deg(q, q_n) > 0


def test_bad_input_is_a_clear_error():
    with pytest.raises(PlacementError, match="yaw_rad"):
        Placement(yaw_rad=float("nan"))
    with pytest.raises(PlacementError, match="90 degrees"):
        Placement(tilt_rad=2.0)
    with pytest.raises(PlacementError, match="index"):
        sample_placement(0, -1)
    with pytest.raises(PlacementError, match="torso_radius_m"):
        Placement().pose_S(0.0)
    with pytest.raises(ValueError, match="max_offset_m"):
        PlacementRanges(max_offset_m=-1.0)


def test_the_arm_reaches_sampled_placements_and_not_a_far_one():
    reach = Reachability(13)
    pset = reach.placements(4, seed=0)
    assert [r.placement.index for r in pset.placements] == [0, 1, 2, 3]
    assert pset.redraws == 0
    for r in pset.placements:
        # the IK solution puts the probe face at the placement (forward kinematics)
        plant = reach.arm_plant
        ctx = plant.CreateDefaultContext()
        plant.SetPositions(ctx, r.q_start)
        X = plant.GetFrameByName("probe_face").CalcPoseInWorld(ctx)
        X_want = reach.X_WP(r.placement)
        assert np.allclose(X.translation(), X_want.translation(), atol=2e-4)
        assert X.rotation().inverse().multiply(X_want.rotation()).ToAngleAxis().angle() < 2e-3
    _, ok = reach.solve(Placement(offset_x_m=1.5, index=9))
    assert not ok


def test_unreachable_candidates_are_redrawn_and_counted():
    class Picky(Reachability):
        """Rejects the first two candidates of case 2."""

        def solve(self, placement):
            if placement.index == 2 and placement.attempt < 2:
                return np.zeros(7), False
            return super().solve(placement)

    pset = Picky(13).placements(3, seed=0)
    got = pset.placements[2]
    assert got.placement == sample_placement(0, 2, attempt=2) and got.redraws == 2
    assert pset.unreachable == [(2, 0), (2, 1)] and pset.redraws == 2

    class Never(Reachability):
        def solve(self, placement):
            return np.zeros(7), placement.index == 0

    with pytest.raises(PlacementError, match="volunteer 13: placement case 1"):
        Never(13).placements(2, seed=0, max_attempts=3)
