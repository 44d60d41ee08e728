"""Compiled (numba) kernels of the segmenter's steps after the networks: each pixel's top class, the mask
regions cut by class (``segmentation.regions.class_regions``, also behind ``split_by_class``, once a mask), the
averages over them (``average_in_regions``), the pixel steps of the masks' guided filter between its box
filters (``segmentation.refine.ImageGuide.filter``: a room frame's refinement 7.8 -> 5.0 ms, bit for bit), each
mask's cut by class in place (``mask_parts``) and the classifier's normalised input (``normalised_planes``:
1.45 -> 0.26 ms a frame, bit for bit).

On a 320x240 room frame (12 classes, 11 masks) these steps took 21 ms of the segmenter's 77 (the two networks
31) as whole-image array operations, most of it in temporaries the size of the image, several a step and a
mask; here each is one pass over the pixels. The region steps give the same integers as the array version;
the averages are summed in float64 and agree with it to float32 rounding (tests keep the array version and
compare on random inputs). ``nogil``: the segmenter runs in a worker thread beside fusion.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def top_class(probs: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """H×W int64 index of each pixel's most probable class in H×W×K ``probs`` (the first of equal ones, as
    ``argmax``)."""
    h, w, k = probs.shape
    out = np.empty((h, w), np.int64)
    for y in range(h):
        for x in range(w):
            best, arg = probs[y, x, 0], 0
            for c in range(1, k):
                if probs[y, x, c] > best:
                    best, arg = probs[y, x, c], c
            out[y, x] = arg
    return out


@njit(cache=True, nogil=True, inline="always")
def _parts_of(counts: np.ndarray, share: float) -> tuple[np.ndarray, np.ndarray, int]:  # pragma: no cover
    """The rule of ``class_regions`` from each region's (n, k) class ``counts``: (the class each (region,
    class) joins: itself where it holds at least ``share`` of its region or is the region's dominant class
    (the first of equal counts), else the dominant one; each (region, class) kept's part index, numbered by
    (region, class) in order, -1 where none; how many parts)."""
    n, k = counts.shape
    target = np.empty((n, k), np.int64)
    for r in range(n):
        dominant, total = 0, 0
        for c in range(k):
            total += counts[r, c]
            if counts[r, c] > counts[r, dominant]:
                dominant = c
        for c in range(k):
            target[r, c] = c if (c == dominant or counts[r, c] >= share * total) else dominant
    index = np.full((n, k), -1, np.int64)
    for r in range(n):
        for c in range(k):
            if counts[r, c] > 0:
                index[r, target[r, c]] = 0
    m = 0
    for r in range(n):
        for c in range(k):
            if index[r, c] == 0:
                index[r, c] = m
                m += 1
    return target, index, m


@njit(cache=True, nogil=True)
def class_regions(regions: np.ndarray, top: np.ndarray, k: int, share: float) -> np.ndarray:  # pragma: no cover
    """``segmentation.regions.class_regions``: H×W int32 ``regions`` (-1 = none) split by the per-pixel top
    class ``top``; new regions are numbered by (region, class) in order."""
    h, w = regions.shape
    n = 0
    for y in range(h):
        for x in range(w):
            n = max(n, regions[y, x] + 1)
    out = np.full((h, w), -1, np.int32)
    if n == 0:
        return out
    counts = np.zeros((n, k), np.int64)
    for y in range(h):
        for x in range(w):
            r = regions[y, x]
            if r >= 0:
                counts[r, top[y, x]] += 1
    target, index, _ = _parts_of(counts, share)
    for y in range(h):
        for x in range(w):
            r = regions[y, x]
            if r >= 0:
                out[y, x] = index[r, target[r, top[y, x]]]
    return out


@njit(cache=True, nogil=True)
def region_means(probs: np.ndarray, regions: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``segmentation.regions.average_in_regions``: H×W×K ``probs`` with each region (``regions`` >= 0) set to
    its pixels' mean distribution (summed in float64, renormalised), the others kept."""
    h, w, k = probs.shape
    n = 0
    for y in range(h):
        for x in range(w):
            n = max(n, regions[y, x] + 1)
    sums = np.zeros((max(n, 1), k), np.float64)
    for y in range(h):
        for x in range(w):
            r = regions[y, x]
            if r >= 0:
                for c in range(k):
                    sums[r, c] += probs[y, x, c]
    means = np.zeros((max(n, 1), k), np.float32)
    for r in range(n):
        total = 0.0
        for c in range(k):
            total += sums[r, c]
        if total > 0:
            for c in range(k):
                means[r, c] = sums[r, c] / total
    out = np.empty((h, w, k), np.float32)
    for y in range(h):
        for x in range(w):
            r = regions[y, x]
            for c in range(k):
                out[y, x, c] = means[r, c] if r >= 0 else probs[y, x, c]
    return out


@njit(cache=True, nogil=True)
def guide_products(p: np.ndarray, planes: np.ndarray, y0: int, x0: int) -> np.ndarray:  # pragma: no cover
    """(h, w, 4) float32 of p ((h, w), over the image region from row ``y0``, column ``x0``) and of the guide's
    colours (``planes[0:3]``, ``segmentation.refine.ImageGuide``) times p, interleaved for one 4-channel box
    filter: the window means of p and of I p."""
    h, w = p.shape
    out = np.empty((h, w, 4), np.float32)
    for y in range(h):
        for x in range(w):
            v = p[y, x]
            out[y, x, 0] = v
            out[y, x, 1] = planes[0, y0 + y, x0 + x] * v
            out[y, x, 2] = planes[1, y0 + y, x0 + x] * v
            out[y, x, 3] = planes[2, y0 + y, x0 + x] * v
    return out


@njit(cache=True, nogil=True)
def guide_coefficients(means: np.ndarray, planes: np.ndarray, y0: int, x0: int) -> np.ndarray:  # pragma: no cover
    """(h, w, 4) float32 of each window's a_k (3) and b_k of the guided filter (He et al., TPAMI 2013, eq.
    14-15) over the region from (``y0``, ``x0``): from ``means`` ((h, w, 4), the window means of p and I p),
    the guide's means (``planes[3:6]``) and its inverse regularised covariances (``planes[6:12]``); float32
    operations in the order of the array version, which they equal bit for bit."""
    h, w = means.shape[0], means.shape[1]
    out = np.empty((h, w, 4), np.float32)
    for y in range(h):
        for x in range(w):
            v, u = y0 + y, x0 + x
            m0, m1, m2 = planes[3, v, u], planes[4, v, u], planes[5, v, u]
            xx, xy, xz = planes[6, v, u], planes[7, v, u], planes[8, v, u]
            yy, yz, zz = planes[9, v, u], planes[10, v, u], planes[11, v, u]
            mp = means[y, x, 0]
            c0 = means[y, x, 1] - m0 * mp
            c1 = means[y, x, 2] - m1 * mp
            c2 = means[y, x, 3] - m2 * mp
            a0 = xx * c0 + xy * c1 + xz * c2
            a1 = xy * c0 + yy * c1 + yz * c2
            a2 = xz * c0 + yz * c1 + zz * c2
            out[y, x, 0] = a0
            out[y, x, 1] = a1
            out[y, x, 2] = a2
            out[y, x, 3] = mp - a0 * m0 - a1 * m1 - a2 * m2
    return out


@njit(cache=True, nogil=True)
def guided_output(means: np.ndarray, planes: np.ndarray, y0: int, x0: int) -> np.ndarray:  # pragma: no cover
    """(h, w) float32 q = mean(a)ᵀ I + mean(b) over the region from (``y0``, ``x0``), from ``means`` ((h, w, 4):
    the window means of a_k and b_k) and the guide's colours (``planes[0:3]``)."""
    h, w = means.shape[0], means.shape[1]
    out = np.empty((h, w), np.float32)
    for y in range(h):
        for x in range(w):
            v, u = y0 + y, x0 + x
            out[y, x] = means[y, x, 0] * planes[0, v, u] + means[y, x, 1] * planes[1, v, u] \
                + means[y, x, 2] * planes[2, v, u] + means[y, x, 3]
    return out


@njit(cache=True, nogil=True)
def mask_parts(mask: np.ndarray, top: np.ndarray, y0: int, y1: int, x0: int, x1: int, k: int,
               share: float) -> tuple[np.ndarray, int]:  # pragma: no cover - compiled
    """One mask cut by class (``segmentation.regions.split_by_class``): ``class_regions`` of the mask's box
    (rows ``y0:y1``, columns ``x0:x1`` of the H×W bool ``mask`` and int64 ``top``) as one region, read in
    place. Returns the box's int32 part indices (-1 outside the mask) and how many parts there are."""
    counts = np.zeros((1, k), np.int64)
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mask[y, x]:
                counts[0, top[y, x]] += 1
    target, index, n = _parts_of(counts, share)
    out = np.full((y1 - y0, x1 - x0), -1, np.int32)
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mask[y, x]:
                out[y - y0, x - x0] = index[0, target[0, top[y, x]]]
    return out, n


@njit(cache=True, nogil=True)
def normalised_planes(rgb: np.ndarray, scale: np.float32, mean: np.ndarray,
                      std: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(1, 3, H, W) float32 network input from an H×W×3 uint8 image: (value · ``scale`` − ``mean``[c]) /
    ``std``[c] per channel, in float32 in that order (the array steps' results bit for bit), one pass."""
    h, w = rgb.shape[0], rgb.shape[1]
    out = np.empty((1, 3, h, w), np.float32)
    for c in range(3):
        m, s = mean[c], std[c]
        for y in range(h):
            for x in range(w):
                out[0, c, y, x] = (np.float32(rgb[y, x, c]) * scale - m) / s
    return out
