"""Ground truth for a mesh from a recording's own label images, and label accuracy against it.

A vertex takes the label (and instance) of the first kept view that sees it: it projects inside the image and
its depth agrees with that frame's depth within ``tolerance``. Works for any sequence with ``labels/`` images,
synthetic or recorded, without a scene model.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion.query import kernels

UNKNOWN = 255
CHUNK = 1 << 18
"""Vertices projected at a time by ``GroundTruthViews.vertex_truth``."""


@dataclass
class GroundTruthViews:
    """The label (and instance) images of some frames with their poses, kept while a sequence is processed."""

    K: np.ndarray
    keep_every: int = 2
    poses: list[np.ndarray] = field(default_factory=list)
    depths: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    instances: list[np.ndarray | None] = field(default_factory=list)

    def add(self, index: int, T_wc: np.ndarray, depth: np.ndarray, labels: np.ndarray | None,
            instances: np.ndarray | None) -> None:
        """Keep frame ``index`` if it has labels and falls on the ``keep_every`` stride."""
        if labels is None or index % self.keep_every:
            return
        self.poses.append(np.asarray(T_wc, dtype=np.float64))
        self.depths.append(depth.astype(np.float16))
        self.labels.append(labels)
        self.instances.append(instances)

    def __len__(self) -> int:
        return len(self.poses)

    def vertex_truth(self, vertices: np.ndarray, tolerance: float,
                     compiled: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(label (V,) uint8, 255 = unseen; instance (V,) int64, 0 = unknown) for world vertices: compiled, a
        view at a time over all of them (``fusion.kernels.view_truth``; the room mesh's 1.4 M vertices took
        2.4 s in numpy), or by the numpy reference ``CHUNK`` vertices at a time (a room mesh's float64
        temporaries were 150 MB at the export's peak), which ``compiled=False`` forces. The two agree but
        where a vertex projects within rounding of a pixel's edge or of the tolerance (their sums run in
        different orders)."""
        vertices = np.asarray(vertices)
        label = np.full(len(vertices), UNKNOWN, dtype=np.uint8)
        inst = np.zeros(len(vertices), dtype=np.int64)
        if compiled and kernels is not None:
            todo = np.ones(len(vertices), dtype=bool)
            none = np.zeros((0, 0), dtype=np.int64)
            for T, depth, lab, ins in zip(self.poses, self.depths, self.labels, self.instances):
                kernels.view_truth(vertices, todo, T, self.K, depth.astype(np.float32), lab,
                                   none if ins is None else ins, tolerance, UNKNOWN, label, inst)
            return label, inst
        for s in range(0, len(vertices), CHUNK):
            label[s:s + CHUNK], inst[s:s + CHUNK] = self._truth(vertices[s:s + CHUNK], tolerance)
        return label, inst

    def _truth(self, vertices: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(vertices, dtype=np.float64)
        label = np.full(len(v), UNKNOWN, dtype=np.uint8)
        inst = np.zeros(len(v), dtype=np.int64)
        todo = np.ones(len(v), dtype=bool)
        for T, depth, lab, ins in zip(self.poses, self.depths, self.labels, self.instances):
            idx = np.flatnonzero(todo)
            if not len(idx):
                break
            h, w = lab.shape
            pc = (v[idx] - T[:3, 3]) @ T[:3, :3]
            z = pc[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.rint(self.K[0, 0] * pc[:, 0] / z + self.K[0, 2])
                r = np.rint(self.K[1, 1] * pc[:, 1] / z + self.K[1, 2])
            inside = (z > 0) & (u >= 0) & (u < w) & (r >= 0) & (r < h)
            sel = idx[inside]
            ui, ri = u[inside].astype(np.int64), r[inside].astype(np.int64)
            d = depth[ri, ui].astype(np.float64)
            seen = (d > 0) & (np.abs(d - z[inside]) < tolerance) & (lab[ri, ui] != UNKNOWN)
            label[sel[seen]] = lab[ri[seen], ui[seen]]
            if ins is not None:
                inst[sel[seen]] = ins[ri[seen], ui[seen]]
            todo[sel[seen]] = False
        return label, inst


def label_accuracy(predicted: np.ndarray, truth: np.ndarray) -> float | None:
    """Share of vertices with known truth whose predicted label equals it (None if none is known)."""
    known = truth != UNKNOWN
    return float(np.mean(predicted[known] == truth[known])) if known.any() else None
