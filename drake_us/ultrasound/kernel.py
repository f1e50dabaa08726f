"""Compiled (numba) per-frame kernels of the ultrasound renderer.

The numpy/OpenCV path of ``simulator.py`` makes ~250 passes over a frame's polar grid; these
kernels fuse the per-sample work into three loops over the grid, with the same arithmetic in the
same order (float32 throughout, as the numpy path):

* ``frame_geometry``: sample positions in S, depth below the skin, inverse wall compression,
  depth-table labels (the numpy path's ``_frame_labels`` before the organs).
* ``frame_echo``: organ painting from the per-line intervals, ribs, the echo model (impedance
  steps, specular echoes, round-trip loss, speckle-field hash and lookup, texture, wall texture,
  probe ring-down, gas reverberation) up to the in-phase/quadrature signal before the PSF.
* ``frame_display``: electronic noise, envelope, gain, log compression to gray levels.

The PSF (``cv2.sepFilter2D``) and the scan conversion (``cv2.remap``) stay in OpenCV. Results
equal the numpy path's up to the last bits of the transcendental functions (numba calls the C
library's ``expf``/``logf``/``atan2f``, the numpy path OpenCV's and numpy's own) and of the
row-wise cumulative loss (a running sum here, differences of an integral image there): see
``tests/test_ultrasound_kernel.py`` for the tolerances. The integer speckle hash is exact.

numba is imported here only; without it ``AVAILABLE`` is False and ``REASON`` says why, and the
simulator falls back to the numpy path. ``cache=True`` keeps the compiled code on disk, so only
the first process on a machine compiles (seconds); later ones load it (well under a second).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a dependency, but the renderer keeps working (numpy path) without it
    import numba
    from numba import njit

    AVAILABLE = True
    REASON = ""
except ImportError as exc:  # pragma: no cover - exercised only where numba is absent
    numba = None
    AVAILABLE = False
    REASON = f"numba is not importable ({exc}); the ultrasound renderer uses its numpy path"

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        """Stand-in decorator: the functions stay plain Python (never called by the simulator)."""
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


_JIT = dict(cache=True, nogil=True, error_model="numpy", boundscheck=False)

_MASK32 = 0xFFFFFFFF


@njit(**_JIT)
def tile_row(x: float, y: float, z: float, inv_cell: float, offset: float, seed_hash: int
             ) -> int:
    """Flat scatterer-tile row of one point (S, m): ``speckle.tile_index`` for one sample.

    ``x, y, z, inv_cell, offset`` are float32; the block hash is done in 64-bit integers and
    masked to 32 bits, which gives the uint32 arithmetic's bits exactly.
    """
    ix = np.int64(np.int32(x * inv_cell + offset))
    iy = np.int64(np.int32(y * inv_cell + offset))
    iz = np.int64(np.int32(z * inv_cell + offset))
    h = ((ix >> 5) * 73856093) & _MASK32
    h ^= ((iy >> 5) * 19349663) & _MASK32
    h ^= ((iz >> 5) * 83492791) & _MASK32
    h ^= seed_hash
    h = (h * 0x9E3779B1) & _MASK32
    h >>= 17
    cx = ((ix << 10) + h) & (31 << 10)
    cy = ((iy << 5) + h) & (31 << 5)
    cz = (iz + h) & 31
    return cx | cy | cz


@njit(**_JIT)
def tile_rows(p: np.ndarray, inv_cell: np.float32, offset: np.float32, seed_hash: int,
              out: np.ndarray) -> None:
    """``tile_row`` of every point of stacked coordinates ``p [3, n]`` into ``out [n]``."""
    for i in range(p.shape[1]):
        out[i] = tile_row(p[0, i], p[1, i], p[2, i], inv_cell, offset, seed_hash)


@njit(**_JIT)
def frame_geometry(gx, gz, R, o, u, Rt, reach, bdry, phi_b, seg_phi, seg_slope, seg_b,
                   lut_scale, lut_offset, fine_lut, p, w, rho, d, labels) -> int:
    """Undeformed positions ``p [3, L, S]``, ``w = Rt - z``, ``rho``, depth ``d`` and the
    depth-table ``labels`` of one frame (in place); returns K, the number of leading samples per
    line that can lie in the wall (as ``UltrasoundSimulator._frame_labels``).

    ``R`` (3 x 3) and ``o`` (3) float32 probe pose in S, ``u [L]`` float64 surface displacement,
    ``reach`` float32 wall thickness plus the largest displacement, the other arguments the
    simulator's tables (see its constructor).
    """
    L, S = gx.shape
    zmax = np.float32(-np.inf)
    for l in range(L):
        for s in range(S):
            a = gx[l, s]
            c = gz[l, s]
            px = a * R[0, 0] + c * R[0, 2] + o[0]
            py = a * R[1, 0] + c * R[1, 2] + o[1]
            pz = a * R[2, 0] + c * R[2, 2] + o[2]
            p[0, l, s] = px
            p[1, l, s] = py
            p[2, l, s] = pz
            ww = Rt - pz
            w[l, s] = ww
            r = np.sqrt(py * py + ww * ww)
            rho[l, s] = r
            d[l, s] = Rt - r
            if pz > zmax:
                zmax = pz
    if zmax > Rt - np.float32(1e-3):  # beyond the torso axis plane: deep
        for l in range(L):
            for s in range(S):
                t = (p[2, l, s] - Rt) * np.float32(1e3)
                if t > d[l, s]:
                    d[l, s] = t
    K = 0
    for l in range(L):
        for s in range(S - 1, K - 1, -1):
            if d[l, s] < reach:
                K = s + 1
                break
    if K:
        nb = bdry.size
        moved = np.empty(nb, dtype=np.float32)
        A = np.empty(nb + 1, dtype=np.float32)
        B = np.empty(nb + 1, dtype=np.float32)
        one = np.float32(1.0)
        tiny = np.float32(1e-6)
        for l in range(L):
            uu = np.float32(u[l])
            for b in range(nb):
                moved[b] = bdry[b] + uu * phi_b[b]
            for b in range(nb + 1):
                A[b] = -uu * seg_phi[b] + uu * seg_slope[b] * seg_b[b]
                B[b] = one + uu * seg_slope[b]
            for s in range(K):
                dd = d[l, s]
                k = 0
                for b in range(nb):
                    if dd >= moved[b]:
                        k += 1
                dd = (A[k] + dd) / B[k]
                d[l, s] = dd
                rk = rho[l, s]
                if rk < tiny:
                    rk = tiny
                sc = (Rt - dd) / rk
                p[1, l, s] *= sc
                p[2, l, s] = Rt - sc * w[l, s]
    top = np.float32(fine_lut.size - 1)
    zero = np.float32(0.0)
    for l in range(L):
        for s in range(S):
            f = d[l, s] * lut_scale + lut_offset
            if f < zero:
                f = zero
            elif f > top:
                f = top
            labels[l, s] = fine_lut[np.intp(f)]
    return K


@njit(**_JIT)
def paint(labels, l_idx, k0, k1, tissue) -> None:
    """Paints the organ intervals in order (later ones win): ``labels[l, k0:k1] = tissue``."""
    for i in range(l_idx.size):
        t = tissue[i]
        row = l_idx[i]
        for s in range(k0[i], k1[i]):
            labels[row, s] = t


@njit(**_JIT)
def ribs(p, d, labels, K, lo, hi, Rt, x0, tan, cx, rd, cd, rib_label) -> None:
    """Labels as rib the first K samples of each line inside a rib's elliptic cross-section."""
    L = labels.shape[0]
    n = x0.size
    one = np.float32(1.0)
    for l in range(L):
        for s in range(K):
            dd = d[l, s]
            if dd < lo or dd > hi:
                continue
            x = p[0, l, s]
            arc = Rt * np.arctan2(p[1, l, s], Rt - p[2, l, s])
            for r in range(n):
                ex = ((x - x0[r]) - arc * tan[r]) * cx[r]
                ed = (dd - rd[r]) * cd[r]
                if ex * ex + ed * ed <= one:
                    labels[l, s] = rib_label
                    break


@njit(**_JIT)
def frame_echo(p, d, labels, K, coupling, lut_Z, lut_sig, lut_log_amp, lut_loss, lut_layer_sig,
               inv_dz, inv_rdtheta, tile, inv_cell, cell_offset, seed_hash, layer_tex,
               inv_tex_dz, inv_tex_dx, ring, gas_lo, gas_hi, gas_label, ds, reverb_amp,
               reverb_len, iq) -> None:
    """In-phase and quadrature echo ``iq [L, S, 2]`` of one frame before the PSF (in place), as
    ``UltrasoundSimulator._frame_envelope`` up to ``sepFilter2D``; lines ``gas_lo:gas_hi`` can
    meet gas (an empty range: none)."""
    L, S = labels.shape
    spec_gain = np.float32(22.0)
    eps_t = np.float32(1.0 + 1e-7)
    eps_g = np.float32(1e-12)
    half = np.float32(0.5)
    two = np.float32(2.0)
    kr = ring.size
    zrow = np.empty(S, dtype=np.float32)
    grow = np.empty(S, dtype=np.float32)  # gain along the line
    for l in range(L):
        lm = l - 1 if l > 0 else 1  # Sobel's reflect-101 border
        lp = l + 1 if l < L - 1 else L - 2
        c_l = coupling[l]
        acc = 0.0  # running sum of the round-trip log loss (float64)
        prev = labels[l, 0]
        for s in range(S):
            zrow[s] = lut_Z[labels[l, s]]
        for s in range(S):
            lab = labels[l, s]
            loss0 = lut_loss[lab]
            loss = loss0
            spec = np.float32(0.0)
            log_t = np.float32(0.0)
            edge = s > 0 and lab != prev
            if edge:
                z1 = zrow[s]
                z0 = zrow[s - 1]
                r = (z1 - z0) / (z1 + z0)
                log_t = np.float32(math.log(eps_t - r * r))
                loss = loss0 + log_t
                sp = s + 1 if s < S - 1 else S - 2
                # 3 x 3 Sobel of Z at (l, s): axial derivative (smoothed laterally) and lateral
                # derivative (smoothed axially), as cv2.Sobel's row-then-column filtering.
                dm = lut_Z[labels[lm, sp]] - lut_Z[labels[lm, s - 1]]
                d0 = zrow[sp] - zrow[s - 1]
                dq = lut_Z[labels[lp, sp]] - lut_Z[labels[lp, s - 1]]
                ga = (d0 * two + (dm + dq)) * inv_dz
                sm = (lut_Z[labels[lm, s]] * two
                      + (lut_Z[labels[lm, s - 1]] + lut_Z[labels[lm, sp]]))
                sq = (lut_Z[labels[lp, s]] * two
                      + (lut_Z[labels[lp, s - 1]] + lut_Z[labels[lp, sp]]))
                gl = (sq - sm) * inv_rdtheta[s]
                ga = ga * ga
                cos2 = ga / (ga + gl * gl + eps_g)
                spec = r * cos2 * cos2 * spec_gain
            prev = lab
            acc += loss
            cum = np.float32(acc) - half * loss0
            if edge:
                cum -= log_t
            gain = np.float32(math.exp(cum)) * c_l
            x = p[0, l, s]
            row = tile_row(x, p[1, l, s], p[2, l, s], inv_cell, cell_offset, seed_hash)
            a = lut_sig[lab] * tile[row, 2] + lut_log_amp[lab]
            if s < K:
                ti = (np.intp(d[l, s] * inv_tex_dz + np.float32(4096.0)) & 511) * 64
                ti += np.intp(x * inv_tex_dx + np.float32(4096.0)) & 63
                a += layer_tex[ti] * lut_layer_sig[lab]
            a = np.float32(math.exp(a)) * gain
            re = a * tile[row, 0]
            if edge:
                re += spec * gain
            if s < kr:
                re += ring[s] * c_l
            iq[l, s, 0] = re
            iq[l, s, 1] = a * tile[row, 1]
            grow[s] = gain
        if gas_lo <= l < gas_hi:
            first = -1
            for s in range(S):
                if labels[l, s] == gas_label:
                    first = s
                    break
            if first >= 0:
                g0 = reverb_amp * grow[first]  # float32, as the numpy path
                k_ds = ds / reverb_len
                for s in range(first + 1, S):
                    k = s - first
                    tail = math.exp(-k * k_ds)
                    rng = 0.6 + 0.4 * math.cos(2 * math.pi * k * ds / 0.002)
                    t = np.float32(g0 * tail * rng)
                    row = tile_row(p[0, l, s], p[1, l, s], p[2, l, s], inv_cell, cell_offset,
                                   seed_hash)
                    iq[l, s, 0] += t * tile[row, 0]
                    iq[l, s, 1] += t * tile[row, 1]


@njit(**_JIT)
def frame_display(f, noise, shown_gain, floor, alpha, beta, env, gray) -> None:
    """Envelope ``env [L, S]`` of the filtered signal ``f [L, S, 2]`` plus noise, and its gray
    levels ``gray`` (uint8): ``|alpha log(max(env gain, floor)) + beta|``, rounded, saturated."""
    L, S = env.shape
    for l in range(L):
        for s in range(S):
            a = f[l, s, 0] + noise[l, s, 0]
            b = f[l, s, 1] + noise[l, s, 1]
            e = np.sqrt(a * a + b * b)
            env[l, s] = e
            v = e * shown_gain[s]
            if v < floor:
                v = floor
            g = abs(np.float32(math.log(v)) * alpha + beta)
            gi = np.rint(g)
            gray[l, s] = 255 if gi > 255.0 else np.uint8(gi)
