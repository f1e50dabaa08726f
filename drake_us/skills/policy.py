"""The paper's GMM skill policy: fit on nodes (v, p, f), predict by GMR, evaluate, adapt.

Nodes are ``(v, w)`` with ``v`` the 40-D image feature and ``w = (p, f)``: ``p`` the probe
orientation quaternion ``(w, x, y, z)`` (canonical hemisphere, unitless) and ``f`` the wrench
``(fx, fy, fz, tx, ty, tz)`` in N and N·m in the sensor frame T (DESIGN.md). Every dimension is
standardised (zero mean, unit variance over the training nodes) before fitting, because the
scales of v, quaternions and forces differ by orders of magnitude; all mixture statistics live in
that standardised space and predictions are mapped back to SI units.

With ``condition_on_state=True`` the policy is the paper's formulation ``ŵ_{t+1} = f(x_t, w_t)``:
nodes are ``(v_t, w_t, w_{t+1})`` (60-D) and GMR conditions on ``(v_t, w_t)``.

Prediction (online stage, batch-vectorised):

1. GMR (standard responsibilities, DESIGN.md point 3) gives ``ŵ`` and its covariance; the
   quaternion part is renormalised and put in the hemisphere ``w >= 0``.
2. Evaluation: ``d̂ = (inputs, ŵ)`` is stable if, for some component k, its likelihood lies in
   the m-sigma range ``[a_k, b_k]``. The maximum ``b_k`` is at the mean, the minimum ``a_k`` on
   the m-sigma boundary, so this is ``Mahalanobis_k(d̂)² ≤ r²`` with (point 4):
   ``literal``: ``r = m``; ``mass``: ``r² = χ²_d quantile of P(|z| ≤ m)`` (68.27/95.45/99.73 %).
3. Adaptation: an unstable ``ŵ`` is replaced by the w-part of the mean of the component nearest
   to ``d̂`` in Mahalanobis distance.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.skills.gmr import (
    FloatArray,
    GaussianMixtureGeometry,
    GaussianMixtureRegression,
    MixtureError,
    logsumexp,
)
from drake_us.skills.kernels import conditioned_inputs, gmm_policy_step

W_DIM = 10  # (qw, qx, qy, qz, fx, fy, fz, tx, ty, tz)
READINGS = ("literal", "mass")
#: What of ``w_t`` a state-conditioned policy reads (``GmmSkillPolicy.state_part``).
STATE_PARTS = ("w", "orientation")


class PolicyError(ValueError):
    """Bad input to, or use of, the skill policy (shape, non-finite, not fitted)."""


def _gamma_p(a: float, x: float) -> float:
    """Regularised lower incomplete gamma P(a, x), a > 0, x ≥ 0: the series below x < a + 1,
    the continued fraction (modified Lentz) above; relative error ~1e-15."""
    if x <= 0.0:
        return 0.0
    log_pre = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        n = a
        for _ in range(10000):
            n += 1.0
            term *= x / n
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return total * math.exp(log_pre)
    tiny = 1e-300
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return 1.0 - h * math.exp(log_pre)


def chi2_quantile(p: float, k: int) -> float:
    """The χ²_k quantile of probability p in (0, 1) (= ``scipy.stats.chi2.ppf``): Newton on
    P(k/2, x/2) from the Wilson–Hilferty start, bisection-safeguarded. Plain math, so the
    m-sigma radius needs no scipy at start-up."""
    if not (0.0 < p < 1.0 and k >= 1):
        raise PolicyError(f"chi2_quantile: need 0 < p < 1 and k >= 1, got p={p!r}, k={k!r}")
    a = 0.5 * k
    # Wilson–Hilferty: x ≈ k (1 − 2/(9k) + z sqrt(2/(9k)))³, z the normal quantile
    z = NormalDist().inv_cdf(p)
    x = max(k * (1.0 - 2.0 / (9 * k) + z * math.sqrt(2.0 / (9 * k))) ** 3, 1e-12)
    lo, hi = 0.0, max(2.0 * x, 1.0)
    while _gamma_p(a, 0.5 * hi) < p:
        hi *= 2.0
    for _ in range(100):
        f = _gamma_p(a, 0.5 * x) - p
        if f < 0:
            lo = x
        else:
            hi = x
        # density of χ²_k at x: d/dx P(k/2, x/2)
        dens = math.exp((a - 1.0) * math.log(0.5 * x) - 0.5 * x - math.lgamma(a)) * 0.5
        x_new = x - f / dens if dens > 0 else 0.5 * (lo + hi)
        if not lo < x_new < hi:
            x_new = 0.5 * (lo + hi)
        if abs(x_new - x) <= 1e-14 * x:
            return x_new
        x = x_new
    return x


@functools.lru_cache(maxsize=256)
def sigma_radius_sq(m: float, dim: int, reading: str) -> float:
    """Squared Mahalanobis radius of the m-sigma region in ``dim`` dimensions (point 4)."""
    if not m > 0:
        raise PolicyError(f"m-sigma: m must be positive, got {m!r}")
    if reading == "literal":
        return float(m) ** 2
    if reading == "mass":
        return chi2_quantile(math.erf(m / math.sqrt(2.0)), dim)
    raise PolicyError(f"m-sigma reading must be one of {READINGS}, got {reading!r}")


def canonical_w(w: ArrayLike, quat_slice: slice = slice(0, 4)) -> FloatArray:
    """Copy of ``w [..., >=4]`` with the quaternion at ``quat_slice`` unit-norm and ``qw >= 0``."""
    out = np.array(w, dtype=np.float64, copy=True)
    q = out[..., quat_slice]
    n = np.sqrt((q * q).sum(-1, keepdims=True))
    n[n <= 1e-12] = 1.0
    n[q[..., :1] < 0] *= -1.0  # flip to the w >= 0 hemisphere
    out[..., quat_slice] = q / n
    return out


def _as_matrix(a: ArrayLike, cols: int, name: str) -> FloatArray:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != cols:
        raise PolicyError(f"{name}: expected shape [N, {cols}], got {np.shape(a)}")
    if not np.all(np.isfinite(x)):
        bad = np.argwhere(~np.isfinite(x))[0]
        raise PolicyError(f"{name}: non-finite value at row {bad[0]}, column {bad[1]}")
    return x


@dataclass(frozen=True)
class SkillPrediction:
    """One batch of predictions (SI units; B rows).

    w: ``[B, 10]`` the commanded ``(p, f)``: quaternion (w,x,y,z) canonical + wrench in T (N, N·m),
       after adaptation (equal to ``w_gmr`` where stable).
    stable: ``[B]`` bool, the evaluation step's verdict on the GMR result.
    log_likelihood: ``[B]`` log density of ``d̂ = (inputs, w_gmr)`` under the joint mixture, in
       the standardised space (comparable across predictions of one model).
    component: ``[B]`` int, the component nearest to ``d̂`` by Mahalanobis distance (the one
       adaptation uses).
    mahalanobis: ``[B]`` that nearest Mahalanobis distance (standardised space, unitless).
    covariance: ``[B, 10, 10]`` GMR conditional covariance of ``w`` in SI units.
    w_gmr: ``[B, 10]`` the GMR result before adaptation.
    """

    w: FloatArray
    stable: NDArray[np.bool_]
    log_likelihood: FloatArray
    component: NDArray[np.int64]
    mahalanobis: FloatArray
    covariance: FloatArray
    w_gmr: FloatArray

    @property
    def quat(self) -> FloatArray:
        return self.w[:, :4]

    @property
    def wrench(self) -> FloatArray:
        return self.w[:, 4:]


class GmmSkillPolicy:
    """GMM over standardised nodes, GMR prediction, m-sigma evaluation and adaptation.

    Parameters (sklearn style; nothing is computed before :meth:`fit`):
        n_components: K (the paper: 16).
        reg_covar: added to covariance diagonals in the standardised space (unit variance), so it
            is a relative floor of ``reg_covar`` on every dimension's variance.
        n_init, max_iter, tol, init_params: passed to ``sklearn.mixture.GaussianMixture``.
        m_sigma: default m of the evaluation step (1, 2 or 3 in the paper).
        reading: default m-sigma reading, ``mass`` or ``literal`` (docs/skills.md says why).
        condition_on_state: the ``(v_t, w_t) -> w_{t+1}`` variant.
        state_part: what of ``w_t`` a state-conditioned policy reads: ``w`` (all 10: orientation
            and wrench) or ``orientation`` (the quaternion only, so the force it predicts does
            not follow the measured one).
        seed: random state of the fit.
    """

    def __init__(self, n_components: int = 16, reg_covar: float = 1e-3, n_init: int = 3,
                 max_iter: int = 300, tol: float = 1e-3, init_params: str = "kmeans",
                 m_sigma: float = 3.0, reading: str = "mass", condition_on_state: bool = False,
                 seed: int = 0, state_part: str = "w") -> None:
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.max_iter = max_iter
        self.tol = tol
        self.init_params = init_params
        self.m_sigma = m_sigma
        self.reading = reading
        self.condition_on_state = condition_on_state
        self.seed = seed
        self.state_part = state_part
        self._fitted = False

    @property
    def state_dim(self) -> int:
        """Columns of ``w_t`` a state-conditioned policy reads (0 when not conditioned)."""
        if not self.condition_on_state:
            return 0
        if self.state_part not in STATE_PARTS:
            raise PolicyError(f"state_part {self.state_part!r}: choose from "
                              f"{', '.join(STATE_PARTS)}")
        return 4 if self.state_part == "orientation" else W_DIM

    # ------------------------------------------------------------------ fitting
    def _nodes(self, V: ArrayLike, W: ArrayLike, W_next: ArrayLike | None) -> FloatArray:
        V = np.asarray(V, dtype=np.float64)
        V = _as_matrix(V, V.shape[-1] if V.ndim else 0, "V (image features)")
        W = canonical_w(_as_matrix(W, W_DIM, "W (quaternion + wrench)"))
        if W.shape[0] != V.shape[0]:
            raise PolicyError(f"V has {V.shape[0]} rows but W has {W.shape[0]}")
        parts = [V, W[:, :self.state_dim]] if self.condition_on_state else [V, W]
        if self.condition_on_state:
            if W_next is None:
                raise PolicyError("condition_on_state=True: fit needs W_next (w at t+1)")
            Wn = canonical_w(_as_matrix(W_next, W_DIM, "W_next"))
            if Wn.shape[0] != V.shape[0]:
                raise PolicyError(f"V has {V.shape[0]} rows but W_next has {Wn.shape[0]}")
            parts.append(Wn)
        elif W_next is not None:
            raise PolicyError("W_next given but condition_on_state=False")
        return np.concatenate(parts, axis=1)

    def fit(self, V: ArrayLike, W: ArrayLike, W_next: ArrayLike | None = None) -> GmmSkillPolicy:
        """Fit on features ``V [N, dv]`` and ``W [N, 10]`` (and ``W_next [N, 10]`` when
        conditioned on the state). Quaternions are canonicalised first."""
        from sklearn.mixture import GaussianMixture

        nodes = self._nodes(V, W, W_next)
        n = nodes.shape[0]
        if n < 2 * self.n_components:
            raise PolicyError(f"fit: {n} nodes are too few for {self.n_components} components")
        mean = nodes.mean(axis=0)
        scale = nodes.std(axis=0)
        scale = np.where(scale > 1e-9, scale, 1.0)  # constant dims stay constant (reg_covar)
        z = (nodes - mean) / scale
        gm = GaussianMixture(n_components=self.n_components, covariance_type="full",
                             reg_covar=self.reg_covar, n_init=self.n_init,
                             max_iter=self.max_iter, tol=self.tol,
                             init_params=self.init_params, random_state=self.seed)
        gm.fit(z)
        self.converged_ = bool(gm.converged_)
        self.n_iter_ = int(gm.n_iter_)
        self.train_log_likelihood_ = float(gm.score(z))
        self.bic_ = float(gm.bic(z))
        self._set_params(mean, scale, gm.weights_, gm.means_, gm.covariances_,
                         v_dim=nodes.shape[1] - W_DIM - self.state_dim)
        return self

    def _set_params(self, mean: ArrayLike, scale: ArrayLike, weights: ArrayLike, means: ArrayLike,
                    covariances: ArrayLike, v_dim: int) -> None:
        mean = np.asarray(mean, dtype=np.float64)
        scale = np.asarray(scale, dtype=np.float64)
        d = v_dim + W_DIM + self.state_dim
        if mean.shape != (d,) or scale.shape != (d,):
            raise MixtureError(f"policy: scaler must be [{d}] (v_dim={v_dim}), got "
                               f"{mean.shape} and {scale.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise MixtureError("policy: scaler mean/scale must be finite and scale > 0")
        self.geometry_ = GaussianMixtureGeometry(weights, means, covariances)
        if self.geometry_.dim != d:
            raise MixtureError(f"policy: mixture has {self.geometry_.dim} dims, expected {d}")
        self.v_dim_ = int(v_dim)
        self.in_dim_ = d - W_DIM
        self.mean_, self.scale_ = mean, scale
        self.gmr_ = GaussianMixtureRegression(weights, means, covariances,
                                              np.arange(self.in_dim_), np.arange(self.in_dim_, d))
        self._out_mean, self._out_scale = mean[self.in_dim_:], scale[self.in_dim_:]
        g, r, i = self.geometry_, self.gmr_, self.in_dim_
        # gmm_policy_step's arrays: the inputs come first, so the output block of the joint
        # covariance's inverse Cholesky factor is the conditional covariance's
        self._kernel_args = tuple(np.ascontiguousarray(a) for a in (
            mean[:i], scale[:i], r._Sall, r._Sconst, r._const, r._cond_flat, g.Linv[:, i:, i:],
            g.means[:, i:], g.log_weights, g.logdet, self._out_mean, self._out_scale))
        self._fitted = True

    # ------------------------------------------------------------------ state
    def get_params_arrays(self) -> dict[str, np.ndarray]:
        """The fitted parameters as plain arrays (for ``.npz``; no objects)."""
        self._check_fitted()
        g = self.geometry_
        return {"weights": g.weights, "means": g.means, "covariances": g.covariances,
                "scaler_mean": self.mean_, "scaler_scale": self.scale_,
                "v_dim": np.array(self.v_dim_, dtype=np.int64)}

    def settings(self) -> dict:
        """Constructor arguments (JSON-able)."""
        return {k: getattr(self, k) for k in (
            "n_components", "reg_covar", "n_init", "max_iter", "tol", "init_params", "m_sigma",
            "reading", "condition_on_state", "seed", "state_part")}

    @classmethod
    def from_arrays(cls, settings: dict, arrays: dict[str, np.ndarray]) -> GmmSkillPolicy:
        """Rebuild a fitted policy from :meth:`settings` and :meth:`get_params_arrays` output."""
        pol = cls(**settings)
        missing = {"weights", "means", "covariances", "scaler_mean", "scaler_scale",
                   "v_dim"} - set(arrays)
        if missing:
            raise MixtureError(f"policy arrays: missing {sorted(missing)}")
        if int(np.asarray(arrays["weights"]).size) != pol.n_components:
            raise MixtureError(f"policy arrays: {np.asarray(arrays['weights']).size} weights but "
                               f"n_components={pol.n_components}")
        pol._set_params(arrays["scaler_mean"], arrays["scaler_scale"], arrays["weights"],
                        arrays["means"], arrays["covariances"], int(arrays["v_dim"]))
        return pol

    def _check_fitted(self) -> None:
        if not self._fitted:
            raise PolicyError("GmmSkillPolicy is not fitted: call fit() or load a model")

    # ------------------------------------------------------------------ online stage
    def _inputs(self, V: ArrayLike, W_prev: ArrayLike | None) -> FloatArray:
        V = _as_matrix(V, self.v_dim_, "V (image features)")
        if self.condition_on_state:
            if W_prev is None:
                raise PolicyError("condition_on_state=True: predict needs W_prev (w at t)")
            Wp = canonical_w(_as_matrix(W_prev, W_DIM, "W_prev"))
            if Wp.shape[0] != V.shape[0]:
                raise PolicyError(f"V has {V.shape[0]} rows but W_prev has {Wp.shape[0]}")
            return np.concatenate([V, Wp[:, :self.state_dim]], axis=1)
        if W_prev is not None:
            raise PolicyError("W_prev given but condition_on_state=False")
        return V

    def predict(self, V: ArrayLike, W_prev: ArrayLike | None = None, m_sigma: float | None = None,
                reading: str | None = None, adapt: bool = True) -> SkillPrediction:
        """GMR + evaluation + adaptation for features ``V [B, dv]`` (``W_prev`` when conditioned).

        ``m_sigma``/``reading`` override the defaults; ``adapt=False`` returns the GMR result as
        ``w`` (the flags are still computed).
        """
        self._check_fitted()
        if (W_prev is None and not self.condition_on_state and type(V) is np.ndarray
                and V.dtype == np.float64 and V.shape == (1, self.v_dim_)
                and V.flags.c_contiguous):
            x = V  # the control loop's call: the kernel checks finiteness
        elif (self.condition_on_state and type(V) is np.ndarray and type(W_prev) is np.ndarray
              and V.dtype == W_prev.dtype == np.float64 and V.shape == (1, self.v_dim_)
              and W_prev.shape == (1, W_DIM) and V.flags.c_contiguous
              and W_prev.flags.c_contiguous):  # the same for a state-conditioned policy
            x, finite = conditioned_inputs(V, W_prev, self.state_dim)
            if not finite:
                x = self._inputs(V, W_prev)  # raises, naming the array
        else:
            x = self._inputs(V, W_prev)
        return self._predict_std(x, m_sigma, reading, adapt)

    def _predict_std(self, x: FloatArray, m_sigma: float | None, reading: str | None,
                     adapt: bool) -> SkillPrediction:
        m = self.m_sigma if m_sigma is None else m_sigma
        r2 = sigma_radius_sq(m, self.geometry_.dim, self.reading if reading is None else reading)
        w, w_gmr, cov, stable, loglik, nearest, maha, finite = gmm_policy_step(
            x, *self._kernel_args, r2, adapt)
        if not finite:  # only from predict's fast path (x is V): _inputs' message
            _as_matrix(x, self.in_dim_, "V (image features)")
        return SkillPrediction(w=w, stable=stable, log_likelihood=loglik, component=nearest,
                               mahalanobis=maha, covariance=cov, w_gmr=w_gmr)

    def _predict_std_numpy(self, x: FloatArray, m_sigma: float | None, reading: str | None,
                           adapt: bool) -> SkillPrediction:
        """``_predict_std`` in NumPy through the mixture classes (the kernel's reference)."""
        m = self.m_sigma if m_sigma is None else m_sigma
        r2 = sigma_radius_sq(m, self.geometry_.dim, self.reading if reading is None else reading)
        xs = (x - self.mean_[:self.in_dim_]) / self.scale_[:self.in_dim_]
        ys, ycov, _, _ = self.gmr_.predict(xs)
        w_gmr = canonical_w(ys * self._out_scale + self._out_mean)
        cov = ycov * (self._out_scale[:, None] * self._out_scale[None, :])[None]
        # Evaluate the renormalised prediction, back in the standardised space.
        d_hat = np.concatenate([xs, (w_gmr - self._out_mean) / self._out_scale], axis=1)
        m2 = self.geometry_.mahalanobis_sq(d_hat)
        loglik = logsumexp(self.geometry_.log_weights[None]
                           + self.geometry_.component_log_pdf(d_hat, m2))
        nearest = np.argmin(m2, axis=1)
        m2_near = m2[np.arange(m2.shape[0]), nearest]
        stable = m2_near <= r2  # ∃k inside its range ⇔ the nearest one is
        w = w_gmr
        if adapt and not np.all(stable):
            mu_w = (self.geometry_.means[nearest][:, self.in_dim_:] * self._out_scale
                    + self._out_mean)
            w = np.where(stable[:, None], w_gmr, canonical_w(mu_w))
        return SkillPrediction(w=w, stable=stable, log_likelihood=loglik, component=nearest,
                               mahalanobis=np.sqrt(m2_near), covariance=cov, w_gmr=w_gmr)

    def evaluate(self, V: ArrayLike, W: ArrayLike, W_prev: ArrayLike | None = None,
                 m_sigma: float | None = None, reading: str | None = None
                 ) -> tuple[NDArray[np.bool_], NDArray[np.int64], FloatArray]:
        """Evaluation step for given nodes: ``(stable [B], nearest component [B], distance)``."""
        self._check_fitted()
        x = self._inputs(V, W_prev)
        w = canonical_w(_as_matrix(W, W_DIM, "W"))
        if w.shape[0] != x.shape[0]:
            raise PolicyError(f"V has {x.shape[0]} rows but W has {w.shape[0]}")
        r2 = sigma_radius_sq(self.m_sigma if m_sigma is None else m_sigma, self.geometry_.dim,
                             self.reading if reading is None else reading)
        d = (np.concatenate([x, w], axis=1) - self.mean_) / self.scale_
        m2 = self.geometry_.mahalanobis_sq(d)
        k = np.argmin(m2, axis=1)
        m2k = m2[np.arange(m2.shape[0]), k]
        return m2k <= r2, k, np.sqrt(m2k)

    def unstable_fractions(self, V: ArrayLike, W_prev: ArrayLike | None = None,
                           ms: tuple[float, ...] = (1.0, 2.0, 3.0)) -> dict[str, dict[str, float]]:
        """Fraction of GMR predictions judged unstable, ``{reading: {"1": f, ...}}``."""
        self._check_fitted()
        x = self._inputs(V, W_prev)
        pred = self._predict_std(x, 1.0, "literal", adapt=False)
        m2 = pred.mahalanobis ** 2
        out: dict[str, dict[str, float]] = {}
        for reading in READINGS:
            out[reading] = {f"{m:g}": float(np.mean(
                m2 > sigma_radius_sq(m, self.geometry_.dim, reading))) for m in ms}
        return out


def bic_scan(V: ArrayLike, W: ArrayLike, ks: tuple[int, ...] = (4, 8, 12, 16, 20, 24),
             W_next: ArrayLike | None = None, max_nodes: int = 10000, seed: int = 0,
             **policy_kwargs) -> dict[int, float]:
    """BIC of the standardised-node GMM for each K in ``ks`` (lower is better), on at most
    ``max_nodes`` evenly spaced nodes (BIC values are only comparable within one call)."""
    V = np.asarray(V)
    n = V.shape[0]
    sel = np.linspace(0, n - 1, min(n, max_nodes)).astype(np.int64)
    out = {}
    for k in ks:
        pol = GmmSkillPolicy(n_components=k, seed=seed,
                             condition_on_state=W_next is not None, **policy_kwargs)
        pol.fit(V[sel], np.asarray(W)[sel], None if W_next is None else np.asarray(W_next)[sel])
        out[int(k)] = pol.bic_
    return out


def make_transitions(V: ArrayLike, W: ArrayLike, episode: ArrayLike
                     ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Consecutive-frame triples ``(v_t, w_t, w_{t+1})`` within each episode (demo) id.

    ``episode [N]`` labels each row; rows of one episode must be in time order. Returns
    ``(V_t, W_t, W_next)`` with one row fewer per episode.
    """
    V = np.asarray(V, dtype=np.float64)
    W = np.asarray(W, dtype=np.float64)
    e = np.asarray(episode).reshape(-1)
    if not (V.shape[0] == W.shape[0] == e.shape[0]):
        raise PolicyError(f"make_transitions: V, W, episode lengths differ: "
                          f"{V.shape[0]}, {W.shape[0]}, {e.shape[0]}")
    same = e[1:] == e[:-1]
    i = np.nonzero(same)[0]
    return V[i], W[i], W[i + 1]
