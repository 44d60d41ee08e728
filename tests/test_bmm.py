"""bmm_update against an independent exact computation (mpmath) and Monte Carlo of the exact posterior."""
import math

import mpmath as mp
import numpy as np
import pytest

from inference.bmm import bmm_update, bmm_update_sequence
from inference.errors import InputError

mp.mp.dps = 40


def exact_posterior(beta, a, kappa, b, gamma, psi):
    """The exact one-measurement posterior moments and their moment-matched parameters, in 40-digit arithmetic.

    Written from the exact mixture directly (README, The inference) (raw moments, no rearrangement), independent of inference/bmm.py.
    """
    k = len(beta)
    beta = [mp.mpf(x) for x in beta]
    a, kappa, b, gamma = ([mp.mpf(x) for x in v] for v in (a, kappa, b, gamma))
    psi = mp.mpf(psi)
    big_b = sum(beta)
    kt = [kappa[j] + 1 for j in range(k)]
    at = [(kappa[j] * a[j] + psi) / kt[j] for j in range(k)]
    bt = [b[j] + mp.mpf(1) / 2 for j in range(k)]
    gt = [gamma[j] + kappa[j] * (psi - a[j]) ** 2 / (2 * kt[j]) for j in range(k)]
    z = [mp.gamma(bt[j]) / mp.gamma(b[j]) * gamma[j] ** b[j] / gt[j] ** bt[j] * mp.sqrt(kappa[j] / kt[j])
         / mp.sqrt(2 * mp.pi) for j in range(k)]
    unnorm = [beta[j] / big_b * z[j] for j in range(k)]
    w = [u / sum(unnorm) for u in unnorm]
    e_theta = [sum(w[j] * (beta[i] + (i == j)) for j in range(k)) / (big_b + 1) for i in range(k)]
    e_theta2 = [sum(w[j] * (beta[i] + (i == j)) * (beta[i] + (i == j) + 1) for j in range(k))
                / ((big_b + 1) * (big_b + 2)) for i in range(k)]
    s_tot = sum(e_theta2)
    s = (1 - s_tot) / (s_tot - sum(e * e for e in e_theta)) if k > 1 else big_b + 1
    out = {"p": e_theta, "beta": [e * s for e in e_theta], "a": [], "kappa": [], "b": [], "gamma": []}
    for i in range(k):
        wi, vi = w[i], 1 - w[i]
        e_lam = wi * bt[i] / gt[i] + vi * b[i] / gamma[i]
        e_lam2 = wi * bt[i] * (bt[i] + 1) / gt[i] ** 2 + vi * b[i] * (b[i] + 1) / gamma[i] ** 2
        e_mulam = wi * at[i] * bt[i] / gt[i] + vi * a[i] * b[i] / gamma[i]
        e_mu2lam = wi * (1 / kt[i] + at[i] ** 2 * bt[i] / gt[i]) + vi * (1 / kappa[i] + a[i] ** 2 * b[i] / gamma[i])
        var = e_lam2 - e_lam ** 2
        out["b"].append(e_lam ** 2 / var)
        out["gamma"].append(e_lam / var)
        out["a"].append(e_mulam / e_lam)
        out["kappa"].append(1 / (e_mu2lam - e_mulam ** 2 / e_lam))
    return {key: np.array([float(x) for x in v]) for key, v in out.items()}


def random_state(rng, k):
    beta = rng.lognormal(0.0, 1.5, k)
    a = rng.uniform(0.05, 0.9, k)
    kappa = rng.lognormal(1.0, 1.5, k)
    b = rng.lognormal(1.5, 1.0, k)
    sigma = rng.uniform(0.02, 0.2, k)
    gamma = b * sigma ** 2
    return beta, a, kappa, b, gamma


def random_batch(rng, n, k):
    """n random states stacked: [beta, a, kappa, b, gamma], each (n, k)."""
    return [np.stack(x) for x in zip(*(random_state(rng, k) for _ in range(n)))]


def test_bmm_update_matches_exact_posterior_on_random_inputs():
    rng = np.random.default_rng(7)
    for _ in range(60):
        k = int(rng.integers(1, 33))
        beta, a, kappa, b, gamma = random_state(rng, k)
        psi = float(rng.uniform(0.0, 1.0))
        ref = exact_posterior(beta, a, kappa, b, gamma, psi)
        nb, na, nk, nbb, ng = bmm_update(beta, a, kappa, b, gamma, psi)
        np.testing.assert_allclose(nb / nb.sum(), ref["p"], rtol=1e-9, atol=0)
        if k > 1:
            np.testing.assert_allclose(nb, ref["beta"], rtol=1e-9)
        np.testing.assert_allclose(na, ref["a"], rtol=1e-9)
        np.testing.assert_allclose(nk, ref["kappa"], rtol=1e-9)
        np.testing.assert_allclose(nbb, ref["b"], rtol=1e-9)
        np.testing.assert_allclose(ng, ref["gamma"], rtol=1e-9)


def test_bmm_update_vectorised_equals_elementwise():
    rng = np.random.default_rng(3)
    n, k = 50, 6
    state = random_batch(rng, n, k)
    psi = rng.uniform(0, 1, n)
    batch = bmm_update(*state, psi)
    for i in range(n):
        single = bmm_update(*(s[i] for s in state), psi[i])
        for x, y in zip(batch, single):
            np.testing.assert_allclose(x[i], y, rtol=1e-13)


def test_closed_forms_agree_with_monte_carlo_of_exact_posterior():
    rng = np.random.default_rng(11)
    k, n = 3, 1_000_000
    beta = np.array([2.0, 1.0, 0.5])
    a = np.array([0.3, 0.45, 0.6])
    kappa = np.array([2.0, 5.0, 1.0])
    b = np.array([3.0, 4.0, 2.5])
    gamma = b * np.array([0.05, 0.08, 0.1]) ** 2
    psi = 0.42
    theta = rng.dirichlet(beta, n)
    lam = rng.gamma(b, 1.0 / gamma, (n, k))
    mu = rng.normal(a, 1.0 / np.sqrt(kappa * lam))
    like = (theta * np.sqrt(lam / (2 * np.pi)) * np.exp(-0.5 * lam * (psi - mu) ** 2)).sum(axis=1)
    wts = like / like.sum()

    def mc(x):
        return (wts[:, None] * x).sum(axis=0)

    e_lam = mc(lam)
    var_lam = mc(lam ** 2) - e_lam ** 2
    e_mulam = mc(mu * lam)
    nb, na, nk, nbb, ng = bmm_update(beta, a, kappa, b, gamma, psi)
    np.testing.assert_allclose(nb / nb.sum(), mc(theta), rtol=0.01)
    np.testing.assert_allclose(nbb / ng, e_lam, rtol=0.01)
    np.testing.assert_allclose(nbb / ng ** 2, var_lam, rtol=0.05)
    np.testing.assert_allclose(na, e_mulam / e_lam, rtol=0.01)
    np.testing.assert_allclose(1 / nk, mc(mu ** 2 * lam) - e_mulam ** 2 / e_lam, rtol=0.05)


def test_kappa_stays_positive_where_seed_eq13_fails():
    """On ordinary updates with the seed's prior, the printed eq. (13) gives kappa <= 0 or inf; ours never."""
    rng = np.random.default_rng(5)
    n, k = 20_000, 12
    sigma = rng.uniform(0.03, 0.12, k)
    c = 40.0
    b = np.broadcast_to(1 / (c * sigma ** 2) ** 2, (n, k))
    gamma = np.sqrt(b) / c
    beta = rng.dirichlet(np.ones(k), n) * 10
    a = np.broadcast_to(rng.uniform(0.1, 0.7, k), (n, k))
    psi = rng.uniform(0, 1, n)
    _, _, kappa, _, _ = bmm_update(beta, a, np.ones((n, k)), b, gamma, psi)
    assert np.all(np.isfinite(kappa)) and np.all(kappa > 0)


@pytest.mark.parametrize("psi", [5.0, -1.0, 0.0, 1e-9])
@pytest.mark.parametrize("beta_scale", [1e-6, 1.0, 1e6])
@pytest.mark.parametrize("k", [1, 2, 64])
def test_bmm_update_finite_for_extreme_inputs(psi, beta_scale, k):
    rng = np.random.default_rng(k)
    beta, a, kappa, b, gamma = random_state(rng, k)
    out = bmm_update(beta * beta_scale, a, kappa, b, gamma, psi)
    for x in out:
        assert np.all(np.isfinite(x))
    assert np.all(out[0] > 0) and np.all(out[2] > 0) and np.all(out[3] > 0) and np.all(out[4] > 0)
    p = out[0] / out[0].sum()
    assert abs(p.sum() - 1) < 1e-12


@pytest.mark.parametrize("name,bad", [
    ("psi", {"psi": np.nan}), ("psi", {"psi": np.inf}), ("beta", {"beta": -1.0}), ("kappa", {"kappa": 0.0}),
    ("b", {"b": -2.0}), ("gamma", {"gamma": 0.0}), ("a", {"a": np.nan}),
])
def test_invalid_arguments_raise_value_error_naming_them(name, bad):
    args = {"beta": np.ones(3), "a": np.full(3, 0.5), "kappa": np.ones(3), "b": np.full(3, 2.0),
            "gamma": np.full(3, 0.01), "psi": 0.4}
    for key, value in bad.items():
        args[key] = np.full(3, value) if key != "psi" else value
    with pytest.raises(ValueError, match=name):
        bmm_update(**args)


def test_shapes_that_do_not_broadcast_raise():
    with pytest.raises(InputError, match="broadcast"):
        bmm_update(np.ones((4, 3)), np.ones((5, 3)) * 0.5, 1.0, 2.0, 0.01, 0.4)
    with pytest.raises(InputError, match="psi"):
        bmm_update(np.ones((4, 3)), 0.5, 1.0, 2.0, 0.01, np.zeros(5))


def test_sequence_applies_samples_in_order():
    rng = np.random.default_rng(2)
    state = random_state(rng, 4)
    samples = [0.3, 0.5, 0.2]
    expect = state
    for s in samples:
        expect = bmm_update(*expect, s)
    got = bmm_update_sequence(*state, samples)
    for x, y in zip(got, expect):
        np.testing.assert_array_equal(x, y)


def test_large_batches_processed_in_blocks_equal_one_block():
    import inference.bmm as bmm_mod
    rng = np.random.default_rng(9)
    n, k = 20_000, 5
    state = random_batch(rng, n, k)
    psi = rng.uniform(0, 1, n)
    full = bmm_update(*state, psi)
    old = bmm_mod._CHUNK
    try:
        bmm_mod._CHUNK = n
        one = bmm_update(*state, psi)
    finally:
        bmm_mod._CHUNK = old
    for x, y in zip(full, one):
        np.testing.assert_array_equal(x, y)


def test_lgamma_half_ratio_is_accurate():
    from inference.special import lgamma_half_ratio
    x = np.concatenate([np.logspace(-8, 40, 300), np.linspace(0.05, 40, 300)])
    with mp.workdps(100):
        ref = np.array([float(mp.loggamma(mp.mpf(v) + mp.mpf(1) / 2) - mp.loggamma(mp.mpf(v))) for v in x])
    np.testing.assert_allclose(lgamma_half_ratio(x), ref, rtol=1e-12, atol=1e-12)
    assert math.isclose(float(lgamma_half_ratio(np.array([1.0]))[0]), math.lgamma(1.5), abs_tol=1e-14)
