"""The skill step's compiled kernels (drake_us.skills.kernels) against the NumPy code they
replaced: the encoder's feature to float32 rounding for every feature mode, the policy's GMR,
evaluation and adaptation to 1e-9 relative (stable and adapted rows, batches, conditioned)."""

from __future__ import annotations

import numpy as np
import pytest

from drake_us.skills.inference import NumpyMaeEncoder
from drake_us.skills.kernels import _matmul_bias, conditioned_inputs
from drake_us.skills.mae_config import MaeConfig
from drake_us.skills.policy import GmmSkillPolicy, PolicyError
from drake_us.skills.synthetic import latent_walk, w_from_latent


@pytest.mark.parametrize("n,k,m", [(40, 784, 64), (7, 13, 6), (1, 5, 3), (3, 16, 40)])
def test_matmul_bias_equals_numpy(n, k, m):
    rng = np.random.default_rng(n * 100 + m)
    x = rng.standard_normal((n, k)).astype(np.float32)
    w = rng.standard_normal((k, m)).astype(np.float32)
    b = rng.standard_normal(m).astype(np.float32)
    out = np.full((n, m), np.nan, np.float32)
    _matmul_bias(x, np.ascontiguousarray(w.T), b, out)
    ref = x.astype(np.float64) @ w.astype(np.float64) + b
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-5 * np.sqrt(k) * np.abs(ref).max())


def _random_encoder(feature: str, embed_dim: int = 32, heads: int = 4) -> NumpyMaeEncoder:
    """A NumPy encoder with random (non-trivial) weights of the given feature mode."""
    cfg = MaeConfig(embed_dim=embed_dim, depth=2, num_heads=heads, decoder_dim=32,
                    feature=feature)
    rng = np.random.default_rng(3)
    d, n = cfg.embed_dim, cfg.num_kept
    hid = int(round(d * cfg.mlp_ratio))
    arrays = {"fixed_patch_indices": np.sort(rng.choice(64, n, replace=False)).astype(np.int64),
              "we": rng.normal(0, 0.05 / 255, (784, d)), "be": rng.normal(0, 0.1, (n, d))}
    for i in range(cfg.depth):
        for name, shape in (("norm1_g", (d,)), ("norm1_b", (d,)), ("w_qkv", (d, 3 * d)),
                            ("b_qkv", (3 * d,)), ("w_proj", (d, d)), ("b_proj", (d,)),
                            ("norm2_g", (d,)), ("norm2_b", (d,)), ("w_fc1", (d, hid)),
                            ("b_fc1", (hid,)), ("w_fc2", (hid, d)), ("b_fc2", (d,))):
            base = 1.0 if name.endswith("_g") else 0.0
            arrays[f"block{i}.{name}"] = base + rng.normal(0, 0.3, shape)
    if feature == "linear":
        arrays.update({"readout.g": 1 + rng.normal(0, 0.1, d), "readout.b": rng.normal(0, .1, d),
                       "readout.u": rng.normal(0, 0.1, (n * d, n)), "readout.c": rng.normal(
                           0, 0.1, n)})
    elif feature != "prenorm":
        arrays.update({"readout.g": 1 + rng.normal(0, 0.1, d), "readout.b": rng.normal(0, .1, d),
                       "readout.u": rng.normal(0, 0.3, d), "readout.c": np.array([0.2])})
    return NumpyMaeEncoder(cfg, arrays)


@pytest.mark.parametrize("feature", ["prenorm", "postnorm", "readout", "decoder_embed",
                                     "linear"])
def test_encoder_kernel_equals_the_numpy_forward(feature):
    enc = _random_encoder(feature)
    imgs = np.random.default_rng(1).integers(0, 256, (3, 224, 224), dtype=np.uint8)
    ref = enc.features(imgs)  # the NumPy batch path
    scale = np.abs(ref).max()
    for img, r in zip(imgs, ref):
        got = enc.feature_one(img)
        assert got.dtype == np.float64 and got.shape == (enc.dim,)
        np.testing.assert_allclose(got, enc.feature_one_numpy(img), rtol=0, atol=3e-6 * scale)
        np.testing.assert_allclose(got, r, rtol=0, atol=3e-6 * scale)
    assert np.abs(ref[0] - ref[1]).max() > 1e-3 * scale  # the images differ, so could fail
    # a non-contiguous view of an image gives the same feature
    big = np.zeros((224, 448), np.uint8)
    big[:, ::2] = imgs[0]
    np.testing.assert_array_equal(enc.feature_one(big[:, ::2]), enc.feature_one(imgs[0]))


def test_encoder_kernel_with_odd_sizes():
    """A width and head count whose products leave remainders (36 = 4·9, 3 heads of 12)."""
    enc = _random_encoder("postnorm", embed_dim=36, heads=3)
    img = np.random.default_rng(2).integers(0, 256, (224, 224), dtype=np.uint8)
    ref = enc.feature_one_numpy(img)
    np.testing.assert_allclose(enc.feature_one(img), ref, rtol=0, atol=3e-6 * np.abs(ref).max())


def _fitted_policy(condition_on_state: bool = False) -> tuple:
    z, _ = latent_walk(1200, np.random.default_rng(0), episodes=4)
    V = np.concatenate([z, np.sin(z), z ** 2, np.cos(z)], axis=1)  # 12-D features
    W = w_from_latent(z)
    W[:, 4:] += np.random.default_rng(1).normal(0, 0.3, W[:, 4:].shape)
    pol = GmmSkillPolicy(n_components=6, n_init=1, seed=0, condition_on_state=condition_on_state)
    if condition_on_state:
        pol.fit(V[:-1], W[:-1], W[1:])
        return pol, V[:-1], W[:-1]
    return pol.fit(V, W), V, None


def _assert_same(pred, ref):
    for f in ("w", "w_gmr", "covariance", "log_likelihood", "mahalanobis"):
        a, b = getattr(pred, f), getattr(ref, f)
        scale = np.abs(b).max(axis=tuple(range(1, b.ndim)), keepdims=True) if b.ndim > 1 \
            else np.abs(b)
        assert np.all(np.abs(a - b) <= 1e-9 * scale), (f, np.abs(a - b).max())
    np.testing.assert_array_equal(pred.stable, ref.stable)
    np.testing.assert_array_equal(pred.component, ref.component)


@pytest.mark.parametrize("conditioned", [False, True])
def test_policy_kernel_equals_the_numpy_reference(conditioned):
    pol, V, W = _fitted_policy(conditioned)
    rng = np.random.default_rng(5)
    Vq = np.concatenate([V[::50], V[::50] + rng.normal(size=V[::50].shape) * 2 * V.std(0)])
    Wq = None if W is None else np.concatenate([W[::50], W[::50]])
    x = pol._inputs(Vq, Wq)
    seen_stable = seen_unstable = False
    for m_sigma, reading in ((3.0, "mass"), (1.0, "literal"), (2.0, "mass")):
        for adapt in (True, False):
            pred = pol.predict(Vq, Wq, m_sigma=m_sigma, reading=reading, adapt=adapt)
            _assert_same(pred, pol._predict_std_numpy(x, m_sigma, reading, adapt))
            seen_stable |= bool(pred.stable.any())
            seen_unstable |= bool((~pred.stable).any())
    assert seen_stable and seen_unstable  # both branches of the adaptation were exercised
    # one row at a time (the control loop's call, its own input path) as in the batch
    for r in (3, 20):
        wp = None if Wq is None else Wq[r:r + 1] * np.array([-2.0] * 4 + [1.0] * 6)
        one = pol.predict(Vq[r:r + 1], wp)  # (a negative, unnormalised quaternion in w_prev)
        _assert_same(one, pol._predict_std_numpy(pol._inputs(Vq[r:r + 1], wp), None, None,
                                                 True))


def test_conditioned_inputs_equal_the_numpy_inputs():
    for part in ("w", "orientation"):
        pol, V, W = _fitted_policy(True)
        pol.state_part = part
        w = W[:1] * np.array([-3.0] * 4 + [1.0] * 6)
        x, finite = conditioned_inputs(V[:1], w, pol.state_dim)
        assert finite
        np.testing.assert_array_equal(x, pol._inputs(V[:1], w))
        w[0, 7] = np.inf
        assert not conditioned_inputs(V[:1], w, pol.state_dim)[1]
        with pytest.raises(PolicyError, match=r"W_prev: non-finite value at row 0, column 7"):
            pol.predict(V[:1], w)


def test_policy_kernel_refuses_non_finite_features_by_name():
    pol, V, _ = _fitted_policy()
    v = V[:1].copy()
    v[0, 3] = np.nan
    with pytest.raises(PolicyError, match=r"V \(image features\).*row 0, column 3"):
        pol.predict(v)
    with pytest.raises(PolicyError, match=r"row 1, column 3"):
        pol.predict(np.concatenate([V[:1], v]))


def test_erf_rational_is_erf_to_float32_rounding():
    import math

    from drake_us.skills.kernels import erf_rational, gelu_inplace

    xs = np.concatenate([np.linspace(-9.0, 9.0, 20001), [0.0, 1e-12, -1e-12, 4.0, -4.0, 50.0]])
    err = max(abs(erf_rational(float(v)) - math.erf(v)) for v in xs)
    assert err < 2e-8
    assert erf_rational(0.0) == 0.0 and erf_rational(-1.0) == -erf_rational(1.0)
    x = np.linspace(-8.0, 8.0, 4 * 257, dtype=np.float32).reshape(4, 257)
    ref = np.array([[0.5 * float(v) * (1.0 + math.erf(float(v) / math.sqrt(2.0))) for v in r]
                    for r in x], np.float32)
    gelu_inplace(x)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-6)
