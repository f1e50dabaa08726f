"""Force-aware B-mode image formation for a curvilinear probe on a patient model.

Pipeline for each frame (vectorised over scan lines x samples, float32; a batch's frames are
split over worker threads):

1. Probe pose ``(q_SP, p_SP)`` and contact force ``F``: the probe goes ``indentation_m(F)`` deeper
   along S ``+z``. Each element's gap to the skin decides its coupling (see ``_contact``); the
   tissue column under each coupled element is displaced by the element's local indentation
   ``u_j`` with the series-spring strain profile of the wall layers (soft layers shorten more,
   the wall's inner surface and everything below stay fixed in S).
2. Every sample point of the polar grid is mapped to its undeformed position and classified
   (tissue label), then the tissue properties are looked up.
3. Echo model per scan line: diffuse scattering (tissue-attached complex Gaussian field times the
   tissue's backscatter amplitude and log-normal texture) plus specular echoes at impedance steps
   (pressure reflection coefficient ``(Z2 - Z1) / (Z2 + Z1)``), times the round-trip transmission
   ``Π (1 - r²)`` of the interfaces passed (bone and gas shadows) and the round-trip attenuation
   ``exp(-2 ∫ α dz)``; a decaying reverberation tail below gas ("dirty" shadow).
4. Separable axial x lateral point-spread function (complex), electronic noise, envelope,
   time-gain compensation, log compression to the display dynamic range, scan conversion.

Amplitudes are relative; the display maps amplitude ``DISPLAY_REF`` to 0 dB (white).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.anatomy import Patient, Tissue, property_table
from drake_us.ultrasound import kernel as _kernel
from drake_us.ultrasound.probe import ProbeSpec
from drake_us.ultrasound.speckle import (
    _OFFSET_CELLS,
    CELL_M,
    _seed_hash,
    _tile_c128,
    scatterer_tile,
    tile_index_stacked,
)

#: Amplitude shown at 0 dB (full white) after gain.
DISPLAY_REF = 6.0
#: Scale of the specular echo amplitude relative to the diffuse backscatter amplitudes.
SPECULAR_GAIN = 22.0
#: Reverberation below gas: initial amplitude (relative) and decay length (m).
REVERB_AMPLITUDE = 0.15
REVERB_LENGTH_M = 0.006
#: Near-field ring-down of the probe: amplitude (relative) and decay length (m).
RING_AMPLITUDE = 0.35
RING_LENGTH_M = 0.0012


class UltrasoundError(ValueError):
    """Bad input to the simulator (shape, non-finite values)."""


@dataclass(frozen=True, eq=False)
class RenderResult:
    """Everything a render computes, batched over N frames.

    Attributes:
        images: screen images, uint8 ``[N, H, W]`` (0 outside the sector).
        labels: tissue labels (``Tissue``), uint8 ``[N, H, W]``; NONE outside the sector and on
            scan lines without coupling.
        envelope: echo envelope before TGC and log compression, float32 ``[N, lines, samples]``.
        polar_labels: labels on the polar grid, uint8 ``[N, lines, samples]`` (no coupling mask).
        coupling: per-line acoustic coupling in [0, 1], float32 ``[N, lines]``.
        indentation_m: probe indentation along S z for each frame's force, ``[N]``.
        tgc_gain: the TGC amplitude gain per sample, float32 ``[samples]`` (ones if off).
    """

    images: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    envelope: NDArray[np.float32]
    polar_labels: NDArray[np.uint8]
    coupling: NDArray[np.float32]
    indentation_m: NDArray[np.float64]
    tgc_gain: NDArray[np.float32]


LAYER_TEX_DZ_M = 0.2e-3
LAYER_TEX_DX_M = 3.0e-3
LAYER_TEX_ND = 512
LAYER_TEX_NX = 64


def _layer_texture_table() -> NDArray[np.float32]:
    """Periodic [depth, cranial] N(0, 1) field smoothed anisotropically (flat, float32)."""
    rng = np.random.default_rng(11)
    n = rng.normal(size=(LAYER_TEX_ND, LAYER_TEX_NX))
    kd = np.fft.fftfreq(LAYER_TEX_ND)[:, None]
    kx = np.fft.fftfreq(LAYER_TEX_NX)[None, :]
    h = np.exp(-2 * np.pi**2 * ((1.2 * kd) ** 2 + (1.5 * kx) ** 2))
    t = np.fft.ifft2(np.fft.fft2(n) * h).real
    t = (t - t.mean()) / t.std()
    return t.astype(np.float32).reshape(-1)


# Rotation matrix of a unit quaternion, entry by entry: base + coef * (q_a q_b + sign q_c q_d), the
# usual formula (e.g. m00 = 1 - 2 (y² + z²), m01 = 2 (x y - w z)) with (w, x, y, z) = 0..3.
_ROT_AB = np.array([[2, 2], [1, 2], [1, 3], [1, 2], [1, 1], [2, 3], [1, 3], [2, 3], [1, 1]])
_ROT_CD = np.array([[3, 3], [0, 3], [0, 2], [0, 3], [3, 3], [0, 1], [0, 2], [0, 1], [2, 2]])
_ROT_SIGN = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_ROT_BASE = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
_ROT_COEF = np.array([-2.0, 2.0, 2.0, 2.0, -2.0, 2.0, 2.0, 2.0, -2.0])


def _rotation_matrices(q: NDArray[np.float64]) -> NDArray[np.float32]:
    """float32 rotation matrices ``[N, 3, 3]`` of unit (w, x, y, z) quaternions ``[N, 4]``.

    Same formula as ``drake_us.geometry.quat_to_matrix`` without its validation (the inputs are
    checked and normalised by ``_check_batch``); used on the hot path, all nine entries at once.
    """
    ab = q[:, _ROT_AB[:, 0]] * q[:, _ROT_AB[:, 1]]
    cd = q[:, _ROT_CD[:, 0]] * q[:, _ROT_CD[:, 1]]
    cd *= _ROT_SIGN
    ab += cd
    ab *= _ROT_COEF
    ab += _ROT_BASE
    return ab.astype(np.float32).reshape(-1, 3, 3)


def _gauss_kernel(sigma: float) -> NDArray[np.float32]:
    """Gaussian kernel normalised to unit energy (so speckle power is preserved)."""
    if sigma < 1e-3:
        return np.ones(1, dtype=np.float32)
    half = max(1, int(np.ceil(3 * sigma)))
    x = np.arange(-half, half + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return (k / np.sqrt(np.sum(k**2))).astype(np.float32)


def _carve(buf: NDArray, rows: int, cols: int) -> NDArray:
    """A C-contiguous ``[rows, cols]`` view of the start of the contiguous buffer ``buf``."""
    return buf.reshape(-1)[:rows * cols].reshape(rows, cols)


class _FrameBuffers:
    """Preallocated arrays for one frame on the polar grid, one set per rendering thread.

    Reused frame after frame, they keep the hot loop free of large allocations: allocating and
    freeing a frame's megabytes of temporaries made the C allocator return the memory to the
    system and page-fault it back in on the next frame (hundreds of page faults per frame).
    """

    def __init__(self, L: int, S: int, n_boundaries: int) -> None:
        def f32(*shape: int) -> NDArray[np.float32]:
            return np.empty(shape, dtype=np.float32)

        self.p, self.p_tmp = f32(3, L, S), f32(3, L, S)  # positions; scratch (hash)
        self.cells = np.empty((3, L, S), dtype=np.uint32)
        self.idx = np.empty((L, S), dtype=np.intp)  # tile rows, LUT bins, table indices
        self.idx2 = np.empty((L, S), dtype=np.intp)
        self.field = np.empty((L, S), dtype=np.complex128)  # (re, im, texture, 0)
        (self.w, self.rho, self.d, self.tmp, self.Z, self.sig, self.log_amp, self.loss0,
         self.loss, self.sobel, self.cum, self.a, self.env) = (f32(L, S) for _ in range(13))
        self.integ = f32(L + 1, S + 1)
        self.iq, self.psf = f32(L, S, 2), f32(L, S, 2)
        self.labels = np.empty((L, S), dtype=np.uint8)
        self.gray = np.empty((L, S), dtype=np.uint8)
        self.gray_pad = np.zeros((L + 1, S + 1), dtype=np.int32)  # zero border (compiled)
        self.mask = np.empty((L, S), dtype=bool)
        self.boundary_ge = np.empty((n_boundaries, L, S), dtype=bool)  # wall-segment search
        self.gas_rows: tuple[int, int] | None = None  # lines a gas pocket meets


class UltrasoundSimulator:
    """Renders B-mode images of ``patient`` seen by ``probe``.

    ``render(q_SP, p_SP, force_N)``: ``q_SP`` the probe orientation in S (w, x, y, z), ``p_SP``
    the probe-face centre in S (m) *before* indentation, ``force_N`` the normal contact force (N);
    the simulator applies ``patient.indentation_m(force_N)`` itself. Deterministic: the same inputs
    give the same image; speckle is attached to the tissue. ``threads`` (default: up to 2, the
    CPU count) is how many worker threads a batch is split over; results do not depend on it.

    ``kernel``: ``"compiled"`` renders with the fused numba kernels (``drake_us.ultrasound.kernel``,
    several times faster), ``"numpy"`` with the numpy/OpenCV reference path, ``"auto"`` (default)
    the compiled one when numba is importable, else numpy (``kernel_note`` says why). The two
    agree to the last bits of the transcendental functions (tests/test_ultrasound_kernel.py). The
    compiled kernels are loaded (or, the first time on a machine, compiled) and run once here, so
    no first render pays for it.
    """

    def __init__(self, patient: Patient, probe: ProbeSpec | None = None,
                 threads: int | None = None, kernel: str = "auto") -> None:
        if not isinstance(patient, Patient):
            raise UltrasoundError(f"UltrasoundSimulator: patient must be a Patient, got "
                                  f"{type(patient).__name__}")
        self.patient = patient
        self.probe = probe if probe is not None else ProbeSpec()
        if threads is None:
            threads = min(2, os.cpu_count() or 1)
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise UltrasoundError(f"UltrasoundSimulator: threads must be an int >= 1, got "
                                  f"{threads!r}")
        #: Worker threads ``render_batch`` splits a batch over (1 = no threads).
        self.threads = threads
        if kernel not in ("auto", "compiled", "numpy"):
            raise UltrasoundError(f"UltrasoundSimulator: kernel must be 'auto', 'compiled' or "
                                  f"'numpy', got {kernel!r}")
        if kernel == "compiled" and not _kernel.AVAILABLE:
            raise UltrasoundError(f"UltrasoundSimulator: kernel='compiled' needs numba: "
                                  f"{_kernel.REASON}")
        self._compiled = kernel != "numpy" and _kernel.AVAILABLE
        #: The path in use, ``"compiled"`` or ``"numpy"``.
        self.kernel = "compiled" if self._compiled else "numpy"
        #: Why the numpy path was chosen under ``kernel="auto"`` ("" otherwise).
        self.kernel_note = _kernel.REASON if kernel == "auto" and not self._compiled else ""
        self._pool: ThreadPoolExecutor | None = None
        self._local = threading.local()  # per-thread frame buffers
        _tile_c128()  # build the shared scatterer tile now, not concurrently in worker threads
        if not isinstance(self.probe, ProbeSpec):
            raise UltrasoundError("UltrasoundSimulator: probe must be a ProbeSpec")
        pr = self.probe
        self._L, self._S = pr.n_lines, pr.samples_per_line
        self._table = property_table(pr.centre_frequency_hz, patient.properties)
        self._ds = np.float32(pr.sample_spacing_m)
        map_x, map_y, self._mask = pr.scan_conversion
        # Pixels outside the sector sample far outside the polar grid, where the constant border
        # (0 = black, 0 = Tissue.NONE) applies; fixed-point maps make remap faster.
        map_x = np.where(self._mask, map_x, -100.0).astype(np.float32)
        map_y = np.where(self._mask, map_y, -100.0).astype(np.float32)
        self._map1, self._map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
        self._map_x, self._map_y = map_x, map_y
        depth_cm = pr.sample_depths_m * 100.0
        fmhz = pr.centre_frequency_hz / 1e6
        self._tgc = (10.0 ** (2.0 * pr.tgc_db_cm_mhz * fmhz * depth_cm / 20.0)).astype(np.float32)
        # Axial: Gaussian pulse-echo envelope (sigma_z = c / (4 pi sigma_f)), at least half a
        # sample so the grid is not aliased. Lateral: sigma in lines.
        sigma_f = pr.fractional_bandwidth * pr.centre_frequency_hz / (2 * np.sqrt(2 * np.log(2)))
        sigma_z = 1540.0 / (4 * np.pi * sigma_f)
        self._k_ax = _gauss_kernel(max(sigma_z / pr.sample_spacing_m, 0.5))
        self._k_lat = _gauss_kernel(pr.lateral_psf_lines)
        rng = np.random.default_rng(patient.seed + 1)
        # Electronic noise (in-phase, quadrature), interleaved [L, S, 2] as the PSF output.
        self._noise_iq = (rng.normal(size=(2, self._L, self._S)) * (pr.noise_level / np.sqrt(2))
                          ).astype(np.float32).transpose(1, 2, 0).copy()
        # The compression law's constants (Patient.indentation_m; properties recomputed per call).
        self._stiffness = patient.contact_stiffness_n_per_m
        self._max_indent = patient.max_indentation_m
        self._cos60, self._cos80 = np.cos(np.radians(60.0)), np.cos(np.radians(80.0))
        self._sag = (pr.radius_m * (1.0 - np.cos(pr.line_angles_rad))).astype(np.float64)
        # Compression profile phi(d) = 1 - C(d)/C(h) on the wall layers: a point at undeformed
        # depth d sits at d + u phi(d) under a local surface displacement u (1 at the skin, 0 at
        # the wall's inner surface, piecewise linear); _frame_labels inverts it exactly.
        b = patient.layer_boundaries_m
        c = np.concatenate([[0.0], np.cumsum(patient.layer_compliance_m_per_pa)])
        phi = 1.0 - c / c[-1]
        slope = np.diff(phi) / np.diff(b)
        n = len(b) - 1
        self._bdry = b.astype(np.float32)
        self._phi_b = phi.astype(np.float32)
        self._seg_phi = np.concatenate([[1.0], phi[:n], [0.0]]).astype(np.float32)
        self._seg_slope = np.concatenate([[0.0], slope, [0.0]]).astype(np.float32)
        self._seg_b = np.concatenate([[0.0], b[:n], [b[n]]]).astype(np.float32)
        self._log_offset = np.float32(pr.gain_db - 20.0 * np.log10(DISPLAY_REF))
        edges, lut = patient._layer_lut()
        box = np.ones(pr.aperture_elements) / pr.aperture_elements
        self._aperture = box
        self._Z, alpha, self._amp, self._sig = (
            np.ascontiguousarray(self._table[:, i]) for i in range(4))
        self._alpha_ds = (alpha * self._ds).astype(np.float32)

        def lut256(col: NDArray) -> NDArray[np.float32]:
            out = np.zeros(256, dtype=np.float32)
            out[:col.size] = col
            return out

        self._lut_Z, self._lut_sig = (lut256(c) for c in (self._Z, self._sig))
        self._lut_loss = lut256(-2.0 * self._alpha_ds)
        layer_sig = np.zeros(len(self._Z))
        layer_sig[Tissue.MUSCLE] = 0.8
        layer_sig[Tissue.FAT] = 0.9
        self._lut_layer_sig = lut256(layer_sig)
        self._layer_tex = _layer_texture_table()
        t = pr.sample_depths_m
        ring = RING_AMPLITUDE * np.exp(-t / RING_LENGTH_M) * (0.7 + 0.3 * np.cos(
            2 * np.pi * t / (1540.0 / pr.centre_frequency_hz)))
        self._ring = ring[t < 5 * RING_LENGTH_M].astype(np.float32)
        self._ring_full = np.zeros(self._S, dtype=np.float32)  # zero-padded (compiled path)
        self._ring_full[:self._ring.size] = self._ring
        log_amp = np.log(np.maximum(self._amp, 1e-30)) - self._sig.astype(np.float64) ** 2
        # Floor at e^-30: echo-free tissue stays far below the noise without reaching float32
        # denormals (whose handling differs between threads and made results differ by an ulp).
        self._lut_log_amp = lut256(np.maximum(log_amp, -30.0))
        self._inv_dz = np.float32(1.0 / pr.sample_spacing_m)
        self._inv_dz64 = 1.0 / pr.sample_spacing_m
        dtheta = pr.sector_angle_rad / (pr.elements - 1)
        r = pr.radius_m + pr.sample_depths_m
        # 1 / (r dtheta) (lateral sample spacing at each depth), per flat sample index.
        inv_rdtheta = (1.0 / (r * dtheta)).astype(np.float32)
        self._inv_rdtheta_flat = np.tile(inv_rdtheta, self._L)
        # Fine lookup table depth -> layer label (0.02 mm bins from 20 mm above the skin).
        res = 2e-5
        d0 = -0.02
        centres = d0 + (np.arange(int((edges[-1] - d0) / res) + 2) + 0.5) * res
        self._fine_lut = lut[np.searchsorted(edges, centres, side="right")]
        self._lut_scale = np.float32(1.0 / res)
        self._lut_offset = np.float32(-d0 / res)
        g = pr.grid_P
        self._gx = np.ascontiguousarray(g[..., 0])
        self._gz = np.ascontiguousarray(g[..., 2])
        self._Rt = np.float32(patient.torso_radius_m)
        self._wall = np.float32(patient.wall_thickness_m)
        # Painting order: organs, then the kidney's parts from the outside in.
        self._paint = [(e, int(t)) for e, t in patient.organs()]
        k = patient.kidney
        if k is not None:
            self._paint += [(k.outer, int(Tissue.KIDNEY_CAPSULE)),
                            (k.capsule_inner, int(Tissue.KIDNEY_CORTEX))]
            self._paint += [(pyr, int(Tissue.KIDNEY_MEDULLA)) for pyr in k.pyramids]
            self._paint += [(k.sinus, int(Tissue.RENAL_SINUS))]
        self._gas_layer = bool(np.any(lut == Tissue.BOWEL_GAS))  # gas from the depth table
        self._ell_gas = np.array([t == Tissue.BOWEL_GAS for _, t in self._paint], dtype=bool)
        if self._paint:
            self._ell_M = np.stack([e.R_SE / e.semi_axes_m[None, :] for e, _ in self._paint])
            self._ell_c = np.stack([e.centre_S for e, _ in self._paint])
            self._ell_cM = np.einsum("ej,ejk->ek", self._ell_c, self._ell_M)
            # Painting by bits: ellipsoid e owns bit e of a per-sample word; the highest set bit
            # (the exponent of the word converted to float, exact up to 24 / 53 bits) is the
            # last painter.
            n_ell = len(self._paint)
            if n_ell > 53:
                raise UltrasoundError(f"UltrasoundSimulator: at most 53 organ ellipsoids are "
                                      f"supported, the patient has {n_ell}")
            wide = n_ell > 24
            self._word = ((np.uint64, np.float64, np.int64, 52, 1023) if wide
                          else (np.uint32, np.float32, np.int32, 23, 127))
            self._ell_bit = np.left_shift(1, np.arange(n_ell)).astype(self._word[0])
            bias = self._word[4]
            self._exp_tissue = np.zeros(2048 if wide else 256, dtype=np.uint8)  # exponent -> tissue
            self._exp_tissue[bias:bias + n_ell] = [t for _, t in self._paint]
        ex, ez = pr.element_positions_P[:, 0], pr.element_positions_P[:, 2]
        dx, dz = pr.line_directions_P[:, 0], pr.line_directions_P[:, 2]
        zero, one = np.zeros_like(ex), np.ones_like(ex)
        # Per-line bases for |u1|², u0·u1, |u0|² against (q00, q02, q22, l0, l2, |v|²).
        basis_a = np.stack([dx * dx, 2 * dx * dz, dz * dz, zero, zero, zero])
        basis_b = np.stack([ex * dx, ex * dz + ez * dx, ez * dz, dx, dz, zero])
        basis_c = np.stack([ex * ex, 2 * ex * ez, ez * ez, 2 * ex, 2 * ez, one])
        self._basis_abc = np.concatenate([basis_a, basis_b, basis_c], axis=1)  # [6, 3 L]
        self._gram_pick = np.array([0, 1, 4, 2, 5, 8])
        # Flat offsets of each line's row in the [L, n+2] wall-segment tables.
        self._row_off = (np.arange(self._L) * self._seg_phi.size).astype(np.intp)[:, None]
        if patient.ribs:
            self._rib_lo = np.float32(min(r.depth_m - r.half_depth_m for r in patient.ribs))
            self._rib_hi = np.float32(max(r.depth_m + r.half_depth_m for r in patient.ribs))
            col = [[r.x0_m, np.tan(r.angle_rad), np.cos(r.angle_rad) / r.half_width_m,
                    r.depth_m, 1.0 / r.half_depth_m] for r in patient.ribs]
            (self._rib_x0, self._rib_tan, self._rib_cx, self._rib_d, self._rib_cd) = (
                np.array(c, dtype=np.float32)[:, None] for c in zip(*col))
        if self._compiled:
            self._init_compiled()

    def _init_compiled(self) -> None:
        """Constants of the compiled path, and one frame rendered to load the kernels."""
        self._tile4 = scatterer_tile()
        self._seed_h = int(_seed_hash(self.patient.seed))
        self._inv_cell = np.float32(1.0 / CELL_M)
        self._inv_rdtheta = np.ascontiguousarray(self._inv_rdtheta_flat[:self._S])
        self._ell_tissue = np.array([t for _, t in self._paint], dtype=np.uint8)
        if self.patient.ribs:
            self._rib_cols = tuple(np.ascontiguousarray(a[:, 0]) for a in (
                self._rib_x0, self._rib_tan, self._rib_cx, self._rib_d, self._rib_cd))
        # Scan conversion as cv2.remap computes it. Bilinear: the fixed-point maps hold the
        # integer sample/line and the 1/32 fractions (table index fy * 32 + fx); OpenCV's weights
        # are (32 - f) or f per axis, times 32 (15 bits in all), and a neighbour outside the grid
        # reads the black border. Nearest: the sample remap picks, found by remapping an image
        # of sample indices.
        L, S = self._L, self._S
        xy = self._map1.reshape(-1, 2).astype(np.int64)
        fx = (self._map2.reshape(-1) & 31).astype(np.int32)
        fy = (self._map2.reshape(-1) >> 5).astype(np.int32)
        src = np.arange(L * S, dtype=np.float32).reshape(L, S)
        nn = cv2.remap(src, self._map_x, self._map_y, cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0).reshape(-1)
        pix = np.flatnonzero(self._mask.reshape(-1))
        if np.any(nn[pix] < 0) or np.any(xy[pix] < 0):
            raise UltrasoundError("UltrasoundSimulator: scan conversion maps leave the grid")
        self._scr_pix = pix.astype(np.int64)
        self._scr_nn = nn[pix].astype(np.int64)
        self._scr_nn_line = self._scr_nn // S
        self._scr_base = (xy[pix, 1] * (S + 1) + xy[pix, 0]).astype(np.int64)
        fx, fy = fx[pix], fy[pix]
        self._scr_w = np.ascontiguousarray(np.stack([(32 - fx) * (32 - fy), fx * (32 - fy),
                                                     (32 - fx) * fy, fx * fy]) * 32,
                                           dtype=np.int32)
        # Warm-up: loads (or compiles) every kernel with the argument types rendering uses, so
        # that no later frame does; the ribs kernel also where this pose meets no wall sample.
        self.simulate(np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([8.0]))
        if self.patient.ribs:
            ws = self._buffers()
            _kernel.ribs(ws.p, ws.d, ws.labels, 0, self._rib_lo, self._rib_hi, self._Rt,
                         *self._rib_cols, np.uint8(Tissue.RIB))

    # ------------------------------------------------------------------ public API

    def render(self, q_SP: ArrayLike, p_SP: ArrayLike, force_N: float
               ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """One frame: ``(image uint8 [H, W], labels uint8 [H, W])``."""
        q = np.asarray(q_SP, dtype=np.float64)
        p = np.asarray(p_SP, dtype=np.float64)
        if q.shape != (4,) or p.shape != (3,) or np.ndim(force_N) != 0:
            raise UltrasoundError(f"render: expected q_SP (4,), p_SP (3,), scalar force_N; got "
                                  f"{q.shape}, {p.shape}, {np.shape(force_N)}")
        res = self.simulate(q[None], p[None], np.array([force_N], dtype=np.float64))
        return res.images[0], res.labels[0]

    def render_batch(self, q_SP: ArrayLike, p_SP: ArrayLike, force_N: ArrayLike
                     ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """N frames: ``(images uint8 [N, H, W], labels uint8 [N, H, W])``."""
        res = self.simulate(q_SP, p_SP, force_N, keep_polar=False)
        return res.images, res.labels

    def simulate(self, q_SP: ArrayLike, p_SP: ArrayLike, force_N: ArrayLike,
                 tgc: bool | None = None, keep_polar: bool = True) -> RenderResult:
        """Full render of N frames with intermediate results (see ``RenderResult``).

        ``tgc`` overrides ``probe.tgc`` (the time-gain compensation) when not None. With
        ``keep_polar=False`` the polar envelope and labels are not kept (``envelope`` and
        ``polar_labels`` are then empty ``[0, lines, samples]`` arrays), which bounds memory for
        long batches.
        """
        q, p, f = self._check_batch(q_SP, p_SP, force_N)
        pr = self.probe
        N, L, S = q.shape[0], self._L, self._S
        R_SP = np.ascontiguousarray(_rotation_matrices(q))  # one [3, 3] block per frame
        delta = self._indentation(f)
        origin = p.copy()
        origin[:, 2] += delta
        origin = origin.astype(np.float32)
        coupling, u_line = self._contact(R_SP, origin, f)
        use_tgc = pr.tgc if tgc is None else bool(tgc)
        tgc_gain = self._tgc if use_tgc else np.ones(S, dtype=np.float32)
        shown_gain = tgc_gain * np.float32(10.0 ** (self._log_offset / 20.0))

        H = pr.image_size
        images = np.empty((N, H, H), dtype=np.uint8)
        out_labels = np.empty((N, H, H), dtype=np.uint8)
        n_keep = N if keep_polar else 0
        env_all = np.empty((n_keep, L, S), dtype=np.float32)
        lab_all = np.empty((n_keep, L, S), dtype=np.uint8)
        dr = np.float32(pr.dynamic_range_db)
        k255 = np.float32(255.0) / dr
        c_db = float(20.0 / np.log(10.0) * k255)  # natural log -> dB -> gray level
        beta = float(dr * k255)
        floor = float(10.0 ** (-pr.dynamic_range_db / 20.0))
        floor32, alpha32, beta32 = np.float32(floor), np.float32(c_db), np.float32(beta)
        shown_gain = shown_gain.astype(np.float32)

        def frames(n0: int, n1: int) -> None:
            ws = self._buffers()
            for n in range(n0, n1):
                p, d, labels, K = self._frame_labels(R_SP[n], origin[n], u_line[n], ws)
                if self._compiled:
                    psf = self._frame_psf_compiled(p, labels, coupling[n], d, K, ws)
                    _kernel.frame_display(psf, self._noise_iq, shown_gain, floor32, alpha32,
                                          beta32, ws.env, ws.gray_pad)
                    if keep_polar:
                        env_all[n] = ws.env
                        lab_all[n] = labels
                    _kernel.frame_screen(ws.gray_pad, labels, coupling[n], self._scr_pix,
                                         self._scr_base, self._scr_w, self._scr_nn,
                                         self._scr_nn_line, images[n], out_labels[n])
                    continue
                env = self._frame_envelope(p, labels, coupling[n], d, K, ws)
                if keep_polar:
                    env_all[n] = env
                    lab_all[n] = labels
                # Clamp at the display floor so the affine map to gray levels is >= 0, then a
                # saturating conversion to uint8.
                ln = np.multiply(env, shown_gain, out=ws.tmp)
                cv2.max(ln, floor, dst=ln)
                cv2.log(ln, dst=ln)
                gray = cv2.convertScaleAbs(ln, dst=ws.gray, alpha=c_db, beta=beta)
                cv2.remap(gray, self._map1, self._map2, cv2.INTER_LINEAR, dst=images[n],
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                off = coupling[n] < 0.5
                if off.any():
                    labels[off] = Tissue.NONE  # the polar labels are kept above, uncoupled
                cv2.remap(labels, self._map_x, self._map_y, cv2.INTER_NEAREST,
                          dst=out_labels[n], borderMode=cv2.BORDER_CONSTANT, borderValue=0)

        workers = min(self.threads, N)
        if workers <= 1:
            frames(0, N)
        else:
            # Frames are independent and numpy/OpenCV release the GIL in their loops: split the
            # batch into contiguous chunks, one per worker thread.
            bounds = np.linspace(0, N, workers + 1).astype(int)
            list(self._executor().map(lambda i: frames(bounds[i], bounds[i + 1]),
                                      range(workers)))
        return RenderResult(images, out_labels, env_all, lab_all, coupling, delta, tgc_gain)

    def _indentation(self, f: NDArray[np.float64]) -> NDArray[np.float64]:
        """``patient.indentation_m`` of validated forces ``[N]`` with its constants cached."""
        return np.minimum(np.clip(f, 0.0, None) / self._stiffness, self._max_indent)

    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads,
                                            thread_name_prefix="drake_us-ultrasound")
        return self._pool

    def reference_points(self, q_SP: ArrayLike, p_SP: ArrayLike, force_N: float
                         ) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
        """Undeformed S positions ``[lines, samples, 3]`` (m) of one frame's samples, and labels.

        The positions are where each polar sample's tissue sits in the uncompressed patient; the
        labels equal ``patient.classify`` of them (tested).
        """
        q, p, f = self._check_batch(np.asarray(q_SP)[None], np.asarray(p_SP)[None],
                                    np.array([force_N], dtype=np.float64))
        R_SP = np.ascontiguousarray(_rotation_matrices(q))  # one [3, 3] block per frame
        origin = p.copy()
        origin[:, 2] += self._indentation(f)
        origin = origin.astype(np.float32)
        _, u_line = self._contact(R_SP, origin, f)
        p, _, labels, _ = self._frame_labels(R_SP[0], origin[0], u_line[0], self._buffers())
        return np.ascontiguousarray(np.moveaxis(p, 0, -1)), labels.copy()

    def _buffers(self) -> _FrameBuffers:
        """This thread's frame buffers (created on first use)."""
        buf = getattr(self._local, "buffers", None)
        if buf is None:
            buf = self._local.buffers = _FrameBuffers(self._L, self._S, self._bdry.size)
        return buf

    def _frame_labels(self, R: NDArray[np.float32], o: NDArray[np.float32],
                      u: NDArray[np.float64], ws: _FrameBuffers
                      ) -> tuple[NDArray, NDArray, NDArray[np.uint8], int]:
        """Undeformed sample positions ``p [3, L, S]`` (x, y, z stacked, m), their depth below
        the skin ``[L, S]``, the labels, and the number K of leading samples per line that can
        lie in the wall. Returns ``(p, d, labels, K)``, views of ``ws``."""
        if self._compiled:
            return self._frame_labels_compiled(R, o, u, ws)
        pat = self.patient
        # p[i] = gx R[i, 0] + gz R[i, 2] + o[i] for the three S axes at once (float32).
        p = np.multiply(self._gx[None], R[:, 0, None, None], out=ws.p)
        p += np.multiply(self._gz[None], R[:, 2, None, None], out=ws.p_tmp)
        p += o[:, None, None]
        y, z = p[1], p[2]
        Rt = self._Rt
        w = np.subtract(Rt, z, out=ws.w)
        rho = np.multiply(y, y, out=ws.rho)
        rho += np.multiply(w, w, out=ws.tmp)
        np.sqrt(rho, out=rho)
        d = np.subtract(Rt, rho, out=ws.d)
        # Beyond the torso axis plane the cylinder model does not apply: treat as deep. (Short
        # of that plane (z - Rt) 1e3 < -1 m is below any depth, so the test is skipped.)
        if z.max() > Rt - np.float32(1e-3):
            t = np.subtract(z, Rt, out=ws.tmp)
            t *= np.float32(1e3)
            np.maximum(d, t, out=d)
        # Undo the wall compression on the prefix of samples that can be inside the wall.
        reach = self._wall + np.float32(max(float(np.max(u)), 0.0) + 1e-4)
        shallow = np.flatnonzero(np.less(d, reach, out=ws.mask).any(axis=0))
        K = int(shallow[-1]) + 1 if shallow.size else 0
        if K:
            self._invert_wall(p, w, rho, d, u, K, ws)
        f = np.multiply(d, self._lut_scale, out=ws.tmp)
        f += self._lut_offset
        np.clip(f, 0, self._fine_lut.size - 1, out=f)
        np.copyto(ws.idx, f, casting="unsafe")  # truncation, as astype
        labels = np.take(self._fine_lut, ws.idx, out=ws.labels, mode="clip")
        # Organs lie below the wall, where deformed and undeformed positions coincide: each scan
        # line meets each ellipsoid on an interval found analytically (see _paint_all).
        ws.gas_rows = self._paint_all(R, o, labels)
        if pat.ribs and K:
            self._frame_ribs(p, d, labels, K)
        return p, d, labels, K

    def _frame_labels_compiled(self, R: NDArray[np.float32], o: NDArray[np.float32],
                               u: NDArray[np.float64], ws: _FrameBuffers
                               ) -> tuple[NDArray, NDArray, NDArray[np.uint8], int]:
        """``_frame_labels`` with the compiled kernels (same results)."""
        reach = self._wall + np.float32(max(float(np.max(u)), 0.0) + 1e-4)
        K = _kernel.frame_geometry(self._gx, self._gz, R, o, u, self._Rt, reach, self._bdry,
                                   self._phi_b, self._seg_phi, self._seg_slope, self._seg_b,
                                   self._lut_scale, self._lut_offset, self._fine_lut, ws.p,
                                   ws.w, ws.rho, ws.d, ws.labels)
        ws.gas_rows = self._paint_all(R, o, ws.labels)
        if self.patient.ribs and K:
            _kernel.ribs(ws.p, ws.d, ws.labels, K, self._rib_lo, self._rib_hi, self._Rt,
                         *self._rib_cols, np.uint8(Tissue.RIB))
        return ws.p, ws.d, ws.labels, K

    def _frame_psf_compiled(self, p: NDArray, labels: NDArray[np.uint8],
                            coupling: NDArray[np.float32], d: NDArray, K: int,
                            ws: _FrameBuffers) -> NDArray[np.float32]:
        """The echo model with the compiled kernel, through the PSF: ``[L, S, 2]`` (a view of
        ``ws``), before noise and envelope."""
        rows = (0, self._L) if self._gas_layer else ws.gas_rows
        lo, hi = rows if rows is not None else (0, 0)
        _kernel.frame_echo(p, d, labels, K, coupling, self._lut_Z, self._lut_sig,
                           self._lut_log_amp, self._lut_loss, self._lut_layer_sig, self._inv_dz,
                           self._inv_rdtheta, self._tile4, self._inv_cell, _OFFSET_CELLS,
                           self._seed_h, self._layer_tex, np.float32(1.0 / LAYER_TEX_DZ_M),
                           np.float32(1.0 / LAYER_TEX_DX_M), self._ring_full, lo, hi,
                           np.uint8(Tissue.BOWEL_GAS), float(self._ds),
                           np.float32(REVERB_AMPLITUDE), REVERB_LENGTH_M, ws.iq)
        return cv2.sepFilter2D(ws.iq, cv2.CV_32F, self._k_ax, self._k_lat, dst=ws.psf,
                               borderType=cv2.BORDER_REFLECT_101)

    def _invert_wall(self, p: NDArray, w: NDArray, rho: NDArray, d: NDArray,
                     u: NDArray[np.float64], K: int, ws: _FrameBuffers) -> None:
        """Maps the first K samples of each line to their undeformed positions (in place).

        A point at undeformed depth ``d0`` in wall segment ``k`` sits at deformed depth
        ``d0 (1 + u s_k) - u (phi_k - s_k b_k)`` under the line's surface displacement ``u``
        (``phi`` the compression profile, ``s_k`` its slope); the segment of a deformed depth is
        the number of moved boundaries above it, compared sample by sample only on the columns
        where some boundary splits the lines (elsewhere a whole column is above or below it).
        """
        Rt = self._Rt
        dp = d[:, :K]
        uu = u.astype(np.float32)[:, None]
        moved = self._bdry[None, :] + uu * self._phi_b[None, :]  # [L, n+1]
        above = dp.min(axis=0)[None, :] >= moved.max(axis=0)[:, None]  # [n+1, K]: all lines
        mixed = ~above
        mixed &= dp.max(axis=0)[None, :] >= moved.min(axis=0)[:, None]
        # A column is above a boundary for all lines, below it for all lines, or mixed. Beyond
        # column cw every sample is past every boundary (segment n+1, where the map is the
        # identity: A = 0, B = 1).
        not_above = np.flatnonzero(~above.all(axis=0))
        cw = int(not_above[-1]) + 1 if not_above.size else 0
        if cw:
            L = dp.shape[0]
            k = np.empty((L, cw), dtype=np.uint8)
            k[:] = above[:, :cw].sum(axis=0, dtype=np.uint8)
            cols = np.flatnonzero(mixed.any(axis=0))
            if cols.size:
                # On the columns where some boundary splits the lines, count sample by sample:
                # all boundaries at once ([n+1, L, columns] comparisons, summed as bytes).
                a0, a1 = int(cols[0]), int(cols[-1]) + 1
                nb = moved.shape[1]
                ge = ws.boundary_ge.reshape(-1)[:nb * L * (a1 - a0)].reshape(nb, L, a1 - a0)
                np.greater_equal(dp[None, :, a0:a1], moved.T[:, :, None], out=ge)
                np.add.reduce(ge.view(np.uint8), axis=0, out=k[:, a0:a1])
            A = -uu * self._seg_phi[None, :] + uu * self._seg_slope[None, :] * self._seg_b[None, :]
            B = np.float32(1.0) + uu * self._seg_slope[None, :]
            # Row-wise gather of the segment constants as one flat take.
            flat_k = _carve(ws.idx, L, cw)
            np.copyto(flat_k, k)
            flat_k += self._row_off
            dref = np.take(A.reshape(-1), flat_k, out=_carve(ws.tmp, L, cw), mode="clip")
            dref += dp[:, :cw]
            dref /= np.take(B.reshape(-1), flat_k, out=_carve(ws.cum, L, cw), mode="clip")
            d[:, :cw] = dref
        rk = rho[:, :K]
        sc = np.subtract(Rt, dp, out=_carve(ws.tmp, dp.shape[0], K))
        sc /= rk if rk.min() >= np.float32(1e-6) else np.maximum(rk, np.float32(1e-6))
        p[1, :, :K] *= sc
        sc *= w[:, :K]
        np.subtract(Rt, sc, out=p[2, :, :K])

    def _paint_intervals(self, R: NDArray, o: NDArray
                         ) -> tuple[NDArray, NDArray, NDArray, NDArray] | None:
        """Sample intervals of the organ ellipsoids on the scan lines for probe pose ``(R, o)``.

        Organs lie below the wall, where deformed and undeformed positions coincide, so each scan
        line ``p(t) = o + R (e_j + t d_j)`` meets ellipsoid ``|(p - c) M| <= 1`` on an interval of
        ``t`` given by a quadratic: all ellipsoids x lines are solved at once. Returns
        ``(ellipsoid, line, first sample, end sample)`` arrays ordered by ellipsoid (the painting
        order), or None when no line meets an organ.
        """
        if not self._paint:
            return None
        # u(t) = (o + R (e + t d) - c) M = e' A + v + t d' A with A = R^T M, v = (o - c) M and
        # e' = (ex, ez), d' = (dx, dz) the in-plane line geometry (y = 0 in P). The quadratic's
        # coefficients are then per-ellipsoid 6-vectors times fixed per-line bases.
        A = np.matmul(R.astype(np.float64).T[None], self._ell_M)  # [E, 3, 3]
        v = o.astype(np.float64) @ self._ell_M - self._ell_cM  # [E, 3]
        # (a0·a0, a0·a2, a2·a2, a0·v, a2·v, v·v) of the rows a0, a2 of A: from the Gram matrix
        # of (a0, a2, v).
        G = np.concatenate([A[:, 0::2, :], v[:, None, :]], axis=1)
        C = np.einsum("eik,ejk->eij", G, G).reshape(-1, 9)[:, self._gram_pick]
        L = self._L
        abc = C @ self._basis_abc  # [E, 3 L]
        a, b, c = abc[:, :L], abc[:, L:2 * L], abc[:, 2 * L:]
        c -= 1.0
        disc = b * b
        disc -= a * c
        root = np.sqrt(np.maximum(disc, 0.0))
        nb = -b
        # first and last sample index inside: k0 = ceil(t0 / dz - 1/2), k1 = floor(t1 / dz - 1/2)
        k0 = nb - root
        k0 /= a
        k0 *= self._inv_dz64
        k0 -= 0.5
        np.ceil(k0, out=k0)
        np.maximum(k0, 0, out=k0)
        k1 = nb
        k1 += root
        k1 /= a
        k1 *= self._inv_dz64
        k1 -= 0.5
        np.floor(k1, out=k1)
        np.minimum(k1, self._S - 1, out=k1)
        valid = k0 <= k1  # the clipped interval is not empty (the line meets the ellipsoid
        valid &= disc > 0  # inside the imaged depth)
        e_idx, l_idx = np.nonzero(valid)
        if e_idx.size == 0:
            return None
        k0 = k0[e_idx, l_idx].astype(np.intp)
        k1 = k1[e_idx, l_idx].astype(np.intp)
        k1 += 1
        return e_idx, l_idx, k0, k1

    def _paint_all(self, R: NDArray, o: NDArray, labels: NDArray[np.uint8]
                   ) -> tuple[int, int] | None:
        """Paints every organ ellipsoid (in order) into ``labels`` for probe pose ``(R, o)``.

        Each scan line meets each ellipsoid on an interval (``_paint_intervals``). Ellipsoid ``e``
        toggles bit ``e`` of a per-sample word at the ends of its intervals; a running XOR along
        each line gives the set of ellipsoids covering a sample and its highest bit (read from
        the word's float exponent) the last one painted, whose tissue wins. Returns the range
        of lines a gas pocket meets (None if none).
        """
        if self._compiled:
            if not self._paint:
                return None
            lo, hi = _kernel.paint_organs(labels, R, o, self._ell_M, self._ell_cM,
                                          self._basis_abc, self._inv_dz64, self._ell_tissue,
                                          self._ell_gas)
            return (lo, hi) if hi > lo else None
        iv = self._paint_intervals(R, o)
        if iv is None:
            return None
        e_idx, l_idx, k0, k1 = iv
        la, lb = int(l_idx.min()), int(l_idx.max()) + 1
        sa, sb = int(k0.min()), int(k1.max())
        W = sb - sa + 1
        word, flt, sint, shift, _ = self._word
        words = np.zeros((lb - la, W), dtype=word)
        row = (l_idx - la) * W - sa
        bits = self._ell_bit[e_idx]
        # Start and end of one ellipsoid's interval never coincide and ellipsoids own distinct
        # bits, so XOR-accumulating the events is exact even where they share a sample.
        np.bitwise_xor.at(words.reshape(-1), np.concatenate([row + k0, row + k1]),
                          np.concatenate([bits, bits]))
        np.bitwise_xor.accumulate(words, axis=1, out=words)
        cover = words[:, :-1]
        top = cover.astype(flt).view(sint)
        top >>= shift
        painted = np.take(self._exp_tissue, top)
        np.copyto(labels[la:lb, sa:sb], painted, where=painted != 0)
        gas_lines = l_idx[self._ell_gas[e_idx]]
        return (int(gas_lines.min()), int(gas_lines.max()) + 1) if gas_lines.size else None

    def _frame_ribs(self, p: NDArray, d: NDArray, labels: NDArray[np.uint8], K: int) -> None:
        sel = cv2.inRange(d[:, :K], float(self._rib_lo), float(self._rib_hi))
        rc = cv2.findNonZero(sel)  # (col, row) pairs, or None
        if rc is None:
            return
        rc = rc.reshape(-1, 2)
        flat = rc[:, 1].astype(np.intp) * self._S
        flat += rc[:, 0]
        Rt = self._Rt
        xs, ys, zs = (np.take(p[i], flat) for i in range(3))
        ds = np.take(d, flat)
        s = Rt * np.arctan2(ys, Rt - zs)
        # All ribs at once: [ribs, samples] (elliptic cross-section in (along-rib, depth)).
        ex = xs - self._rib_x0
        ex -= s * self._rib_tan
        ex *= self._rib_cx
        ed = ds - self._rib_d
        ed *= self._rib_cd
        ex *= ex
        ed *= ed
        ex += ed
        hit = (ex <= 1.0).any(axis=0)
        labels.reshape(-1)[flat[hit]] = Tissue.RIB

    def _frame_envelope(self, p: NDArray, labels: NDArray[np.uint8],
                        coupling: NDArray[np.float32], d: NDArray, K: int,
                        ws: _FrameBuffers) -> NDArray[np.float32]:
        """Echo envelope ``[L, S]`` (before TGC) of one frame from its sample positions/labels
        (a view of ``ws``)."""
        Z = cv2.LUT(labels, self._lut_Z, dst=ws.Z)
        sig = cv2.LUT(labels, self._lut_sig, dst=ws.sig)
        log_amp = cv2.LUT(labels, self._lut_log_amp, dst=ws.log_amp)  # log(backscatter) - sigma²
        # Round-trip loss per sample in log amplitude (attenuation -2 alpha dz plus, at
        # interfaces, log(1 - r²)); a sample's echo sees the interfaces before it and half of
        # its own cell.
        loss0 = cv2.LUT(labels, self._lut_loss, dst=ws.loss0)
        loss = cv2.LUT(labels, self._lut_loss, dst=ws.loss)
        # Interfaces (label changes along a line) are sparse: the specular terms are computed
        # only there, with flat indices ``fi`` of the sample just past each interface.
        S = self._S
        flat = labels.reshape(-1)
        ne = np.not_equal(flat[1:], flat[:-1], out=ws.mask.reshape(-1)[1:])
        ne[S - 1::S] = False  # (the last sample of a line vs the first of the next)
        fi = np.flatnonzero(ne)
        if fi.size:
            fi += 1
            Zf = Z.reshape(-1)
            z1 = np.take(Zf, fi)
            z0 = np.take(Zf, fi - 1)
            r = (z1 - z0) / (z1 + z0)
            log_t = np.log(np.float32(1.0 + 1e-7) - r * r)
            lf = loss.reshape(-1)
            lf[fi] += log_t
            # Specular echoes return to the probe only near normal incidence: weight by cos^4
            # of the angle between the beam and the interface normal (the impedance gradient,
            # axial vs lateral from Sobel filters, scaled to metres).
            ga = np.take(cv2.Sobel(Z, cv2.CV_32F, 1, 0, dst=ws.sobel, ksize=3).reshape(-1), fi)
            ga *= self._inv_dz
            gl = np.take(cv2.Sobel(Z, cv2.CV_32F, 0, 1, dst=ws.sobel, ksize=3).reshape(-1), fi)
            gl *= np.take(self._inv_rdtheta_flat, fi)
            ga *= ga
            cos2 = ga / (ga + gl * gl + np.float32(1e-12))
            spec = r * cos2 * cos2 * np.float32(SPECULAR_GAIN)
        # Row-wise cumulative sum from the integral image (one fast call; float32 error ~1e-3 of
        # a neper over a whole frame, far below a display grey level).
        integ = cv2.integral(loss, sum=ws.integ, sdepth=cv2.CV_32F)
        cum = cv2.subtract(integ[1:, 1:], integ[:-1, 1:], dst=ws.cum)
        cv2.scaleAdd(loss0, -0.5, cum, dst=cum)  # + alpha dz
        if fi.size:
            cum.reshape(-1)[fi] -= log_t
        gain = cv2.exp(cum, dst=cum)
        gain *= coupling[:, None]
        idx = tile_index_stacked(p, self.patient.seed, out=ws.idx, scratch=(ws.p_tmp, ws.cells))
        field = np.take(_tile_c128(), idx, out=ws.field, mode="clip")
        fv = field.view(np.float32).reshape(self._L, S, 4)  # (re, im, texture, 0)
        # Diffuse amplitude: backscatter times the log-normal texture exp(sig n - sig²) (unit
        # mean square), as one exponential.
        a = np.multiply(sig, fv[..., 2], out=ws.a)
        a += log_amp
        self._add_layer_texture(a, labels, p[0], d, K, ws)
        cv2.exp(a, dst=a)
        a *= gain
        # In-phase and quadrature parts interleaved [L, S, 2]: one filter call does both.
        iq = ws.iq
        np.multiply(a, fv[..., 0], out=iq[..., 0])
        np.multiply(a, fv[..., 1], out=iq[..., 1])
        if fi.size:
            iq.reshape(-1, 2)[fi, 0] += spec * np.take(gain.reshape(-1), fi)
        # Lens/matching-layer ring-down: a bright band just under the face on coupled lines
        # (an artefact of the probe, so it stays with the frame, not the tissue).
        kr = self._ring.size
        iq[:, :kr, 0] += self._ring[None, :] * coupling[:, None]
        self._add_gas_reverb(labels, fv, gain, iq, (0, self._L) if self._gas_layer
                             else ws.gas_rows)
        f = cv2.sepFilter2D(iq, cv2.CV_32F, self._k_ax, self._k_lat, dst=ws.psf,
                            borderType=cv2.BORDER_REFLECT_101)
        f += self._noise_iq
        # Envelope |fr + i fi| with numpy: cv2.magnitude is not bitwise repeatable (its first
        # element depends on buffer alignment), which made identical renders differ by an ulp.
        f *= f
        env = np.add(f[..., 0], f[..., 1], out=ws.env)
        return np.sqrt(env, out=env)

    # ------------------------------------------------------------------ pieces

    def _check_batch(self, q_SP: ArrayLike, p_SP: ArrayLike, force_N: ArrayLike
                     ) -> tuple[NDArray, NDArray, NDArray]:
        q = np.asarray(q_SP, dtype=np.float64)
        p = np.asarray(p_SP, dtype=np.float64)
        f = np.asarray(force_N, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 4:
            raise UltrasoundError(f"render_batch: q_SP must be [N, 4] (w, x, y, z), got {q.shape}")
        n = q.shape[0]
        if p.shape != (n, 3):
            raise UltrasoundError(f"render_batch: p_SP must be [{n}, 3] (m), got {p.shape}")
        if f.shape != (n,):
            raise UltrasoundError(f"render_batch: force_N must be [{n}] (N), got {f.shape}")
        for name, a in (("q_SP", q), ("p_SP", p), ("force_N", f)):
            if not np.all(np.isfinite(a)):
                raise UltrasoundError(f"render_batch: {name} contains NaN or inf")
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            bad = int(np.argmax(np.abs(norms - 1.0)))
            raise UltrasoundError(f"render_batch: q_SP[{bad}] is not a unit quaternion "
                                  f"(norm {norms[bad]:.6f})")
        return q / norms[:, None], p, f

    def _contact(self, R_SP: NDArray, origin: NDArray, force: NDArray
                 ) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
        """Per-line coupling in [0, 1] and local surface displacement ``u_j`` (m, + = inward).

        The skin conforms to the convex curvature of the face (the sag ``R (1 - cos θ)`` of each
        element behind the face-centre tangent plane) but not to a rigid tilt or lift of the
        probe: element ``j`` has gap ``-e_j - sag_j`` where ``e_j`` is its depth below the
        undeformed skin. A gap up to ``gel_gap_m`` is bridged by gel; beyond it the element is
        uncoupled. A beam that meets the skin at more than 60° from its normal loses coupling,
        none is left beyond 80°. Below ``min_coupling_force_N`` nothing couples; coupling ramps up
        to full at ``full_coupling_force_N``. Line coupling averages element coupling over the
        active sub-aperture.
        """
        pr = self.probe
        Rt = self.patient.torso_radius_m
        if self._compiled:
            n = R_SP.shape[0]
            coupling = np.empty((n, self._L), dtype=np.float32)
            u = np.empty((n, self._L))
            _kernel.contact(np.ascontiguousarray(R_SP), np.ascontiguousarray(origin),
                            np.ascontiguousarray(force), pr.element_positions_P,
                            pr.line_directions_P, self._sag, float(Rt), float(pr.gel_gap_m),
                            float(self._cos60), float(self._cos80),
                            float(pr.min_coupling_force_N), float(pr.full_coupling_force_N),
                            len(self._aperture), coupling, u)
            return coupling, u
        R_T = R_SP.transpose(0, 2, 1).astype(np.float64)
        elem = np.matmul(pr.element_positions_P[None], R_T)
        elem += origin[:, None, :].astype(np.float64)
        e = np.asarray(self.patient.depth_below_skin_m(elem))
        gap = -e - self._sag[None, :]
        c_elem = np.clip(1.0 - np.maximum(gap, 0.0) / pr.gel_gap_m, 0.0, 1.0)
        beam = np.matmul(pr.line_directions_P[None], R_T)
        # Inward skin normal at the element: (0, -y, Rt - z) / |.| (the torso is a cylinder
        # along S x); the incidence cosine is the beam's component along it.
        ny = -elem[..., 1]
        nz = Rt - elem[..., 2]
        norm = np.sqrt(ny * ny + nz * nz)
        np.maximum(norm, 1e-12, out=norm)
        cos_in = beam[..., 1] * (ny / norm)
        cos_in += beam[..., 2] * (nz / norm)
        c_elem *= np.clip((cos_in - self._cos80) / (self._cos60 - self._cos80), 0.0, 1.0)
        ff = np.clip((force - pr.min_coupling_force_N)
                     / (pr.full_coupling_force_N - pr.min_coupling_force_N), 0.0, 1.0)
        ff = ff * ff * (3.0 - 2.0 * ff)
        n_ap = len(self._aperture)
        half = n_ap // 2
        padded = np.concatenate([np.repeat(c_elem[:, :1], half, axis=1), c_elem,
                                 np.repeat(c_elem[:, -1:], n_ap - 1 - half, axis=1)], axis=1)
        c_line = np.stack([np.convolve(row, self._aperture, mode="valid") for row in padded])
        u = np.maximum(e, -self._sag[None, :])
        return (c_line * ff[:, None]).astype(np.float32), u

    def _add_layer_texture(self, log_a: NDArray[np.float32], labels: NDArray[np.uint8],
                           x: NDArray, d: NDArray, K: int, ws: _FrameBuffers) -> None:
        """Adds the wall's fibrillar texture to the log amplitude (in place).

        Muscle fibres and fat septa run parallel to the skin: a smooth random function of the
        undeformed depth below the skin (correlation ~0.2 mm) and the cranial coordinate (~6 mm),
        scaled per tissue, modulates the backscatter of the wall layers (tissue-attached). Only
        the first K samples of each line can be in the wall.
        """
        if K == 0:
            return
        L = self._L
        # Work on contiguous [L, K] arrays carved from the frame buffers: only the reads of the
        # inputs and the final accumulation touch the strided [:, :K] views.
        f = np.multiply(d[:, :K], np.float32(1.0 / LAYER_TEX_DZ_M), out=_carve(ws.tmp, L, K))
        f += np.float32(4096.0)
        idx = _carve(ws.idx, L, K)
        np.copyto(idx, f, casting="unsafe")  # truncation, as astype
        idx &= LAYER_TEX_ND - 1
        idx *= LAYER_TEX_NX
        np.multiply(x[:, :K], np.float32(1.0 / LAYER_TEX_DX_M), out=f)
        f += np.float32(4096.0)
        ix = _carve(ws.idx2, L, K)
        np.copyto(ix, f, casting="unsafe")
        ix &= LAYER_TEX_NX - 1
        idx += ix
        t = np.take(self._layer_tex, idx, out=f, mode="clip")
        t *= cv2.LUT(labels[:, :K], self._lut_layer_sig, dst=_carve(ws.sobel, L, K))
        log_a[:, :K] += t

    def _add_gas_reverb(self, labels: NDArray[np.uint8], field: NDArray[np.float32],
                        gain: NDArray[np.float32], iq: NDArray[np.float32],
                        rows: tuple[int, int] | None) -> None:
        """Adds a decaying reverberation tail below the first gas hit of each line (in place);
        only lines ``rows[0]:rows[1]`` can meet gas."""
        if rows is None:
            return
        is_gas = labels[rows[0]:rows[1]] == Tissue.BOWEL_GAS
        hit = is_gas.any(axis=-1)
        if not hit.any():
            return
        first = np.argmax(is_gas[hit], axis=-1)
        l_idx = np.flatnonzero(hit) + rows[0]
        g0 = gain[l_idx, first]
        k = np.arange(self._S)[None, :] - first[:, None]
        tail = np.where(k > 0, np.exp(-k * (float(self._ds) / REVERB_LENGTH_M)), 0.0)
        # Ring-down: bright bands every ~2 mm, modulated by the tissue-attached field.
        ring = 0.6 + 0.4 * np.cos(2 * np.pi * k * float(self._ds) / 0.002)
        t = (REVERB_AMPLITUDE * g0[:, None] * tail * ring).astype(np.float32)
        iq[l_idx] += t[..., None] * field[l_idx, :, :2]


def kidney_fraction(labels: ArrayLike) -> float | NDArray[np.float64]:
    """Fraction of the in-sector, coupled pixels of a label map that show kidney.

    ``labels`` is ``[H, W]`` (returns a float) or ``[N, H, W]`` (returns ``[N]``). Pixels labelled
    ``NONE`` (outside the sector or uncoupled) are excluded from the denominator; with no such
    pixels the fraction is 0.
    """
    lab = np.asarray(labels)
    if lab.ndim not in (2, 3):
        raise UltrasoundError(f"kidney_fraction: labels must be [H, W] or [N, H, W], got "
                              f"{lab.shape}")
    kid = (lab >= Tissue.KIDNEY_CAPSULE) & (lab <= Tissue.RENAL_SINUS)
    valid = lab != Tissue.NONE
    num = kid.sum(axis=(-2, -1)).astype(np.float64)
    den = valid.sum(axis=(-2, -1)).astype(np.float64)
    out = np.where(den > 0, num / np.maximum(den, 1.0), 0.0)
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class KidneyView:
    """How the kidney appears in one label map (for the sonographer and run metrics).

    Attributes:
        fraction: kidney pixels / in-sector coupled pixels (``kidney_fraction``).
        centroid_rc: kidney centroid (row, col) in pixels, or None when no kidney is visible.
        centroid_offset: centroid relative to the image centre column and the image height,
            ``(lateral, depth)`` in [-1, 1] x [0, 1] (lateral +1 = right edge = probe +x), or None.
        bbox: (row0, col0, row1, col1) inclusive bounds of the kidney pixels, or None.
        sinus_fraction: renal-sinus pixels / kidney pixels (a long-axis cut through the hilum
            shows much sinus; a tangential cut shows only cortex).
    """

    fraction: float
    centroid_rc: tuple[float, float] | None
    centroid_offset: tuple[float, float] | None
    bbox: tuple[int, int, int, int] | None
    sinus_fraction: float


def kidney_view(labels: ArrayLike) -> KidneyView:
    """Summary of the kidney in a single ``[H, W]`` label map."""
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise UltrasoundError(f"kidney_view: labels must be [H, W], got {lab.shape}")
    kid = (lab >= Tissue.KIDNEY_CAPSULE) & (lab <= Tissue.RENAL_SINUS)
    frac = float(kidney_fraction(lab))
    n = int(kid.sum())
    if n == 0:
        return KidneyView(frac, None, None, None, 0.0)
    rows, cols = np.nonzero(kid)
    h, w = lab.shape
    rc = (float(rows.mean()), float(cols.mean()))
    off = ((rc[1] - (w - 1) / 2) / ((w - 1) / 2), rc[0] / (h - 1))
    bbox = (int(rows.min()), int(cols.min()), int(rows.max()), int(cols.max()))
    sinus = float((lab == Tissue.RENAL_SINUS).sum()) / n
    return KidneyView(frac, rc, off, bbox, sinus)
