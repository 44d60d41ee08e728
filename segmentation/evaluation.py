"""Scoring segmentation against the synthetic scenes' ground truth: confusion matrices, mIoU, camouflage.

``heldout_scores`` runs a segmenter on frames of ``random:SEED`` scenes and scores the SegFormer-only and the
mask-averaged predictions over the pixels of non-camouflaged surfaces (a camouflaged object is excluded: its
label is its true material, which no appearance model can see). ``camouflage_scores`` measures, on the named
scenes, how much of each camouflaged object comes out as the material it imitates. ``scene_scores`` scores one
scene whole (a camouflaged object counted as its look-alike) with the mask model's instance matching.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from scenes import Sequence, make_scene
from segmentation.segmenter import Segmenter

NO_LABEL = 255
HELDOUT_SEEDS = tuple(range(90001, 90009))
"""Random-scene seeds for evaluation; training draws its scenes from ``scenes.training_frames`` instead."""


def confusion(pred: np.ndarray, truth: np.ndarray, k: int, valid: np.ndarray | None = None) -> np.ndarray:
    """(k, k) int64 pixel counts, rows the true class and columns the predicted one, over pixels whose truth
    is a class (< k) and, if given, where ``valid``."""
    keep = truth < k if valid is None else (truth < k) & valid
    return np.bincount(truth[keep].astype(np.int64) * k + pred[keep], minlength=k * k).reshape(k, k)


def class_iou(conf: np.ndarray) -> np.ndarray:
    """(k,) intersection over union per class; NaN for classes neither present nor predicted."""
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(axis=0) + conf.sum(axis=1) - tp
    return np.divide(tp, union, out=np.full(len(tp), np.nan), where=union > 0)


def mean_iou(conf: np.ndarray) -> float:
    """Mean IoU over the classes present in the ground truth. (A class that is only predicted still lowers
    the IoU of the classes it took pixels from; it just has no IoU of its own to average, which on a few
    frames would otherwise turn a handful of stray pixels into a zero.)"""
    present = conf.sum(axis=1) > 0
    return float(class_iou(conf)[present].mean()) if present.any() else float("nan")


@dataclass(frozen=True)
class MaskQuality:
    """How predicted masks match ground-truth instances: for each instance (of at least ``min_pixels``) the
    best IoU of any predicted mask with it, and for each predicted mask its purity, the largest share of its
    pixels that lies on one instance (or on no surface)."""

    best_iou: np.ndarray
    purity: np.ndarray


def _overlaps(masks: np.ndarray, instances: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel intersections (N, G) of N predicted masks with the instance ids 0..G-1, the instances' areas (G,)
    and their IoUs (N, G)."""
    ids = instances.astype(np.int64).ravel()
    g = int(ids.max()) + 1
    inter = np.stack([np.bincount(ids[m.ravel()], minlength=g) for m in masks]) if len(masks) else \
        np.zeros((0, g), np.int64)
    gt_area = np.bincount(ids, minlength=g)
    union = inter.sum(axis=1)[:, None] + gt_area[None, :] - inter
    return inter, gt_area, np.divide(inter, union, out=np.zeros(inter.shape), where=union > 0)


def mask_quality(masks: np.ndarray, instances: np.ndarray, min_pixels: int = 100) -> MaskQuality:
    """Compare (N, H, W) bool predicted masks with an H×W ground-truth instance map (0: no surface)."""
    inter, gt_area, iou = _overlaps(masks, instances)
    pred_area = inter.sum(axis=1)
    big = np.flatnonzero(gt_area >= min_pixels)
    big = big[big > 0]
    best = iou[:, big].max(axis=0) if len(masks) else np.zeros(len(big))
    purity = inter.max(axis=1) / np.maximum(pred_area, 1)
    return MaskQuality(best, purity[pred_area > 0])


@dataclass(frozen=True)
class InstanceMatching:
    """Ground-truth objects (of at least ``min_pixels`` in a frame, counted per frame), how many of them one
    predicted mask matches with IoU >= ``iou``, and how many share a mask with another object (the mask that
    covers most of the object also covers at least half of another one)."""

    objects: int
    matched: int
    shared: int

    def __add__(self, other: InstanceMatching) -> InstanceMatching:
        return InstanceMatching(self.objects + other.objects, self.matched + other.matched,
                                self.shared + other.shared)

    @property
    def matched_share(self) -> float:
        return self.matched / max(self.objects, 1)

    @property
    def shared_share(self) -> float:
        return self.shared / max(self.objects, 1)


MATCH_IOU = 0.7
"""IoU at which a predicted mask counts as matching a ground-truth object (the segments issue's measure)."""


def instance_matching(masks: np.ndarray, instances: np.ndarray, min_pixels: int = 100,
                      iou: float = MATCH_IOU) -> InstanceMatching:
    """Match (N, H, W) bool predicted masks to an H×W ground-truth instance map (0: no surface)."""
    inter, gt_area, ious = _overlaps(masks, instances)
    objects = np.flatnonzero(gt_area >= min_pixels)
    objects = objects[objects > 0]
    if not len(masks) or not len(objects):
        return InstanceMatching(len(objects), 0, 0)
    matched = int((ious[:, objects].max(axis=0) >= iou).sum())
    holds_half = inter[:, objects] >= 0.5 * gt_area[objects]  # (N, objects): the mask covers half the object
    best = inter[:, objects].argmax(axis=0)
    shared = int(sum(holds_half[b, j] and holds_half[b].sum() > 1 for j, b in enumerate(best)))
    return InstanceMatching(len(objects), matched, shared)


@dataclass(frozen=True)
class PipelineConfusions:
    """Confusion matrices of the SegFormer-only and the mask-averaged predictions, and their mIoUs."""

    segformer: np.ndarray
    fused: np.ndarray

    @property
    def miou_segformer(self) -> float:
        return mean_iou(self.segformer)

    @property
    def miou_fused(self) -> float:
        return mean_iou(self.fused)


@dataclass(frozen=True)
class HeldoutScores(PipelineConfusions):
    """The confusions on held-out frames, the quality of the masks (over all frames) and the frame count."""

    masks: MaskQuality
    frames: int


def camouflaged_ids(seq: Sequence) -> list[int]:
    """Instance ids of the objects of a synthetic sequence that wear another material's look."""
    return [i for i, o in zip(seq.scene.instance_ids, seq.scene.objects) if o.look != o.material]


def heldout_scores(segmenter: Segmenter, seeds: Iterable[int] = HELDOUT_SEEDS, frames_per_scene: int = 2,
                   width: int = 320, height: int = 240) -> HeldoutScores:
    """Score ``segmenter`` on ``frames_per_scene`` frames of each ``random:SEED`` scene (see the module doc)."""
    k = segmenter.k
    seg_conf, fused_conf, n = np.zeros((k, k), np.int64), np.zeros((k, k), np.int64), 0
    quality = []
    for seed in seeds:
        seq = make_scene(f"random:{seed}", frames=frames_per_scene, width=width, height=height, seed=seed)
        camo = camouflaged_ids(seq)
        for frame in seq.frames:
            parts = segmenter.predict_parts(frame.color)
            valid = ~np.isin(frame.instances, camo)
            seg_conf += confusion(parts.class_probs.argmax(axis=2), frame.labels, k, valid)
            fused_conf += confusion(parts.probs.argmax(axis=2), frame.labels, k, valid)
            quality.append(mask_quality(parts.instances.masks, frame.instances))
            n += 1
    masks = MaskQuality(np.concatenate([q.best_iou for q in quality]), np.concatenate([q.purity for q in quality]))
    return HeldoutScores(seg_conf, fused_conf, masks, n)


@dataclass(frozen=True)
class CamouflageScore:
    """For one camouflaged object of a named scene: its true and apparent material and the fraction of its
    visible pixels (over all frames) predicted as each."""

    scene: str
    name: str
    material: str
    looks_like: str
    as_look: float
    as_material: float
    pixels: int


def camouflage_scores(segmenter: Segmenter, scene: str, frames: int = 3, width: int = 320,
                      height: int = 240) -> list[CamouflageScore]:
    """Score every camouflaged object of the named ``scene`` on ``frames`` frames of its trajectory."""
    seq = make_scene(scene, frames=frames, width=width, height=height)
    lib = segmenter.library
    ids = camouflaged_ids(seq)
    counts = {i: np.zeros(lib.k, np.int64) for i in ids}
    for frame in seq.frames:
        pred = segmenter.predict(frame.color).argmax(axis=2)
        for i in ids:
            counts[i] += np.bincount(pred[frame.instances == i], minlength=lib.k)
    out = []
    for i in ids:
        obj, c = seq.scene.objects[i - 1], counts[i]
        total = max(int(c.sum()), 1)
        out.append(CamouflageScore(scene, obj.name, obj.material, obj.look, c[lib.index(obj.look)] / total,
                                   c[lib.index(obj.material)] / total, int(c.sum())))
    return out


@dataclass(frozen=True)
class SceneScores(PipelineConfusions):
    """Scores of a segmenter on frames of one synthetic scene, a camouflaged object counted as the material
    it imitates: the pipeline's confusions and the mask model's instance matching, of every object
    (``instances``) and of the objects not camouflaged (``instances_seen``: one that looks like what it lies
    on, as the ice scene's patch, has no edge in the image to be cut at)."""

    scene: str
    instances: InstanceMatching
    instances_seen: InstanceMatching
    frames: int


def apparent_labels(seq: Sequence, labels: np.ndarray, instances: np.ndarray) -> np.ndarray:
    """``labels`` with each camouflaged object's pixels relabelled as the material it looks like."""
    out = labels.copy()
    for i, obj in zip(seq.scene.instance_ids, seq.scene.objects):
        if obj.look != obj.material:
            out[instances == i] = seq.scene.library.index(obj.look)
    return out


def scene_scores(segmenter: Segmenter, scene: str, frames: int = 8, width: int = 320,
                 height: int = 240) -> SceneScores:
    """Score ``segmenter`` on ``frames`` frames spread over the trajectory of ``scene`` (a named scene or
    ``random:SEED`` / ``random-room:SEED``)."""
    seq = make_scene(scene, frames=frames, width=width, height=height)
    k = segmenter.k
    seg_conf, fused_conf = np.zeros((k, k), np.int64), np.zeros((k, k), np.int64)
    matching = seen = InstanceMatching(0, 0, 0)
    camouflaged = np.array(camouflaged_ids(seq), dtype=np.int64)
    for frame in seq.frames:
        parts = segmenter.predict_parts(frame.color)
        truth = apparent_labels(seq, frame.labels, frame.instances)
        seg_conf += confusion(parts.class_probs.argmax(axis=2), truth, k)
        fused_conf += confusion(parts.probs.argmax(axis=2), truth, k)
        matching += instance_matching(parts.instances.masks, frame.instances)
        seen += instance_matching(parts.instances.masks,
                                  np.where(np.isin(frame.instances, camouflaged), 0, frame.instances))
    return SceneScores(seg_conf, fused_conf, scene=scene, instances=matching, instances_seen=seen,
                       frames=len(seq.frames))
