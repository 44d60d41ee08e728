"""Touch as a robot would: a few short drags per map segment, chosen from the map alone, then scored.

``touch_segments`` decides from the map only (never from ground truth), the same for one map and one random
generator whatever order Open3D keeps the map's blocks in: every segment of at least
``min_segment_voxels`` observed voxels gets ``DRAGS`` drags at random voxels of it within a voxel of
the surface and inside it (no surface voxel of another segment or look within the contact radius:
``inside_surfaces``),
each moved onto the surface by the probe. The drags are spread over the segment's surfaces (its
voxels by the class vision sees, ``fusion.segments.surface_key``: what one drag speaks for) of that size too,
largest first, one each in turn, so a mask that took in a second object's look still has it touched; a
contact that misses the surface is tried again elsewhere on it (``ATTEMPTS``). What each drag measures is
the world's answer, given by ``friction_at(point, rng)`` (for synthetic scenes ``SimulatedProbe``: consecutive
held-out samples of the material a probe approaching the point meets). ``score_objects``
compares two meshes of the map with the scene's truth, per object: the share of its vertices with the true
class, and the share whose label changed.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from fusion.seams import VoxelIndex
from fusion.segments import surface_key, voxel_segments
from inference.dirichlet import class_probabilities

if TYPE_CHECKING:
    from fusion.grid import SemanticMap
    from fusion.mesh import SemanticMesh

DRAGS = 3
"""Drags per segment."""
DRAG_SAMPLES = 20
"""Consecutive friction samples per drag."""
MIN_SEGMENT_SHARE = 0.005
"""A segment is touched when it holds at least this share of the map's segmented voxels..."""
MIN_SEGMENT_VOXELS = 200
"""... and at least this many voxels."""
ATTEMPTS = 3
"""Contacts tried per drag wanted: a contact off the observed surface is a miss, and the robot tries another."""


APPROACH = 0.02
"""How far out (m) along the map's surface normal the simulated probe starts its approach to a contact."""


class SimulatedProbe:
    """The world's answer to a drag in a synthetic scene: called with (point, rng) it gives ``DRAG_SAMPLES``
    consecutive held-out friction samples of the material a probe approaching ``point`` along the map's
    outward surface normal (the TSDF's gradient there) first meets (``scene.touched``), and ``instance(points)``
    the objects it meets at contact points, for scoring. An object of a material without measurements keeps
    the one friction level its first drag drew for all its drags (``scenes.synthetic.groundtruth``). Ground
    truth answers here only: where to touch is the map's choice (``touch_segments``)."""

    def __init__(self, scene: Any, smap: "SemanticMap") -> None:
        self.scene, self.smap = scene, smap
        self._levels: dict[int, float] = {}
        """Instance -> friction level, for the objects of unmeasured materials touched so far."""

    def _touched(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from fusion.query import sample_tsdf

        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        _, grad, ok = sample_tsdf(self.smap, points)
        length = np.linalg.norm(grad, axis=1, keepdims=True)
        normals = np.where(ok[:, None] & (length > 0), grad / np.maximum(length, 1e-12), 0.0)
        return self.scene.touched(points, normals, APPROACH)

    def __call__(self, point: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        from scenes.synthetic.groundtruth import friction_truth, instance_level

        kind, instance, _ = self._touched(point)
        material = self.scene.library.materials[int(kind[0])]
        if not material.measured and int(instance[0]) not in self._levels:
            self._levels[int(instance[0])] = instance_level(material, rng)
        return friction_truth(material, rng, DRAG_SAMPLES, self._levels.get(int(instance[0])))[1]

    def instance(self, points: np.ndarray) -> np.ndarray:
        """(n,) the instance ids the probe meets at contact points (n, 3)."""
        return self._touched(points)[1]


def min_segment_voxels(segmented: int) -> int:
    """The size below which a segment is not worth touching, in a map of ``segmented`` observed voxels with a
    segment: ``MIN_SEGMENT_SHARE`` of them, at least ``MIN_SEGMENT_VOXELS``."""
    return max(MIN_SEGMENT_VOXELS, int(MIN_SEGMENT_SHARE * segmented))


def touch_segments(smap: "SemanticMap", friction_at: Callable[[np.ndarray, np.random.Generator], np.ndarray],
                   rng: np.random.Generator, drags: int = DRAGS) -> list[dict]:
    """Drag every segment large enough (see the module docstring); returns one record per drag made (a contact
    that missed the surface measured nothing and is not one): segment, contact point, the probe's mode."""
    seg, flat, voxels = voxel_segments(smap)
    order = np.lexsort(voxels.T[::-1])  # voxels by coordinates: Open3D's block order differs from run to run
    seg, flat, voxels = seg[order], flat[order], voxels[order]
    ids, counts = np.unique(seg, return_counts=True)
    size = min_segment_voxels(len(seg))
    surface = np.abs(smap.read_attribute("tsdf", flat)[:, 0] * smap.settings.sdf_trunc) <= smap.settings.voxel_size
    look = class_probabilities(smap.read_beta(flat)[0].astype(np.float64)).argmax(axis=1)
    inside = np.zeros(len(seg), dtype=bool)
    reach = int(np.ceil(smap.settings.contact_radius / smap.settings.voxel_size))
    index = VoxelIndex(smap, voxels[surface], flat[surface])
    inside[surface] = inside_surfaces(index, surface_key(seg, look)[surface], reach)
    out = []
    for s in ids[counts >= size].tolist():
        in_segment = np.flatnonzero(seg == s)
        for group, wanted in _surfaces(look[in_segment], surface[in_segment], size, drags):
            hits = 0
            picks = in_segment[group[rng.permutation(len(group))]]
            for v in first_inside(voxels[picks], inside[picks], ATTEMPTS * wanted):
                point = v * smap.settings.voxel_size
                r = smap.probe_point(point, friction_at(point, rng))
                if r.hit:
                    out.append({"segment": s, "point": r.point, "mode": r.mode, "probe_segment": r.segment})
                    hits += 1
                if hits == wanted:
                    break
    return out


def inside_surfaces(index: VoxelIndex, keys: np.ndarray, reach: int) -> np.ndarray:
    """(n,) which of ``index``'s surface voxels lie inside their surface: no surface voxel of another surface
    (``keys``, ``surface_key``) within ``reach`` voxels of them (a contact's radius). A contact at a surface's
    edge touches what lies beside it as often as the surface (a box's base meets the floor it stands on, where
    masks and vision bleed onto the floor), and its friction then speaks for the wrong surface."""
    span = np.arange(-reach, reach + 1)
    cube = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    return ~index.beside_other(keys, cube[(cube ** 2).sum(axis=1) <= reach * reach])


def first_inside(voxels: np.ndarray, inside: np.ndarray, n: int) -> np.ndarray:
    """The first ``n`` of ``voxels`` (in order) that are ``inside``; the first ``n`` of all when none is."""
    picked = voxels[inside][:n]
    return picked if len(picked) else voxels[:n]


def _surfaces(look: np.ndarray, near: np.ndarray, size: int, drags: int) -> list[tuple[np.ndarray, int]]:
    """A segment's drags spread over its looks: (indices of its voxels near the surface that vision sees as one
    class, drags for them), for the looks of at least ``size`` voxels (all its voxels as one when none is that
    large), largest first, one drag each in turn: 3 drags -> 3 | 2+1 | 1+1+1."""
    looks, n = np.unique(look, return_counts=True)
    order = np.argsort(-n, kind="stable")
    groups = [g for c in looks[order][n[order] >= size] if len(g := np.flatnonzero((look == c) & near))]
    groups = groups or [np.flatnonzero(near)]  # a look with no voxel near the surface gets no drags to waste
    return [(g, len(range(i, drags, len(groups)))) for i, g in enumerate(groups[:drags]) if len(g)]


def score_objects(before: "SemanticMesh", after: "SemanticMesh", truth: Any, drags: list[dict],
                  tolerance: float, contact_instance: Callable[[np.ndarray], np.ndarray] | None = None) -> list[dict]:
    """Per object of the scene: vertices, true material index, share of vertices with the true class before
    and after, share whose label changed, drags whose contact lay on it. ``truth(points)`` gives (material,
    instance, distance) of the nearest scene surface (``SyntheticScene.closest``); vertices farther than
    ``tolerance`` from any surface are left out. ``contact_instance(points)`` names the object each drag's
    contact met (``SimulatedProbe.instance``; default: the nearest surface's)."""
    rows = []
    mat_b, inst_b, dist_b = truth(before.vertices)
    mat_a, inst_a, dist_a = truth(after.vertices)
    contacts = np.array([d["point"] for d in drags]).reshape(-1, 3)
    met = contact_instance or (lambda points: truth(points)[1])
    contact_inst = met(contacts) if len(contacts) else np.zeros(0, dtype=np.int64)
    for i in np.unique(inst_b[dist_b < tolerance]).tolist():
        sel_b = (inst_b == i) & (dist_b < tolerance)
        sel_a = (inst_a == i) & (dist_a < tolerance)
        true = int(np.bincount(mat_b[sel_b]).argmax())
        lb, la = before.properties["label"][sel_b], after.properties["label"][sel_a]
        rows.append({"instance": int(i), "true": true, "vertices": int(sel_b.sum()),
                     "before": float(np.mean(lb == true)), "after": float(np.mean(la == true)),
                     "changed": _changed(before, after, sel_b), "drags": int(np.sum(contact_inst == i))})
    return rows


def _changed(before: "SemanticMesh", after: "SemanticMesh", sel: np.ndarray) -> float:
    """Share of the selected vertices of ``before`` whose label differs at the same vertex of ``after`` (two
    meshes of one map's geometry: the same vertices, perhaps in another order)."""
    ob, oa = np.lexsort(before.vertices.T[::-1]), np.lexsort(after.vertices.T[::-1])
    if not np.array_equal(before.vertices[ob], after.vertices[oa]):
        raise ValueError("score_objects compares two meshes of the same geometry")
    at = np.empty(len(ob), dtype=np.int64)
    at[ob] = oa  # vertex i of before is vertex at[i] of after
    return float(np.mean(before.properties["label"][sel] != after.properties["label"][at[sel]]))
