"""Segments settled by the planes they stand on, once a sequence is mapped (``fusion.pipeline.map_sequence``).

A floor's masks and its look spill onto what stands on it: a cone's tip and base, a slab's top edge, a box's
lowest centimetres end in the floor's segment or keep the floor's class (the masks are a quarter of the model's
input size, the classifier's logits too, and a camouflaged object wears its ground's colour, so no edge in the
image holds them back). Colour cannot tell those voxels apart; the geometry can: they stand off the floor's
plane. For each segment of at least ``MIN_VOXELS`` surface voxels whose voxels lie on a plane (``PLANAR_SHARE``
of those within a voxel of the surface within ``ON_PLANE`` voxels of the plane ``fit_plane`` gives):

1. its voxels more than ``OFF_PLANE`` voxels off the plane on the cameras' side, in connected parts
   (26-neighbours), each join the other segment whose off-plane voxels they touch most, if the part is at most
   ``FRINGE_SHARE`` of that segment or meets it along a seam (``fusion.seams.SEAM``: the other half of one
   object, which the plane's masks took), and at least half of it looks like one of the two segments; a part of at
   least ``MIN_VOXELS`` that joins none is an object standing on the plane that the plane's masks took in
   whole, and becomes a segment of its own (else no drag could speak for it alone: a camouflaged one wears
   the plane's look, so it is not even a surface of its own, ``fusion.segments.surface_key``), taking along
   the voxels of its own look around its base that the plane's segment keeps (``_grow``, when that look is
   not the plane segment's: the base of a thing of its own colour); its voxels keep their looks (such a part
   may hold more than one thing);
2. its voxels between ``BASE_LOW`` and ``OFF_PLANE`` above the plane that touch another segment's voxels just
   off it, and those touching them, join that segment (``_bases``): the lowest centimetre of what stands on the
   plane, whose voxels the plane's masks took and whose vertices otherwise read the plane's belief;
3. the voxels of the other segments within ``BAND`` voxels above the plane, inside its extent, that look like
   the planar segment while their own segment's main look is another, take their segment's main look, unless
   they are at least half of their segment's voxels in that band (then that look is the object's own: an
   object of the floor's material).

Taking a look replaces a voxel's Dirichlet by the mean of its segment's voxels of that look: in 3-D what the
segmenter does within a mask (``segmentation.regions``: a region's class probabilities averaged). The voxels
settled are the observed voxels with a segment within ``REACH`` voxels of the surface; heights are taken along the
plane's normal (``_heights``), and planes are fitted to samples chosen by the voxels' coordinates (``_sample``),
so one map settles the same whatever order Open3D keeps its blocks in. Chosen on development maps
(``random:1200-1219`` x 3 realizations of the robot's drags, and the development pairs from seed 16000; never the
bench's seeds): the ice pair 16 -> 18 of 24, kept and corrected within the realizations' noise (281 -> 279-285 of
288, 22 -> 20-23 of 66), spill 0.28 -> 0.6-0.8%; then the parts of their own, on 24 development pairs each (the
first realization): ice 13 -> 17 of 24, wood 17 -> 20 of 23 (with ``fusion.mesh.fill_from_neighbours``), the maps
within the drags' noise (kept 279 -> 277-283 of 288, corrected 23 -> 20-22 of 66, spill 0.81 -> 0.45-0.72%); then
the seams and the bases (rule 2): ice 17 -> 19 of 24, wood 20 of 23, the maps' kept 279 -> 282 of 288, corrected
20 -> 22 of 66, spill 0.61 -> 0.58%; then the planar test over the voxels nearest the surface: two objects in
noisy floors 0 -> 84% and 50 -> 87%, no count moved, spill 0.51 -> 0.43%; bench/HISTORY.md has each variant
tried and the bench's figures. Last, segments that meet along a seam merge (``fusion.seams``).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fusion.seams import SEAM, VoxelIndex, merge_along_seams
from fusion.segments import voxel_segments

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

REACH = 2.0
"""Voxels of the surface (signed distance, in voxels) whose segments and looks are settled: the mesh's
vertices take theirs from voxels up to about this far (a thin tip's fused distances are smeared)."""
MIN_VOXELS = 200
"""Surface voxels a segment needs for its plane to be fitted."""
PLANAR_SHARE = 0.75
"""A segment is planar when this share of its voxels within a voxel of the surface (those its plane is fitted
to, whose heights err least) lies within ``ON_PLANE`` of its plane... Counted over all its surface voxels at
0.7, whose heights err by up to ``REACH`` where the fused surface is noisy, two development floors (68% within a
voxel) were no planes and the objects their masks took stayed in them (ice 0 and 50% after touch; 84 and 87%
now); at 0.7 over these voxels a wall of the room (73%) became one, and the room's labels map lost 0.5% of its
vertices' true labels."""
ON_PLANE = 1.0
"""... voxels (at 1.5, the room's labels map lost 0.7% of its vertices' true labels to the segments it then
found planar)."""
OFF_PLANE = 1.5
"""Voxels off the plane (on the cameras' side) beyond which a voxel does not lie on it."""
FRINGE_SHARE = 0.2
"""An off-plane part joins a segment at most this many times its size, or of any size along a seam."""
BASE_LOW = 0.5
"""Voxels above a plane beyond which (up to ``OFF_PLANE``) the plane's voxels that touch an object standing on
it are that object's base (rule 2)..."""
BASE_ROUNDS = 2
"""... taken this many 26-neighbour steps from the object's voxels."""
BAND = 5.0
"""Voxels above a plane within which another segment's voxels that look like the plane's segment take their
own segment's look."""
FIT_SAMPLE = 5000
"""Voxels a plane is fitted to (a segment's, evenly strided)."""
CHUNK = 1 << 20
"""Voxels whose Dirichlet is read at once for their looks."""


def fit_plane(points: np.ndarray, rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(a point on the plane, its unit normal) fitted to points (n, 3) by least squares (the singular vector of
    the smallest singular value), refitted ``rounds`` times to the points within twice the median distance of
    the last fit, so that an object standing on a floor does not tilt the floor's plane."""
    points = np.asarray(points, dtype=np.float64)
    keep = points
    for _ in range(rounds + 1):
        centre = keep.mean(axis=0)
        normal = np.linalg.svd(keep - centre, full_matrices=False)[2][2]
        dist = np.abs((points - centre) @ normal)
        keep = points[dist <= 2.0 * np.median(dist) + 1e-9]
    return centre, normal


def settle_segments(smap: "SemanticMap") -> dict[str, int]:
    """Settle the map's segments and looks by its planar segments (see the module docstring), in place;
    returns the voxels that joined another segment (a new one included), the voxels that took another look
    the segments made and the merges along seams (``fusion.seams``)."""
    from fusion.query import sample_tsdf

    if smap.segments.count == 0:  # no mask stage (``--segmenter none``): nothing to settle
        return {"joined": 0, "relooked": 0, "made": 0, "merged": 0}
    vs = smap.settings.voxel_size
    flat, vox, seg, sdf, look = _surface_voxels(smap)
    if not len(seg):
        return {"joined": 0, "relooked": 0, "made": 0, "merged": 0}
    xyz = tuple(np.ascontiguousarray(vox[:, a], dtype=np.float64) for a in range(3))  # for heights and boxes
    tally = np.bincount(seg)  # segment ids are small (they are handed out one by one)
    ids = np.flatnonzero(tally)
    counts = tally[ids]
    index = np.zeros(len(tally), dtype=np.int64)
    index[ids] = np.arange(len(ids))
    inverse = index[seg]
    main = _main_looks(inverse, look, len(ids), smap.k)
    new = inverse.copy()  # segments as indices into ids
    index = VoxelIndex(smap, vox, flat)
    planes, loose = [], []
    for s in np.flatnonzero(counts >= MIN_VOXELS)[np.argsort(-counts[counts >= MIN_VOXELS], kind="stable")]:
        own = np.flatnonzero(inverse == s)
        fit = own[np.abs(sdf[own]) <= 1.0]
        if len(fit) < MIN_VOXELS:
            continue
        centre, normal = fit_plane(vox[_sample(fit, vox, FIT_SAMPLE)].astype(np.float64))
        probe = _sample(fit, vox, 2000)
        _, grad, ok = sample_tsdf(smap, vox[probe] * vs)  # the TSDF grows toward the cameras
        if np.sum(grad[ok] @ normal) < 0:
            normal = -normal
        if np.mean(np.abs(_heights(fit, centre, normal, xyz, sdf)) <= ON_PLANE) < PLANAR_SHARE:
            continue
        height = _heights(own, centre, normal, xyz, sdf)
        planes.append((s, centre, normal, vox[own].min(axis=0), vox[own].max(axis=0), own, height))
        loose += [_grow(m, s, index, new, look, main, smap.k) for m in _join_fringes(
            own[height > OFF_PLANE], s, centre, normal, index, xyz, sdf, inverse, look, main, counts, new)]
    made = np.zeros(len(new), dtype=bool)
    for j, members in enumerate(loose):
        new[members] = len(ids) + j
        made[members] = True
    ids = np.concatenate([ids, smap.segments.new_ids(len(loose))])
    for s, centre, normal, lo, hi, own, height in planes:
        _bases(s, centre, normal, lo, hi, own, height, index, xyz, sdf, new, len(ids))
    joined = new != inverse
    main = _main_looks(new, look, len(ids), smap.k)
    relook = joined & (look != main[new]) & ~made  # a part of its own may hold more than one thing
    for s, centre, normal, lo, hi, _, _ in planes:
        relook |= _band_looks(s, centre, normal, lo, hi, xyz, sdf, new, look, main)
    if joined.any():
        rows = flat[joined]
        values = smap.read_attribute("segment", rows)
        values[:, 0] = ids[new[joined]]
        smap.write_attribute("segment", rows, values)
    todo = np.flatnonzero(relook)
    for t in np.unique(new[todo]).tolist():
        like = flat[(new == t) & (look == main[t])]
        mean = np.zeros(smap.k)
        for i in range(0, len(like), CHUNK):
            mean += smap.read_beta(like[i:i + CHUNK])[0].sum(axis=0, dtype=np.float64)
        rows = flat[todo[new[todo] == t]]
        smap.write_beta(rows, np.repeat((mean / len(like)).astype(np.float32)[None], len(rows), axis=0))
    heights = {s: (lambda i, c=centre, n=normal: _heights(i, c, n, xyz, sdf)) for s, centre, normal, *_ in planes}
    merged = merge_along_seams(smap, index, new, ids, main, heights)
    return {"joined": int(joined.sum()), "relooked": int(len(todo)), "made": len(loose), "merged": merged}


def _surface_voxels(smap: "SemanticMap", compiled: bool = True) -> tuple[np.ndarray, ...]:
    """(grid rows, integer voxels (n, 3), root segments, signed distances in voxels (+ toward the cameras),
    looks) of the observed voxels with a segment within ``REACH`` of the surface; a CPU map in one compiled
    pass (``fusion.kernels.surface_voxels``; the room's grid: 0.3 s in numpy), which ``compiled=False``
    declines."""
    from fusion.query import compiles

    scale = smap.settings.sdf_trunc / smap.settings.voxel_size  # stored TSDF -> voxels
    if compiled and compiles(smap):
        from fusion import kernels

        keys, buf = smap.active_blocks()
        rows, vox, seg, sdf, look = kernels.surface_voxels(
            smap.attribute_view("segment"), smap.attribute_view("weight"), smap.attribute_view("tsdf"),
            smap.attribute_view("beta"), smap.segments.parent, buf, keys.astype(np.int64),
            smap.settings.block_resolution, np.float32(REACH / scale), smap.initial_beta)
        return rows, vox, seg, sdf.astype(np.float64) * scale, look
    seg, rows, vox = voxel_segments(smap)
    sdf = smap.read_attribute("tsdf", rows)[:, 0].astype(np.float64) * scale
    near = np.abs(sdf) <= REACH
    rows, vox, seg, sdf = rows[near], vox[near], seg[near], sdf[near]
    look = np.concatenate([smap.read_beta(rows[i:i + CHUNK])[0].argmax(axis=1) for i in range(0, len(rows), CHUNK)]
                          or [np.zeros(0, dtype=np.int64)])
    return rows, vox, seg, sdf, look


def _sample(i: np.ndarray, vox: np.ndarray, n: int) -> np.ndarray:
    """About ``n`` of the voxels ``i``, chosen by their coordinates (a hash), so that the same map gives the same
    sample whatever order Open3D keeps its blocks in."""
    step = len(i) // n
    if step <= 1:
        return i
    v = vox[i].astype(np.uint64)
    mixed = (v[:, 0] * np.uint64(73856093)) ^ (v[:, 1] * np.uint64(19349663)) ^ (v[:, 2] * np.uint64(83492791))
    return i[mixed % np.uint64(step) == 0]


def _main_looks(segment: np.ndarray, look: np.ndarray, n: int, k: int) -> np.ndarray:
    """(n,) each segment's most common look among its voxels (segment indices (m,), looks (m,))."""
    return np.bincount(segment * k + look, minlength=n * k).reshape(n, k).argmax(axis=1)


def _join_fringes(off: np.ndarray, s: int, centre: np.ndarray, normal: np.ndarray, index: VoxelIndex,
                  xyz: tuple[np.ndarray, ...], sdf: np.ndarray, segment: np.ndarray, look: np.ndarray,
                  main: np.ndarray, counts: np.ndarray, new: np.ndarray) -> list[np.ndarray]:
    """Rule 1 for the planar segment ``s``: its off-plane voxels ``off`` (indices) in connected parts, each
    written into ``new`` as the segment it joins (if any); returns the parts of at least ``MIN_VOXELS`` that
    join none (indices)."""
    from fusion import kernels

    if not len(off):
        return []
    i, j = index.neighbours(off)
    position = np.full(len(sdf), -1, dtype=np.int64)
    position[off] = np.arange(len(off))
    inner = position[j] >= 0
    part = kernels.connected_parts(len(off), i[inner], position[j[inner]])
    other = ~inner & (segment[j] != s) & (_heights(j, centre, normal, xyz, sdf) > OFF_PLANE)
    size = np.bincount(part, minlength=len(off))
    members_of = np.split(off[np.argsort(part, kind="stable")], np.cumsum(size)[:-1])  # each part's, in order
    pair = part[i[other]] * len(counts) + segment[j[other]]
    pairs, touches = np.unique(pair, return_counts=True)
    parts, segs = np.divmod(pairs, len(counts))
    best = np.lexsort((-touches, parts))
    best = best[np.r_[True, parts[best][1:] != parts[best][:-1]]] if len(pairs) else best
    joined = np.zeros(len(size), dtype=bool)
    for p, t, n in zip(parts[best].tolist(), segs[best].tolist(), touches[best].tolist()):
        members = members_of[p]
        alike = (look[members] == main[t]) | (look[members] == main[s])
        seam = n >= SEAM * np.sqrt(min(size[p], counts[t]))
        if (size[p] <= FRINGE_SHARE * counts[t] or seam) and np.mean(alike) >= 0.5:
            new[members] = t
            joined[p] = True
    return [members_of[p] for p in np.flatnonzero(~joined & (size >= MIN_VOXELS))]


def _grow(members: np.ndarray, s: int, index: VoxelIndex, segment: np.ndarray, look: np.ndarray,
          main: np.ndarray, k: int, rounds: int = 3) -> np.ndarray:
    """A loose part ``members`` of the planar segment ``s`` with the voxels of its own main look that ``s``
    keeps, ``rounds`` 26-neighbour steps out (its base, within ``OFF_PLANE`` of the plane), when that look is
    not ``s``'s."""
    own = np.bincount(look[members], minlength=k).argmax()
    if own == main[s]:
        return members
    frontier, taken = members, members
    for _ in range(rounds):
        _, j = index.neighbours(frontier)
        j = np.unique(j[(segment[j] == s) & (look[j] == own)])
        frontier = np.setdiff1d(j, taken)
        if not len(frontier):
            break
        taken = np.concatenate([taken, frontier])
    return taken


def _bases(s: int, centre: np.ndarray, normal: np.ndarray, lo: np.ndarray, hi: np.ndarray, own: np.ndarray,
           height: np.ndarray, index: VoxelIndex, xyz: tuple[np.ndarray, ...], sdf: np.ndarray, segment: np.ndarray,
           n: int) -> None:
    """Rule 2 for the planar segment ``s``: its voxels between ``BASE_LOW`` and ``OFF_PLANE`` above the plane
    (``own`` and their ``height``) that touch another segment's voxels just off the plane, and then those
    touching them (``BASE_ROUNDS`` steps), are that segment's base: each is written into ``segment`` as the
    segment of the most voxels it touches (ties: the lowest index of ``n``)."""
    base = np.zeros(len(sdf), dtype=bool)
    base[own[(height > BASE_LOW) & (height <= OFF_PLANE)]] = True
    if not base.any():
        return
    box = np.flatnonzero(_in_box(xyz, lo - 2, hi + 2) & (segment != s))
    h = _heights(box, centre, normal, xyz, sdf)
    frontier = box[(h > OFF_PLANE) & (h <= OFF_PLANE + 2.0)]  # a 26-neighbour rises at most ~1.7 voxels
    for _ in range(BASE_ROUNDS):
        if not len(frontier):
            break
        i, j = index.neighbours(frontier)
        keep = base[j] & (segment[j] == s)
        pair, votes = np.unique(j[keep] * n + segment[frontier[i[keep]]], return_counts=True)
        voxel, seg = np.divmod(pair, n)
        best = np.lexsort((seg, -votes, voxel))  # per voxel: most votes, then the lowest segment
        best = best[np.r_[True, voxel[best][1:] != voxel[best][:-1]]] if len(pair) else best
        segment[voxel[best]] = seg[best]
        frontier = voxel[best]


def _band_looks(s: int, centre: np.ndarray, normal: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                xyz: tuple[np.ndarray, ...], sdf: np.ndarray, segment: np.ndarray, look: np.ndarray,
                main: np.ndarray) -> np.ndarray:
    """Rule 3 for the planar segment ``s``: (n,) the voxels that take their segment's main look."""
    n, out = len(main), np.zeros(len(sdf), dtype=bool)
    reach = int(np.ceil(BAND))

    def in_band(i: np.ndarray) -> np.ndarray:
        i = i[(segment[i] != s) & (main[segment[i]] != main[s])]
        i = i[_in_box(tuple(c[i] for c in xyz), lo - reach, hi + reach)]
        height = _heights(i, centre, normal, xyz, sdf)
        return i[(height > OFF_PLANE) & (height <= BAND)]

    like = in_band(np.flatnonzero(look == main[s]))
    if not len(like):
        return out
    band = in_band(np.flatnonzero(np.isin(segment, np.unique(segment[like]))))  # their segments' band voxels
    share = np.bincount(segment[like], minlength=n) < 0.5 * np.bincount(segment[band], minlength=n)
    out[like[share[segment[like]]]] = True
    return out


def _heights(i: np.ndarray, centre: np.ndarray, normal: np.ndarray, xyz: tuple[np.ndarray, ...],
             sdf: np.ndarray) -> np.ndarray:
    """Height (voxels) above the plane (``centre``, unit ``normal`` toward the cameras) of the surface near
    voxels ``i`` (their coordinates the columns ``xyz``): the voxel's own height less its signed distance, as if
    the surface there were parallel to the plane (exact for the plane's own voxels; for others it errs by at
    most ``REACH``)."""
    x, y, z = (c[i] for c in xyz)
    return (x - centre[0]) * normal[0] + (y - centre[1]) * normal[1] + (z - centre[2]) * normal[2] - sdf[i]


def _in_box(xyz: tuple[np.ndarray, ...], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether each voxel (its coordinates the columns ``xyz``) lies in the box from ``lo`` to ``hi``."""
    inside = (xyz[0] >= lo[0]) & (xyz[0] <= hi[0])
    for a in (1, 2):
        inside &= (xyz[a] >= lo[a]) & (xyz[a] <= hi[a])
    return inside


def _codes(v: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """One integer per voxel offset ``v`` (..., 3) within a box of ``dims``."""
    return (v[..., 0] * dims[1] + v[..., 1]) * dims[2] + v[..., 2]
