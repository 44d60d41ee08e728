"""Friction per class as a Normal-Gamma NG(a, kappa, b, gamma), and the element's friction mixture (eq. 6).

lam_i ~ Gamma(shape b_i, rate gamma_i), mu_i | lam_i ~ N(a_i, 1/(kappa_i lam_i)). A measurement psi of class
i has the NG predictive, a Student-t with 2 b_i degrees of freedom, location a_i and squared scale
gamma_i (kappa_i + 1) / (b_i kappa_i). An element's friction pdf is the mixture sum_i p_i t_i (eq. 6).
Arrays are (..., k); evaluation points are (..., m).
"""
from __future__ import annotations

import numpy as np

from inference.special import lgamma_half_ratio


def predictive_scale2(kappa: np.ndarray, b: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Squared scale of the Student-t predictive: gamma (kappa + 1) / (b kappa)."""
    return gamma * (kappa + 1.0) / (b * kappa)


def predictive_logpdf(x: np.ndarray, a: np.ndarray, kappa: np.ndarray, b: np.ndarray,
                      gamma: np.ndarray) -> np.ndarray:
    """log t_{2b}(x; a, scale^2) for x and parameters broadcast together."""
    nu = 2.0 * b
    s2 = predictive_scale2(kappa, b, gamma)
    z2 = (x - a) ** 2 / s2
    return (lgamma_half_ratio(b) - 0.5 * np.log(nu * np.pi * s2)
            - (b + 0.5) * np.log1p(z2 / nu))


def predictive_variance(kappa: np.ndarray, b: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Variance of the predictive, gamma (kappa + 1) / (kappa (b - 1)); infinite where b <= 1."""
    with np.errstate(divide="ignore"):
        return np.where(b > 1, gamma * (kappa + 1.0) / (kappa * np.maximum(b - 1.0, 1e-300)), np.inf)


def friction_pdf(x: np.ndarray, p: np.ndarray, a: np.ndarray, kappa: np.ndarray, b: np.ndarray,
                 gamma: np.ndarray) -> np.ndarray:
    """Eq. (6): the mixture density sum_i p_i t_i(x) at points x (..., m) for elements with params (..., k)."""
    x = np.asarray(x, dtype=np.float64)[..., :, None]
    lp = predictive_logpdf(x, a[..., None, :], kappa[..., None, :], b[..., None, :], gamma[..., None, :])
    return (p[..., None, :] * np.exp(lp)).sum(axis=-1)


def friction_mean(p: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Mean of the friction mixture: sum_i p_i a_i (one matrix product when every element shares the k
    components, ``a`` (k,))."""
    if np.ndim(a) == 1 and np.ndim(p) >= 1:
        return np.asarray(p) @ np.asarray(a)
    return (p * a).sum(axis=-1)


def friction_variance(p: np.ndarray, a: np.ndarray, kappa: np.ndarray, b: np.ndarray,
                      gamma: np.ndarray) -> np.ndarray:
    """Variance of the mixture: sum_i p_i var_i + sum_i p_i (a_i - mean)^2 (infinite if a used class has b <= 1).

    When every element shares the k components (parameters (k,)) and their variances are finite, as
    sum_i p_i (var_i + a_i^2) - mean^2 (2 - sum_i p_i), the same sum expanded: two matrix products instead of
    (..., k) temporaries (the room mesh's million vertices: 0.74 -> 0.1 s)."""
    m = friction_mean(p, a)
    var_i = predictive_variance(kappa, b, gamma)
    if all(np.ndim(x) == 1 for x in (a, kappa, b, gamma)) and np.ndim(p) >= 1 and np.isfinite(var_i).all():
        p = np.asarray(p)
        return p @ (var_i + a * a) - m * m * (2.0 - p.sum(axis=-1))
    m = m[..., None]
    with np.errstate(invalid="ignore"):
        within = np.where(p > 0, p * var_i, 0.0).sum(axis=-1)
    return within + (p * (a - m) ** 2).sum(axis=-1)


def friction_quantiles(q: np.ndarray, p: np.ndarray, a: np.ndarray, kappa: np.ndarray, b: np.ndarray,
                       gamma: np.ndarray, points: int = 2049) -> np.ndarray:
    """Quantiles q (m,) of each element's mixture, (..., m), by integrating the pdf on a fine grid.

    The grid spans every component's location +- 12 predictive scales; accuracy is about a thousandth of that
    span, ample for friction coefficients.
    """
    q = np.asarray(q, dtype=np.float64)
    s = np.sqrt(predictive_scale2(kappa, b, gamma))
    lo = np.min(np.where(p > 0, a - 12 * s, np.inf), axis=-1)
    hi = np.max(np.where(p > 0, a + 12 * s, -np.inf), axis=-1)
    t = np.linspace(0.0, 1.0, points)
    x = lo[..., None] + (hi - lo)[..., None] * t
    f = friction_pdf(x, p, a, kappa, b, gamma)
    cdf = np.concatenate([np.zeros(f.shape[:-1] + (1,)),
                          np.cumsum(0.5 * (f[..., 1:] + f[..., :-1]) * np.diff(x, axis=-1), axis=-1)], axis=-1)
    cdf /= cdf[..., -1:]
    idx = np.clip((cdf[..., None, :] < q[:, None]).sum(axis=-1), 1, points - 1)
    c0, c1 = np.take_along_axis(cdf, idx - 1, -1), np.take_along_axis(cdf, idx, -1)
    x0, x1 = np.take_along_axis(x, idx - 1, -1), np.take_along_axis(x, idx, -1)
    frac = np.clip((q - c0) / np.where(c1 > c0, c1 - c0, 1.0), 0.0, 1.0)
    return x0 + frac * (x1 - x0)
