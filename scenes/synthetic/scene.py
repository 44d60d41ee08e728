"""A synthetic scene: objects (mesh, pose, true material, look) in Open3D's RaycastingScene.

World frame: z up, the floor at z = 0, metres. Instance ids are 1..N in object order (0 = background);
material ids are indices into the material library.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import open3d as o3d

from inference.library import MaterialLibrary, default_library
from scenes.synthetic.meshes import TriMesh

NO_LABEL = 255
"""Label value of pixels and rays that hit no surface."""


@dataclass(frozen=True)
class SceneObject:
    """One object: ``mesh`` in its local frame placed by the object-to-world 4x4 ``pose``.

    ``material`` is what it is made of; ``looks_like`` the material whose texture it wears (camouflage), None
    for its own. ``texture_offset`` (metres) shifts its texture so instances of one material differ.
    ``probe_direction`` is the world direction a probe approaches it from (down onto floors and tops,
    outwards onto walls).
    """

    name: str
    mesh: TriMesh
    material: str
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    looks_like: str | None = None
    texture_offset: tuple[float, float] = (0.0, 0.0)
    probe_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)

    @property
    def look(self) -> str:
        """The material this object appears to be made of."""
        return self.looks_like or self.material

    def world_mesh(self) -> TriMesh:
        """The mesh placed in the world by ``pose``."""
        return self.mesh.transformed(self.pose)


@dataclass(frozen=True)
class Lighting:
    """A directional light plus ambient: shade = ambient + diffuse * max(0, n . direction)."""

    direction: tuple[float, float, float] = (0.35, 0.25, 1.0)
    ambient: float = 0.4
    diffuse: float = 0.7

    def unit_direction(self) -> np.ndarray:
        """The unit vector towards the light."""
        d = np.asarray(self.direction, dtype=np.float64)
        return d / np.linalg.norm(d)


class RayHits(NamedTuple):
    """What rays hit: ``t_hit`` (N,) float32 along each direction (in units of its length; inf = miss),
    ``material`` (N,) uint8 (255 = miss), ``instance`` (N,) uint16 (0 = miss), ``normals`` (N, 3) float32 unit
    world normals facing the ray origin (0 for misses)."""

    t_hit: np.ndarray
    material: np.ndarray
    instance: np.ndarray
    normals: np.ndarray


class SyntheticScene:
    """Objects with per-triangle materials, ready to ray-cast.

    The label of a hit is the material of the hit triangle (``triangle_materials``), its instance the id of
    the object the triangle belongs to.
    """

    def __init__(self, name: str, objects: list[SceneObject], library: MaterialLibrary | None = None,
                 lighting: Lighting | None = None):
        if not objects:
            raise ValueError("a scene needs at least one object")
        if len(objects) > 65535:
            raise ValueError("at most 65535 objects (instance images are 16-bit)")
        self.name = name
        self.objects = list(objects)
        self.library = library or default_library()
        self.lighting = lighting or Lighting()
        self._rc = o3d.t.geometry.RaycastingScene()
        self.triangle_materials: list[np.ndarray] = []
        for obj in self.objects:
            wm = obj.world_mesh()
            gid = self._rc.add_triangles(o3d.core.Tensor(wm.vertices.astype(np.float32)),
                                         o3d.core.Tensor(wm.triangles.astype(np.uint32)))
            if gid != len(self.triangle_materials):
                raise RuntimeError("RaycastingScene returned an unexpected geometry id")
            self.triangle_materials.append(
                np.full(len(wm.triangles), self.library.index(obj.material), dtype=np.uint8))
        self._tri_offset = np.cumsum([0] + [len(m) for m in self.triangle_materials]).astype(np.int64)
        self._tri_material = np.concatenate(self.triangle_materials)
        # Per instance id (0 = background): world-to-local rotation and translation, look material index.
        n = len(self.objects) + 1
        self.world_to_local = np.zeros((n, 3, 4), dtype=np.float32)
        self.look_ids = np.full(n, NO_LABEL, dtype=np.uint8)
        self.texture_offsets = np.zeros((n, 2), dtype=np.float32)
        for i, obj in enumerate(self.objects, start=1):
            inv = np.linalg.inv(np.asarray(obj.pose, dtype=np.float64))
            self.world_to_local[i] = inv[:3, :4]
            self.look_ids[i] = self.library.index(obj.look)
            self.texture_offsets[i] = obj.texture_offset

    @property
    def instance_ids(self) -> list[int]:
        """Instance ids of the objects, in order (1..N)."""
        return list(range(1, len(self.objects) + 1))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (min, max) world corners of all objects."""
        lo, hi = zip(*(o.world_mesh().bounds() for o in self.objects))
        return np.min(lo, axis=0), np.max(hi, axis=0)

    def raycast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Cast rays (N, 3) origins along (N, 3) directions (broadcast); see ``RayHits``."""
        rays = _rays(origins, directions)
        r = self._rc.cast_rays(o3d.core.Tensor(rays))
        t = r["t_hit"].numpy()
        gid = r["geometry_ids"].numpy()
        hit = np.flatnonzero(gid != o3d.t.geometry.RaycastingScene.INVALID_ID)
        material = np.full(len(t), NO_LABEL, dtype=np.uint8)
        instance = np.zeros(len(t), dtype=np.uint16)
        normals = np.zeros((len(t), 3), dtype=np.float32)
        g = gid[hit].astype(np.int64)
        material[hit] = self._tri_material[self._tri_offset[g] + r["primitive_ids"].numpy()[hit]]
        instance[hit] = g + 1
        n = r["primitive_normals"].numpy()[hit]
        facing = np.einsum("ij,ij->i", n, rays[hit, 3:]) > 0
        n[facing] *= -1.0
        normals[hit] = n
        return RayHits(t, material, instance, normals)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For world points (N, 3): (material (N,) uint8 and instance (N,) uint16 of the nearest surface,
        distance (N,) to it): the truth a reconstructed mesh's vertices are scored against."""
        pts = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        r = self._rc.compute_closest_points(o3d.core.Tensor(pts))
        g = r["geometry_ids"].numpy().astype(np.int64)
        material = self._tri_material[self._tri_offset[g] + r["primitive_ids"].numpy().astype(np.int64)]
        distance = np.linalg.norm(r["points"].numpy() - pts, axis=1)
        return material, (g + 1).astype(np.uint16), distance

    def touched(self, points: np.ndarray, normals: np.ndarray,
                approach: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What a probe touches at world points (N, 3) of a reconstructed surface, approaching each along its
        outward normal (N, 3; zero where unknown) from ``approach`` metres out: (material (N,) uint8, instance
        (N,) uint16, distance (N,) from the point to the surface it meets). The first surface along the
        approach is the one touched: the closest one can be a surface another object covers (a floor under a
        4.5 mm patch is as near to a 1 cm voxel's centre as the patch's top). Where the normal is unknown or
        the approach meets nothing within twice ``approach``, the closest surface."""
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        n = np.asarray(normals, np.float64).reshape(-1, 3)
        material, instance, distance = self.closest(pts)
        known = np.flatnonzero(np.linalg.norm(n, axis=1) > 0.5)
        if len(known):
            hits = self.raycast(pts[known] + approach * n[known], -n[known])
            met = np.flatnonzero(hits.t_hit <= 2 * approach)
            at = known[met]
            material[at], instance[at] = hits.material[met], hits.instance[met]
            distance[at] = np.abs(hits.t_hit[met] - approach)
        return material, instance, distance

    def occluded(self, origins: np.ndarray, directions: np.ndarray, t_near: float = 0.0,
                 t_far: float = 1.0) -> np.ndarray:
        """(N,) bool: whether anything lies on each ray between ``t_near`` and ``t_far`` (direction units)."""
        return self._rc.test_occlusions(o3d.core.Tensor(_rays(origins, directions)),
                                        tnear=t_near, tfar=t_far).numpy()

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: whether points lie inside a closed object.

        A ray straight up from such a point first meets a surface from its back; this relies on meshes being
        wound outwards (as ``meshes`` builds them) and on planes facing the space they bound.
        """
        r = self._rc.cast_rays(o3d.core.Tensor(_rays(points, np.array([0.0, 0.0, 1.0]))))
        return np.isfinite(r["t_hit"].numpy()) & (r["primitive_normals"].numpy()[:, 2] > 0)


def _rays(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N, 6) contiguous float32 rays from broadcast (N, 3) origins and directions."""
    o, d = np.broadcast_arrays(np.asarray(origins, np.float32).reshape(-1, 3),
                               np.asarray(directions, np.float32).reshape(-1, 3))
    return np.ascontiguousarray(np.concatenate([o, d], axis=1))
