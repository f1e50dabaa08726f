"""Ultrasound image formation: physics checks, contact, determinism, API."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from drake_us.anatomy import Tissue, make_patient, make_phantom
from drake_us.cohort import cohort
from drake_us.geometry import quat_from_axis_angle
from drake_us.ultrasound import (
    ProbeError,
    ProbeSpec,
    UltrasoundError,
    UltrasoundSimulator,
    kidney_fraction,
)

I4 = np.array([[1.0, 0.0, 0.0, 0.0]])
Z3 = np.zeros((1, 3))


def _kidney(lab):
    return (lab >= Tissue.KIDNEY_CAPSULE) & (lab <= Tissue.RENAL_SINUS)


@pytest.fixture(scope="module")
def sim5():
    return UltrasoundSimulator(make_patient(5))


def test_render_api_shapes_and_sector(sim5):
    img, lab = sim5.render([1, 0, 0, 0], [0, 0, 0], 8.0)
    assert img.shape == (224, 224) and img.dtype == np.uint8
    assert lab.shape == (224, 224) and lab.dtype == np.uint8
    mask = sim5.probe.scan_conversion[2]
    assert np.all(img[~mask] == 0) and np.all(lab[~mask] == Tissue.NONE)
    # top corners and bottom corners are outside the fan; the axis is inside
    assert not mask[0, 0] and not mask[0, -1] and mask[100, 112]
    assert img[mask].mean() > 40
    assert set(np.unique(lab)) <= {int(t) for t in Tissue}


def test_deterministic_and_batch_equals_single(sim5):
    q = np.stack([I4[0], quat_from_axis_angle([1, 0, 0], 0.2),
                  quat_from_axis_angle([0, 0, 1], 0.5)])
    p = np.array([[0, 0, 0], [0.01, 0.0, 0.0], [0.0, 0.005, 0.001]])
    f = np.array([6.0, 12.0, 3.0])
    imgs, labs = sim5.render_batch(q, p, f)
    for i in range(3):
        im, lb = sim5.render(q[i], p[i], f[i])
        np.testing.assert_array_equal(im, imgs[i])
        np.testing.assert_array_equal(lb, labs[i])
    again = UltrasoundSimulator(make_patient(5)).render(q[1], p[1], f[1])
    np.testing.assert_array_equal(again[0], imgs[1])
    # bitwise repeatable down to the float envelope, whatever the thread split of a batch
    one = UltrasoundSimulator(make_patient(5), threads=1).simulate(q, p, f).envelope
    two = sim5.simulate(np.concatenate([q, q]), np.concatenate([p, p]), np.concatenate([f, f]))
    np.testing.assert_array_equal(one, two.envelope[:3])
    np.testing.assert_array_equal(one, two.envelope[3:])
    with pytest.raises(UltrasoundError, match="threads"):
        UltrasoundSimulator(make_patient(5), threads=0)
    other_seed = UltrasoundSimulator(make_patient(5, seed=99)).render(q[1], p[1], f[1])
    assert not np.array_equal(other_seed[0], imgs[1])


def test_bad_input_is_named(sim5):
    with pytest.raises(UltrasoundError, match="q_SP"):
        sim5.render([1, 0, 0], [0, 0, 0], 5.0)
    with pytest.raises(UltrasoundError, match="unit quaternion"):
        sim5.render([2, 0, 0, 0], [0, 0, 0], 5.0)
    with pytest.raises(UltrasoundError, match="force_N contains NaN"):
        sim5.render_batch(I4, Z3, [np.nan])
    with pytest.raises(UltrasoundError, match=r"p_SP must be \[2, 3\]"):
        sim5.render_batch(np.repeat(I4, 2, 0), Z3, [1.0, 2.0])
    with pytest.raises(ProbeError, match="depth_m"):
        ProbeSpec(depth_m=1.0)
    with pytest.raises(UltrasoundError, match="Patient"):
        UltrasoundSimulator("patient")  # type: ignore[arg-type]


def test_polar_labels_match_patient_classification(sim5):
    q = quat_from_axis_angle([1, 1, 0], 0.3)
    for force in (2.0, 15.0):
        pts, lab = sim5.reference_points(q, [0.005, -0.003, 0.0], force)
        ref = sim5.patient.classify(pts.astype(np.float64))
        assert np.mean(ref != lab) < 2e-3


def test_speckle_is_rayleigh_in_homogeneous_tissue():
    sim = UltrasoundSimulator(make_phantom(Tissue.SPLEEN))
    env = sim.simulate(I4, Z3, [8.0], tgc=False).envelope[0]
    region = env[8:-8, 60:220]
    region = region / region.mean(axis=0, keepdims=True)  # remove the depth trend
    snr = region.mean() / region.std()
    assert snr == pytest.approx(1.91, abs=0.08)
    # Rayleigh: the squared envelope is exponential, so P(I > mean I) = 1/e.
    inten = region**2
    assert np.mean(inten > inten.mean()) == pytest.approx(np.exp(-1.0), abs=0.02)


def test_heterogeneous_tissue_is_not_rayleigh():
    sim = UltrasoundSimulator(make_phantom(Tissue.FAT, heterogeneity=None))
    env = sim.simulate(I4, Z3, [8.0], tgc=False).envelope[0][8:-8, 60:220]
    env = env / env.mean(axis=0, keepdims=True)
    assert env.mean() / env.std() < 1.6


@pytest.mark.parametrize("tissue", [Tissue.VISCERA, Tissue.MUSCLE])
def test_mean_echo_falls_at_the_attenuation_rate(tissue):
    sim = UltrasoundSimulator(make_phantom(tissue))
    res = sim.simulate(I4, Z3, [8.0], tgc=False)
    mean = res.envelope[0].mean(axis=0)
    depth_cm = sim.probe.sample_depths_m * 100
    sel = (depth_cm > 4) & (depth_cm < 14)
    slope = np.polyfit(depth_cm[sel], 20 * np.log10(mean[sel]), 1)[0]
    alpha = sim.patient.properties[tissue].attenuation_db_cm_mhz
    expected = -2 * alpha * sim.probe.centre_frequency_hz / 1e6  # round trip, dB/cm
    assert slope == pytest.approx(expected, rel=0.06)
    # with TGC the scanner compensates its preset attenuation
    on = sim.simulate(I4, Z3, [8.0])
    np.testing.assert_array_equal(on.envelope, res.envelope)  # the envelope is before TGC
    with_tgc = on.envelope[0].mean(axis=0) * on.tgc_gain
    tgc_slope = np.polyfit(depth_cm[sel], 20 * np.log10(with_tgc[sel]), 1)[0]
    preset = sim.probe.tgc_db_cm_mhz * 2 * sim.probe.centre_frequency_hz / 1e6
    assert tgc_slope == pytest.approx(expected + preset, abs=0.3)


def test_columns_behind_a_rib_are_darker():
    pat = make_patient(2)
    sim = UltrasoundSimulator(pat)
    rib = pat.ribs[0]
    res = sim.simulate(I4, np.array([[rib.x0_m, 0, 0]]), [8.0])
    lab = res.polar_labels[0]
    db = 20 * np.log10(res.envelope[0] * res.tgc_gain + 1e-12)
    is_rib = lab == Tissue.RIB
    rib_lines = np.flatnonzero(is_rib.any(axis=1))
    assert rib_lines.size >= 10
    deepest = int(np.flatnonzero(is_rib.any(axis=0)).max())
    below = slice(deepest + 15, deepest + 80)
    near = np.zeros(lab.shape[0], dtype=bool)
    for k in rib_lines:
        near[max(k - 3, 0):k + 4] = True
    clear = np.flatnonzero(~near)
    # scan lines (polar columns) through a rib are far darker behind it than their neighbours
    inner = [k for k in rib_lines if near[k - 2:k + 3].all()]
    assert len(inner) >= 4 and clear.size >= 10
    assert db[clear, below].mean() - db[inner, below].mean() > 25.0
    # the rib's surface is a bright echo, and the screen shows the shadow under the centre rib
    img, slab = res.images[0], res.labels[0]
    rows = np.flatnonzero((slab[:, 104:120] == Tissue.RIB).any(axis=1))
    assert rows.size > 0
    assert img[rows.min() - 2:rows.min() + 3, 104:120].max() > 200
    shadow = img[rows.max() + 10:rows.max() + 50, 108:116].mean()
    assert shadow < 0.3 * img[rows.max() + 10:rows.max() + 50][:, [40, 41, 182, 183]].mean() or (
        shadow < 15)


def test_kidney_visible_in_nominal_view_of_every_volunteer_and_deeper_for_high_bmi():
    depths, bmis = [], []
    for v in cohort():
        sim = UltrasoundSimulator(make_patient(v.id))
        res = sim.simulate(I4, Z3, [8.0])
        img, lab = res.images[0], res.labels[0]
        frac = kidney_fraction(lab)
        assert frac > 0.05, f"volunteer {v.id}: kidney fraction {frac:.3f}"
        # visible = contrast: the renal sinus is brighter than the cortex around it
        sinus = img[lab == Tissue.RENAL_SINUS]
        cortex = img[lab == Tissue.KIDNEY_CORTEX]
        assert sinus.size > 50 and sinus.mean() > cortex.mean() + 30, f"volunteer {v.id}"
        col = lab[:, 108:116]
        depths.append(np.flatnonzero(_kidney(col).any(axis=1))[0])
        bmis.append(v.bmi)
    assert spearmanr(bmis, depths).statistic > 0.7


def test_force_compresses_superficial_layers_by_the_stiffness_model(sim5):
    pat, pr = sim5.patient, sim5.probe
    res = sim5.simulate(np.repeat(I4, 2, 0), np.zeros((2, 3)), [5.0, 20.0])
    centre = pr.elements // 2
    top = [np.flatnonzero(_kidney(res.polar_labels[i, centre]))[0] for i in range(2)]
    moved = (top[0] - top[1]) * pr.sample_spacing_m
    expected = pat.indentation_m(20.0) - pat.indentation_m(5.0)
    assert expected > 0.005
    assert moved == pytest.approx(expected, abs=1.5 * pr.sample_spacing_m)
    # and on the screen the kidney's first row moves up by about the same amount
    rows = [np.flatnonzero(_kidney(res.labels[i][:, 110:114]).any(axis=1))[0] for i in range(2)]
    assert (rows[0] - rows[1]) * pr.pixel_size_m == pytest.approx(expected, abs=2 * pr.pixel_size_m)
    np.testing.assert_allclose(res.indentation_m, pat.indentation_m(np.array([5.0, 20.0])))


def test_no_contact_is_black_and_lifted_side_is_dark(sim5):
    mask = sim5.probe.scan_conversion[2]
    for force in (0.0, 0.3):
        img, lab = sim5.render([1, 0, 0, 0], [0, 0, 0], force)
        assert img[mask].mean() < 1.0 and np.percentile(img[mask], 99.5) < 10
        assert np.all(lab == Tissue.NONE)
    # lifted: the whole probe 5 mm above the skin, even if the force says otherwise
    img, _ = sim5.render([1, 0, 0, 0], [0, 0, -0.005 - sim5.patient.indentation_m(8.0)], 8.0)
    assert img[mask].mean() < 1.0
    # tilted 20 degrees about the elevation axis at light force: the +x (right) side lifts off
    q = quat_from_axis_angle([0, 1, 0], np.radians(20))
    res = sim5.simulate(q[None], Z3, [3.0])
    img, lab = res.images[0], res.labels[0]
    left, right = img[:, :80][mask[:, :80]].mean(), img[:, 144:][mask[:, 144:]].mean()
    assert right < 0.35 * left
    assert res.coupling[0, :20].min() > 0.9 and res.coupling[0, -20:].max() < 0.1
    assert (lab[:, 150:] == Tissue.NONE).mean() > 0.95
    # a beam grazing the skin does not couple, however hard the probe presses
    grazing = sim5.render(quat_from_axis_angle([1, 0, 0], np.radians(85)), [0, 0, 0], 25.0)[0]
    assert grazing[mask].mean() < 1.0
    # the same tilt pressed hard couples again
    res_hard = sim5.simulate(q[None], Z3, [25.0])
    assert res_hard.coupling[0].mean() > res.coupling[0].mean() + 0.2


def test_low_force_ramps_coupling(sim5):
    means = [sim5.render([1, 0, 0, 0], [0, 0, 0], f)[0].mean() for f in (0.4, 1.0, 1.5, 3.0)]
    assert means[0] < 1.0 < means[1] < means[2] < means[3]


def test_speckle_belongs_to_the_tissue():
    sim = UltrasoundSimulator(make_phantom(Tissue.SPLEEN))
    dz = sim.probe.sample_spacing_m
    def env(p):
        e = sim.simulate(I4, np.asarray([p]), [8.0]).envelope[0]
        return e / e.mean(axis=0, keepdims=True)  # remove the depth trend

    a = env([0.0, 0.0, 0.0])
    b = env([0.0, 0.0, dz])
    lines = slice(sim.probe.elements // 2 - 4, sim.probe.elements // 2 + 5)
    S = sim.probe.samples_per_line
    k0 = int(0.05 / dz)  # below the phantom's 30 mm compliant layer
    deep, deep1 = slice(k0, S - 2), slice(k0 + 1, S - 1)
    shifted = np.corrcoef(b[lines, deep].ravel(), a[lines, deep1].ravel())[0, 1]
    same_index = np.corrcoef(b[lines, deep].ravel(), a[lines, deep].ravel())[0, 1]
    assert shifted > 0.9 and same_index < 0.3
    # a tiny lateral move keeps the pattern; a large one changes it
    small = env([5e-5, 0.0, 0.0])
    large = env([5e-3, 0.0, 0.0])
    c_small = np.corrcoef(small[:, deep].ravel(), a[:, deep].ravel())[0, 1]
    c_large = np.corrcoef(large[:, deep].ravel(), a[:, deep].ravel())[0, 1]
    assert c_small > 0.8 and c_large < 0.3


def test_kidney_fraction_helper():
    lab = np.zeros((10, 10), dtype=np.uint8)
    assert kidney_fraction(lab) == 0.0
    lab[:5] = Tissue.MUSCLE
    lab[:2] = Tissue.KIDNEY_CORTEX
    assert kidney_fraction(lab) == pytest.approx(0.4)
    np.testing.assert_allclose(kidney_fraction(np.stack([lab, lab])), [0.4, 0.4])
    with pytest.raises(UltrasoundError):
        kidney_fraction(np.zeros(5))


def _phantom_with(**changes):
    import dataclasses

    return dataclasses.replace(make_phantom(Tissue.VISCERA), **changes)


def test_gas_gives_a_bright_surface_and_a_dirty_shadow():
    from drake_us.anatomy import Ellipsoid

    gas = Ellipsoid(np.array([0.0, 0.0, 0.05]), np.eye(3), np.array([0.008, 0.008, 0.006]))
    sim = UltrasoundSimulator(_phantom_with(gas=(gas,)))
    res = sim.simulate(I4, Z3, [8.0])
    db = 20 * np.log10(res.envelope[0] * res.tgc_gain + 1e-12)
    lab = res.polar_labels[0]
    L = sim.probe.elements
    hit = [k for k in range(L) if (lab[k] == Tissue.BOWEL_GAS).any()]
    assert len(hit) >= 6
    centre = L // 2
    k_gas = int(np.flatnonzero(lab[centre] == Tissue.BOWEL_GAS)[0])
    dz = sim.probe.sample_spacing_m
    far = slice(k_gas + int(0.03 / dz), k_gas + int(0.07 / dz))
    clear = [k for k in range(L) if abs(k - centre) > 30]
    # total shadow far behind the gas, a very bright gas surface, and ring-down just behind it
    assert db[clear, far].mean() - db[centre, far].mean() > 30
    assert db[centre, k_gas - 1:k_gas + 2].max() > db[clear, k_gas].mean() + 15
    tail = db[centre, k_gas + 3:k_gas + int(0.01 / dz)].mean()
    assert tail > db[centre, far].mean() + 15


def test_specular_echo_is_strongest_at_normal_incidence():
    from drake_us.anatomy import Layer

    # a flat muscle / fat interface 30 mm deep: the beam meets it head-on on the axis and at
    # about 37 degrees on the outermost lines
    sim = UltrasoundSimulator(_phantom_with(layers=(Layer(Tissue.MUSCLE, 0.03),),
                                            deep_tissue=Tissue.FAT))
    res = sim.simulate(I4, Z3, [0.6 * sim.probe.full_coupling_force_N + 0.4 * 2.0])
    env = res.envelope[0]
    lab = res.polar_labels[0]

    def peak(k):
        j = int(np.flatnonzero(lab[k] == Tissue.FAT)[0])
        return 20 * np.log10(env[k, j - 2:j + 3].max())

    centre, edge = sim.probe.elements // 2, 3
    # attenuation on the longer oblique path costs ~1 dB; cos^4(37 deg) costs ~8 dB
    assert peak(centre) - peak(edge) > 4.0


def test_wall_deformation_is_inverted_exactly(sim5):
    pat, pr = sim5.patient, sim5.probe
    force = 15.0
    delta = pat.indentation_m(force)
    pts, _ = sim5.reference_points([1, 0, 0, 0], [0, 0, 0], force)
    centre = pts[pr.elements // 2]  # the vertical central line: x = y = 0
    d_ref = pat.depth_below_skin_m(centre.astype(np.float64))
    d_def = delta + pr.sample_depths_m  # where those samples are in the pressed patient
    b_ref, b_def = pat.compressed_boundaries_m(delta)
    wall = d_ref < pat.wall_thickness_m
    assert wall.sum() > 10
    # forward-mapping the recovered undeformed depths reproduces the deformed sample depths
    np.testing.assert_allclose(np.interp(d_ref[wall], b_ref, b_def), d_def[wall], atol=2e-5)
    # below the wall nothing moves (up to the torso's axis plane, beyond which the cylinder
    # model counts everything as deep); the first sample sits just under the skin
    below = ~wall & (d_def < pat.torso_radius_m - 0.01)
    assert below.sum() > 100
    np.testing.assert_allclose(d_ref[below], d_def[below], atol=2e-5)
    assert 0 < d_ref[0] < pr.sample_spacing_m


def test_long_axis_pose_shows_more_kidney_than_the_nominal_view():
    from drake_us.ultrasound import kidney_view

    better = 0
    for vid in (1, 7, 13, 18, 21):
        pat = make_patient(vid)
        sim = UltrasoundSimulator(pat)
        nominal = kidney_view(sim.render(*pat.target_pose(), 8.0)[1])
        long_axis = kidney_view(sim.render(*pat.kidney_long_axis_pose(), 8.0)[1])
        better += (long_axis.fraction > nominal.fraction
                   and long_axis.sinus_fraction > nominal.sinus_fraction)
    assert better >= 4


# Reference rendering: statistics of the renderer before its speed-up (issue 15, commit 4a094ca),
# per volunteer and pose of _reference_poses: screen-image mean and standard deviation, the mean
# gray level of each 56 x 56 block (row-major) and the screen label histogram (Tissue 0..15).
# The optimised numpy renderer reproduces them exactly on the development machine; the
# tolerances absorb last-bit differences of other CPUs/BLAS builds and of the compiled kernels
# (gray levels on a rounding boundary, see tests/test_ultrasound_kernel.py).
_REFERENCE = {
    5: [
        (82.095, 59.63, [16.03, 98.2, 99.53, 15.62, 92.82, 121.21, 115.95, 58.61, 118.81, 98.23,
                         96.24, 104.41, 58.0, 60.25, 75.31, 84.3],
         [9232, 0, 260, 2642, 871, 9811, 7424, 514, 5774, 739, 1050, 2091, 129, 0, 0, 9639]),
        (90.14, 63.594, [17.65, 104.99, 101.66, 19.15, 86.26, 118.41, 77.06, 37.6, 123.4, 141.79,
                         120.87, 58.81, 110.8, 138.76, 133.67, 51.38],
         [9232, 0, 269, 2279, 855, 3933, 6896, 0, 0, 0, 0, 501, 353, 0, 0, 25858]),
        (57.476, 61.522, [17.19, 100.2, 29.79, 0.0, 89.37, 119.23, 48.96, 0.0, 94.98, 103.45,
                          89.77, 0.0, 40.24, 77.38, 106.97, 2.09],
         [23767, 1, 152, 1504, 517, 6129, 5562, 488, 5781, 732, 1056, 479, 0, 0, 0, 4008]),
        (65.075, 63.951, [17.81, 104.22, 95.97, 6.87, 84.74, 91.84, 63.76, 32.21, 100.95, 86.3,
                          100.29, 42.9, 43.78, 39.31, 92.77, 37.49],
         [9232, 0, 252, 1666, 732, 6859, 5291, 384, 5387, 710, 1048, 3632, 442, 0, 0, 14541]),
    ],
    13: [
        (93.526, 63.223, [17.99, 94.93, 98.35, 18.72, 100.2, 134.54, 130.24, 72.45, 138.0, 113.0,
                          114.56, 130.17, 87.12, 67.24, 78.91, 100.0],
         [9232, 0, 208, 3950, 848, 8744, 6849, 414, 3994, 723, 762, 3221, 144, 0, 0, 11087]),
        (91.374, 64.442, [21.12, 106.88, 99.74, 18.16, 104.47, 124.5, 94.03, 56.16, 109.59,
                          115.08, 152.67, 71.57, 78.14, 105.32, 147.65, 56.9],
         [9232, 0, 212, 3369, 898, 2666, 8097, 468, 2558, 253, 0, 2902, 335, 0, 0, 19186]),
        (67.936, 67.868, [21.55, 96.12, 28.85, 0.0, 110.3, 132.39, 67.5, 0.0, 111.39, 114.36,
                          120.99, 0.25, 50.02, 85.99, 138.5, 8.77],
         [22655, 1, 122, 2405, 570, 5899, 6214, 419, 3989, 723, 758, 1529, 0, 0, 0, 4892]),
        (72.956, 65.249, [20.99, 106.18, 98.93, 15.05, 91.79, 96.84, 72.17, 64.54, 110.9, 88.57,
                          111.21, 60.35, 53.32, 40.33, 98.73, 37.38],
         [9232, 0, 192, 2422, 724, 6018, 4923, 432, 3988, 730, 754, 4810, 370, 0, 0, 15581]),
    ],
}


def _reference_poses(pat):
    """Nominal, oblique and pressed, tilted with the right side lifted, over a rib."""
    return [
        ([1.0, 0, 0, 0], [0.0, 0.0, 0.0], 8.0),
        (quat_from_axis_angle([1, 1, 0], 0.3), [0.005, -0.003, 0.0], 15.0),
        (quat_from_axis_angle([0, 1, 0], np.radians(20)), [0.0, 0.0, 0.0], 3.0),
        ([1.0, 0, 0, 0], [pat.ribs[0].x0_m, 0.0, 0.0], 20.0),
    ]


@pytest.mark.parametrize("kernel", ["numpy", "compiled"])
@pytest.mark.parametrize("vid", sorted(_REFERENCE))
def test_renderer_matches_the_reference_rendering(vid, kernel):
    from drake_us.ultrasound import kernel as compiled

    if kernel == "compiled" and not compiled.AVAILABLE:
        pytest.skip(compiled.REASON)
    pat = make_patient(vid)
    sim = UltrasoundSimulator(pat, kernel=kernel)
    for (q, p, f), (mean, std, blocks, counts) in zip(_reference_poses(pat), _REFERENCE[vid]):
        img, lab = sim.render(q, p, f)
        assert img.mean() == pytest.approx(mean, abs=0.05)
        assert img.std() == pytest.approx(std, abs=0.05)
        np.testing.assert_allclose(img.reshape(4, 56, 4, 56).mean(axis=(1, 3)).ravel(), blocks,
                                   atol=0.25)
        np.testing.assert_allclose(np.bincount(lab.ravel(), minlength=16), counts, atol=20)


def test_tile_index_follows_its_definition():
    from drake_us.ultrasound import speckle

    # the hash as documented, one axis at a time
    def tile_index(x, y, z, seed):
        ix, iy, iz = ((np.asarray(a, np.float32) * np.float32(1 / speckle.CELL_M)
                       + np.float32(1 << 16)).astype(np.uint32) for a in (x, y, z))
        h = ((ix >> 5) * np.uint32(73856093)) ^ ((iy >> 5) * np.uint32(19349663))
        h ^= (iz >> 5) * np.uint32(83492791)
        h ^= np.uint32((seed * 2654435761) & 0xFFFFFFFF)
        h *= np.uint32(0x9E3779B1)
        ix, iy, iz = (ix + (h >> 27)) & 31, (iy + (h >> 22)) & 31, (iz + (h >> 17)) & 31
        return (ix.astype(np.intp) << 10) | (iy << 5) | iz

    rng = np.random.default_rng(4)
    x, y, z = rng.uniform(-0.3, 0.3, (3, 50, 70)).astype(np.float32)
    for seed in (0, 7, 123456789):
        np.testing.assert_array_equal(speckle.tile_index(x, y, z, seed), tile_index(x, y, z, seed))
    out = np.empty((50, 70), dtype=np.intp)
    scratch = (np.empty((3, 50, 70), np.float32), np.empty((3, 50, 70), np.uint32))
    p = np.stack([x, y, z])
    speckle.tile_index_stacked(p, 7, out=out, scratch=scratch)
    np.testing.assert_array_equal(out, tile_index(x, y, z, 7))


def test_results_do_not_alias_the_renderers_buffers(sim5):
    q = quat_from_axis_angle([1, 0, 0], 0.2)
    first = sim5.simulate(q[None], Z3, [8.0])
    kept = [a.copy() for a in (first.images, first.labels, first.envelope, first.polar_labels)]
    pts, lab = sim5.reference_points(q, [0, 0, 0], 8.0)
    pts_kept, lab_kept = pts.copy(), lab.copy()
    sim5.render_batch(np.repeat(I4, 3, 0), np.array([[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0]]),
                      [3.0, 12.0, 20.0])
    for a, b in zip((first.images, first.labels, first.envelope, first.polar_labels), kept):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pts, pts_kept)
    np.testing.assert_array_equal(lab, lab_kept)
    # the force law is the patient's, exactly
    forces = np.array([0.0, 3.0, 12.5, 40.0, 1e4])
    res = sim5.simulate(np.repeat(I4, 5, 0), np.zeros((5, 3)), forces)
    np.testing.assert_array_equal(res.indentation_m, sim5.patient.indentation_m(forces))


def test_many_organ_ellipsoids_paint_in_order():
    import dataclasses

    from drake_us.anatomy import Ellipsoid

    pat = make_patient(13)
    # 30 extra gas pockets in the image plane below the wall: more ellipsoids than a 24-bit
    # float word holds
    rng = np.random.default_rng(3)
    gas = tuple(Ellipsoid(np.array([rng.uniform(-0.04, 0.04), 0.0, rng.uniform(0.07, 0.13)]),
                          np.eye(3), np.array([0.006, 0.005, 0.004])) for _ in range(30))
    pat = dataclasses.replace(pat, gas=pat.gas + gas)
    sim = UltrasoundSimulator(pat)
    assert len(sim._paint) > 24
    pts, lab = sim.reference_points([1, 0, 0, 0], [0, 0, 0], 8.0)
    assert (lab == Tissue.BOWEL_GAS).sum() > 200
    # the kidney paints after the gas (later ellipsoids win), as the classifier orders them
    assert np.mean(pat.classify(pts.astype(np.float64)) != lab) < 2e-3
