"""Touch evidence for a segment that shares one material: a drag as correlated samples, its evidence per
class, the segment's class posterior, and whether its drags agree (README, "Touch on segments").

A drag is n consecutive friction samples psi_1..n at one contact. Given the class j of the surface, the
surface has one level M ~ N(a_j, T_j^2) that all its drags share (T_j: how uncertain the class's level is:
for a measured class the error of a_j estimated from B_j drags, tau_j^2 / B_j; for a class without
measurements its broad prior, the whole of which one surface shares: one wall is one paint), each drag's
spot its own mean mu ~ N(M, tau_j^2) (spots of one surface differ: the spread of the drag means of class j),
and the samples are a stationary AR(1) process around it, of variance sigma_j^2 and lag-1 correlation rho:
psi_t - mu = rho (psi_t-1 - mu) + e_t,  e_t ~ N(0, (1 - rho^2) sigma_j^2).

The drag is summarised by its mean m and its sample variance s^2 (``drag_statistics``). For AR(1),
Var(m | mu) = sigma^2 f(rho, n) with f = (1 + 2 sum_{l=1}^{n-1} (1 - l/n) rho^l) / n (``mean_variance_factor``),
and E[s^2] = sigma^2 n (1 - f) / (n - 1). So the means m_1..m_D of a surface's D drags are jointly
(``means_log_evidence``; a_j and tau_j are estimated from B_j drags, so a spot's mean about the level is a
Student-t, not a normal)

    p(m_1..m_D | j) = int N(M; a_j, T_j^2) prod_d t_{B-1}(m_d; M, tau_j^2 + sigma_j^2 f(n_d)) dM

(one drag of a measured class: close to the t_{B-1}(a_j, tau_j^2 (1 + 1/B) + sigma_j^2 f) of the spot and the
estimate's error together). The exact predictive of D drags for a_j and tau_j unknown would also share tau_j's
uncertainty between them (a multivariate Student-t): three drags far from a class are then less surprising
together, as if they might share a wider spread than it was measured with: on development maps it left one
ice object seen as flooring at 0.64 of its vertices true instead of 0.98. Each drag keeps its own t here, as
before the level was shared. Each drag's spread

    log s^2 | j ~ N(log E[s^2 | j], 2/nu + omega_j^2),  nu = (n - 1)(1 - rho^2)/(1 + rho^2)
                                          (Bartlett: Var(s^2) = 2 sigma^4 / nu; the log's variance is then
                                          about 2/nu: ``spread_dof``; omega_j^2: how much the spread
                                          itself varies between drags of class j)

independently. One drag's evidence is Z_j = p(m | j) p(log s^2 | j) (``drag_log_evidence``; the Jacobian of
the log is the same for every class). In log space a spread too small counts like one too large (a chi^2
density with nu < 2, as at rho = 0.8, grows without bound as s^2 -> 0 and would hand a smooth drag to the
least variable class). Counting the n samples as independent (rho = 0: f = 1/n, nu = n - 1) makes a
20-sample drag worth 20 measurements where, at the measured rho of 0.8, it is worth about 2.

A surface s with drags D_1..D_m has L_j = p(m_1..m_m | j) prod_d p(log s_d^2 | j) (``surface_log_evidence``):
not the product of the drags' Z_j, which would count the uncertainty of the class's level once a drag (three
20-sample drags at plywood's mean, 0.35-0.37, speak 5.6 nats for plywood against a painted wall, whose level
is only known to +-0.2, counted drag by drag; one level shared by the wall's three spots makes it 3.0). The
surface has one class and one vision belief p_S, the mean of its voxels' eq. (5) beliefs: each voxel of it
has P(z = j) ∝ p_S(j) L_j (``segment_posterior``; each voxel's own belief in place of p_S let the voxels
whose minority classes happen to favour a look-alike hold out against agreeing drags). Whether
the drags share a class at all is the Bayes factor of "one class for all drags" against "a class of its own
for each" (``agreement``).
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
    """Per class: ``a`` the mean of its drag means, ``tau2`` their variance between spots of one surface,
    ``shared`` the variance of the level one surface's drags share (see the module docstring), ``sigma2``
    the variance within a drag, ``omega2`` the variance of its log between drags (spots differ in spread
    too), ``blocks`` how many drags these come from; ``rho`` the lag-1 correlation of drags (all (k,) but
    rho)."""

    a: np.ndarray
    tau2: np.ndarray
    shared: np.ndarray
    sigma2: np.ndarray
    omega2: np.ndarray
    blocks: np.ndarray
    rho: float

    @classmethod
    def from_library(cls, library: MaterialLibrary) -> "TouchModel":
        """Estimated from the fit blocks of the shipped measurements (never the held-out blocks that probes
        are drawn from); a measured class's ``shared`` is ``tau2 / blocks``, the error of its mean. A class
        without measurements keeps its prior as the level a surface shares (``shared``: its prior variance,
        as from ``UNMEASURED_BLOCKS`` drags), and the spread between spots and within a drag typical of the
        measured ones (the median of their ``tau2`` and of all fit blocks' within-block variance)."""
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
                tau2.append(np.nan)
                sigma2.append(np.nan)
                omega2.append(np.nan)
                count.append(UNMEASURED_BLOCKS)
        count = np.array(count, dtype=np.float64)
        unmeasured = np.isnan(tau2)
        tau2 = np.array(tau2)
        shared = np.where(unmeasured, [m.friction.std ** 2 for m in library.materials], tau2 / count)
        tau2 = np.where(unmeasured, np.nanmedian(tau2) if not unmeasured.all() else 0.04 ** 2, tau2)
        typical = float(np.median([np.var(r, ddof=1) for r in runs])) if runs else 0.05 ** 2
        sigma2 = np.where(np.isnan(sigma2), typical, sigma2)
        omega2 = np.array(omega2)
        omega2 = np.where(np.isnan(omega2), np.nanmedian(omega2) if np.isfinite(omega2).any() else 1.0, omega2)
        rho = lag1_correlation(runs) if runs else 0.0
        return cls(np.array(a), tau2, shared, sigma2, omega2, count, float(np.clip(rho, 0.0, 0.99)))


def _fit_blocks(name: str) -> list[np.ndarray]:
    try:
        x = measured_samples(name)
    except InputError:
        return []
    blocks = [x[s:s + SPLIT_BLOCK] for s in range(0, len(x), 2 * SPLIT_BLOCK)]
    return [b for b in blocks if len(b) >= MIN_BLOCK]


LEVEL_NODES = np.linspace(-8.0, 8.0, 1601)
"""Quadrature nodes of the surface's level, in standard deviations T_j about a_j (``means_log_evidence``)."""


def means_log_evidence(means: np.ndarray, ns: np.ndarray, model: TouchModel) -> np.ndarray:
    """(k,) log p(m_1..m_D | j): the joint density of the means of D drags of one surface (lengths ``ns``),
    int N(M; a_j, T_j^2) prod_d t_{B-1}(m_d; M, tau_j^2 + sigma_j^2 f(rho, n_d)) dM (module docstring), the
    level M integrated by the trapezoid rule over ``LEVEL_NODES``."""
    means = np.asarray(means, dtype=np.float64).reshape(-1, 1, 1)
    f = np.array([mean_variance_factor(model.rho, int(n)) for n in np.asarray(ns).reshape(-1)])
    d = (model.tau2[None] + model.sigma2[None] * f[:, None])[:, None]  # (D, 1, k)
    dof = model.blocks - 1.0
    level = model.a + np.sqrt(model.shared) * LEVEL_NODES[:, None]  # (G, k)
    log_t = (_lgamma((dof + 1.0) / 2.0) - _lgamma(dof / 2.0) - 0.5 * np.log(dof * math.pi * d)
             - (dof + 1.0) / 2.0 * np.log1p((means - level) ** 2 / (dof * d)))  # (D, G, k)
    log_q = log_t.sum(axis=0) - 0.5 * LEVEL_NODES[:, None] ** 2  # with the level's normal weight
    top = log_q.max(axis=0)
    step = LEVEL_NODES[1] - LEVEL_NODES[0]
    return top + np.log(np.exp(log_q - top).sum(axis=0) * step / math.sqrt(2.0 * math.pi))


def spread_log_evidence(s2: float, n: int, model: TouchModel) -> np.ndarray:
    """(k,) log p(log s^2 | j) of one drag of ``n`` > 1 samples with sample variance ``s2`` (module docstring)."""
    f = mean_variance_factor(model.rho, n)
    nu = spread_dof(model.rho, n)
    expected = model.sigma2 * n * (1.0 - f) / (n - 1)  # E[s^2 | j]
    spread_var = 2.0 / nu + model.omega2
    return (-0.5 * np.log(2.0 * math.pi * spread_var)
            - 0.5 * (math.log(max(s2, VARIANCE_FLOOR)) - np.log(expected)) ** 2 / spread_var)


def drag_log_evidence(psi: np.ndarray, model: TouchModel) -> np.ndarray:
    """(k,) log Z_j of one drag under each class (see the module docstring); a single sample has no spread,
    so only its value counts."""
    m, s2, n = drag_statistics(psi)
    log_mean = means_log_evidence(np.array([m]), np.array([n]), model)
    return log_mean if n == 1 else log_mean + spread_log_evidence(s2, n, model)


def surface_log_evidence(means: np.ndarray, ns: np.ndarray, log_z: np.ndarray, model: TouchModel) -> np.ndarray:
    """(k,) log L_j of one surface's drags: the joint density of their means (``means_log_evidence``) and
    each one's spread, from the drags' means (D,), lengths (D,) and evidence ``log_z`` (D, k) (the spread
    term is each drag's log Z_j less its mean's own density). A drag recorded without its mean (NaN: maps
    saved before it was kept) counts its log Z_j on its own."""
    means = np.asarray(means, dtype=np.float64).reshape(-1)
    ns = np.asarray(ns).reshape(-1)
    log_z = np.asarray(log_z, dtype=np.float64).reshape(len(means), -1)
    known = np.isfinite(means) & (ns >= 1)
    out = log_z.sum(axis=0)
    if known.sum() > 1:
        own = sum(means_log_evidence(means[i:i + 1], ns[i:i + 1], model) for i in np.flatnonzero(known))
        out = out - own + means_log_evidence(means[known], ns[known], model)
    return out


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


def agreement(prior: np.ndarray, surface_log_l: np.ndarray, drag_log_z: np.ndarray) -> float:
    """log Bayes factor of "all drags share one class" against "each drag has a class of its own", each
    class drawn from ``prior`` (k,), with ``surface_log_l`` (k,) the drags' evidence together
    (``surface_log_evidence``) and ``drag_log_z`` (m, k) each one's alone:
    log sum_j prior_j L_j - sum_d log sum_j prior_j Z_dj. Zero for one drag, negative where the drags favour
    different classes."""
    z = np.atleast_2d(drag_log_z)
    lp = np.log(np.maximum(np.asarray(prior, dtype=np.float64), 1e-300))
    return _log_sum_exp(lp + np.asarray(surface_log_l, dtype=np.float64)) - sum(_log_sum_exp(lp + row) for row in z)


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
