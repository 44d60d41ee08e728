"""The compiled marching cubes (``fusion.marching``): Open3D's mesh, vertex for vertex, in a fixed order."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from fusion import SemanticMap
from fusion.marching import EDGES, cube_table, surface
from fusion.settings import open3d_weight
from inference.library import default_library
from scenes import make_scene


@lru_cache(maxsize=None)
def noisy_map(block_resolution: int = 8) -> SemanticMap:
    """The cone scene with depth noise at 1 cm: many blocks, their borders crossed by the surface, and blocks
    at the map's edge whose neighbours are missing."""
    seq = make_scene("cone", noise=True, frames=8, width=160, height=120, seed=3)
    smap = SemanticMap(default_library(), voxel_size=0.01, block_resolution=block_resolution)
    for f in seq.frames:
        smap.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
    return smap


def _ordered(vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the order of the vertices by position, then normal; the triangles over that order, each turned to
    start at its smallest vertex (so its winding is kept), sorted)."""
    order = np.lexsort(np.concatenate([vertices, normals], axis=1).T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tri = rank[triangles]
    start = tri.argmin(axis=1)[:, None]
    tri = np.take_along_axis(tri, (start + np.arange(3)) % 3, axis=1)
    return order, tri[np.lexsort(tri.T[::-1])]


@pytest.mark.parametrize("block_resolution", [8, 5])
def test_the_compiled_surface_is_open3ds_vertex_for_vertex(block_resolution):
    """At the map's threshold and at a higher one, with Open3D's usual blocks and with 5-voxel ones: the same
    vertices, normals and colours as Open3D's extract_triangle_mesh of the same grid, bit for bit, and the same
    triangles with the same winding."""
    smap = noisy_map(block_resolution)
    for minimum in (smap.settings.weight_threshold, 3.0):
        threshold = open3d_weight(minimum)
        vertices, triangles, normals, colors = surface(smap, threshold)
        ref = smap.grid.extract_triangle_mesh(threshold)
        assert len(vertices) > 5000
        ours, ours_tri = _ordered(vertices, normals, triangles)
        theirs, theirs_tri = _ordered(ref.vertex.positions.numpy(), ref.vertex.normals.numpy(),
                                      ref.triangle.indices.numpy())
        assert np.array_equal(vertices[ours], ref.vertex.positions.numpy()[theirs])
        assert np.array_equal(normals[ours], ref.vertex.normals.numpy()[theirs])
        assert np.array_equal(colors[ours], ref.vertex.colors.numpy()[theirs])
        assert np.array_equal(ours_tri, theirs_tri)


def test_each_cube_pattern_crosses_the_edges_whose_corners_differ_in_sign():
    """The table read from Open3D: a pattern's triangles use exactly the edges whose two corners lie on
    different sides of the surface, each crossed edge at least once; no triangles for all-in or all-out."""
    tri_table, edge_mask = cube_table()
    corners = np.arange(8)
    for c in range(256):
        inside = (c >> corners) & 1
        start = EDGES[:, 0] + 2 * EDGES[:, 1] + 4 * EDGES[:, 2]
        end = start + (1 << EDGES[:, 3])
        crossed = {e for e in range(12) if inside[start[e]] != inside[end[e]]}
        used = set(tri_table[c][tri_table[c] >= 0].tolist())
        assert used == crossed == {e for e in range(12) if edge_mask[c] >> e & 1}, c
        assert (len(used) == 0) == (c in (0, 255))


def test_the_surface_does_not_depend_on_where_the_grid_holds_its_blocks():
    """The same blocks allocated in another order (so at other buffer rows, listed in another order) give the
    same arrays in the same order: vertices follow the blocks' coordinates, not Open3D's hash order."""
    import open3d.core as o3c

    smap = noisy_map()
    threshold = open3d_weight(smap.settings.weight_threshold)
    before = surface(smap, threshold)
    hm = smap.grid.hashmap()
    buf = hm.active_buf_indices().to(o3c.int64)
    shuffled = o3c.Tensor(np.random.default_rng(0).permutation(len(buf)))
    copy = SemanticMap(default_library(), voxel_size=0.01)
    copy.reserve(smap.capacity())
    rows, _ = copy.grid.hashmap().activate(hm.key_tensor()[buf[shuffled]])
    for name in smap.channels:
        copy.grid.attribute(name)[rows.to(o3c.int64)] = smap.grid.attribute(name)[buf[shuffled]]
    assert not np.array_equal(copy.active_blocks()[0], smap.active_blocks()[0])
    after = surface(copy, threshold)
    for a, b in zip(before, after):
        assert np.array_equal(a, b)
