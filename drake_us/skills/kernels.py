"""Compiled (numba) batch-of-one numerics of the skill policy's step: the MAE encoder's forward
pass and the GMM policy's GMR + evaluation + adaptation.

In the control loop the step runs once per image (every 100 ms) after the physics and the
controller have evicted its data and code from the caches. The NumPy versions
(``NumpyMaeEncoder._forward``, ``GmmSkillPolicy._predict_std_numpy``) make some 60 and 40 NumPy
calls on small arrays per step; cold, each costs several microseconds of cache misses in the
interpreter and NumPy's dispatch, more than its arithmetic. These kernels do the same
arithmetic in one call each, reading their weights once, in order.

The encoder's kernel is float32 like the NumPy code (products accumulated in float32, the
LayerNorm statistics and GELU in float64 as the NumPy path's numba helpers), so it agrees with
it to float32 rounding; the policy's kernel is float64 and agrees with the NumPy reference to
rounding (``tests/test_skills_kernels.py``). ``cache=True``: compiled once per machine.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")
_EPS = 1e-6
LOG_2PI = math.log(2.0 * math.pi)

#: ``mode`` of :func:`mae_feature_one`: the feature read from the last tokens.
FEATURE_PRENORM, FEATURE_READOUT, FEATURE_LINEAR = 0, 1, 2


#: The products' flags: reassociation lets LLVM keep the sums in vector registers (float32
#: rounding differs from BLAS's order, as BLAS's own does between kernels).
_JIT_SUM = dict(_JIT, fastmath={"reassoc", "contract"})


@njit(**_JIT_SUM)
def _matmul_bias(x, wt, b, out):
    """``out = x @ wtᵀ + b`` (float32; ``x [n, k]``, ``wt [m, k]`` the transposed weight,
    ``b [m]``): dot products along contiguous rows, two rows by four columns at a time."""
    n, k = x.shape
    m = wt.shape[0]
    n2 = n - n % 2
    m4 = m - m % 4
    for i in range(0, n2, 2):
        x0 = x[i]
        x1 = x[i + 1]
        for j in range(0, m4, 4):
            w0 = wt[j]
            w1 = wt[j + 1]
            w2 = wt[j + 2]
            w3 = wt[j + 3]
            a00 = a01 = a02 = a03 = a10 = a11 = a12 = a13 = np.float32(0.0)
            for t in range(k):
                u = x0[t]
                v = x1[t]
                a00 += u * w0[t]
                a01 += u * w1[t]
                a02 += u * w2[t]
                a03 += u * w3[t]
                a10 += v * w0[t]
                a11 += v * w1[t]
                a12 += v * w2[t]
                a13 += v * w3[t]
            out[i, j] = a00 + b[j]
            out[i, j + 1] = a01 + b[j + 1]
            out[i, j + 2] = a02 + b[j + 2]
            out[i, j + 3] = a03 + b[j + 3]
            out[i + 1, j] = a10 + b[j]
            out[i + 1, j + 1] = a11 + b[j + 1]
            out[i + 1, j + 2] = a12 + b[j + 2]
            out[i + 1, j + 3] = a13 + b[j + 3]
    for i in range(n):  # the remainders: the last row, the last columns
        j0 = 0 if i >= n2 else m4
        xi = x[i]
        for j in range(j0, m):
            wj = wt[j]
            a = np.float32(0.0)
            for t in range(k):
                a += xi[t] * wj[t]
            out[i, j] = a + b[j]


#: ``erf(x) ≈ x · P(x²) / Q(x²)`` for ``|x| <= 4`` (clamped beyond: ``1 - erf(4) < 2e-8``),
#: fitted by iterated linearised least squares (``benchmarks/fit_erf.py``); the largest absolute
#: error over the real line is 1.4e-8, below float32's rounding of the GELU it feeds. Unlike
#: ``math.erf`` (a libm call per element) it is plain arithmetic, which LLVM vectorises.
_ERF_P = (1.1283791810266175e+00, 1.8467766178127526e-01, 5.4353345825256388e-02,
          3.8415650965286088e-03, 3.8376899049230107e-04, 4.8094082491130508e-06,
          -1.3811245591632826e-08)
_ERF_Q = (1.0, 4.9699985905823685e-01, 1.1383503021790943e-01, 1.5461166061970632e-02,
          1.3114626353516892e-03, 6.4285472792530683e-05)


@njit(**_JIT)
def erf_rational(x):
    """``erf(x)`` (float64) to 1.4e-8 absolute: the rational form above."""
    z = min(max(x, -4.0), 4.0)
    u = z * z
    p = _ERF_P[6]
    for c in range(5, -1, -1):
        p = p * u + _ERF_P[c]
    q = _ERF_Q[5]
    for c in range(4, -1, -1):
        q = q * u + _ERF_Q[c]
    return z * p / q


@njit(**_JIT)
def gelu_inplace(x):
    """In place on a float32 array ``[n, m]``: ``x · Φ(x)``, torch's exact (erf) GELU, with
    ``erf_rational`` in float64."""
    n, m = x.shape
    for i in range(n):
        for j in range(m):
            v = np.float64(x[i, j])
            x[i, j] = 0.5 * v * (1.0 + erf_rational(v * 0.7071067811865476))


@njit(**_JIT)
def _logsumexp(a, mx):
    """``log(sum(exp(a)))`` of a 1-D array given its maximum ``mx`` (0 if it is not finite)."""
    if not np.isfinite(mx):
        mx = 0.0
    tot = 0.0
    for c in range(a.size):
        tot += math.exp(a[c] - mx)
    return math.log(tot) + mx


@njit(**_JIT)
def _layer_norm_into(x, g, b, out):
    """LayerNorm of each row of ``x [n, d]`` into ``out`` (statistics in float64, eps 1e-6)."""
    n, d = x.shape
    for r in range(n):
        mu = 0.0
        for j in range(d):
            mu += x[r, j]
        mu /= d
        var = 0.0
        for j in range(d):
            c = x[r, j] - mu
            var += c * c
        inv = 1.0 / math.sqrt(var / d + _EPS)
        for j in range(d):
            out[r, j] = (x[r, j] - mu) * inv * g[j] + b[j]


@njit(**_JIT)
def _attention_into(qkv, heads, out):
    """Multi-head self-attention of ``qkv [n, 3d]`` into ``out [n, d]``: per head
    softmax(q kᵀ / sqrt(d/heads)) v, float32, the products by ``_matmul_bias``."""
    n = qkv.shape[0]
    d = qkv.shape[1] // 3
    hd = d // heads
    scale = np.float32(hd ** -0.5)
    q = np.empty((n, hd), np.float32)
    k = np.empty((n, hd), np.float32)
    vt = np.empty((hd, n), np.float32)
    s = np.empty((n, n), np.float32)
    o = np.empty((n, hd), np.float32)
    zn = np.zeros(n, np.float32)
    zh = np.zeros(hd, np.float32)
    for hh in range(heads):
        qo = hh * hd
        for i in range(n):
            for t in range(hd):
                q[i, t] = qkv[i, qo + t]
                k[i, t] = qkv[i, d + qo + t]
                vt[t, i] = qkv[i, 2 * d + qo + t]
        _matmul_bias(q, k, zn, s)
        for i in range(n):
            srow = s[i]
            mx = np.float32(-np.inf)
            for j in range(n):
                srow[j] *= scale
                if srow[j] > mx:
                    mx = srow[j]
            tot = np.float32(0.0)
            for j in range(n):
                e = np.float32(math.exp(srow[j] - mx))
                srow[j] = e
                tot += e
            for j in range(n):
                srow[j] /= tot
        _matmul_bias(s, vt, zh, o)
        for i in range(n):
            for t in range(hd):
                out[i, qo + t] = o[i, t]


@njit(**_JIT)
def mae_feature_one(image, patch_r0, patch_c0, patch_size, we_t, be, g1, b1, wqkv_t, bqkv, wo_t,
                    bo, g2, b2, w1_t, bb1, w2_t, bb2, ro_g, ro_b, ro_u_t, ro_c, mode, heads):
    """The MAE encoder's feature of one uint8 image ``[H, W]`` (float64 ``[n]``).

    ``patch_r0``/``patch_c0 [n]``: the kept patches' first pixel row and column (``patch_size``
    pixels square, row-major inside); every weight transposed (``*_t``: ``[out, in]``):
    ``we_t [d, p²]`` the patch embedding (the 1/255 scale folded in), ``be [n, d]`` its bias plus
    the position code; the blocks' weights of ``BLOCK_ARRAYS`` stacked along a leading depth
    axis; the readout ``ro_g, ro_b`` (LayerNorm), ``ro_u_t`` (``[1, d]``, or ``[n, n·d]`` for
    ``FEATURE_LINEAR``) and ``ro_c``; ``mode`` one of the ``FEATURE_*``.
    """
    n = patch_r0.shape[0]
    d = we_t.shape[0]
    depth = wqkv_t.shape[0]
    hidden = w1_t.shape[1]
    ps = patch_size
    x = np.empty((n, ps * ps), np.float32)  # the kept patches' pixels, 0..255
    for i in range(n):
        r0, c0 = patch_r0[i], patch_c0[i]
        xi = x[i]
        for pr in range(ps):
            pix = image[r0 + pr]
            for pc in range(ps):
                xi[pr * ps + pc] = pix[c0 + pc]
    h = np.empty((n, d), np.float32)
    _matmul_bias(x, we_t, np.zeros(d, np.float32), h)
    for i in range(n):
        for j in range(d):
            h[i, j] += be[i, j]
    y = np.empty((n, d), np.float32)
    qkv = np.empty((n, 3 * d), np.float32)
    att = np.empty((n, d), np.float32)
    tmp = np.empty((n, d), np.float32)
    mlp = np.empty((n, hidden), np.float32)
    for blk in range(depth):
        _layer_norm_into(h, g1[blk], b1[blk], y)
        _matmul_bias(y, wqkv_t[blk], bqkv[blk], qkv)
        _attention_into(qkv, heads, att)
        _matmul_bias(att, wo_t[blk], bo[blk], tmp)
        for i in range(n):
            for j in range(d):
                h[i, j] = tmp[i, j] + h[i, j]
        _layer_norm_into(h, g2[blk], b2[blk], y)
        _matmul_bias(y, w1_t[blk], bb1[blk], mlp)
        gelu_inplace(mlp)
        _matmul_bias(mlp, w2_t[blk], bb2[blk], tmp)
        for i in range(n):
            for j in range(d):
                h[i, j] = tmp[i, j] + h[i, j]
    out = np.empty(n)
    if mode == FEATURE_PRENORM:
        for i in range(n):
            acc = np.float32(0.0)
            for j in range(d):
                acc += h[i, j]
            out[i] = acc
        return out
    _layer_norm_into(h, ro_g, ro_b, y)
    if mode == FEATURE_LINEAR:  # the flattened [n·d] tokens through one [n·d, n] map
        o = np.empty((1, n), np.float32)
        _matmul_bias(y.reshape((1, n * d)), ro_u_t, ro_c, o)
        for i in range(n):
            out[i] = o[0, i]
        return out
    o = np.empty((n, 1), np.float32)
    _matmul_bias(y, ro_u_t, ro_c, o)
    for i in range(n):
        out[i] = o[i, 0]
    return out


@njit(**_JIT)
def _canonical_quat_(w):
    """In place: the quaternion ``w[0:4]`` unit-norm with ``w[0] >= 0`` (``canonical_w``)."""
    nq = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + w[3] * w[3])
    if nq <= 1e-12:
        nq = 1.0
    if w[0] < 0.0:
        nq = -nq
    for j in range(4):
        w[j] = w[j] / nq


@njit(**_JIT)
def conditioned_inputs(v, w_prev, state_dim):
    """A state-conditioned policy's inputs ``[B, dv + state_dim]``: the features, then the first
    ``state_dim`` of ``w_prev`` with its quaternion canonical (``canonical_w``), and whether all
    of ``v`` and ``w_prev`` are finite (the rest undefined when not)."""
    b, dv = v.shape
    x = np.empty((b, dv + state_dim))
    w = np.empty(w_prev.shape[1])
    finite = True
    for row in range(b):
        for i in range(dv):
            x[row, i] = v[row, i]
            if not np.isfinite(v[row, i]):
                finite = False
        for j in range(w.size):
            w[j] = w_prev[row, j]
            if not np.isfinite(w[j]):
                finite = False
        _canonical_quat_(w)
        for j in range(state_dim):
            x[row, dv + j] = w[j]
    return x, finite


@njit(**_JIT)
def gmm_policy_step(x, in_mean, in_scale, s_all, s_const, const, cond_flat, loo_inv, mu_out,
                    log_w, logdet, out_mean, out_scale, r2, adapt):
    """GMR + evaluation + adaptation of ``GmmSkillPolicy`` for inputs ``x [B, din]`` (SI).

    Mixture terms in the standardised space (``GaussianMixtureRegression``'s precomputation):
    ``s_all [din, K·e]``/``s_const [K·e]`` whiten the input and regress the output of every
    component (``e = din + dout``), ``const [K]`` the log prior minus the input marginal's
    normaliser, ``cond_flat [K, dout²]`` the conditional covariances; for the evaluation
    ``loo_inv [K, dout, dout]`` the inverse Cholesky factor of each component's conditional
    covariance (the output block of the joint covariance's ``L⁻¹``), ``mu_out [K, dout]`` the
    output part of the means, ``log_w``/``logdet [K]`` the log priors and joint log-determinants.

    The squared Mahalanobis distance of ``d̂ = (x, ŵ)`` in all dimensions is split as the
    input's (``‖z_k‖²``, from the GMR) plus the conditional one
    ``‖L_oo,k⁻¹ (ŵ − m_k(x))‖²`` (the block-triangular factor), so the evaluation costs a
    ``dout × dout`` product per component instead of the full ``d × d``.

    Returns ``(w, w_gmr [B, dout], cov [B, dout, dout], stable [B], log_likelihood [B],
    component [B], mahalanobis [B], finite)`` as ``SkillPrediction``'s fields; ``finite`` False
    (and the rest undefined) when ``x`` has a NaN or an infinity.
    """
    b, din = x.shape
    finite = True
    for row in range(b):
        for i in range(din):
            if not np.isfinite(x[row, i]):
                finite = False
    k = const.shape[0]
    dout = mu_out.shape[1]
    e = din + dout
    dim = din + dout
    w_out = np.empty((b, dout))
    w_gmr = np.empty((b, dout))
    cov = np.empty((b, dout, dout))
    stable = np.empty(b, np.bool_)
    loglik = np.empty(b)
    comp = np.empty(b, np.int64)
    maha = np.empty(b)
    xs = np.empty(din)
    za = np.empty(k * e)
    logp = np.empty(k)
    h = np.empty(k)
    mean = np.empty(dout)
    second = np.empty((dout, dout))
    m2 = np.empty(k)
    r = np.empty(dout)
    lls = np.empty(k)
    for row in range(b if finite else 0):
        for i in range(din):
            xs[i] = (x[row, i] - in_mean[i]) / in_scale[i]
        # every component's whitened input and regressed output: one [din] x [din, K e] product
        for c in range(k * e):
            za[c] = 0.0
        for i in range(din):
            xv = xs[i]
            sr = s_all[i]
            for c in range(k * e):
                za[c] += xv * sr[c]
        for c in range(k * e):
            za[c] += s_const[c]
        mx = -np.inf
        for c in range(k):
            q = 0.0
            for i in range(din):
                z = za[c * e + i]
                q += z * z
            logp[c] = const[c] - 0.5 * q
            m2[c] = q
            if logp[c] > mx:
                mx = logp[c]
        log_marg = _logsumexp(logp, mx)
        for c in range(k):
            h[c] = math.exp(logp[c] - log_marg)
        # conditional mean and covariance of the mixture
        for j in range(dout):
            mean[j] = 0.0
        for j in range(dout):
            for l in range(dout):
                second[j, l] = 0.0
        for c in range(k):
            hc = h[c]
            base = c * e + din
            cf = cond_flat[c]
            for j in range(dout):
                mj = za[base + j]
                mean[j] += hc * mj
                hm = hc * mj
                for l in range(dout):
                    second[j, l] += cf[j * dout + l] * hc + hm * za[base + l]
        for j in range(dout):
            for l in range(dout):
                cjl = second[j, l] - mean[j] * mean[l]
                clj = second[l, j] - mean[l] * mean[j]
                cov[row, j, l] = 0.5 * (cjl + clj) * (out_scale[j] * out_scale[l])
        wg = w_gmr[row]
        for j in range(dout):
            wg[j] = mean[j] * out_scale[j] + out_mean[j]
        _canonical_quat_(wg)
        # evaluation: Mahalanobis distance of (x, ŵ) to every component, in all dimensions
        for j in range(dout):
            r[j] = (wg[j] - out_mean[j]) / out_scale[j]
        near = 0
        lmx = -np.inf
        for c in range(k):
            base = c * e + din
            lc = loo_inv[c]
            q = 0.0
            for j in range(dout):
                t = 0.0
                for l in range(j + 1):
                    t += lc[j, l] * (r[l] - za[base + l])
                q += t * t
            m2[c] += q
            if m2[c] < m2[near]:
                near = c
            lls[c] = log_w[c] - 0.5 * (m2[c] + dim * LOG_2PI + logdet[c])
            if lls[c] > lmx:
                lmx = lls[c]
        loglik[row] = _logsumexp(lls, lmx)
        comp[row] = near
        maha[row] = math.sqrt(m2[near])
        stable[row] = m2[near] <= r2
        wr = w_out[row]
        if adapt and not stable[row]:  # the nearest component's mean
            for j in range(dout):
                wr[j] = mu_out[near, j] * out_scale[j] + out_mean[j]
            _canonical_quat_(wr)
        else:
            for j in range(dout):
                wr[j] = wg[j]
    return w_out, w_gmr, cov, stable, loglik, comp, maha, finite
