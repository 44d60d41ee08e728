"""Mask averaging: one probability distribution per FastSAM region, as the seed does it, except where a region
holds two materials.

The seed averages SegFormer's distributions over each mask. A mask that spans two objects (a floor mask that
takes in a mat lying on it) then gives the smaller one the larger one's class. ``class_regions`` splits a
region by the per-pixel top class wherever a class holds at least ``MIN_CLASS_SHARE`` of the region; smaller
shares are the classifier's scattered errors and are averaged away into the region's dominant class. The
share was chosen on held-out random scenes and rooms (``random-room:70001-70006``, ``random:7001-7004``,
6 frames each): mIoU 0.913 without averaging, 0.937 averaging whole masks, 0.953 with the split at 0.1
(0.941 at 0.03, 0.947 at 0.2).
"""
from __future__ import annotations

import numpy as np

from segmentation.fastsam import Instances, box_slices


def mask_regions(masks: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """H×W int32 region index: each pixel goes to the smallest of the (N, H, W) bool masks that contains it,
    so that nested masks (a box on a table) keep their own region; -1 where no mask does. ``boxes`` (N, 4) xyxy
    bound the masks (mask pixels outside their box are ignored), so the work is over the boxes only."""
    regions = np.full(masks.shape[1:], -1, dtype=np.int32)
    slices = box_slices(boxes, *masks.shape[1:])
    areas = [int(np.count_nonzero(m[s])) for m, s in zip(masks, slices)]
    for i in np.argsort(areas, kind="stable")[::-1]:
        regions[slices[i]][masks[i][slices[i]]] = i
    return regions


MIN_CLASS_SHARE = 0.1
"""A class that is the top class of at least this share of a region's pixels keeps a region of its own."""


def class_regions(regions: np.ndarray, top: np.ndarray, k: int, share: float = MIN_CLASS_SHARE) -> np.ndarray:
    """``regions`` (H×W, -1 = none) split by the per-pixel top class ``top`` (H×W, < k): pixels of a class that
    holds at least ``share`` of their region form a region of their own, the others join the region's dominant
    class. Returns H×W int32 region indices (-1 where ``regions`` is)."""
    r, t = regions.ravel(), top.ravel().astype(np.int64)
    n = int(r.max()) + 1
    if n == 0:
        return regions
    inside = r >= 0
    counts = np.bincount(r[inside] * k + t[inside], minlength=n * k).reshape(n, k)
    dominant = counts.argmax(axis=1)
    kept = counts >= share * counts.sum(axis=1, keepdims=True)
    kept[np.arange(n), dominant] = True
    r0 = np.maximum(r, 0)
    key = r0 * k + np.where(kept[r0, t], t, dominant[r0])
    present = np.zeros(n * k, dtype=bool)
    present[key[inside]] = True
    index = (np.cumsum(present) - 1).astype(np.int32)  # the keys in use, numbered in order
    return np.where(inside, index[key], -1).reshape(regions.shape).astype(np.int32)


def split_by_class(instances: Instances, top: np.ndarray, k: int, share: float = MIN_CLASS_SHARE) -> Instances:
    """Each mask cut by the per-pixel top class ``top`` (H×W, < k) by ``class_regions``: a class
    that holds at least ``share`` of the mask's pixels keeps a mask of its own (its box the part's, its score
    the mask's), the mask's other pixels join its dominant class. A mask over a wooden table top and the
    flooring around it is two objects to the classifier; on the choosing scenes (``random-room:70001-70006``,
    ``random:7001-7004``, 8 frames each) objects matched at IoU 0.7 went from 403 to 421 of 465 (416 at a
    share of 0.25). A mask that is cut gives way to its parts, largest first, in its place."""
    boxes, scores, masks = [], [], []
    h, w = instances.masks.shape[1:] if len(instances) else top.shape
    for i, (rows, cols) in enumerate(box_slices(instances.boxes, h, w)):
        parts = class_regions(np.where(instances.masks[i, rows, cols], 0, -1).astype(np.int32), top[rows, cols],
                              k, share)
        n = int(parts.max(initial=-1)) + 1
        if n <= 1:
            boxes.append(instances.boxes[i])
            scores.append(instances.scores[i])
            masks.append(instances.masks[i])
            continue
        for j in np.argsort(-np.bincount(parts[parts >= 0], minlength=n), kind="stable"):
            part = parts == j
            ys, xs = np.nonzero(part)
            full = np.zeros((h, w), dtype=bool)
            full[rows, cols] = part
            boxes.append(np.array([cols.start + xs.min(), rows.start + ys.min(), cols.start + xs.max() + 1,
                                   rows.start + ys.max() + 1], dtype=instances.boxes.dtype))
            scores.append(instances.scores[i])
            masks.append(full)
    if len(masks) == len(instances):
        return instances
    return Instances(np.stack(boxes), np.asarray(scores, dtype=instances.scores.dtype), np.stack(masks))


def average_in_regions(probs: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """H×W×k probabilities with every region (``regions`` >= 0) set to the mean of its pixels' distributions;
    pixels in no region (-1) keep their own. Pixels are sorted by region (a radix sort on 16-bit ids) so that
    each region's sum is one contiguous reduction; slot n collects the pixels in no region."""
    h, w, k = probs.shape
    flat = probs.reshape(-1, k)
    n = int(regions.max()) + 1
    if n == 0:
        return probs
    slot = np.where(regions.ravel() >= 0, regions.ravel(), n).astype(np.int16 if n < 2 ** 15 - 1 else np.int32)
    counts = np.bincount(slot, minlength=n + 1)
    nonempty = np.flatnonzero(counts)
    means = np.zeros((n + 1, k), dtype=np.float32)
    sums = np.add.reduceat(flat[np.argsort(slot, kind="stable")], (np.cumsum(counts) - counts)[nonempty], axis=0)
    means[nonempty] = sums / sums.sum(axis=1, keepdims=True)  # = sums / counts, exactly normalised
    out = means[slot]
    outside = np.flatnonzero(slot == n)
    out[outside] = flat[outside]
    return out.reshape(h, w, k)
