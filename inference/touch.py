"""Touch evidence for a segment that shares one material: a drag as correlated samples, its evidence per
class, the segment's class posterior, and whether its drags agree (README, "Touch on segments").

A drag is n consecutive friction samples psi_1..n at one contact. Given the class j of the surface, the
drag's spot has its own mean friction mu ~ N(a_j, tau_j^2) (surfaces of one class differ: the spread of
the drag means of class j), and the samples are a stationary AR(1) process around it, of variance
sigma_j^2 and lag-1 correlation rho:  psi_t - mu = rho (psi_t-1 - mu) + e_t,  e_t ~ N(0, (1 - rho^2) sigma_j^2).

The drag is summarised by its mean m and its sample variance s^2 (``drag_statistics``). For AR(1),
Var(m | mu) = sigma^2 f(rho, n) with f = (1 + 2 sum_{l=1}^{n-1} (1 - l/n) rho^l) / n (``mean_variance_factor``),
and E[s^2] = sigma^2 n (1 - f) / (n - 1). So (``drag_log_evidence``)

    m | j   ~ t_{B-1}(a_j, tau_j^2 (1 + 1/B) + sigma_j^2 f)           (mu integrated out; a_j and tau_j are
                                                                      estimated from B drags, so the new
                                                                      spot's mean is Student-t, not normal)
    log s^2 | j ~ N(log E[s^2 | j], 2/nu + omega_j^2),  nu = (n - 1)(1 - rho^2)/(1 + rho^2)
                                          (Bartlett: Var(s^2) = 2 sigma^4 / nu; the log's variance is then
                                          about 2/nu: ``spread_dof``; omega_j^2: how much the spread
                                          itself varies between drags of class j)

and Z_j = p(m | j) p(log s^2 | j) (the Jacobian of the log is the same for every class). In log space a
spread too small counts like one too large (a chi^2 density with nu < 2, as at rho = 0.8, grows without
bound as s^2 -> 0 and would hand a smooth drag to the least variable class). Counting the n samples as
independent (rho = 0: f = 1/n, nu = n - 1) makes a
20-sample drag worth 20 measurements where, at the measured rho of 0.8, it is worth about 2.

Drags at different spots of a segment are independent given its class, so a segment s with drags
D_1..D_m has log L_j = sum_d log Z_j(D_d), and a voxel of it whose vision belief is p_v (eq. 5) has
P(z = j) ∝ p_v(j) L_j (``segment_posterior``). Whether the drags share a class at all is the Bayes factor of
"one class for all drags" against "a class of its own for each" (``agreement``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from inference.errors import InputError
from inference.library import SPLIT_BLOCK, MaterialLibrary, measured_samples

_lgamma = np.vectorize(math.lgamma, otypes=[np.float64])
UNMEASURED_BLOCKS = 3
"""A class without measurements counts its prior as this many drags (a Student-t of 2 degrees of freedom)."""
MIN_BLOCK = 20
"""Fit blocks shorter than this (a file's tail) do not enter the class statistics."""
VARIANCE_FLOOR = 1e-6
"""Sample variances are floored here (friction resolution 0.001): a drag of equal values is not infinitely
informative."""
DISAGREE = math.log(0.1)
"""log Bayes factor below which a segment's drags are taken to disagree (ten to one for separate classes)."""


def mean_variance_factor(rho: float, n: int) -> float:
    """f(rho, n) = Var(drag mean) / sigma^2 for a stationary AR(1) drag of n samples."""
    lag = np.arange(1, n)
    return float((1.0 + 2.0 * np.sum((1.0 - lag / n) * rho ** lag)) / n)


def spread_dof(rho: float, n: int) -> float:
    """nu, the degrees of freedom of a drag's sample variance: Var(s^2) ~ 2 sigma^4 (1 + rho^2) / (n (1 - rho^2))
    for AR(1) (Bartlett), so nu = (n - 1) (1 - rho^2) / (1 + rho^2) (n - 1 for independent samples), at
    least one half. Checked by simulation (tests/test_touch.py): right within 10% up to rho = 0.5; at the
    measured rho = 0.83 and n = 20 it overstates the spread of log s^2 (0.57 against 0.34), so the spread
    counts for less than it could: conservative."""
    return max((n - 1) * (1.0 - rho * rho) / (1.0 + rho * rho), 0.5)


def drag_statistics(psi: np.ndarray) -> tuple[float, float, int]:
    """(mean, sample variance (0 for one sample), n) of a drag of finite samples."""
    psi = np.asarray(psi, dtype=np.float64).reshape(-1)
    if psi.size == 0 or not np.all(np.isfinite(psi)):
        raise InputError("a drag needs finite friction samples, in the order measured")
    return float(psi.mean()), float(psi.var(ddof=1)) if psi.size > 1 else 0.0, int(psi.size)


@dataclass(frozen=True)
class TouchModel:
    """Per class: ``a`` the mean of its drag means, ``tau2`` their variance (between spots), ``sigma2`` the
    variance within a drag, ``omega2`` the variance of its log between drags (spots differ in spread too),
    ``blocks`` how many drags these come from; ``rho`` the lag-1 correlation of drags (all (k,) but rho)."""

    a: np.ndarray
    tau2: np.ndarray
    sigma2: np.ndarray
    omega2: np.ndarray
    blocks: np.ndarray
    rho: float

    @classmethod
    def from_library(cls, library: MaterialLibrary) -> "TouchModel":
        """Estimated from the fit blocks of the shipped measurements (never the held-out blocks that probes
        are drawn from). A class without measurements keeps its prior: tau = its prior std, from
        ``UNMEASURED_BLOCKS`` drags, and the within-drag spread typical of the measured ones (the median
        within-block std of all fit blocks)."""
        a, tau2, sigma2, omega2, count, runs = [], [], [], [], [], []
        for m in library.materials:
            blocks = _fit_blocks(m.name) if m.measured else []
            if len(blocks) >= 2:
                means = np.array([b.mean() for b in blocks])
                log_var = np.log([b.var(ddof=1) for b in blocks])
                a.append(float(means.mean()))
                tau2.append(float(means.var(ddof=1)))
                sigma2.append(float(np.mean(np.exp(log_var))))
                omega2.append(float(log_var.var(ddof=1)))
                count.append(len(blocks))
                runs += blocks
            else:
                a.append(m.friction.mean)
                tau2.append(m.friction.std ** 2)
                sigma2.append(np.nan)
                omega2.append(np.nan)
                count.append(UNMEASURED_BLOCKS)
        typical = float(np.median([np.var(r, ddof=1) for r in runs])) if runs else 0.05 ** 2
        sigma2 = np.where(np.isnan(sigma2), typical, sigma2)
        omega2 = np.array(omega2)
        omega2 = np.where(np.isnan(omega2), np.nanmedian(omega2) if np.isfinite(omega2).any() else 1.0, omega2)
        rho = lag1_correlation(runs) if runs else 0.0
        return cls(np.array(a), np.array(tau2), sigma2, omega2, np.array(count, dtype=np.float64),
                   float(np.clip(rho, 0.0, 0.99)))


def _fit_blocks(name: str) -> list[np.ndarray]:
    try:
        x = measured_samples(name)
    except InputError:
        return []
    blocks = [x[s:s + SPLIT_BLOCK] for s in range(0, len(x), 2 * SPLIT_BLOCK)]
    return [b for b in blocks if len(b) >= MIN_BLOCK]


def drag_log_evidence(psi: np.ndarray, model: TouchModel) -> np.ndarray:
    """(k,) log Z_j of one drag under each class (see the module docstring); a single sample has no spread,
    so only its value counts."""
    m, s2, n = drag_statistics(psi)
    f = mean_variance_factor(model.rho, n)
    v = model.tau2 * (1.0 + 1.0 / model.blocks) + model.sigma2 * f
    dof = model.blocks - 1.0
    log_mean = (_lgamma((dof + 1.0) / 2.0) - _lgamma(dof / 2.0) - 0.5 * np.log(dof * math.pi * v)
                - (dof + 1.0) / 2.0 * np.log1p((m - model.a) ** 2 / (dof * v)))
    if n == 1:
        return log_mean
    nu = spread_dof(model.rho, n)
    expected = model.sigma2 * n * (1.0 - f) / (n - 1)  # E[s^2 | j]
    spread_var = 2.0 / nu + model.omega2
    log_spread = (-0.5 * np.log(2.0 * math.pi * spread_var)
                  - 0.5 * (math.log(max(s2, VARIANCE_FLOOR)) - np.log(expected)) ** 2 / spread_var)
    return log_mean + log_spread


def segment_posterior(p: np.ndarray, log_l: np.ndarray) -> np.ndarray:
    """P(z = j) ∝ p_j exp(log L_j), normalised over the last axis (p: vision class probabilities, (..., k);
    log_l: the segment's summed drag log evidence, (k,) or broadcastable)."""
    lw = np.log(np.maximum(np.asarray(p, dtype=np.float64), 1e-300)) + log_l
    lw -= lw.max(axis=-1, keepdims=True)
    q = np.exp(lw)
    return q / q.sum(axis=-1, keepdims=True)


def _log_sum_exp(x: np.ndarray) -> float:
    top = float(np.max(x))
    return top + math.log(float(np.sum(np.exp(x - top))))


def agreement(prior: np.ndarray, drag_log_z: np.ndarray) -> float:
    """log Bayes factor of "all drags share one class" against "each drag has a class of its own", each
    class drawn from ``prior`` (k,), with ``drag_log_z`` (m, k) the drags' evidence:
    log sum_j prior_j prod_d Z_dj - sum_d log sum_j prior_j Z_dj. Zero for one drag, negative where the
    drags favour different classes."""
    z = np.atleast_2d(drag_log_z)
    lp = np.log(np.maximum(np.asarray(prior, dtype=np.float64), 1e-300))
    return _log_sum_exp(lp + z.sum(axis=0)) - sum(_log_sum_exp(lp + row) for row in z)


def lag1_correlation(runs: list[np.ndarray]) -> float:
    """Pooled lag-1 autocorrelation of drags: deviations from each run's own mean, summed over runs."""
    num = den = 0.0
    for r in runs:
        d = np.asarray(r, dtype=np.float64) - np.mean(r)
        num += float(np.sum(d[1:] * d[:-1]))
        den += float(np.sum(d * d))
    if den <= 0:
        raise InputError("lag-1 correlation needs runs that vary")
    return num / den
