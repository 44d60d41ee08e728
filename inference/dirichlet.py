"""Class evidence per map element: the Dirichlet Dir(beta) of the seed paper, eq. (4) and (5).

Each observation of an element adds its class evidence to beta (eq. 4); class probabilities are the
Dirichlet mean beta / sum(beta) (eq. 5). Arrays are (..., k).
"""
from __future__ import annotations

import numpy as np

from inference.errors import InputError


def one_hot(labels: np.ndarray, k: int, dtype: type = np.float32) -> np.ndarray:
    """Hard labels (...) in 0..k-1 as (..., k) evidence; any other value (e.g. 255 = unknown) gives zeros."""
    labels = np.asarray(labels)
    out = np.zeros(labels.shape + (k,), dtype=dtype)
    valid = (labels >= 0) & (labels < k)
    out[valid, labels[valid].astype(np.intp)] = 1
    return out


def add_vision_evidence(beta: np.ndarray, evidence: np.ndarray, weight: float | np.ndarray = 1.0,
                        cap: float | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """Eq. (4): beta + weight * evidence, with an optional cap on the concentration sum(beta).

    ``evidence`` is soft class probabilities or one-hot hard labels, (..., k). ``weight`` is the evidence
    weight of one frame, a scalar or broadcastable to (...). Successive frames of one surface are strongly
    correlated, so counting each as independent makes vision arbitrarily certain; with ``cap``, elements
    whose concentration would exceed it are rescaled to sum to ``cap`` (older evidence fades in proportion),
    which keeps the class probabilities of eq. (5) and bounds how firmly vision alone can hold a label.
    The result goes to ``out`` if given (``beta`` itself for an update in place), else to a new array.
    """
    w = np.asarray(weight, dtype=beta.dtype)
    if w.ndim:
        w = w[..., None]
    out = np.add(beta, evidence if w.ndim == 0 and w == 1 else evidence * w, out=out, dtype=beta.dtype)
    return out if cap is None else _cap_concentration(out, cap)


def add_class_shares(beta: np.ndarray, rows: np.ndarray, classes: np.ndarray, shares: np.ndarray,
                     weight: float = 1.0, cap: float | None = None) -> np.ndarray:
    """Eq. (4) in place for sparse evidence, as hard labels give it: ``beta[rows[i], classes[i]] +=
    weight * shares[i]`` (the (row, class) pairs distinct), then the concentration cap of
    ``add_vision_evidence``, which this equals for the dense evidence the pairs describe. ``beta`` is a
    C-contiguous (n, k) array; returns it."""
    if not beta.flags.c_contiguous:
        raise InputError("add_class_shares updates beta in place: it must be a C-contiguous (n, k) array")
    k = beta.shape[1]
    flat = beta.reshape(-1)
    index = rows * k + classes
    np.put(flat, index, np.take(flat, index) + shares * np.asarray(weight, dtype=beta.dtype))
    return beta if cap is None else _cap_concentration(beta, cap)


def _cap_concentration(beta: np.ndarray, cap: float) -> np.ndarray:
    """Rescale, in place, the elements of ``beta`` whose concentration exceeds ``cap`` to sum to ``cap``."""
    total = row_sums(beta)
    scale = np.minimum(np.asarray(1.0, beta.dtype), cap / np.maximum(total, np.finfo(beta.dtype).tiny))
    beta *= scale.astype(beta.dtype)[..., None]
    return beta


def row_sums(x: np.ndarray) -> np.ndarray:
    """Sum over the last axis as a matrix-vector product: (..., k) -> (...). For the short class axis this
    is several times faster than ``x.sum(axis=-1)``, which loops over k per row."""
    return np.matmul(x, np.ones(x.shape[-1], dtype=x.dtype))


def class_probabilities(beta: np.ndarray) -> np.ndarray:
    """Eq. (5): the Dirichlet mean beta / sum(beta) over the last axis."""
    beta = np.asarray(beta)
    return beta / beta.sum(axis=-1, keepdims=True)


def entropy(p: np.ndarray, normalized: bool = False) -> np.ndarray:
    """Shannon entropy (nats) of class probabilities (..., k), 0 log 0 = 0; ``normalized`` divides by log k."""
    p = np.asarray(p)
    logp = np.log(np.where(p > 0, p, 1.0))
    h = -(p * logp).sum(axis=-1)
    if normalized:
        k = p.shape[-1]
        h = h / np.log(k) if k > 1 else np.zeros_like(h)
    return h


def check_beta(beta: np.ndarray) -> None:
    """Raise ``InputError`` unless beta is finite and positive."""
    if not np.all(np.isfinite(beta)):
        raise InputError("beta must be finite")
    if not np.all(beta > 0):
        raise InputError("beta must be positive (Dirichlet parameters)")
