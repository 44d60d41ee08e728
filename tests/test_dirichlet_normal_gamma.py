"""Vision evidence (eq. 4, 5), entropy, and the friction mixture (eq. 6)."""
import math

import numpy as np
import pytest

from inference.dirichlet import add_class_shares, add_vision_evidence, class_probabilities, entropy, one_hot
from inference.normal_gamma import (friction_mean, friction_pdf, friction_quantiles, friction_variance,
                                    predictive_logpdf)
from inference.presets import PRESETS, get_preset
from inference.library import default_library
from inference.errors import InputError


def test_hard_labels_add_one_count_each_and_unknown_adds_nothing():
    beta = np.full((3, 4), 0.25)
    labels = np.array([0, 3, 255])
    out = add_vision_evidence(beta, one_hot(labels, 4), weight=2.0)
    np.testing.assert_allclose(out[0], [2.25, 0.25, 0.25, 0.25])
    np.testing.assert_allclose(out[1], [0.25, 0.25, 0.25, 2.25])
    np.testing.assert_allclose(out[2], beta[2])


def test_soft_evidence_with_per_element_weight():
    beta = np.ones((2, 3))
    probs = np.array([[0.5, 0.5, 0.0], [0.2, 0.3, 0.5]])
    out = add_vision_evidence(beta, probs, weight=np.array([1.0, 10.0]))
    np.testing.assert_allclose(out, [[1.5, 1.5, 1.0], [3.0, 4.0, 6.0]])


def test_concentration_cap_bounds_sum_and_keeps_probabilities():
    beta = np.ones(3)
    for _ in range(100):
        beta = add_vision_evidence(beta, np.array([0.7, 0.2, 0.1]), cap=10.0)
    assert beta.sum() == pytest.approx(10.0)
    np.testing.assert_allclose(class_probabilities(beta), [0.7, 0.2, 0.1], atol=1e-3)


@pytest.mark.parametrize("cap", [None, 3.0])
def test_sparse_class_shares_equal_the_dense_update_in_place(cap):
    rng = np.random.default_rng(3)
    beta = rng.uniform(0.1, 2.0, (50, 6)).astype(np.float32)
    rows = np.repeat(np.arange(50), 2)
    classes = np.concatenate([rng.choice(6, 2, replace=False) for _ in range(50)])
    shares = np.tile(np.float32([0.75, 0.25]), 50)
    dense = np.zeros_like(beta)
    dense[rows, classes] = shares
    expected = add_vision_evidence(beta, dense, weight=1.5, cap=cap)
    out = add_class_shares(beta, rows, classes, shares, weight=1.5, cap=cap)
    assert out is beta
    np.testing.assert_allclose(out, expected, rtol=1e-6)
    assert out.dtype == np.float32
    with pytest.raises(InputError, match="C-contiguous"):
        add_class_shares(np.asfortranarray(beta), rows, classes, shares)


def test_vision_update_into_beta_itself():
    beta = np.ones((4, 3), dtype=np.float32)
    evidence = np.eye(3, dtype=np.float32)[[0, 1, 2, 0]]
    expected = add_vision_evidence(beta, evidence, weight=2.0, cap=4.0)
    out = add_vision_evidence(beta, evidence, weight=2.0, cap=4.0, out=beta)
    assert out is beta
    np.testing.assert_allclose(beta, expected)


def test_entropy_of_uniform_and_certain():
    assert entropy(np.full(4, 0.25)) == pytest.approx(math.log(4))
    assert entropy(np.array([1.0, 0, 0, 0])) == 0.0
    assert entropy(np.full(4, 0.25), normalized=True) == pytest.approx(1.0)


def _ng(k=3):
    a = np.array([0.2, 0.4, 0.6])[:k]
    kappa = np.array([5.0, 10.0, 2.0])[:k]
    b = np.array([3.0, 6.0, 4.0])[:k]
    gamma = b * np.array([0.05, 0.04, 0.08])[:k] ** 2
    return a, kappa, b, gamma


def test_predictive_is_the_student_t_of_the_normal_gamma():
    a, kappa, b, gamma = _ng()
    x = 0.33
    nu = 2 * b[0]
    s2 = gamma[0] * (kappa[0] + 1) / (b[0] * kappa[0])
    ref = (math.lgamma((nu + 1) / 2) - math.lgamma(nu / 2) - 0.5 * math.log(nu * math.pi * s2)
           - (nu + 1) / 2 * math.log1p((x - a[0]) ** 2 / (nu * s2)))
    assert predictive_logpdf(x, a[0], kappa[0], b[0], gamma[0]) == pytest.approx(ref, rel=1e-12)


def test_mixture_moments_of_shared_components_are_those_of_per_element_ones():
    """Elements sharing the k components (parameters (k,): the matrix-product forms) have the mean and
    variance that the same components given per element ((n, k)) have, with p summing to one or not; an
    infinite component variance (b <= 1) still gives infinity where it is used."""
    a, kappa, b, gamma = _ng()
    rng = np.random.default_rng(3)
    p = rng.dirichlet(np.ones(3), size=50)
    for probs in (p, 0.7 * p):
        each = [np.broadcast_to(x, probs.shape) for x in (a, kappa, b, gamma)]
        np.testing.assert_allclose(friction_mean(probs, a), friction_mean(probs, each[0]), rtol=1e-14)
        np.testing.assert_allclose(friction_variance(probs, a, kappa, b, gamma), friction_variance(probs, *each),
                                   rtol=1e-12)
    heavy = b.copy()
    heavy[1] = 0.8
    v = friction_variance(np.array([[0.5, 0.5, 0.0], [0.5, 0.0, 0.5]]), a, kappa, heavy, gamma)
    assert np.isinf(v[0]) and np.isfinite(v[1])


def test_mixture_pdf_integrates_to_one_and_matches_mean_and_variance():
    a, kappa, b, gamma = _ng()
    p = np.array([0.5, 0.3, 0.2])
    x = np.linspace(-3, 4, 200001)
    f = friction_pdf(x, p, a, kappa, b, gamma)
    dx = x[1] - x[0]
    assert f.sum() * dx == pytest.approx(1.0, abs=1e-4)
    assert (f * x).sum() * dx == pytest.approx(friction_mean(p, a), abs=1e-4)
    m = friction_mean(p, a)
    assert (f * (x - m) ** 2).sum() * dx == pytest.approx(friction_variance(p, a, kappa, b, gamma), rel=2e-3)


def test_quantiles_bracket_the_median_and_are_monotone():
    a, kappa, b, gamma = _ng()
    p = np.array([[1.0, 0.0, 0.0], [0.2, 0.5, 0.3]])
    q = friction_quantiles(np.array([0.05, 0.5, 0.95]), p, np.tile(a, (2, 1)), np.tile(kappa, (2, 1)),
                           np.tile(b, (2, 1)), np.tile(gamma, (2, 1)))
    assert q.shape == (2, 3)
    assert q[0, 1] == pytest.approx(a[0], abs=1e-3)
    assert np.all(np.diff(q, axis=-1) > 0)


def test_presets_give_expected_precision_one_over_sigma_squared():
    lib = default_library()
    for name in PRESETS:
        a, kappa, b, gamma = get_preset(name).normal_gamma_prior(lib)
        np.testing.assert_allclose(b / gamma, 1 / lib.prior_stds() ** 2, rtol=1e-12)
        np.testing.assert_allclose(a, lib.prior_means())
    a, kappa, b, gamma = get_preset("paper").normal_gamma_prior(lib)
    np.testing.assert_array_equal(kappa, 1.0)
    with pytest.raises(InputError, match="unknown preset"):
        get_preset("nope")
