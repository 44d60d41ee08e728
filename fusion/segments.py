"""Segments in the map: the mask stage's instances fused into persistent segments, and touch evidence kept
per segment, apart from vision's capped Dirichlet.

Association follows Voxblox++ (Grinvald et al., "Volumetric Instance-Aware Semantic Mapping and 3D Object
Discovery", RA-L 2019) in spirit: every voxel carries a segment id and a confidence (grid attribute
``segment``); each frame's instance masks reach voxels through the semantic update's pixel samples; a mask is
given the segment most of its already-labelled voxels carry when that is at least ``MATCH_SHARE`` of them,
else a new segment; a mask that covers ``MERGE_SHARE`` of the voxels in view of both its segment and a
second one votes for merging the two, and ``MERGE_VOTES`` votes merge them (a union-find ``parent`` table,
so no voxel is rewritten) if vision sees the two as one class (``looks_alike``). Each voxel's label then
follows ``fuse_label``: the same id raises its confidence, another lowers it, and at zero the voxel takes the
new id.

Touch: each drag is a record (its segment, the class vision sees at the contact, contact point, radius and
per-class log evidence, from ``inference.touch``). A touched surface is a segment's voxels that vision sees
as the contact's class (a segment from an undersegmenting mask can span objects of different looks; the
drag speaks for the part that looks like what it touched). A surface whose drags agree
(``inference.touch.agreement``) gives every voxel of it its drags' evidence together
(``inference.touch.surface_log_evidence``: they share the surface's level); a surface whose drags
disagree, and voxels of no segment, get the evidence of the drags within their contact radius only (local).
``Segments.posterior`` combines it with vision where it reaches (``inference.touch.segment_posterior``),
for ``fusion.query``, the probe and the summary.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from inference.dirichlet import class_probabilities
from inference.touch import DISAGREE, TouchModel, agreement, segment_posterior, surface_log_evidence

try:
    from fusion import kernels
except ImportError:  # pragma: no cover - numba is a dependency; without it numpy counts
    kernels = None

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

MATCH_SHARE = 0.3
"""A mask takes the existing segment that holds the most of its already-labelled voxels when that is at least
this share of them. At 0.5, a mask model that cuts one surface differently every frame (masks over parts of
three segments, none holding half) started a new segment with each such mask: the board scene at 640x480
with full-size masks ended in 47 segments, the grass floor in some 40 pieces, each taking its own drags;
at 0.3, 4 (one per object), and on 12 development maps (``random:`` 1100-1107, 5102, 5136, 5266, 5422, none
a bench scene) correctly seen objects kept 57/60 against 55/60, spill 1.1% against 8.4%, corrected 4/16
both."""
MERGE_SHARE = 0.5
"""A mask that covers this share of the voxels in view of each of two segments votes to merge them (a mask
that only spills onto a neighbour covers a sliver of it)."""
MERGE_VOTES = 5
"""Votes (frames) after which two segments are merged."""
MAX_CONFIDENCE = 10.0
"""Cap of a voxel's label confidence, so a label seen long ago can still be replaced."""
MIN_VOXELS = 5
"""A frame's mask reaching fewer voxels than this starts no segment."""


LOOKS = 256
"""Surface keys: segment * LOOKS + the vision class (k <= 255)."""


def surface_key(segment: np.ndarray, look: np.ndarray) -> np.ndarray:
    """The surface a voxel belongs to for touch: its segment and the class vision sees there (0: no segment)."""
    segment = np.asarray(segment, dtype=np.int64)
    return np.where(segment > 0, segment * LOOKS + np.asarray(look, dtype=np.int64), 0)


def looks_alike(tally: np.ndarray) -> bool:
    """Whether two segments that masks vote to merge look like one class: ``tally`` (2, k) counts the classes
    vision sees (each voxel's most likely one) at the voxels of each segment in view in the frames that voted;
    their most common classes must be one. Touch takes a segment to share one material, and a mask model
    that misses an object in a few frames gives its voxels to the mask of what it stands on, whose votes would
    otherwise merge the object into it (two of ten ice objects seen as flooring on development maps, each
    then left with one of its floor's three drags). Summed over the voting frames, not per frame: a frame that
    sees a sliver of a segment (one voxel, or the rim where the floor's look bleeds onto it) says little."""
    return bool(tally[0].argmax() == tally[1].argmax())


def fuse_label(stored: np.ndarray, confidence: np.ndarray, new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The label-fusion rule per voxel: (id, confidence) after a frame labels it ``new``. The same id (or
    none yet) raises the confidence by one (up to ``MAX_CONFIDENCE``); another lowers it by one, and where it
    reaches zero the voxel takes ``new`` with confidence one."""
    same = (stored == new) | (stored == 0)
    conf = np.where(same, np.minimum(confidence + 1.0, MAX_CONFIDENCE), confidence - 1.0)
    switch = conf <= 0
    ids = np.where(same | switch, new, stored)
    return ids, np.where(switch, 1.0, conf)


class Segments:
    """The segment table of a map: union-find parents (id 0 = no segment), merge votes, and drag records,
    whose evidence ``model`` (the map's touch model) combines per surface."""

    def __init__(self, k: int, model: TouchModel) -> None:
        self.k = k
        self.model = model
        self.parent = np.zeros(1, dtype=np.int64)
        self.votes: dict[tuple[int, int], int] = {}
        self.vote_looks: dict[tuple[int, int], np.ndarray] = {}
        """Per pair voted for: (2, k) classes vision saw at each segment's voxels in the voting frames."""
        self.drag_segment = np.zeros(0, dtype=np.int64)
        self.drag_look = np.zeros(0, dtype=np.int64)
        self.drag_point = np.zeros((0, 3))
        self.drag_radius = np.zeros(0)
        self.drag_log_z = np.zeros((0, k))
        self.drag_prior = np.zeros((0, k))
        """Each drag's segment prior (the mean vision belief of its segment when it was made)."""
        self.drag_mean = np.zeros(0)
        """Each drag's mean friction (NaN: a drag loaded from a map saved before it was kept)."""
        self.drag_n = np.zeros(0, dtype=np.int64)
        """Each drag's number of samples."""

    # -- identity ------------------------------------------------------------------------------------------

    @property
    def count(self) -> int:
        """Segment ids handed out (1..count)."""
        return len(self.parent) - 1

    def new_ids(self, n: int) -> np.ndarray:
        start = len(self.parent)
        self.parent = np.concatenate([self.parent, np.arange(start, start + n, dtype=np.int64)])
        return np.arange(start, start + n, dtype=np.int64)

    def resolve(self, ids: np.ndarray) -> np.ndarray:
        """The root segment of each id (merged segments share one)."""
        ids = np.asarray(ids, dtype=np.int64)
        while True:
            up = self.parent[ids]
            if np.array_equal(up, ids):
                return ids
            ids = up

    def merge(self, a: int, b: int) -> None:
        ra, rb = (int(x) for x in self.resolve(np.array([a, b])))
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)

    # -- association ---------------------------------------------------------------------------------------

    def associate(self, instance: np.ndarray, segment: np.ndarray,
                  look: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[int, int]:
        """Frame instance id -> segment id, for voxels' frame instances (n,) and their current root
        segments (n,; 0 = none); new segments are allocated and merge votes counted. ``look(i)``: the class
        vision sees at the voxels of indices ``i``, asked for those of the two segments of a vote; without
        it, looks are not compared."""
        out: dict[int, int] = {}
        seen_as: dict[int, np.ndarray] = {}  # per segment of a vote: the classes vision sees at its voxels in view
        ids, total, pairs, overlap, in_view = _overlaps(instance, segment)
        for m, n in zip(ids.tolist(), total.tolist()):
            sel = pairs[0] == m
            segs, counts = pairs[1][sel], overlap[sel]
            seen = int(counts.sum())
            if seen and counts.max() >= MATCH_SHARE * seen:
                order = np.argsort(-counts, kind="stable")
                best = int(segs[order[0]])
                out[m] = best
                if counts[order[0]] < MERGE_SHARE * in_view[best]:
                    continue
                for s, c in zip(segs[order[1:]].tolist(), counts[order[1:]].tolist()):
                    if c >= MERGE_SHARE * in_view[s]:
                        key = (min(best, s), max(best, s))
                        self.votes[key] = self.votes.get(key, 0) + 1
                        if look is not None:
                            tally = self.vote_looks.setdefault(key, np.zeros((2, self.k), dtype=np.int64))
                            for side, seg_id in enumerate(key):
                                if seg_id not in seen_as:
                                    seen_as[seg_id] = np.bincount(look(np.flatnonzero(segment == seg_id)),
                                                                  minlength=self.k)
                                tally[side] += seen_as[seg_id]
                        alike = look is None or looks_alike(self.vote_looks[key])
                        if self.votes[key] >= MERGE_VOTES and alike:
                            self.merge(*key)
            elif n >= MIN_VOXELS:
                out[m] = int(self.new_ids(1)[0])
        return out

    # -- touch -----------------------------------------------------------------------------------------------

    def add_drag(self, segment: int, look: int, point: np.ndarray, radius: float, log_z: np.ndarray,
                 prior: np.ndarray, mean: float, n: int) -> None:
        """Record a drag on ``segment`` where vision sees class ``look``: its evidence, the prior its agreement
        test uses, and its mean and sample count (the surface's joint evidence needs them)."""
        self.drag_segment = np.append(self.drag_segment, int(segment))
        self.drag_look = np.append(self.drag_look, int(look))
        self.drag_point = np.vstack([self.drag_point, np.asarray(point, dtype=np.float64)[None]])
        self.drag_radius = np.append(self.drag_radius, float(radius))
        self.drag_log_z = np.vstack([self.drag_log_z, np.asarray(log_z, dtype=np.float64)[None]])
        self.drag_prior = np.vstack([self.drag_prior, np.asarray(prior, dtype=np.float64)[None]])
        self.drag_mean = np.append(self.drag_mean, float(mean))
        self.drag_n = np.append(self.drag_n, int(n))

    def _drag_surfaces(self) -> np.ndarray:
        """Each drag's surface key (``surface_key`` of its root segment and look; 0 where no segment)."""
        return surface_key(self.resolve(self.drag_segment), self.drag_look)

    def drags_of(self, segment: int, look: int | None = None) -> np.ndarray:
        """Indices of the drags made on (the root of) ``segment`` (where vision sees ``look``, if given)."""
        if segment == 0 or not len(self.drag_segment):
            return np.zeros(0, dtype=np.int64)
        same = self.resolve(self.drag_segment) == self.resolve(np.array([segment]))[0]
        return np.flatnonzero(same if look is None else same & (self.drag_look == look))

    def agrees(self, segment: int, look: int | None = None) -> bool:
        """Whether the drags on the surface (``segment``, ``look``) share a class
        (``inference.touch.agreement`` >= ``DISAGREE``); with no ``look``, whether every surface's do."""
        if look is None:
            return all(self.agrees(segment, int(c)) for c in np.unique(self.drag_look[self.drags_of(segment)]))
        return self._surface(self.drags_of(segment, look))[1]

    def _surface(self, d: np.ndarray) -> tuple[np.ndarray, bool]:
        """(the evidence of drags ``d`` of one surface together (``surface_log_evidence``), whether they agree)."""
        together = surface_log_evidence(self.drag_mean[d], self.drag_n[d], self.drag_log_z[d], self.model)
        return together, len(d) <= 1 or agreement(self.drag_prior[d[0]], together, self.drag_log_z[d]) >= DISAGREE

    def surface_evidence(self) -> dict[int, np.ndarray]:
        """Surface key -> its drags' evidence together, for the surfaces whose drags agree."""
        out: dict[int, np.ndarray] = {}
        if not len(self.drag_segment):
            return out
        keys = self._drag_surfaces()
        for key in np.unique(keys[keys > 0]).tolist():
            together, agree = self._surface(np.flatnonzero(keys == key))
            if agree:
                out[key] = together
        return out

    def evidence(self, segment: np.ndarray, look: np.ndarray,
                 points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The touch evidence of voxels with root segments (n,) whose vision sees classes ``look`` (n,), at world
        points (n, 3): (rows (m,) it reaches, their summed log evidence (m, k), the vision belief each of them
        takes (m, k): its surface's (``touch_tables``) where its surface's drags agree, NaN where its own
        stays); the rest have none."""
        parts: list[tuple[np.ndarray, np.ndarray]] = []
        pooled: list[tuple[np.ndarray, np.ndarray]] = []
        if len(self.drag_segment):
            surfaces, surface_log, surface_prior, contacts, radii, contact_log = self.touch_tables()
            keys = surface_key(segment, look)
            for key, log_l, prior in zip(surfaces.tolist(), surface_log, surface_prior):
                on = np.flatnonzero(keys == key)
                parts.append((on, log_l))
                pooled.append((on, prior))
            for c, r, log_l in zip(contacts, radii, contact_log):
                slab = np.flatnonzero(np.abs(points[:, 0] - c[0]) <= r)  # one pass over x, then the few near it
                parts.append((slab[np.sum((points[slab] - c) ** 2, axis=1) <= r * r], log_l))
        if not parts:
            return np.zeros(0, dtype=np.int64), np.zeros((0, self.k)), np.zeros((0, self.k))
        rows, inverse = np.unique(np.concatenate([p[0] for p in parts]), return_inverse=True)
        log_l = np.zeros((len(rows), self.k))
        np.add.at(log_l, inverse, np.concatenate([np.broadcast_to(v, (len(r), self.k)) for r, v in parts]))
        base = np.full((len(rows), self.k), np.nan)
        for on, prior in pooled:  # a voxel has one surface
            base[np.searchsorted(rows, on)] = prior
        return rows, log_l, base

    def touch_tables(self) -> tuple[np.ndarray, ...]:
        """The touch evidence, as ``evidence`` applies it and ``fusion.kernels.point_beliefs`` takes it: the
        surface keys whose drags agree, sorted (S,), their log evidence together (S, k), the surface's vision
        belief (S, k: the mean eq. (5) belief of its voxels when it was first touched, ``drag_prior``), which
        its voxels take in place of their own, and the other drags' contacts (D, 3), radii (D,) and log
        evidence (D, k), each of which reaches only its contact."""
        whole = self.surface_evidence()
        keys = np.array(sorted(whole), dtype=np.int64)
        surfaces = self._drag_surfaces()
        local = np.array([int(key) not in whole for key in surfaces], dtype=bool)
        first = [int(np.flatnonzero(surfaces == key)[0]) for key in keys.tolist()]
        return (keys, np.array([whole[int(key)] for key in keys], dtype=np.float64).reshape(-1, self.k),
                self.drag_prior[first].astype(np.float64).reshape(-1, self.k),
                self.drag_point[local], self.drag_radius[local], self.drag_log_z[local])

    def posterior(self, p: np.ndarray, segment: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Vision beliefs ``p`` (n, k) of voxels (root segments (n,), world points (n, 3)) with the touch
        evidence applied where it reaches (``inference.touch.segment_posterior``): a voxel of a surface whose
        drags agree starts from the surface's vision belief, not its own (the surface has one class); the
        look is p's top class."""
        rows, log_l, base = self.evidence(segment, p.argmax(axis=1), points)
        if not len(rows):
            return p
        out = np.array(p, dtype=np.float64)
        start = np.where(np.isnan(base), out[rows], base)
        out[rows] = segment_posterior(start, log_l)
        return out

    # -- storage ---------------------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        votes = np.array([[a, b, n] for (a, b), n in self.votes.items()], dtype=np.int64).reshape(-1, 3)
        none = np.zeros((2, self.k), dtype=np.int64)
        looks = np.array([self.vote_looks.get(key, none) for key in self.votes], dtype=np.int64)
        return {"seg_parent": self.parent, "seg_votes": votes, "seg_vote_looks": looks.reshape(-1, 2, self.k),
                "drag_segment": self.drag_segment, "drag_look": self.drag_look,
                "drag_point": self.drag_point, "drag_radius": self.drag_radius, "drag_log_z": self.drag_log_z,
                "drag_prior": self.drag_prior, "drag_mean": self.drag_mean, "drag_n": self.drag_n}

    @classmethod
    def from_arrays(cls, k: int, arrays: dict[str, np.ndarray], model: TouchModel) -> "Segments":
        """The table ``to_arrays`` gave; without ``drag_mean`` and ``drag_n`` (maps saved before them) each
        drag's evidence counts on its own."""
        s = cls(k, model)
        s.parent = np.asarray(arrays["seg_parent"], dtype=np.int64)
        s.votes = {(int(a), int(b)): int(n) for a, b, n in np.asarray(arrays["seg_votes"]).reshape(-1, 3)}
        looks = arrays.get("seg_vote_looks")  # maps saved before it: a pair's looks are tallied from its next vote
        if looks is not None:
            s.vote_looks = {key: np.array(t, dtype=np.int64) for key, t in zip(s.votes, np.asarray(looks))}
        s.drag_segment = np.asarray(arrays["drag_segment"], dtype=np.int64)
        s.drag_look = np.asarray(arrays["drag_look"], dtype=np.int64)
        s.drag_point = np.asarray(arrays["drag_point"], dtype=np.float64).reshape(-1, 3)
        s.drag_radius = np.asarray(arrays["drag_radius"], dtype=np.float64)
        s.drag_log_z = np.asarray(arrays["drag_log_z"], dtype=np.float64).reshape(-1, k)
        s.drag_prior = np.asarray(arrays["drag_prior"], dtype=np.float64).reshape(-1, k)
        m = len(s.drag_segment)
        s.drag_mean = np.asarray(arrays.get("drag_mean", np.full(m, np.nan)), dtype=np.float64)
        s.drag_n = np.asarray(arrays.get("drag_n", np.zeros(m)), dtype=np.int64)
        return s


def integrate_instances(smap: "SemanticMap", rows: np.ndarray, instance: np.ndarray) -> int:
    """Fuse one frame's instance ids of the semantic samples (grid rows (n,), negative = none; instance ids
    (n,), 0 = none) into the voxels' segments; returns the voxels relabelled. Each voxel takes the instance
    most of its samples carry."""
    keep = (rows >= 0) & (instance > 0)
    rows, instance = rows[keep].astype(np.int64), instance[keep].astype(np.int64)
    if not len(rows):
        return 0
    keys, counts = np.unique(rows * 65536 + instance, return_counts=True)
    vrow, vinst = keys // 65536, keys % 65536
    order = np.lexsort((-counts, vrow))
    first = order[np.r_[True, vrow[order][1:] != vrow[order][:-1]]]
    return fuse_majority(smap, vrow[first], vinst[first])


def fuse_majority(smap: "SemanticMap", vrow: np.ndarray, vinst: np.ndarray, compiled: bool = False) -> int:
    """Fuse the frame's instance ``vinst`` (> 0) that most samples of each voxel (grid rows ``vrow``, no
    repeats, any order) carry into the voxels' segments (``Segments.associate``, ``fuse_label``); returns
    the voxels relabelled. ``compiled`` (CPU maps) reads and writes the voxels in place through
    ``fusion.kernels`` (``segment_roots``, ``fuse_segment_labels``)."""
    if not len(vrow):
        return 0
    table = smap.segments

    def look(i: np.ndarray) -> np.ndarray:
        """The class vision sees at the voxels ``vrow[i]`` (their most likely one)."""
        return smap.read_beta(vrow[i])[0].argmax(axis=1)

    if compiled:
        from fusion import kernels

        segment = smap.attribute_view("segment")
        current = kernels.segment_roots(segment, vrow, table.parent)
        return kernels.fuse_segment_labels(segment, vrow, current, vinst,
                                           _lookup(table.associate(vinst, current, look), vinst),
                                           np.float32(MAX_CONFIDENCE))
    stored = smap.read_attribute("segment", vrow)
    current = table.resolve(stored[:, 0].astype(np.int64))
    new = _lookup(table.associate(vinst, current, look), vinst)[vinst]
    ok = new > 0
    ids, conf = fuse_label(current[ok], stored[ok, 1], new[ok])
    smap.write_attribute("segment", vrow[ok], np.stack([ids, conf], axis=1).astype(np.float32))
    return int(ok.sum())


def _overlaps(instance: np.ndarray, segment: np.ndarray, compiled: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, int]]:
    """(instance ids (sorted), their voxel counts, (2, P) the (instance, segment) pairs of the voxels with a
    segment, sorted, their counts, segment -> voxels in view) of a frame's voxels (instances (n,) > 0, root
    segments (n,), 0 = none): counted in one compiled pass (``fusion.kernels.instance_overlaps``, three sorts
    in numpy) where its tables fit, else by ``np.unique``."""
    instance = np.asarray(instance, dtype=np.int64)
    segment = np.asarray(segment, dtype=np.int64)
    if compiled and kernels is not None:
        done, ids, total, pi, ps, overlap, seg, count = kernels.instance_overlaps(instance, segment)
        if done:
            return ids, total, np.stack([pi, ps]), overlap, dict(zip(seg.tolist(), count.tolist()))
    ids, total = np.unique(instance, return_counts=True)
    labelled = segment > 0
    key, overlap = np.unique(instance[labelled] << 32 | segment[labelled], return_counts=True)
    pairs = np.stack([key >> 32, key & 0xFFFFFFFF])
    in_view = dict(zip(*(x.tolist() for x in np.unique(segment[labelled], return_counts=True))))
    return ids, total, pairs, overlap, in_view


def _lookup(mapping: dict[int, int], vinst: np.ndarray) -> np.ndarray:
    """``associate``'s frame instance -> segment mapping as a table over the instance ids (0: none)."""
    lookup = np.zeros(int(vinst.max()) + 1, dtype=np.int64)
    for m, s in mapping.items():
        lookup[m] = s
    return lookup


def _tally_segments(smap: "SemanticMap") -> tuple[np.ndarray, ...]:
    """(segment ids (S,), voxel counts (S,), label votes (S, k), summed class probabilities (S, k)) over the
    observed voxels of each segment, their beliefs with touch evidence (``voxel_beliefs``)."""
    seg, flat, voxels = voxel_segments(smap)
    k = smap.k
    ids, index, counts = np.unique(seg, return_inverse=True, return_counts=True)
    votes = np.zeros(len(ids) * k, dtype=np.int64)
    mass = np.zeros((k, len(ids)))
    for s in range(0, len(seg), SUMMARY_CHUNK):
        part = slice(s, s + SUMMARY_CHUNK)
        p = voxel_beliefs(smap, seg[part], flat[part], voxels[part])
        votes += np.bincount(index[part] * k + p.argmax(axis=1), minlength=len(ids) * k)
        for j in range(k):
            mass[j] += np.bincount(index[part], weights=p[:, j], minlength=len(ids))
    return ids, counts, votes.reshape(-1, k), mass.T


def voxel_segments(smap: "SemanticMap") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root segment (n,), flat index (n,), integer voxel (n, 3)) of every observed voxel with a segment."""
    keys, buf = smap.active_blocks()
    res = smap.settings.block_resolution
    per = smap.voxels_per_block
    flat = (buf[:, None] * per + np.arange(per)).ravel()
    seg = smap.read_attribute("segment", flat)[:, 0].astype(np.int64)
    keep = np.flatnonzero((seg > 0) & (smap.read_attribute("weight", flat)[:, 0] > 0))
    block, idx = np.divmod(keep, per)  # coordinates of the kept voxels only (most allocated ones are empty)
    local = np.stack([idx % res, idx // res % res, idx // (res * res)], axis=1)
    voxels = keys[block].astype(np.int64) * res + local
    return smap.segments.resolve(seg[keep]), flat[keep], voxels


def voxel_beliefs(smap: "SemanticMap", seg: np.ndarray, flat: np.ndarray, voxels: np.ndarray) -> np.ndarray:
    """(n, k) class posterior of voxels: vision (eq. 5) times their touch evidence, normalised."""
    beta, _ = smap.read_beta(flat)
    p = class_probabilities(beta.astype(np.float64))
    return smap.segments.posterior(p, seg, voxels * smap.settings.voxel_size)


SUMMARY_CHUNK = 1 << 20
"""Voxels whose beliefs ``segment_summary`` computes at once (k float64 each)."""


def segment_summary(smap: "SemanticMap", min_voxels: int = 1,
                    tallies: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> list[dict]:
    """Per segment of at least ``min_voxels`` observed voxels, largest first: id, voxels, the most common
    label of its voxels and their mean confidence in it, its drags, and whether they agree. ``tallies``: (voxel
    count (S,), label votes (S, k), summed class probabilities (S, k)) indexed by segment id, when counted
    already (``fusion.kernels.voxel_tallies``); otherwise the beliefs are computed ``SUMMARY_CHUNK`` voxels at
    a time and tallied per segment."""
    if tallies is None:
        ids, counts, votes, mass = _tally_segments(smap)
    else:
        ids = np.flatnonzero(tallies[0])
        counts, votes, mass = (t[ids] for t in tallies)
    if not len(ids):
        return []
    top = votes.argmax(axis=1)
    confidence = mass[np.arange(len(ids)), top] / counts
    out = []
    for i in np.argsort(-counts, kind="stable").tolist():
        if counts[i] < min_voxels:
            continue
        sid = int(ids[i])
        drags = len(smap.segments.drags_of(sid))
        out.append({"id": sid, "voxels": int(counts[i]), "label": smap.library.names[int(top[i])],
                    "confidence": round(float(confidence[i]), 4), "drags": drags,
                    "drags_agree": bool(smap.segments.agrees(sid)) if drags else None})
    return out
