"""Examination scores on synthetic label sequences and probe poses, and their aggregation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drake_us.anatomy import Tissue, make_patient
from drake_us.geometry import matrix_to_quat
from drake_us.ultrasound import UltrasoundSimulator, kidney_fraction
from drake_us.views import (
    SCAN_PHASE,
    EpisodeRun,
    EpisodeScorer,
    EpisodeScores,
    LongAxisReference,
    ScoreConfig,
    ScoreError,
    ViewScore,
    aggregate,
    bootstrap_interval,
    format_table,
    held_view,
    kidney_fraction_of,
    kidney_long_axis_S,
    kidney_voxels,
    label_counts,
    plane_coverage,
    sinus_fraction,
    t_interval,
    wilson_interval,
)

N_PIX = 224 * 224


def label_map(kidney: int = 100, sinus: int = 50) -> np.ndarray:
    """Viscera everywhere, a kidney square of side ``kidney`` px with a sinus square inside."""
    lab = np.full((224, 224), Tissue.VISCERA, np.uint8)
    lab[50:50 + kidney, 60:60 + kidney] = Tissue.KIDNEY_CORTEX
    lab[60:60 + sinus, 70:70 + sinus] = Tissue.RENAL_SINUS
    return lab


class FixedRenderer:
    """Renders the reference view as ``label_map()`` whatever the force."""

    def __init__(self):
        self.calls = 0

    def render_batch(self, q, p, f):
        self.calls += 1
        n = len(f)
        return np.zeros((n, 224, 224), np.uint8), np.repeat(label_map()[None], n, axis=0)


@pytest.fixture(scope="module")
def patient():
    return make_patient(13)


@pytest.fixture(scope="module")
def scorer(patient):
    return EpisodeScorer(patient, LongAxisReference(patient, FixedRenderer()))


def run_from(labels, q=(1.0, 0, 0, 0), p=(0.0, 0, 0), force=8.0, phase=2, rate_hz=10.0):
    labels = np.asarray(labels)
    n = labels.shape[0]
    q = np.broadcast_to(np.asarray(q, float), (n, 4))
    p = np.broadcast_to(np.asarray(p, float), (n, 3))
    return EpisodeRun(np.arange(n) / rate_hz + 3.0, np.concatenate([q, p], 1),
                      np.full(n, force), labels, np.broadcast_to(phase, (n,)))


def test_scan_phase_is_the_supervisors():
    from drake_us.control import Phase

    assert SCAN_PHASE == Phase.SCAN


def test_fractions(patient):
    lab = label_map(100, 50)
    assert sinus_fraction(lab[None])[0] == pytest.approx(2500 / 10000)
    assert sinus_fraction(np.full((1, 224, 224), Tissue.FAT, np.uint8))[0] == 0.0
    # the kidney fraction from label counts is the ultrasound package's own definition
    sim = UltrasoundSimulator(patient)
    _, labs = sim.render_batch(np.array([[1.0, 0, 0, 0], [0.9962, 0.0872, 0, 0]]),
                               np.zeros((2, 3)), np.array([1.0, 9.0]))
    assert np.allclose(kidney_fraction_of(label_counts(labs)), kidney_fraction(labs))
    assert (labs == Tissue.NONE).any()  # the denominator excludes the uncoupled sector
    with pytest.raises(ScoreError, match="labels outside"):
        label_counts(np.full((1, 224, 224), 40, np.int16))


def test_long_axis_held_1_2_s_passes_and_0_8_s_fails(scorer):
    good, other = label_map(), label_map(kidney=40, sinus=20)  # other: too little kidney
    for n_good, acquired in ((12, True), (8, False), (10, True)):
        seq = [other] * 5 + [good] * n_good + [other] * 5
        s = scorer.score(run_from(seq))
        assert s.long_axis.acquired is acquired, n_good
        assert s.long_axis.longest_hold_s == pytest.approx(n_good / 10)
        if acquired:
            assert s.long_axis.time_to_acquire_s == pytest.approx(0.5)  # from the scan start
        else:
            assert math.isnan(s.long_axis.time_to_acquire_s)
    # broken holds do not add up: 6 + 6 frames with a one-frame gap
    s = scorer.score(run_from([good] * 6 + [other] + [good] * 6))
    assert not s.long_axis.acquired and s.long_axis.qualifying_frames == 12


def test_long_axis_needs_the_sinus_the_ratio_and_the_scan_phase(scorer):
    tangential = label_map(kidney=100, sinus=0)       # all kidney, no sinus
    small = label_map(kidney=94, sinus=50)            # 0.88 of the reference's kidney
    just = label_map(kidney=96, sinus=50)             # 0.92
    sparse_sinus = label_map(kidney=100, sinus=44)    # 0.19 sinus
    assert not scorer.score(run_from([tangential] * 15)).long_axis.acquired
    assert not scorer.score(run_from([small] * 15)).long_axis.acquired
    assert scorer.score(run_from([just] * 15)).long_axis.acquired
    assert not scorer.score(run_from([sparse_sinus] * 15)).long_axis.acquired
    # the alignment (phase 1) does not count
    assert not scorer.score(run_from([label_map()] * 15, phase=1)).long_axis.acquired
    # the reference is rendered once per force bin and cached
    ref = LongAxisReference(scorer.patient, FixedRenderer())
    ref.fraction([7.6, 8.4, 8.0])
    ref.fraction([8.2, 12.0])
    assert ref.renderer.calls == 2 and sorted(ref._fraction) == [8, 12]
    assert ref.fraction(3.0) == pytest.approx(10000 / N_PIX)


def test_long_axis_reference_view_of_the_simulator_qualifies(patient):
    sim = UltrasoundSimulator(patient)
    q, p = patient.kidney_long_axis_pose()
    _, lab = sim.render(q, p, 10.0)
    scorer = EpisodeScorer(patient, LongAxisReference(patient, sim))
    s = scorer.score(run_from([lab] * 11, q=q, p=p, force=10.0))
    assert s.long_axis.acquired
    # the vertical start view of volunteer 13 shows too little renal sinus
    _, lab0 = sim.render([1.0, 0, 0, 0], [0.0, 0, 0], 10.0)
    assert sinus_fraction(lab0[None])[0] < 0.2
    assert not scorer.score(run_from([lab0] * 11, force=10.0)).long_axis.acquired


def _plane_pose(patient, normal_S, through_S, depth_m=0.06):
    """A probe pose whose image plane has normal ``normal_S`` (= y_P) and passes ``through_S``
    ``depth_m`` below the face, the beam as close to S z as the plane allows."""
    y = np.asarray(normal_S, float) / np.linalg.norm(normal_S)
    z = np.array([0.0, 0, 1]) - y[2] * y
    z /= np.linalg.norm(z)
    R = np.stack([np.cross(y, z), y, z], axis=1)
    return matrix_to_quat(R), np.asarray(through_S, float) - depth_m * z


def test_short_axis_perpendicular_plane_passes_and_in_plane_fails(scorer, patient):
    a = kidney_long_axis_S(patient)
    c = patient.kidney_centre_S
    kid = label_map(kidney=60, sinus=0)
    q_perp, p_perp = _plane_pose(patient, a, c)
    assert scorer.score(run_from([kid] * 12, q=q_perp, p=p_perp)).short_axis.acquired
    assert not scorer.score(run_from([kid] * 8, q=q_perp, p=p_perp)).short_axis.acquired
    # no kidney on screen: no short-axis view
    none = np.full((12, 224, 224), Tissue.VISCERA, np.uint8)
    assert not scorer.score(run_from(none, q=q_perp, p=p_perp)).short_axis.acquired
    # tilted 25 degrees from perpendicular: fails; 15 degrees: passes
    side = np.cross(a, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    for deg, ok in ((25.0, False), (15.0, True)):
        n = math.cos(math.radians(deg)) * a + math.sin(math.radians(deg)) * side
        q, p = _plane_pose(patient, n, c)
        assert scorer.score(run_from([kid] * 12, q=q, p=p)).short_axis.acquired is ok, deg
    # the long-axis view (the long axis in the plane) is no short-axis view
    q_long, p_long = patient.kidney_long_axis_pose()
    assert not scorer.score(run_from([kid] * 12, q=q_long, p=p_long)).short_axis.acquired


def test_coverage_of_a_full_sweep_and_of_a_single_plane(patient):
    vox = kidney_voxels(patient, 0.001)
    k = patient.kidney
    vol = 4 / 3 * math.pi * float(np.prod(k.outer.semi_axes_m))
    assert vox.shape[0] * 1e-9 == pytest.approx(vol, rel=0.02)
    # one plane through the centre, normal to the kidney's thinnest axis (semi-axis c)
    c_semi = float(k.outer.semi_axes_m[1])
    q, p = _plane_pose(patient, k.outer.R_SE[:, 1], k.centre_S)
    one = plane_coverage(vox, np.concatenate([q, p])[None]).mean()
    h = 0.002
    slab = 0.75 * (2 * h / c_semi - 2 * h**3 / (3 * c_semi**3))  # ellipsoid slab |y| <= h
    assert one == pytest.approx(slab, rel=0.15)
    # a fan sweep through the organ from the long-axis pose covers nearly all of it
    q0, p0 = patient.kidney_long_axis_pose()
    from drake_us.geometry import quat_from_axis_angle, quat_multiply
    fans = np.radians(np.linspace(-30, 30, 61))
    qs = np.array([quat_multiply(q0, quat_from_axis_angle([1.0, 0, 0], f)) for f in fans])
    poses = np.concatenate([qs, np.tile(p0 + [0, 0, 0.005], (len(fans), 1))], axis=1)
    assert plane_coverage(vox, poses).mean() > 0.95
    # a held probe is one plane however long it is held (and poses repeat bit for bit)
    held = np.repeat(np.concatenate([q, p])[None], 50, axis=0)
    assert np.array_equal(plane_coverage(vox, held), plane_coverage(vox, held[:1]))
    # a plane far away from the kidney covers nothing; the beam pointing out of the body neither
    far = np.concatenate([q, p + [0.3, 0, 0]])[None]
    assert plane_coverage(vox, far).mean() == 0.0
    flipped = np.concatenate([[0.0, 1.0, 0, 0], p])[None]  # rotated 180 deg about x: beam up
    assert plane_coverage(vox, flipped).mean() < 0.01
    # episode coverage counts scan-phase frames in contact only
    sc = EpisodeScorer(patient, LongAxisReference(patient, FixedRenderer()))
    labs = np.repeat(label_map()[None], len(fans), axis=0)
    n = len(fans)
    run = EpisodeRun(np.arange(n) * 0.1, poses, np.full(n, 8.0), labs, np.full(n, 2))
    assert sc.score(run).coverage > 0.95
    light = EpisodeRun(np.arange(n) * 0.1, poses, np.full(n, 1.0), labs, np.full(n, 2))
    assert sc.score(light).coverage == 0.0
    align = EpisodeRun(np.arange(n) * 0.1, poses, np.full(n, 8.0), labs, np.full(n, 1))
    assert sc.score(align).coverage == 0.0 and sc.score(align).n_scan_frames == 0


def test_held_view_edges():
    t = np.arange(20) * 0.1
    ok = np.zeros(20, bool)
    assert held_view(ok, t, 1.0) == ViewScore(False, float("nan"), 0.0, 0) or \
        math.isnan(held_view(ok, t, 1.0).time_to_acquire_s)
    ok[-10:] = True  # a run at the very end
    s = held_view(ok, t, 1.0, t0=0.0)
    assert s.acquired and s.time_to_acquire_s == pytest.approx(1.0)
    with pytest.raises(ScoreError, match="held_view"):
        held_view(ok[:5], t, 1.0)


def test_bad_runs_are_clear_errors():
    lab = np.zeros((3, 224, 224), np.uint8)
    good = dict(time_s=np.arange(3.0), pose_S=np.tile([1.0, 0, 0, 0, 0, 0, 0], (3, 1)),
                normal_force_N=np.ones(3), labels=lab, phase=np.full(3, 2))
    EpisodeRun(**good)
    with pytest.raises(ScoreError, match="pose_S"):
        EpisodeRun(**{**good, "pose_S": np.zeros((3, 6))})
    with pytest.raises(ScoreError, match="labels"):
        EpisodeRun(**{**good, "labels": np.zeros((3, 100, 100))})
    with pytest.raises(ScoreError, match="normal_force_N"):
        EpisodeRun(**{**good, "normal_force_N": np.array([1.0, np.nan, 1.0])})
    with pytest.raises(ScoreError, match="increase"):
        EpisodeRun(**{**good, "time_s": np.array([0.0, 0.0, 1.0])})
    with pytest.raises(ScoreError, match="unit quaternion"):
        EpisodeRun(**{**good, "pose_S": np.zeros((3, 7))})
    with pytest.raises(ScoreError, match="voxel_m"):
        ScoreConfig(voxel_m=0.0)


def test_intervals():
    lo, hi = wilson_interval(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(
        0.2775, abs=1e-4)
    assert wilson_interval(10, 10)[1] == 1.0
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ScoreError):
        wilson_interval(3, 2)
    m, lo, hi = t_interval([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and hi - m == pytest.approx(3.18245 * np.std([1, 2, 3, 4], ddof=1) / 2,
                                                rel=1e-4)
    assert math.isnan(t_interval([1.0])[1]) and math.isnan(t_interval([])[0])
    m, lo, hi = bootstrap_interval(np.arange(100.0), seed=1)
    assert m == 49.5 and 40 < lo < 49.5 < hi < 59


def test_aggregate_makes_one_row_per_policy():
    def ep(long_ok, short_ok, cov, t_long, rmse):
        return EpisodeScores(ViewScore(long_ok, t_long if long_ok else float("nan"), 1.2, 12),
                             ViewScore(short_ok, 3.0 if short_ok else float("nan"), 1.0, 10),
                             cov, 100, 80, {"force_rmse_N": rmse, "max_force_N": 10 + rmse})
    expert = [ep(True, True, 0.8, 4.0, 0.3), ep(True, False, 0.7, 6.0, 0.4),
              ep(False, True, 0.9, 0.0, 0.5)]
    hold = [ep(False, False, 0.1, 0.0, 0.2)] * 3
    rows = [aggregate("expert", expert), aggregate("hold-still", hold)]
    r = rows[0]
    assert r["episodes"] == 3 and r["long_axis_successes"] == 2
    assert r["long_axis_rate"] == pytest.approx(2 / 3)
    assert r["long_axis_ci"] == pytest.approx(wilson_interval(2, 3))
    assert r["long_axis_time_s_mean"] == pytest.approx(5.0)  # over the two that acquired
    assert r["coverage_mean"] == pytest.approx(0.8) and r["coverage_ci"][0] < 0.8
    assert r["force_rmse_N_mean"] == pytest.approx(0.4) and r["max_force_N_max"] == 10.5
    assert rows[1]["long_axis_rate"] == 0.0 and math.isnan(rows[1]["long_axis_time_s_mean"])
    table = format_table(rows, extras=("force_rmse_N",))
    lines = table.splitlines()
    assert len(lines) == 4 and "expert" in lines[2] and "hold-still" in lines[3]
    assert "67 %" in lines[2] and "0 %" in lines[3]
