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

from segmentation import kernels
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
    class (the first of equal counts). Returns H×W int32 region indices (-1 where ``regions`` is), numbered by
    (region, class) in order (compiled: ``segmentation.kernels.class_regions``)."""
    return kernels.class_regions(np.asarray(regions, dtype=np.int32), np.asarray(top, dtype=np.int64), int(k),
                                 float(share))


def split_by_class(instances: Instances, top: np.ndarray, k: int, share: float = MIN_CLASS_SHARE) -> Instances:
    """Each mask cut by the per-pixel top class ``top`` (H×W, < k) by ``class_regions``: a class
    that holds at least ``share`` of the mask's pixels keeps a mask of its own (its box the part's, its score
    the mask's), the mask's other pixels join its dominant class. A mask over a wooden table top and the
    flooring around it is two objects to the classifier; on the choosing scenes (``random-room:70001-70006``,
    ``random:7001-7004``, 8 frames each) objects matched at IoU 0.7 went from 403 to 421 of 465 (416 at a
    share of 0.25). A mask that is cut gives way to its parts, largest first, in its place (compiled, a mask
    read in place: ``segmentation.kernels.mask_parts``)."""
    top = np.asarray(top, dtype=np.int64)
    boxes, scores, masks = [], [], []
    h, w = instances.masks.shape[1:] if len(instances) else top.shape
    for i, (rows, cols) in enumerate(box_slices(instances.boxes, h, w)):
        parts, n = kernels.mask_parts(instances.masks[i], top, rows.start, rows.stop, cols.start, cols.stop, k,
                                      float(share))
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
    """H×W×k float32 probabilities with every region (``regions`` >= 0) set to the mean of its pixels'
    distributions; pixels in no region (-1) keep their own (compiled: ``segmentation.kernels.region_means``)."""
    return kernels.region_means(np.asarray(probs, dtype=np.float32), np.asarray(regions, dtype=np.int32))
