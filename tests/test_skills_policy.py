"""GMM skill policy: evaluation and adaptation on hand-built mixtures; fitting on generated data."""

import numpy as np
import pytest
from scipy.special import erf
from scipy.stats import chi2

from drake_us.skills.policy import (
    GmmSkillPolicy,
    PolicyError,
    bic_scan,
    make_transitions,
    sigma_radius_sq,
)
from drake_us.skills.synthetic import latent_walk, w_from_latent

V_DIM = 2
D = V_DIM + 10
FX = V_DIM + 4  # index of fx in a node (v1, v2, qw, qx, qy, qz, fx, ...)


def _hand_policy(weights, means, sigmas, **kw):
    """Policy with identity scaler and diagonal covariances given per dimension."""
    k = len(weights)
    arrays = {"weights": np.asarray(weights, float), "means": np.asarray(means, float),
              "covariances": np.stack([np.diag(np.asarray(s, float) ** 2) for s in sigmas]),
              "scaler_mean": np.zeros(D), "scaler_scale": np.ones(D),
              "v_dim": np.array(V_DIM)}
    settings = GmmSkillPolicy(n_components=k, **kw).settings()
    return GmmSkillPolicy.from_arrays(settings, arrays)


def _node(v=(0.0, 0.0), fx=0.0):
    n = np.zeros(D)
    n[:V_DIM] = v
    n[V_DIM] = 1.0  # identity quaternion
    n[FX] = fx
    return n


def test_sigma_radius_readings():
    assert sigma_radius_sq(2.0, 50, "literal") == 4.0
    assert sigma_radius_sq(1.0, 50, "mass") == pytest.approx(chi2.ppf(erf(1 / np.sqrt(2)), 50))
    assert sigma_radius_sq(3.0, 1, "mass") == pytest.approx(9.0, rel=1e-6)  # 1-D: the same
    with pytest.raises(PolicyError):
        sigma_radius_sq(1.0, 50, "strict")


@pytest.mark.parametrize("r", [0.5, 2.0, 4.5, 7.0])
def test_inside_outside_one_component_both_readings(r):
    sig = np.full(D, 0.1)
    pol = _hand_policy([1.0], [_node()], [sig])
    x = _node(fx=0.1 * r)  # Mahalanobis distance r along fx
    for reading in ("literal", "mass"):
        for m in (1.0, 2.0, 3.0):
            stable, k, dist = pol.evaluate(x[None, :V_DIM], x[None, V_DIM:], m_sigma=m,
                                           reading=reading)
            assert dist[0] == pytest.approx(r)
            expect = r <= m if reading == "literal" else r**2 <= chi2.ppf(erf(m / np.sqrt(2)), D)
            assert bool(stable[0]) == expect, (reading, m)


def _two_component_case():
    # A: narrow in fx at -5 (weight 0.7); B: wide in fx at +7 (weight 0.3); same v marginal.
    sA = np.full(D, 1.0)
    sB = np.full(D, 1.0)
    sA[V_DIM:V_DIM + 4] = sB[V_DIM:V_DIM + 4] = 0.01
    sA[FX], sB[FX] = 0.1, 0.5
    return _hand_policy([0.7, 0.3], [_node(fx=-5.0), _node(fx=7.0)], [sA, sB]), sA, sB


def test_gmr_mixes_components_and_reports_covariance():
    pol, sA, sB = _two_component_case()
    p = pol.predict(np.zeros((1, V_DIM)), adapt=False)
    # Equal v marginals: responsibilities are the priors.
    assert p.w_gmr[0, 4] == pytest.approx(0.7 * -5 + 0.3 * 7)
    var_fx = 0.7 * 0.3 * 12.0**2 + 0.7 * sA[FX] ** 2 + 0.3 * sB[FX] ** 2
    assert p.covariance[0, 4, 4] == pytest.approx(var_fx)
    np.testing.assert_allclose(p.covariance[0], p.covariance[0].T)


def test_adaptation_uses_nearest_component_by_mahalanobis_not_euclidean():
    pol, sA, sB = _two_component_case()
    v = np.zeros((1, V_DIM))
    p = pol.predict(v, m_sigma=3.0, reading="mass")
    d_hat = np.concatenate([v[0], p.w_gmr[0]])
    means = np.stack([_node(fx=-5.0), _node(fx=7.0)])
    covs = [np.diag(sA**2), np.diag(sB**2)]
    maha = [np.sqrt((d_hat - means[k]) @ np.linalg.inv(covs[k]) @ (d_hat - means[k]))
            for k in range(2)]
    eucl = np.linalg.norm(d_hat[None] - means, axis=1)
    assert np.argmin(eucl) == 0 and np.argmin(maha) == 1  # the case discriminates
    assert not p.stable[0]
    assert p.component[0] == 1
    assert p.mahalanobis[0] == pytest.approx(min(maha))
    np.testing.assert_allclose(p.w[0], means[1, V_DIM:], atol=1e-12)
    # Same case with adaptation off leaves the GMR result.
    q = pol.predict(v, adapt=False)
    np.testing.assert_allclose(q.w, q.w_gmr)


def test_stable_prediction_is_kept():
    sig = np.full(D, 0.5)
    pol = _hand_policy([1.0], [_node(fx=2.0)], [sig])
    p = pol.predict(np.array([[0.1, -0.2]]))
    assert p.stable[0]
    np.testing.assert_allclose(p.w, p.w_gmr)
    assert p.w[0, 4] == pytest.approx(2.0)


# --------------------------------------------------------------------------- fitted on data


def _data(n=1500, seed=0, episodes=6):
    rng = np.random.default_rng(seed)
    z, ep = latent_walk(n, rng, episodes)
    W = w_from_latent(z)
    P = rng.normal(size=(3, 40))
    V = np.tanh(((z - z.mean(0)) / z.std(0)) @ P) + rng.normal(0, 0.05, (n, 40))
    return V, W, ep


@pytest.fixture(scope="module")
def fitted():
    V, W, ep = _data()
    pol = GmmSkillPolicy(n_components=6, n_init=1, seed=0).fit(V[:1200], W[:1200])
    return pol, V, W, ep


def test_fit_predicts_better_than_the_mean(fitted):
    pol, V, W, _ = fitted
    p = pol.predict(V[1200:])
    err = np.abs(p.w_gmr - W[1200:]).mean(0)
    base = np.abs(W[1200:] - W[:1200].mean(0)).mean(0)
    assert err[6] < 0.5 * base[6]  # fz
    assert err[1] < 0.5 * base[1]  # qx (tilt a)
    q = p.w[:, :4]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    assert p.w.shape == (300, 10) and p.covariance.shape == (300, 10, 10)
    assert p.stable.dtype == bool and np.all(np.isfinite(p.log_likelihood))
    assert np.all(np.linalg.eigvalsh(p.covariance) > -1e-9)


def test_batch_equals_one_at_a_time(fitted):
    pol, V, _, _ = fitted
    pb = pol.predict(V[1200:1210])
    for i in range(10):
        p1 = pol.predict(V[1200 + i])
        np.testing.assert_allclose(p1.w[0], pb.w[i], rtol=1e-10, atol=1e-12)
        assert p1.component[0] == pb.component[i] and p1.stable[0] == pb.stable[i]


def test_quaternion_sign_does_not_change_the_fit():
    V, W, _ = _data(600)
    flipped = W.copy()
    flipped[::2, :4] *= -1
    a = GmmSkillPolicy(n_components=3, n_init=1).fit(V, W).predict(V[:50])
    b = GmmSkillPolicy(n_components=3, n_init=1).fit(V, flipped).predict(V[:50])
    np.testing.assert_allclose(a.w, b.w, rtol=1e-9, atol=1e-12)


def test_standardisation_makes_units_irrelevant():
    V, W, _ = _data(600)
    W2 = W.copy()
    W2[:, 4:] *= 1000.0  # forces in mN, torques in mN·m
    a = GmmSkillPolicy(n_components=3, n_init=1).fit(V, W).predict(V[:50])
    b = GmmSkillPolicy(n_components=3, n_init=1).fit(V, W2).predict(V[:50])
    np.testing.assert_allclose(b.w[:, 4:], 1000.0 * a.w[:, 4:], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(b.w[:, :4], a.w[:, :4], rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(a.stable, b.stable)


def test_readings_report_unstable_fractions(fitted):
    pol, V, _, _ = fitted
    f = pol.unstable_fractions(V[1200:])
    for reading in ("literal", "mass"):
        assert f[reading]["1"] >= f[reading]["2"] >= f[reading]["3"]
    # In 50 dimensions the literal reading judges almost everything unstable (point 4).
    assert f["literal"]["3"] > 0.9
    assert f["mass"]["3"] < f["literal"]["3"]


def test_state_conditioned_variant():
    V, W, ep = _data(1500)
    Vt, Wt, Wn = make_transitions(V, W, ep)
    assert Vt.shape[0] == 1500 - 6
    pol = GmmSkillPolicy(n_components=6, n_init=1, condition_on_state=True).fit(Vt, Wt, Wn)
    with pytest.raises(PolicyError, match="W_prev"):
        pol.predict(Vt[:3])
    p = pol.predict(Vt[1200:], Wt[1200:])
    plain = GmmSkillPolicy(n_components=6, n_init=1).fit(Vt[:1200], Wn[:1200])
    q = plain.predict(Vt[1200:])
    # Knowing w_t helps predict w_{t+1} (smooth trajectories).
    assert np.abs(p.w_gmr[:, 4:7] - Wn[1200:, 4:7]).mean() < np.abs(
        q.w_gmr[:, 4:7] - Wn[1200:, 4:7]).mean()
    assert pol.geometry_.dim == 60


def test_state_conditioned_on_the_orientation_only_does_not_copy_the_measured_force():
    V, W, ep = _data(1500)
    Vt, Wt, Wn = make_transitions(V, W, ep)
    full = GmmSkillPolicy(n_components=6, n_init=1, condition_on_state=True).fit(Vt, Wt, Wn)
    ori = GmmSkillPolicy(n_components=6, n_init=1, condition_on_state=True,
                         state_part="orientation").fit(Vt, Wt, Wn)
    assert ori.geometry_.dim == V.shape[1] + 4 + 10 and ori.state_dim == 4
    low, high = Wt[:200].copy(), Wt[:200].copy()
    low[:, 4:] -= 3.0  # the same images and orientations, another measured wrench
    high[:, 4:] += 3.0
    gap = lambda pol: np.abs(pol.predict(Vt[:200], high).w_gmr[:, 4:7]  # noqa: E731
                             - pol.predict(Vt[:200], low).w_gmr[:, 4:7]).mean()
    assert gap(full) > 0.5 and gap(ori) < 1e-9  # the full state's force follows the measured one
    back = GmmSkillPolicy.from_arrays(ori.settings(), ori.get_params_arrays())
    np.testing.assert_allclose(back.predict(Vt[:5], Wt[:5]).w, ori.predict(Vt[:5], Wt[:5]).w)
    with pytest.raises(PolicyError, match="state_part"):
        GmmSkillPolicy(condition_on_state=True, state_part="force").fit(Vt, Wt, Wn)


def test_bic_scan_values():
    V, W, _ = _data(800)
    bic = bic_scan(V, W, ks=(1, 3), n_init=1)
    assert set(bic) == {1, 3} and all(np.isfinite(list(bic.values())))
    assert bic[3] < bic[1]  # the data are clearly not one Gaussian


def test_errors_are_clear():
    pol = GmmSkillPolicy()
    with pytest.raises(PolicyError, match="not fitted"):
        pol.predict(np.zeros((1, 40)))
    V, W, _ = _data(300)
    with pytest.raises(PolicyError, match="too few"):
        GmmSkillPolicy(n_components=200).fit(V, W)
    bad = V.copy()
    bad[5, 3] = np.nan
    with pytest.raises(PolicyError, match="row 5, column 3"):
        GmmSkillPolicy(n_components=2).fit(bad, W)
    with pytest.raises(PolicyError, match=r"\[N, 10\]"):
        GmmSkillPolicy(n_components=2).fit(V, W[:, :7])
    fitted = GmmSkillPolicy(n_components=2, n_init=1).fit(V, W)
    with pytest.raises(PolicyError, match=r"\[N, 40\]"):
        fitted.predict(np.zeros((2, 39)))
