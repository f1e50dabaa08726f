"""Compiled (numba) per-frame kernels of the ultrasound renderer.

The numpy/OpenCV path of ``simulator.py`` makes ~250 passes over a frame's polar grid; these
kernels fuse the per-sample work into a few loops per scan line, with the same arithmetic in the
same order where it can be (float32 as the numpy path; float64 for contact and organs):

* ``contact``: per-line coupling and surface displacement of a batch (``_contact``).
* ``frame_geometry``: sample positions in S, depth below the skin, inverse wall compression,
  depth-table labels (``_frame_labels`` before the organs).
* ``paint_organs``: each line's interval in each organ ellipsoid, painted in order; ``ribs``.
* ``frame_echo``: the echo model (impedance steps, specular echoes, round-trip loss,
  speckle-field hash and lookup, texture, wall texture, probe ring-down, gas reverberation) up
  to the in-phase/quadrature signal before the PSF.
* ``frame_display``: electronic noise, envelope, gain, log compression to gray levels.
* ``frame_screen``: scan conversion, bit for bit ``cv2.remap``'s (bilinear fixed point, nearest).

The PSF stays in OpenCV (``cv2.sepFilter2D``). Loops are kept simple and free of C-library calls
so that they vectorise (``expf``/``logf`` below are branch-free polynomials). Results equal the
numpy path's up to the last bits of exp/log (these polynomials against OpenCV's and numpy's own)
and of the row-wise cumulative loss (a running sum here, differences of an integral image there):
labels, coupling and the speckle hash are exact, gray levels on a rounding boundary move by one
(``tests/test_ultrasound_kernel.py`` has the tolerances).

numba is imported here only; without it ``AVAILABLE`` is False and ``REASON`` says why, and the
simulator falls back to the numpy path. ``cache=True`` keeps the compiled code on disk, so only
the first process on a machine compiles (10-30 s); later ones load it (under a second).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a dependency, but the renderer keeps working (numpy path) without it
    import numba
    from llvmlite import ir
    from numba import njit, types
    from numba.extending import intrinsic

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

    def intrinsic(f):  # type: ignore[no-redef]
        return f


_JIT = dict(cache=True, nogil=True, error_model="numpy", boundscheck=False)

_MASK32 = 0xFFFFFFFF


@intrinsic
def _bits_to_f32(typingctx, x):
    """The float32 whose bit pattern is the low 32 bits of the integer ``x``."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        v = args[0]
        if v.type.width > 32:
            v = builder.trunc(v, ir.IntType(32))
        return builder.bitcast(v, ir.FloatType())

    return types.float32(x), codegen


@intrinsic
def _f32_to_bits(typingctx, x):
    """The bit pattern of the float32 ``x`` as an int32."""
    if x != types.float32:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(32))

    return types.int32(x), codegen


@njit(inline="always")
def expf(x):
    """exp of a float32 (Cephes' expf polynomial, within ~2 ulp; the input is clamped to
    [-87, 88]): branch-free, so that loops calling it vectorise (the C library's expf does not)."""
    x = min(max(x, np.float32(-87.0)), np.float32(88.0))
    n = np.floor(x * np.float32(1.44269504088896341) + np.float32(0.5))
    r = x - n * np.float32(0.693359375)
    r = r - n * np.float32(-2.12194440e-4)
    y = np.float32(1.9875691500e-4)
    y = y * r + np.float32(1.3981999507e-3)
    y = y * r + np.float32(8.3334519073e-3)
    y = y * r + np.float32(4.1665795894e-2)
    y = y * r + np.float32(1.6666665459e-1)
    y = y * r + np.float32(5.0000001201e-1)
    y = y * (r * r) + r + np.float32(1.0)
    return y * _bits_to_f32((np.int32(n) + 127) << 23)


@njit(inline="always")
def logf(x):
    """Natural log of a positive normal float32 (Cephes' logf polynomial, within ~2 ulp),
    branch-free like ``expf``."""
    bits = _f32_to_bits(x)
    e = np.float32((bits >> 23) - 126)
    m = _bits_to_f32((bits & 0x007FFFFF) | 0x3F000000)  # mantissa in [0.5, 1)
    small = m < np.float32(0.707106781186547524)
    e = e - np.float32(1.0) if small else e
    m = (m + m if small else m) - np.float32(1.0)
    z = m * m
    y = np.float32(7.0376836292e-2)
    y = y * m - np.float32(1.1514610310e-1)
    y = y * m + np.float32(1.1676998740e-1)
    y = y * m - np.float32(1.2420140846e-1)
    y = y * m + np.float32(1.4249322787e-1)
    y = y * m - np.float32(1.6668057665e-1)
    y = y * m + np.float32(2.0000714765e-1)
    y = y * m - np.float32(2.4999993993e-1)
    y = y * m + np.float32(3.3333331174e-1)
    y = y * m * z
    y += e * np.float32(-2.12194440e-4)
    y -= np.float32(0.5) * z
    return m + y + e * np.float32(0.693359375)


@njit(inline="always")
def tile_row(x: float, y: float, z: float, inv_cell: float, offset: float, seed_hash: int
             ) -> int:
    """Flat scatterer-tile row of one point (S, m): ``speckle.tile_index`` for one sample.

    ``x, y, z, inv_cell, offset`` are float32, the arithmetic uint32 (wrapping) as there.
    """
    u5 = np.uint32(5)
    ix = np.uint32(np.int32(x * inv_cell + offset))
    iy = np.uint32(np.int32(y * inv_cell + offset))
    iz = np.uint32(np.int32(z * inv_cell + offset))
    h = np.uint32((ix >> u5) * np.uint32(73856093))
    h ^= np.uint32((iy >> u5) * np.uint32(19349663))
    h ^= np.uint32((iz >> u5) * np.uint32(83492791))
    h ^= np.uint32(seed_hash)
    h = np.uint32(h * np.uint32(0x9E3779B1)) >> np.uint32(17)
    return np.int32((((ix << np.uint32(10)) + h) & np.uint32(31 << 10))
                    | (((iy << u5) + h) & np.uint32(31 << 5)) | ((iz + h) & np.uint32(31)))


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
    r00, r02, r10, r12, r20, r22 = R[0, 0], R[0, 2], R[1, 0], R[1, 2], R[2, 0], R[2, 2]
    o0, o1, o2 = o[0], o[1], o[2]
    for l in range(L):  # per-line 1-D views: the loops vectorise
        gxl, gzl = gx[l], gz[l]
        pxl, pyl, pzl = p[0, l], p[1, l], p[2, l]
        wl, rl, dl = w[l], rho[l], d[l]
        for s in range(S):
            a = gxl[s]
            c = gzl[s]
            pz = a * r20 + c * r22 + o2
            py = a * r10 + c * r12 + o1
            pxl[s] = a * r00 + c * r02 + o0
            pyl[s] = py
            pzl[s] = pz
            ww = Rt - pz
            wl[s] = ww
            r = np.sqrt(py * py + ww * ww)
            rl[s] = r
            dl[s] = Rt - r
            zmax = max(zmax, pz)
    if zmax > Rt - np.float32(1e-3):  # beyond the torso axis plane: deep
        for l in range(L):
            pzl, dl = p[2, l], d[l]
            for s in range(S):
                dl[s] = max(dl[s], (pzl[s] - Rt) * np.float32(1e3))
    K = 0  # one past the last sample (of any line) shallower than reach
    for l in range(L):
        dl = d[l]
        for s in range(S):
            K = max(K, (s + 1) * (dl[s] < reach))
    if K:
        nb = bdry.size
        moved = np.empty(nb, dtype=np.float32)
        A = np.empty(nb + 1, dtype=np.float32)
        B = np.empty(nb + 1, dtype=np.float32)
        seg = np.empty(K, dtype=np.int32)
        one = np.float32(1.0)
        tiny = np.float32(1e-6)
        for l in range(L):
            uu = np.float32(u[l])
            for b in range(nb):
                moved[b] = bdry[b] + uu * phi_b[b]
            for b in range(nb + 1):
                A[b] = -uu * seg_phi[b] + uu * seg_slope[b] * seg_b[b]
                B[b] = one + uu * seg_slope[b]
            dl, rl, wl = d[l], rho[l], w[l]
            pyl, pzl = p[1, l], p[2, l]
            for s in range(K):
                seg[s] = 0
            for b in range(nb):  # segment = number of moved boundaries at or above the sample
                mb = moved[b]
                for s in range(K):
                    seg[s] += dl[s] >= mb
            for s in range(K):
                k = seg[s]
                dd = (A[k] + dl[s]) / B[k]
                dl[s] = dd
                sc = (Rt - dd) / max(rl[s], tiny)
                pyl[s] *= sc
                pzl[s] = Rt - sc * wl[s]
    top = np.float32(fine_lut.size - 1)
    zero = np.float32(0.0)
    for l in range(L):
        dl, lab = d[l], labels[l]
        for s in range(S):
            f = min(max(dl[s] * lut_scale + lut_offset, zero), top)
            lab[s] = fine_lut[np.intp(f)]
    return K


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
    meet gas (an empty range: none). ``ring`` is the probe ring-down, zero-padded to S samples.

    Line by line, in branch-free passes over the line's samples (they vectorise): table lookups,
    the sparse interfaces (specular echo and transmission loss, zero elsewhere), the running
    round-trip loss, then field lookup and amplitude.
    """
    L, S = labels.shape
    spec_gain = np.float32(22.0)
    eps_t = np.float32(1.0 + 1e-7)
    eps_g = np.float32(1e-12)
    half = np.float32(0.5)
    two = np.float32(2.0)
    zero = np.float32(0.0)
    tex_off = np.float32(4096.0)
    zrow = np.empty(S, dtype=np.float32)
    loss0 = np.empty(S, dtype=np.float32)
    log_t = np.empty(S, dtype=np.float32)
    spec = np.empty(S, dtype=np.float32)
    cum = np.empty(S, dtype=np.float32)
    amp = np.empty(S, dtype=np.float32)
    edges = np.empty(S, dtype=np.int64)
    rows = np.empty(S, dtype=np.int32)
    tf = tile.reshape(-1)
    for l in range(L):
        lm = l - 1 if l > 0 else 1  # Sobel's reflect-101 border
        lp = l + 1 if l < L - 1 else L - 2
        c_l = coupling[l]
        lab = labels[l]
        for s in range(S):
            zrow[s] = lut_Z[lab[s]]
            loss0[s] = lut_loss[lab[s]]
            log_t[s] = zero
            spec[s] = zero
        n_edges = 0
        for s in range(1, S):
            if lab[s] == lab[s - 1]:
                continue
            edges[n_edges] = s
            n_edges += 1
            z1 = zrow[s]
            z0 = zrow[s - 1]
            r = (z1 - z0) / (z1 + z0)
            log_t[s] = np.float32(math.log(eps_t - r * r))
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
            spec[s] = r * cos2 * cos2 * spec_gain
        # Round-trip log loss before each sample (a sample sees half of its own cell and not
        # its own interface), accumulated in float64.
        # The gain exp(cum) c is folded into the amplitude's exponential below; the specular
        # echoes (at the interfaces only) take it here.
        acc = 0.0
        for s in range(S):
            acc += loss0[s] + log_t[s]
            cum[s] = np.float32(acc) - half * loss0[s] - log_t[s]
        for i in range(n_edges):
            e = edges[i]
            spec[e] *= expf(cum[e]) * c_l
        px = p[0, l]
        py = p[1, l]
        pz = p[2, l]
        dl = d[l]
        out = iq[l].reshape(-1)
        # Separate simple loops (each vectorises; one fused loop does not).
        for s in range(S):
            rows[s] = 4 * tile_row(px[s], py[s], pz[s], inv_cell, cell_offset, seed_hash)
        for s in range(S):
            amp[s] = lut_sig[lab[s]] * tf[rows[s] + 2] + lut_log_amp[lab[s]]
        for s in range(min(K, S)):  # samples that can be in the wall: plus its texture
            ti = (np.intp(dl[s] * inv_tex_dz + tex_off) & 511) * 64
            ti += np.intp(px[s] * inv_tex_dx + tex_off) & 63
            amp[s] += layer_tex[ti] * lut_layer_sig[lab[s]]
        for s in range(S):
            amp[s] = expf(amp[s] + cum[s]) * c_l
        for s in range(S):
            out[2 * s] = amp[s] * tf[rows[s]] + spec[s] + ring[s] * c_l
            out[2 * s + 1] = amp[s] * tf[rows[s] + 1]
        if gas_lo <= l < gas_hi:
            first = -1
            for s in range(S):
                if lab[s] == gas_label:
                    first = s
                    break
            if first >= 0:
                g0 = reverb_amp * (expf(cum[first]) * c_l)  # float32, as the numpy path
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
    levels ``gray [L, >= S]`` (0..255, any integer type): ``|alpha log(max(env gain, floor)) +
    beta|``, rounded, saturated. (Flat 1-D views: the loop vectorises, which it does not with
    3-D indexing.)"""
    L, S = env.shape
    ff = f.reshape(-1)
    nn = noise.reshape(-1)
    ee = env.reshape(-1)
    top = np.float32(255.0)
    for l in range(L):
        o = l * S
        gg = gray[l]
        for s in range(S):
            i = o + s
            a = ff[2 * i] + nn[2 * i]
            b = ff[2 * i + 1] + nn[2 * i + 1]
            e = np.sqrt(a * a + b * b)
            ee[i] = e
            v = max(e * shown_gain[s], floor)
            g = min(np.rint(abs(logf(v) * alpha + beta)), top)
            gg[s] = np.int32(g)


@njit(**_JIT)
def frame_screen(gray_pad, labels, coupling, pix, base, w, nn, nn_line, image, screen_labels
                 ) -> None:
    """Scan conversion of one frame (in place), bit for bit ``cv2.remap``'s.

    ``gray_pad [L + 1, S + 1]`` (int32, so that the gathers vectorise): the gray levels with a
    zero last row and column (the constant black border). Sector pixels ``pix`` (flat screen
    indices; all others are 0): ``image`` is the bilinear fixed-point interpolation of OpenCV
    (15-bit weights ``w [4, P]`` of the padded samples ``base``, ``base + 1``, ``base + S + 1``,
    ``base + S + 2``); ``screen_labels`` the nearest polar sample ``nn [P]`` (flat ``[L, S]``
    index, on line ``nn_line``), NONE on lines with coupling below one half.
    """
    g = gray_pad.reshape(-1)
    lab = labels.reshape(-1)
    img = image.reshape(-1)
    out = screen_labels.reshape(-1)
    S1 = labels.shape[1] + 1
    img[:] = 0
    out[:] = 0
    w0, w1, w2, w3 = w[0], w[1], w[2], w[3]
    for j in range(pix.size):
        b = base[j]
        acc = (g[b] * w0[j] + g[b + 1] * w1[j] + g[b + S1] * w2[j] + g[b + S1 + 1] * w3[j]
               + 16384)
        img[pix[j]] = np.uint8(acc >> 15)
    for j in range(pix.size):
        if coupling[nn_line[j]] >= np.float32(0.5):
            out[pix[j]] = lab[nn[j]]


@njit(**_JIT)
def paint_organs(labels, R, o, ell_M, ell_cM, basis, inv_dz, tissue, is_gas) -> tuple:
    """Paints every organ ellipsoid, in order (later ones win), into ``labels [L, S]`` for
    probe pose ``R`` (3 x 3), ``o`` (3), as ``UltrasoundSimulator._paint_intervals`` and
    ``_paint_all`` (float64, the same quadratic per line and ellipsoid). Returns the range
    ``(first, end)`` of lines a gas pocket meets, ``(0, 0)`` if none."""
    L, S = labels.shape
    E = ell_M.shape[0]
    gas_lo = L
    gas_hi = 0
    Rd = R.astype(np.float64)
    od = o.astype(np.float64)
    C = np.empty(6)
    for e in range(E):
        M = ell_M[e]
        # rows 0 and 2 of A = R^T M, and v = o M - c M
        a0 = np.empty(3)
        a2 = np.empty(3)
        v = np.empty(3)
        for k in range(3):
            a0[k] = Rd[0, 0] * M[0, k] + Rd[1, 0] * M[1, k] + Rd[2, 0] * M[2, k]
            a2[k] = Rd[0, 2] * M[0, k] + Rd[1, 2] * M[1, k] + Rd[2, 2] * M[2, k]
            v[k] = (od[0] * M[0, k] + od[1] * M[1, k] + od[2] * M[2, k]) - ell_cM[e, k]
        C[0] = a0[0] * a0[0] + a0[1] * a0[1] + a0[2] * a0[2]
        C[1] = a0[0] * a2[0] + a0[1] * a2[1] + a0[2] * a2[2]
        C[2] = a2[0] * a2[0] + a2[1] * a2[1] + a2[2] * a2[2]
        C[3] = a0[0] * v[0] + a0[1] * v[1] + a0[2] * v[2]
        C[4] = a2[0] * v[0] + a2[1] * v[1] + a2[2] * v[2]
        C[5] = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        t = tissue[e]
        for l in range(L):
            a = 0.0
            b = 0.0
            c = 0.0
            for k in range(6):
                a += C[k] * basis[k, l]
                b += C[k] * basis[k, L + l]
                c += C[k] * basis[k, 2 * L + l]
            c -= 1.0
            disc = b * b - a * c
            if not disc > 0.0:
                continue
            root = math.sqrt(disc)
            k0 = max(math.ceil((-b - root) / a * inv_dz - 0.5), 0.0)
            k1 = min(math.floor((-b + root) / a * inv_dz - 0.5), S - 1.0)
            if not k0 <= k1:
                continue
            row = labels[l]
            for s in range(int(k0), int(k1) + 1):
                row[s] = t
            if is_gas[e]:
                gas_lo = min(gas_lo, l)
                gas_hi = max(gas_hi, l + 1)
    if gas_hi == 0:
        gas_lo = 0
    return gas_lo, gas_hi


@njit(**_JIT)
def contact(R_SP, origin, force, elem_P, dir_P, sag, Rt, gel_gap, cos60, cos80, f_min, f_full,
            n_ap, coupling, u) -> None:
    """Per-line coupling ``coupling [N, L]`` and surface displacement ``u [N, L]`` (m) of N
    frames (in place), as ``UltrasoundSimulator._contact`` (float64; the sums of its matrix
    products and aperture average in a fixed order, so the last bits may differ)."""
    N = R_SP.shape[0]
    L = elem_P.shape[0]
    half = n_ap // 2
    c_elem = np.empty(L)
    for n in range(N):
        R = R_SP[n].astype(np.float64)
        o = origin[n].astype(np.float64)
        fr = (force[n] - f_min) / (f_full - f_min)
        fr = min(max(fr, 0.0), 1.0)
        ff = fr * fr * (3.0 - 2.0 * fr)
        for j in range(L):
            ex, ez = elem_P[j, 0], elem_P[j, 2]
            y = ex * R[1, 0] + ez * R[1, 2] + o[1]
            z = ex * R[2, 0] + ez * R[2, 2] + o[2]
            e = Rt - math.sqrt(y * y + (Rt - z) * (Rt - z))
            gap = -e - sag[j]
            c = min(max(1.0 - max(gap, 0.0) / gel_gap, 0.0), 1.0)
            bx, bz = dir_P[j, 0], dir_P[j, 2]
            by_ = bx * R[1, 0] + bz * R[1, 2]
            bz_ = bx * R[2, 0] + bz * R[2, 2]
            ny = -y
            nz = Rt - z
            norm = max(math.sqrt(ny * ny + nz * nz), 1e-12)
            cos_in = by_ * (ny / norm) + bz_ * (nz / norm)
            c *= min(max((cos_in - cos80) / (cos60 - cos80), 0.0), 1.0)
            c_elem[j] = c
            u[n, j] = max(e, -sag[j])
        for j in range(L):  # aperture average, edge elements repeated
            acc = 0.0
            for k in range(n_ap):
                acc += c_elem[min(max(j - half + k, 0), L - 1)]
            coupling[n, j] = np.float32(acc / n_ap * ff)
