"""The map's surface by marching cubes, compiled: the same mesh as Open3D's ``extract_triangle_mesh``, without
holding Python's GIL.

Open3D's extraction of the room's map (1.36 M vertices) takes 1.4-1.9 s on both cores of this machine and holds
the GIL all the while, so nothing else of the export moves meanwhile (bench ``process``). ``surface`` runs the
same marching cubes in ``fusion.kernels.marching_cubes`` on one core, releasing the GIL: the map is written,
tallied and drawn beside it. Its output is Open3D's vertex for vertex (positions, normals and colours computed
as Open3D computes them; tests/test_marching.py compares the two), in a fixed order (blocks by coordinate,
voxels, axes) where Open3D's depends on its threads.

The triangles of each of the 256 sign patterns of a cube are Open3D's own, read once from Open3D itself
(``cube_table``): one extraction of 256 blocks, each holding one cube of one pattern, with every crossing at
its edge's midpoint. The table is the classic one of marching cubes (Lorensen and Cline, SIGGRAPH 1987)."""
from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d
import open3d.core as o3c

from fusion.query import kernels

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

EDGES = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 1, 1, 0],
                  [0, 0, 0, 1], [1, 0, 0, 1], [0, 0, 1, 1], [1, 0, 1, 1],
                  [0, 0, 0, 2], [1, 0, 0, 2], [0, 1, 0, 2], [1, 1, 0, 2]], dtype=np.int64)
"""A cube's 12 edges: the offset (0 or 1 a coordinate) of the corner each starts from, and its axis."""
NEIGHBOURS = np.array([[dx, dy, dz] for dz in (-1, 0, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
"""Block offsets of a block's 27 neighbours (itself among them), x fastest, as ``kernels._nb_row`` indexes them."""


@lru_cache(maxsize=1)
def cube_table() -> tuple[np.ndarray, np.ndarray]:
    """(tri_table (256, 16) int64: each sign pattern's triangles as ``EDGES`` indices in Open3D's vertex order,
    -1 after the last; edge_mask (256,) int64: the edges each pattern crosses). Pattern bit c is corner
    (c & 1, c >> 1 & 1, c >> 2 & 1) inside (TSDF < 0). Read from Open3D: pattern c is a cube at voxel 0 of
    block (2c, 0, 0), its corners at TSDF -0.5 (inside) or 0.5 and weight 1, every other voxel at weight 0."""
    res = 8
    grid = o3d.t.geometry.VoxelBlockGrid(("tsdf", "weight"), (o3c.float32, o3c.float32), (1, 1), 1.0, res, 512,
                                         o3c.Device("CPU:0"))
    keys = np.zeros((256, 3), dtype=np.int32)
    keys[:, 0] = 2 * np.arange(256)
    buf = grid.hashmap().activate(o3c.Tensor(keys))[0].numpy().astype(np.int64)
    tsdf = grid.attribute("tsdf").numpy().reshape(-1, res ** 3)
    weight = grid.attribute("weight").numpy().reshape(-1, res ** 3)
    tsdf[buf], weight[buf] = 1.0, 0.0
    corners = np.arange(8)
    local = (corners & 1) + res * ((corners >> 1) & 1) + res * res * (corners >> 2)
    inside = (np.arange(256)[:, None] >> corners) & 1
    tsdf[buf[:, None], local] = np.where(inside, -0.5, 0.5)
    weight[buf[:, None], local] = 1.0
    mesh = grid.extract_triangle_mesh(0.0)
    points = mesh.vertex.positions.numpy().astype(np.float64)
    pattern = np.floor(points[:, 0] / (2 * res)).astype(np.int64)
    points[:, 0] -= 2 * res * pattern
    axis = np.argmax(np.abs(points - np.round(points)), axis=1)  # the coordinate at the midpoint, .5
    owner = np.floor(points).astype(np.int64)
    edge = np.full(len(points), -1)
    for e, (ox, oy, oz, a) in enumerate(EDGES):
        edge[(owner[:, 0] == ox) & (owner[:, 1] == oy) & (owner[:, 2] == oz) & (axis == a)] = e
    triangles = mesh.triangle.indices.numpy()
    tri_table = np.full((256, 16), -1, dtype=np.int64)
    edge_mask = np.zeros(256, dtype=np.int64)
    for c in range(256):
        mine = triangles[pattern[triangles[:, 0]] == c]  # one cube's triangles keep Open3D's order
        tri_table[c, :3 * len(mine)] = edge[mine].reshape(-1)
        for e in np.unique(edge[mine]):
            edge_mask[c] |= 1 << int(e)
    if (edge < 0).any() or (tri_table[:, 15] >= 0).any():
        raise RuntimeError("Open3D's marching cubes did not give one vertex per crossed edge")  # never seen
    return tri_table, edge_mask


def neighbour_table(keys: np.ndarray) -> np.ndarray:
    """(m, 27) int64: the position in ``keys`` (m, 3) of each block's neighbours (``NEIGHBOURS``), -1 where a
    neighbour is not among them. Found by sorting the keys packed into one integer, so a map spread over a
    large box of blocks needs no table over it."""
    lo = keys.min(axis=0) - 1
    span = keys.max(axis=0) - lo + 2

    def packed(k: np.ndarray) -> np.ndarray:
        return ((k[..., 0] - lo[0]) * span[1] + (k[..., 1] - lo[1])) * span[2] + (k[..., 2] - lo[2])

    code = packed(keys.astype(np.int64))
    order = np.argsort(code)
    sorted_code = code[order]
    around = packed(keys.astype(np.int64)[:, None, :] + NEIGHBOURS[None])
    at = np.minimum(np.searchsorted(sorted_code, around), len(keys) - 1)
    return np.where(sorted_code[at] == around, order[at], -1)


def surface(smap: "SemanticMap", threshold: float, blocks: tuple[np.ndarray, np.ndarray] | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (n, 3) float32 in metres, triangles (t, 3) int32, normals (n, 3) float32, colours (n, 3) float32
    RGB 0..255) of a CPU map's surface over voxels of weight above ``threshold`` (Open3D's threshold,
    ``fusion.settings.open3d_weight``), as Open3D's ``extract_triangle_mesh`` gives it: of the whole map, or of
    ``blocks`` (their keys (m, 3) and buffer indices (m,)) as if they were all of it."""
    keys, buf = smap.active_blocks() if blocks is None else blocks
    order = np.lexsort(keys.T[::-1])
    keys, buf = keys[order].astype(np.int64), buf[order]
    tri_table, edge_mask = cube_table()
    res = smap.settings.block_resolution
    return kernels.marching_cubes(
        smap.attribute_view("tsdf").reshape(-1), smap.attribute_view("weight"), smap.attribute_view("color"),
        keys, buf, neighbour_table(keys), res, np.float32(threshold), np.float32(smap.settings.voxel_size),
        EDGES, tri_table, edge_mask)
