"""The compiled (numba) renderer against the numpy/OpenCV reference path."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drake_us.anatomy import make_patient
from drake_us.geometry import quat_from_axis_angle
from drake_us.ultrasound import UltrasoundError, UltrasoundSimulator, kernel, speckle

needs_numba = pytest.mark.skipif(not kernel.AVAILABLE, reason=kernel.REASON or "numba")


def _poses(pat):
    """Nominal, oblique and pressed, tilted with a side lifted, over a rib, jittered."""
    rng = np.random.default_rng(2)
    qs = [np.array([1.0, 0, 0, 0]), quat_from_axis_angle([1, 1, 0], 0.3),
          quat_from_axis_angle([0, 1, 0], np.radians(20)), np.array([1.0, 0, 0, 0])]
    ps = [np.zeros(3), np.array([0.005, -0.003, 0.0]), np.zeros(3),
          np.array([pat.ribs[0].x0_m, 0.0, 0.0])]
    fs = [8.0, 15.0, 3.0, 20.0]
    for _ in range(3):
        axis = rng.normal(size=3)
        qs.append(quat_from_axis_angle(axis / np.linalg.norm(axis), rng.uniform(0.05, 0.3)))
        ps.append(np.array([*rng.uniform(-0.01, 0.01, 2), 0.0]))
        fs.append(rng.uniform(1.0, 20.0))
    return np.stack(qs), np.stack(ps), np.array(fs)


@needs_numba
@pytest.mark.parametrize("vid", [5, 13])
def test_compiled_path_equals_the_numpy_path(vid):
    pat = make_patient(vid)
    ref = UltrasoundSimulator(pat, kernel="numpy")
    fast = UltrasoundSimulator(pat, kernel="compiled")
    assert (ref.kernel, fast.kernel) == ("numpy", "compiled")
    q, p, f = _poses(pat)
    a, b = ref.simulate(q, p, f), fast.simulate(q, p, f)
    # Geometry and labels are exact (same float32 arithmetic in the same order; the scan
    # conversion reproduces cv2.remap bit for bit).
    np.testing.assert_array_equal(a.polar_labels, b.polar_labels)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.coupling, b.coupling)
    # The envelope differs in the last bits of exp/log (polynomials here, OpenCV's tables
    # there) and of the cumulative loss (a running sum here, an integral image there).
    rel = np.abs(a.envelope - b.envelope) / np.maximum(a.envelope, 1e-6)
    assert np.median(rel) < 2e-5 and rel.max() < 1e-2
    # ... so a few gray levels that sit on a rounding boundary move by one.
    diff = np.abs(a.images.astype(int) - b.images)
    assert diff.max() <= 1
    assert np.mean(diff > 0) < 1e-3


@needs_numba
def test_compiled_speckle_hash_is_the_seeded_one():
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.3, 0.3, (3, 5000)).astype(np.float32)
    out = np.empty(5000, dtype=np.int64)
    for seed in (0, 7, 13, 123456789):
        kernel.tile_rows(pts, np.float32(1.0 / speckle.CELL_M), speckle._OFFSET_CELLS,
                         int(speckle._seed_hash(seed)), out)
        np.testing.assert_array_equal(out, speckle.tile_index(*pts, seed))


@needs_numba
def test_compiled_scan_conversion_is_cv2_remap():
    sim = UltrasoundSimulator(make_patient(13), kernel="compiled")
    L, S = sim._L, sim._S
    rng = np.random.default_rng(1)
    gray = rng.integers(0, 256, (L, S), dtype=np.uint8)
    labels = rng.integers(1, 16, (L, S), dtype=np.uint8)
    coupling = np.ones(L, dtype=np.float32)
    coupling[:10] = 0.2
    coupling[-3:] = 0.49
    pad = np.zeros((L + 1, S + 1), dtype=np.int32)
    pad[:L, :S] = gray
    img = np.full((224, 224), 7, dtype=np.uint8)
    lab = np.full((224, 224), 7, dtype=np.uint8)
    kernel.frame_screen(pad, labels, coupling, sim._scr_pix, sim._scr_base, sim._scr_w,
                        sim._scr_nn, sim._scr_nn_line, img, lab)
    ref = cv2.remap(gray, sim._map1, sim._map2, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    np.testing.assert_array_equal(img, ref)
    off = labels.copy()
    off[coupling < 0.5] = 0
    ref = cv2.remap(off, sim._map_x, sim._map_y, cv2.INTER_NEAREST,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    np.testing.assert_array_equal(lab, ref)


@needs_numba
def test_no_kernel_compiles_after_construction():
    """The constructor loads every kernel signature rendering uses: a batch (whose per-frame
    rotations are slices of the batch's), single frames and reference points add none, so no
    JIT compile can land inside a timed or closed-loop frame."""
    sim = UltrasoundSimulator(make_patient(13), kernel="compiled")
    names = ("frame_geometry", "paint_organs", "ribs", "frame_echo", "frame_display",
             "frame_screen", "contact")
    before = {n: len(getattr(kernel, n).signatures) for n in names}
    q, p, f = _poses(sim.patient)
    sim.render_batch(q, p, f)
    sim.render(q[1], p[1], f[1])
    sim.reference_points(q[2], p[2], f[2])
    assert {n: len(getattr(kernel, n).signatures) for n in names} == before


def test_kernel_option():
    pat = make_patient(5)
    sim = UltrasoundSimulator(pat, kernel="numpy")
    assert sim.kernel == "numpy" and sim.kernel_note == ""
    auto = UltrasoundSimulator(pat)
    assert auto.kernel == ("compiled" if kernel.AVAILABLE else "numpy")
    assert (auto.kernel_note == "") == kernel.AVAILABLE
    with pytest.raises(UltrasoundError, match="kernel must be"):
        UltrasoundSimulator(pat, kernel="fast")
