"""Segments that meet along a seam merge, once the planes have settled them (``fusion.planes.settle_segments``
calls ``merge_along_seams`` last).

The mask model cuts some objects in two the same way in most frames (a board's far end, a cone's lower
half), and then the association (``fusion.segments``: masks that keep overlapping merge) keeps two segments,
each taking its own drags: three drags no longer speak for the whole object. Two segments of one object meet
along a seam as long as the object's girth there; two objects that touch meet along a contact much shorter
than either (a box beside a box, a cone leaning on a crate), and an object meets the floor it stands on along
its whole base. So two segments merge (the segment table's union-find, ``Segments.merge``: no voxel is
rewritten) when

- their main looks are one: touch takes a segment to share one material, as the mask votes' merge does
  (``fusion.segments.looks_alike``);
- they meet along a seam: at least ``SEAM`` 26-neighbour pairs of their surface voxels per square root of
  the smaller one's surface voxels (a length over the square root of an area; rule 1 of ``fusion.planes``
  joins a part of a floor's segment to another by the same measure);
- where one is planar (a segment ``settle_segments`` fitted a plane to), the other lies on its plane (the
  median of its voxels' heights within ``COPLANAR`` voxels): a floor's two pieces, a board's two halves
  merge; a mat, a board or a camouflaged slab lying on the floor, whose seam with it is its whole underside,
  does not.

On the development maps (``random:1200-1219``, the pairs from seed 16000; never the bench's), the segments
that met along a seam of at least ``SEAM`` were pieces of one object but for pairs of which one was planar and
the other stood a voxel or more off its plane; merging them: ice seen as flooring 19 -> 20 of 24 (a board in two
pieces, 6 drags -> 3), wood 20 of 23, the maps within the drags' noise (kept 282 -> 284 of 288, corrected 22 of
66, spill 0.58 -> 0.51%). On the room's 1.6 M surface voxels the seams take 0.12 s (0.24 s before only the
blocks where two segments meet were read).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

SEAM = 10.0
"""Touching voxel pairs per square root of the smaller segment's voxels from which two segments meet along a
seam (development maps: the two halves of one object 25-86, another object touching 0.5-4)."""
COPLANAR = 0.5
"""Voxels: the median height above a planar segment's plane within which another segment lies on it (a
board 1.6 cm thick on the floor of a development map lay at 1.6-1.9 voxels, a mat at 1.0)."""


NEIGHBOURS = np.array([o for o in np.ndindex(3, 3, 3) if o != (1, 1, 1)], dtype=np.int64) - 1
"""The 26 offsets of a voxel's neighbours; the last 13 come after it (``STEPS``)."""
STEPS = NEIGHBOURS[13:]


class VoxelIndex:
    """Neighbour look-ups among surface voxels (n, 3) (their grid ``rows``), the 26 or any other offsets:
    compiled through the map's block table (``fusion.kernels.voxel_neighbours``; the room's 1.6 M: the index
    0.02 s, all seams 0.12 s); by a sort of the voxels' codes where the map is not on the CPU or its block table
    is too large (the reference: 0.15 s to sort, 2.2-3.0 s for the seams on the room)."""

    def __init__(self, smap: "SemanticMap", vox: np.ndarray, rows: np.ndarray, compiled: bool = True) -> None:
        from fusion.query import compiles

        self.vox = np.ascontiguousarray(vox, dtype=np.int64)
        table = smap.block_table() if compiled and compiles(smap) and len(rows) else None
        if table is not None:
            self.table, self.low, self.dims = table
            self.rows = np.ascontiguousarray(rows, dtype=np.int64)
            self.slot = np.full(int(rows.max()) + 1, -1, dtype=np.int32)
            self.slot[rows] = np.arange(len(rows), dtype=np.int32)
            self.res = smap.settings.block_resolution
            keys, buf = smap.active_blocks()
            self.coords = np.zeros((int(buf.max()) + 1, 3), dtype=np.int64)
            self.coords[buf] = keys
            return
        self.table = None
        self.lo = self.vox.min(axis=0) - 1 if len(vox) else np.zeros(3, dtype=np.int64)
        self.span = (self.vox.max(axis=0) + 2 - self.lo) if len(vox) else np.ones(3, dtype=np.int64)
        code = self._code(self.vox)
        self.order = np.argsort(code)  # codes are unique
        self.code = code[self.order]

    def _code(self, v: np.ndarray) -> np.ndarray:
        v = v - self.lo
        return (v[..., 0] * self.span[1] + v[..., 1]) * self.span[2] + v[..., 2]

    def _pairs(self, a: np.ndarray, offsets: np.ndarray, label: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if self.table is not None:
            from fusion import kernels

            none = np.zeros(1, dtype=np.int64)
            return kernels.voxel_neighbours(self.vox, self.rows, np.ascontiguousarray(a, dtype=np.int64), offsets,
                                            self.table, self.low, self.dims, self.res, self.slot,
                                            none if label is None else label, label is not None)
        v = self.vox[a][:, None, :] + offsets[None]
        q = self._code(v)
        at = np.minimum(np.searchsorted(self.code, q), len(self.code) - 1)
        hit = (self.code[at] == q) & np.all((v >= self.lo) & (v < self.lo + self.span), axis=2)  # no wrapping
        i, j = np.repeat(np.arange(len(a)), len(offsets))[hit.ravel()], self.order[at[hit]]
        if label is not None:
            keep = label[a[i]] != label[j]
            i, j = i[keep], j[keep]
        return i, j

    def neighbours(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(i, j): the pairs of voxels ``a[i]`` and ``j`` (indices) that are 26-neighbours, by ``a`` then offset."""
        return self._pairs(a, NEIGHBOURS, None)

    def beside_other(self, label: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """(n,) whether each voxel has a voxel of another ``label`` (n,) at one of ``offsets`` (m, 3) from it."""
        label = np.ascontiguousarray(label, dtype=np.int64)
        i, _ = self._pairs(np.arange(len(label)), np.ascontiguousarray(offsets, dtype=np.int64), label)
        out = np.zeros(len(label), dtype=bool)
        out[i] = True
        return out

    def seam_lengths(self, segment: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a, b, n): the pairs of segments a < b (as ``segment`` (n,) gives them per voxel) whose voxels are
        26-neighbours, and how many such voxel pairs each has."""
        segment = np.ascontiguousarray(segment, dtype=np.int64)
        if not len(segment):
            return segment[:0], segment[:0], segment[:0]
        a = np.arange(len(segment))
        if self.table is not None:  # only the voxels of blocks where two segments meet (the room's: 46%)
            from fusion import kernels

            r3 = self.res ** 3
            mixed = kernels.mixed_blocks(self.rows, segment, r3, self.coords, self.table, self.low, self.dims)
            a = a[mixed[self.rows // r3]]
        i, j = self._pairs(a, STEPS, segment)
        i = a[i]
        x, y = segment[i], segment[j]
        n = int(segment.max()) + 1
        key, count = np.unique(np.minimum(x, y) * n + np.maximum(x, y), return_counts=True)
        a, b = np.divmod(key, n)
        return a, b, count


def merge_along_seams(smap: "SemanticMap", index: VoxelIndex, segment: np.ndarray, ids: np.ndarray,
                      main: np.ndarray, heights: dict[int, Callable[[np.ndarray], np.ndarray]]) -> int:
    """Merge the segments that meet along a seam (see the module docstring), in the map's segment table;
    returns the merges made. ``segment`` (m,): each of ``index``'s voxels' segment as an index into ``ids`` (the
    segments' ids); ``main``: each segment's main look; ``heights[p](i)``: the heights (voxels) of voxels ``i``
    above the plane of the planar segment ``p``."""
    a, b, count = index.seam_lengths(segment)
    if not len(a):
        return 0
    size = np.bincount(segment, minlength=len(ids))
    long = (main[a] == main[b]) & (count >= SEAM * np.sqrt(np.minimum(size[a], size[b])))
    merged = 0
    for x, y in zip(a[long].tolist(), b[long].tolist()):
        if all(np.median(np.abs(heights[p](np.flatnonzero(segment == q)))) <= COPLANAR
               for p, q in ((x, y), (y, x)) if p in heights):
            smap.segments.merge(int(ids[x]), int(ids[y]))
            merged += 1
    return merged
