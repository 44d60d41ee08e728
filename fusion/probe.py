"""Friction probes: find the touched surface, then update the voxels in contact by moment matching.

A probe is a ray (from a pixel of a camera, or any origin and direction) or a world point. The surface along
a ray is proposed by ``VoxelBlockGrid.ray_cast`` on a small virtual camera looking down the ray and decided
by the first zero crossing of the trilinear TSDF from the ray's origin to one truncation distance past the
proposal (Open3D 0.20's ray-cast depth is off by a few millimetres at 1 cm voxels, it passes over thin
surfaces and stops at dips of grazed ones, so its ``index`` / ``interp_ratio`` voxels are not used; the
contact set below replaces them). A point is moved onto the surface along the TSDF gradient.

The contact voxels are the observed voxels (weight > 0) within ``contact_radius`` of the hit point and
within the semantic band plus one voxel of the surface (|sdf| <= semantic_band + voxel_size), the voxels the
vision update writes to (or, where there are none, the observed corners of the voxel cell the hit point
lies in). Each is updated with ``inference.bmm.bmm_update_sequence`` for all friction samples
(eq. 7-13 as corrected in the README): its Dirichlet in the grid, its Normal-Gamma in the map's layout.

A ray that meets no surface, a point farther than the contact radius from every observed surface, and any
probe of an empty map return a result with ``hit`` False and a ``reason``, and change nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import open3d as o3d
import open3d.core as o3c

from inference.bmm import bmm_update_sequence
from inference.dirichlet import class_probabilities
from inference.touch import drag_log_evidence, drag_statistics
from inference.errors import InputError
from fusion.inputs import as_camera, as_direction, as_points, as_pose, as_samples, positive
from fusion.query import sample_tsdf
from fusion.segments import voxel_segments
from scenes.formats.probes import MAX_RADIUS

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

_VIEW = 9
"""Size in pixels of the virtual camera that ray-casts one ray (its centre pixel is the ray)."""
_FOCAL = 4.0 * _VIEW
_RAY_DEPTH_MIN = 1e-3


@dataclass(frozen=True)
class ProbeResult:
    """The outcome of one probe.

    ``hit``: whether a surface was touched (otherwise ``reason`` says why and nothing changed). ``point``
    the contact point and ``normal`` the surface normal there (world); ``distance`` along the ray (None for a
    point probe). ``voxels`` (m, 3) integer coordinates of the updated voxels and ``weights`` (m,) their
    share in the summaries, exp(-(d / radius)^2) of their distance d to the contact, normalised.
    ``probs_before`` / ``probs_after`` (k,): that weighted mean of the voxels' class probabilities.
    """

    hit: bool
    reason: str
    point: np.ndarray | None
    normal: np.ndarray | None
    distance: float | None
    samples: np.ndarray
    voxels: np.ndarray
    weights: np.ndarray
    probs_before: np.ndarray | None
    probs_after: np.ndarray | None
    segment: int = 0
    """The map segment the contact lies on (0: none)."""
    mode: str = ""
    """How the drag informs the class: "segment" (every voxel of the segment), or "local: ..." (the contact
    only, when the segment's drags disagree or there is no segment)."""

    @property
    def label_before(self) -> int | None:
        return None if self.probs_before is None else int(np.argmax(self.probs_before))

    @property
    def label_after(self) -> int | None:
        return None if self.probs_after is None else int(np.argmax(self.probs_after))


def _miss(reason: str, samples: np.ndarray) -> ProbeResult:
    return ProbeResult(False, reason, None, None, None, samples, np.zeros((0, 3), dtype=np.int64),
                       np.zeros(0), None, None)


def _radius(smap: "SemanticMap", contact_radius: float | None) -> float:
    r = smap.settings.contact_radius if contact_radius is None else positive("contact_radius", contact_radius)
    if r > MAX_RADIUS:
        raise InputError(f"contact_radius must be at most {MAX_RADIUS:g} m (a probe's contact), got {r:g}")
    return r


def probe_ray(smap: "SemanticMap", origin: Any, direction: Any, samples: Any,
              contact_radius: float | None = None, max_distance: float | None = None) -> ProbeResult:
    """Probe the first surface along the ray ``origin + t direction``, 0 < t <= ``max_distance`` (default
    the map's ``depth_max``), with friction ``samples`` (one value or a list, applied in order)."""
    o = as_points(origin, "origin")
    if len(o) != 1:
        raise InputError("origin must be one 3-vector")
    d = as_direction(direction)
    samples = as_samples(samples)
    radius = _radius(smap, contact_radius)
    reach = smap.settings.depth_max if max_distance is None else positive("max_distance", max_distance)
    if smap.block_count() == 0:
        return _miss("no surface: the map is empty", samples)
    t = cast_ray(smap, o[0], d, reach)
    if t is None:
        return _miss(f"no surface along the ray within {reach:g} m", samples)
    return _touch(smap, o[0] + t * d, samples, radius, t)


def probe_pixel(smap: "SemanticMap", T_wc: Any, intrinsics: Any, u: float, v: float, samples: Any,
                contact_radius: float | None = None, width: int | None = None,
                height: int | None = None) -> ProbeResult:
    """Probe the surface seen at pixel (u, v) (pixel centres at integers) of a camera with pose ``T_wc``,
    up to the map's ``depth_max`` in depth. ``intrinsics``: an ``Intrinsics``-like object, or a 3x3
    matrix with ``width`` and ``height``."""
    cam = as_camera(intrinsics, width, height)
    T = as_pose(T_wc)
    for name, val, size in (("u", u, cam.width), ("v", v, cam.height)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)) \
                or not -0.5 <= float(val) <= size - 0.5:
            raise InputError(f"pixel {name} must be a number in [-0.5, {size - 0.5}], got {val!r}")
    ray = np.array([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], 1.0])
    return probe_ray(smap, T[:3, 3], T[:3, :3] @ ray, samples, contact_radius,
                     smap.settings.depth_max * float(np.linalg.norm(ray)))


def probe_point(smap: "SemanticMap", point: Any, samples: Any,
                contact_radius: float | None = None) -> ProbeResult:
    """Probe the surface at a world point; a point off the surface moves onto it along the TSDF gradient.

    A point farther than the contact radius from the observed surface (or in unobserved space) gives a
    no-surface result, not an error."""
    p = as_points(point, "point")
    if len(p) != 1:
        raise InputError("point must be one 3-vector")
    samples = as_samples(samples)
    radius = _radius(smap, contact_radius)
    if smap.block_count() == 0:
        return _miss("no surface: the map is empty", samples)
    x = p[0]
    for _ in range(2):  # Two gradient steps: the TSDF is close to a distance field near the surface.
        sdf, grad, ok = sample_tsdf(smap, x[None])
        norm = float(np.linalg.norm(grad[0]))
        if not ok[0] or norm < 1e-9:
            return _miss(f"no observed surface at the point {p[0].round(4).tolist()}", samples)
        x = x - sdf[0] * grad[0] / norm ** 2
    if np.linalg.norm(x - p[0]) > radius:
        return _miss(f"no surface within the contact radius {radius:g} m of the point", samples)
    return _touch(smap, x, samples, radius, None)


def cast_ray(smap: "SemanticMap", origin: np.ndarray, direction: np.ndarray, reach: float) -> float | None:
    """Distance to the first surface along a unit-direction ray, or None. Open3D's ray cast proposes it;
    the first crossing of the trilinear TSDF from + to -, sampled from the origin, decides. Open3D 0.20
    passes over thin surfaces (a few voxels of negative TSDF) and reports the dip of a grazed surface
    at the edge of unobserved space as a hit (both seen in the room scene), so the samples run from the
    origin to one truncation distance past the proposal. Without a crossing there, the proposal stands
    unless every observed sample around it is positive (a dip); then the samples go on to ``reach``."""
    trunc = smap.settings.sdf_trunc
    t0 = _first_hit(smap, origin, direction, reach)
    bound = reach if t0 is None else min(reach, t0 + trunc)
    t, sdf, ok = _tsdf_along(smap, origin, direction, 0.0, bound)
    hit = _first_crossing(t, sdf, ok)
    if hit is not None or t0 is None:
        return hit
    near = ok & (t >= t0 - trunc)
    if not near.any() or (sdf[near] <= 0).any():
        return t0
    return _first_crossing(*_tsdf_along(smap, origin, direction, bound, reach))


def _tsdf_along(smap: "SemanticMap", origin: np.ndarray, direction: np.ndarray, start: float,
                end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances every quarter voxel from ``start`` to ``end`` along the ray, the trilinear TSDF there and
    whether it is observed (``fusion.query.sample_tsdf``)."""
    t = np.arange(start, end + 1e-9, smap.settings.voxel_size / 4)
    sdf, _, ok = sample_tsdf(smap, origin + t[:, None] * direction)
    return t, sdf, ok


def _first_crossing(t: np.ndarray, sdf: np.ndarray, ok: np.ndarray) -> float | None:
    """The first zero crossing from + to - between neighbouring observed samples, interpolated linearly."""
    cross = np.flatnonzero(ok[:-1] & ok[1:] & (sdf[:-1] > 0) & (sdf[1:] <= 0))
    if len(cross) == 0:
        return None
    i = cross[0]
    return float(t[i] + (t[i + 1] - t[i]) * sdf[i] / (sdf[i] - sdf[i + 1]))


def _first_hit(smap: "SemanticMap", origin: np.ndarray, direction: np.ndarray, reach: float) -> float | None:
    """Open3D's ray-cast distance to the first surface along the ray, or None."""
    s = smap.settings
    z = direction
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, origin
    c = (_VIEW - 1) / 2
    K = np.array([[_FOCAL, 0.0, c], [0.0, _FOCAL, c], [0.0, 0.0, 1.0]])
    blocks = _ray_blocks(smap, origin, direction, reach)
    if blocks.shape[0] == 0:
        return None
    # Open3D sizes its range-map buffer from the previous call (a few hundred blocks at first); a call that
    # needs more leaves pixels without a range and enlarges the buffer. Casting only the blocks next to the
    # ray keeps the need small, and a miss is cast once more.
    for _ in range(2):
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            out = smap.grid.ray_cast(blocks, o3c.Tensor(K), o3c.Tensor(np.linalg.inv(T)), _VIEW, _VIEW,
                                     ["depth"], 1.0, _RAY_DEPTH_MIN, reach, s.open3d_weight_threshold,
                                     s.trunc_voxel_multiplier, 1)
        t0 = float(out["depth"].cpu().numpy()[int(c), int(c), 0])
        if t0 > 0:
            return t0
    return None


def _ray_blocks(smap: "SemanticMap", origin: np.ndarray, direction: np.ndarray, reach: float) -> o3c.Tensor:
    """Allocated blocks within one block of the ray segment (3x3x3 around samples half a block apart)."""
    size = smap.settings.voxel_size * smap.settings.block_resolution
    t = np.arange(0.0, reach + size, size / 2)
    centre = np.floor((origin + t[:, None] * direction) / size).astype(np.int64)
    span = np.arange(-1, 2)
    near = (centre[:, None, :] + np.stack(np.meshgrid(span, span, span, indexing="ij"), -1).reshape(1, -1, 3))
    near = np.unique(near.reshape(-1, 3), axis=0).astype(np.int32)
    keys = o3c.Tensor.from_numpy(near).to(smap.device)
    _, mask = smap.grid.hashmap().find(keys)
    return keys[mask]


def contact_voxels(smap: "SemanticMap", point: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray,
                                                                                    np.ndarray]:
    """(voxels (m, 3), flat indices (m,), distances (m,)) of the contact voxels around ``point``: the
    observed voxels within ``radius`` and the semantic band plus one voxel of the surface; where there are
    none (a contact smaller than the voxels, or a grazing surface whose projective distances exceed the
    band), the observed corners of the voxel cell the point lies in, those that define the surface there."""
    s = smap.settings
    r = int(np.ceil(max(radius, s.voxel_size) / s.voxel_size))
    span = np.arange(-r, r + 1)
    offsets = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    voxels = np.round(point / s.voxel_size).astype(np.int64) + offsets
    dist = np.linalg.norm(voxels * s.voxel_size - point, axis=1)
    cell = np.floor(point / s.voxel_size).astype(np.int64)
    corner = np.all((voxels >= cell) & (voxels <= cell + 1), axis=1)
    flat = smap.flat_indices(voxels)
    keep = ((dist <= radius) | corner) & (flat >= 0)
    voxels, flat, dist, corner = voxels[keep], flat[keep], dist[keep], corner[keep]
    weight = smap.read_attribute("weight", flat)[:, 0]
    sdf = smap.read_attribute("tsdf", flat)[:, 0] * s.sdf_trunc
    keep = (weight > 0) & (dist <= radius) & (np.abs(sdf) <= s.semantic_band + s.voxel_size)
    if not keep.any():
        keep = (weight > 0) & corner
    return voxels[keep], flat[keep], dist[keep]


def _touch(smap: "SemanticMap", point: np.ndarray, samples: np.ndarray, radius: float,
           distance: float | None) -> ProbeResult:
    voxels, flat, dist = contact_voxels(smap, point, radius)
    if len(flat) == 0:
        return _miss(f"no observed voxel within {radius:g} m of the contact point", samples)
    _, grad, ok = sample_tsdf(smap, point[None])
    n = np.linalg.norm(grad[0])
    normal = grad[0] / n if ok[0] and n > 0 else None
    w = np.exp(-(dist / radius) ** 2)
    w /= w.sum()
    beta, _ = smap.read_beta(flat)
    vision = class_probabilities(beta.astype(np.float64))
    table = smap.segments
    seg = table.resolve(smap.read_attribute("segment", flat)[:, 0].astype(np.int64))
    labelled = seg[seg > 0]
    segment = int(np.bincount(labelled).argmax()) if len(labelled) else 0
    centres = voxels * smap.settings.voxel_size
    before = w @ table.posterior(vision, seg, centres)
    look = int(np.argmax(w @ vision))
    prior = segment_vision(smap, segment, look) if segment else w @ vision
    mean, _, n = drag_statistics(samples)
    table.add_drag(segment, look, point, radius, drag_log_evidence(samples, smap.touch_model), prior, mean, n)
    # The surface's friction at the contact: the seed's update (eq. 7-13 as corrected) of the contact voxels'
    # Normal-Gamma. Its Dirichlet is not written: touch speaks for the class through the drag records,
    # apart from vision's capped evidence, so later frames cannot wash it out.
    _, *new_ng = bmm_update_sequence(beta, *smap.ng.read(flat, voxels), samples)
    smap.ng.write(flat, voxels, tuple(new_ng))
    after = w @ table.posterior(vision, seg, centres)
    mode = ("segment" if table.agrees(segment, look) else "local: the segment's drags disagree") if segment \
        else "local: no segment"
    return ProbeResult(True, "", point, normal, distance, samples, voxels, w, before, after, segment, mode)


def segment_vision(smap: "SemanticMap", segment: int, look: int) -> np.ndarray:
    """(k,) mean vision class belief (eq. 5) of the voxels of ``segment`` that vision sees as ``look``."""
    seg, flat, _ = voxel_segments(smap)
    beta, _ = smap.read_beta(flat[seg == segment])
    p = class_probabilities(beta.astype(np.float64))
    same = p.argmax(axis=1) == look
    return (p[same] if same.any() else p).mean(axis=0)


def apply_probe(smap: "SemanticMap", spec: dict, pose: np.ndarray | None = None,
                intrinsics: Any = None) -> ProbeResult:
    """Apply one probe given as in ``probes.json`` (parsed by ``scenes.formats.probes``): ``point``, ``ray``,
    or ``pixel`` of a camera at ``pose`` with ``intrinsics``; ``friction`` a value or samples in the order
    measured, and optionally ``radius``."""
    samples = np.atleast_1d(np.asarray(spec["friction"], dtype=np.float64))
    radius = spec.get("radius")
    if "point" in spec:
        return probe_point(smap, np.asarray(spec["point"], dtype=np.float64), samples, radius)
    if "ray" in spec:
        ray = np.asarray(spec["ray"], dtype=np.float64)
        return probe_ray(smap, ray[:3], ray[3:], samples, radius)
    if pose is None or intrinsics is None:
        raise InputError("a pixel probe needs the pose and intrinsics of its frame")
    return probe_pixel(smap, pose, intrinsics, *spec["pixel"], samples, radius)
