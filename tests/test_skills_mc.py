"""MC baseline: contrastive scorer and best-of-N sampling."""

import numpy as np
import pytest

from drake_us.skills.mc import McBaseline
from drake_us.skills.policy import PolicyError
from drake_us.skills.synthetic import latent_walk, w_from_latent


def _data(n=1200, seed=0):
    rng = np.random.default_rng(seed)
    z, _ = latent_walk(n, rng, 6)
    W = w_from_latent(z)
    P = rng.normal(size=(3, 40))
    V = np.tanh(((z - z.mean(0)) / z.std(0)) @ P) + rng.normal(0, 0.05, (n, 40))
    return V, W


@pytest.fixture(scope="module")
def fitted():
    V, W = _data()
    mc = McBaseline(hidden=(64, 64), epochs=10, batch_size=128, seed=0).fit(V[:1000], W[:1000])
    return mc, V, W


def test_scorer_prefers_true_pairs(fitted):
    mc, V, W = fitted
    Vt, Wt = V[1000:], W[1000:]
    s = mc.score(Vt, Wt)  # [B, B]: row i, candidate j
    rank_true = (s > np.diag(s)[:, None]).sum(1)  # candidates scoring above the true w
    assert np.median(rank_true) < 0.1 * Wt.shape[0]
    assert mc.loss_history_[-1] < mc.loss_history_[0]


def test_best_of_n_beats_random_candidates_and_comes_from_the_pool(fitted):
    mc, V, W = fitted
    assert mc.prior_weight == 0.0  # the default: the uncorrected scorer
    Vt, Wt = V[1000:], W[1000:]
    w, score = mc.predict(Vt, n_candidates=200, rng=np.random.default_rng(1))
    assert w.shape == (200, 10) and score.shape == (200,)
    pool = {tuple(r) for r in mc.pool_}
    assert all(tuple(r) in pool for r in w)
    rnd = mc.pool_[np.random.default_rng(2).integers(0, len(mc.pool_), 200)]
    err = np.abs(w[:, 6] - Wt[:, 6]).mean()
    assert err < 0.5 * np.abs(rnd[:, 6] - Wt[:, 6]).mean()
    # The returned candidate is the best of its draw: re-scoring agrees (prior off).
    np.testing.assert_allclose(score, mc.score(Vt, w[:, None, :])[:, 0], rtol=1e-9)


def test_n_range_and_determinism(fitted):
    mc, V, _ = fitted
    for n in (50, 10_000):
        a, _ = mc.predict(V[:3], n_candidates=n, rng=np.random.default_rng(5))
        b, _ = mc.predict(V[:3], n_candidates=n, rng=np.random.default_rng(5))
        np.testing.assert_array_equal(a, b)
    with pytest.raises(PolicyError, match="n_candidates"):
        mc.predict(V[:1], n_candidates=0)


def test_round_trip_through_arrays(fitted):
    mc, V, _ = fitted
    mc2 = McBaseline.from_arrays(mc.settings(), mc.get_params_arrays())
    np.testing.assert_allclose(mc2.score(V[:4], mc.pool_[:7]), mc.score(V[:4], mc.pool_[:7]))
    arrays = mc.get_params_arrays()
    arrays["layer1_weight"] = arrays["layer1_weight"][:, :3]
    with pytest.raises(PolicyError, match="layer 1"):
        McBaseline.from_arrays(mc.settings(), arrays)


def test_unfitted_and_bad_input():
    with pytest.raises(PolicyError, match="not fitted"):
        McBaseline().predict(np.zeros((1, 40)))
    V, W = _data(50)
    with pytest.raises(PolicyError):
        McBaseline(epochs=1).fit(V, W[:40])


def _best_of_n_errors(mc, V, W, ns, seed=3):
    out = []
    for n in ns:
        w, _ = mc.predict(V, n_candidates=n, rng=np.random.default_rng([seed, n]))
        out.append(float(np.mean(np.linalg.norm((w - W) / W.std(0).clip(1e-9), axis=1))))
    return out


def test_similarity_scorer_does_not_get_worse_with_more_samples():
    V, W = _data(1600, seed=2)
    mc = McBaseline(hidden=(64, 64), epochs=15, batch_size=128, seed=0,
                    objective="similarity").fit(V[:1200], W[:1200])
    err = _best_of_n_errors(mc, V[1200:], W[1200:], (10, 100, 1000))
    assert err[2] <= err[0] and err[1] <= 1.05 * err[0], err
    assert mc.loss_history_[-1] < mc.loss_history_[0]
    # Its score ranks near misses: a small step from the truth scores above a big one.
    s = mc.score(V[1200:1300], np.stack([W[1200:1300], W[1200:1300] + 0.5 * W.std(0)], 1))
    assert np.mean(s[:, 0] > s[:, 1]) > 0.9


def test_infonce_with_the_pool_prior_does_not_get_worse_with_more_samples():
    V, W = _data(1600, seed=2)
    mc = McBaseline(hidden=(64, 64), epochs=15, batch_size=128, seed=0,
                    prior_weight=1.0).fit(V[:1200], W[:1200])
    assert mc.pool_log_prior_.shape == (len(mc.pool_),)
    err = _best_of_n_errors(mc, V[1200:], W[1200:], (10, 100, 1000))
    assert err[2] <= 1.02 * err[0] and err[1] <= 1.02 * err[0], err
    # prior_weight 0: the plain arg-max of the MLP score.
    raw = McBaseline.from_arrays({**mc.settings(), "prior_weight": 0.0}, mc.get_params_arrays())
    w, s = raw.predict(V[1200:1210], 64, np.random.default_rng(0))
    np.testing.assert_allclose(s, raw.score(V[1200:1210], w[:, None, :])[:, 0], rtol=1e-9)


def test_the_prior_is_fitted_only_when_used_and_the_same_at_load(fitted):
    mc, V, _ = fitted
    assert mc.pool_log_prior_ is None and "pool_log_prior" not in mc.get_params_arrays()
    on = McBaseline.from_arrays({**mc.settings(), "prior_weight": 1.0, "objective": "infonce"},
                                mc.get_params_arrays())
    assert on.pool_log_prior_ is None  # not fitted at load (start-up)
    on.predict(V[:2], 8, np.random.default_rng(0))
    ref = on.pool_log_prior_
    assert ref.shape == (len(mc.pool_),)
    again = McBaseline.from_arrays(on.settings(), on.get_params_arrays())
    np.testing.assert_array_equal(again.pool_log_prior_, ref)  # stored once fitted
    with pytest.raises(PolicyError, match="prior_weight"):
        McBaseline(prior_weight=-1.0)


def test_objective_is_a_setting_and_old_models_read_as_infonce(fitted):
    from drake_us.skills import recipe

    mc, V, W = fitted
    assert mc.objective == "kernel" == recipe.MC_OBJECTIVE  # the default, chosen by measurement
    assert mc.settings()["objective"] == "kernel"
    settings = {k: v for k, v in mc.settings().items()
                if k not in ("objective", "hard_negatives", "hard_scale", "kernel_width")}
    old = McBaseline.from_arrays(settings, mc.get_params_arrays())
    assert old.objective == "infonce"
    assert McBaseline.from_arrays({**settings, "objective": "similarity"},
                                  mc.get_params_arrays()).objective == "similarity"
    with pytest.raises(PolicyError, match="objective"):
        McBaseline(objective="ranking")
    with pytest.raises(PolicyError, match="hard"):
        McBaseline(hard_scale=(0.0, 1.0))
    nce = McBaseline(hidden=(32,), epochs=2, batch_size=128, seed=0,
                     objective="infonce").fit(V[:600], W[:600])
    assert nce.loss_history_[-1] < nce.loss_history_[0]


def test_kernel_scorer_improves_with_more_samples_and_ranks_near_misses():
    V, W = _data(1600, seed=2)
    mc = McBaseline(hidden=(64, 64), epochs=15, batch_size=128, seed=0,
                    objective="kernel").fit(V[:1200], W[:1200])
    err = _best_of_n_errors(mc, V[1200:], W[1200:], (10, 100, 1000))
    assert err[2] <= err[1] <= err[0], err
    assert err[2] < 0.6 * err[0], err
    assert mc.loss_history_[-1] < mc.loss_history_[0]
    s = mc.score(V[1200:1300], np.stack([W[1200:1300], W[1200:1300] + 0.5 * W.std(0)], 1))
    assert np.mean(s[:, 0] > s[:, 1]) > 0.75  # held-out frames: chance is 0.5
    assert mc.settings()["kernel_width"] == 0.5
    with pytest.raises(PolicyError, match="kernel_width"):
        McBaseline(kernel_width=0.0)
    back = McBaseline.from_arrays(mc.settings(), mc.get_params_arrays())
    assert back.objective == "kernel" and back.kernel_width == 0.5
