"""Helpers shared by tests: maps and meshes in forms that compare independently of hash order."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion import SemanticMap, load_map


def voxel_table(smap: SemanticMap | str | Path) -> dict[str, np.ndarray]:
    """Every attribute of every allocated voxel, ordered by block coordinate (independent of hash order),
    with the voxels' integer coordinates, and the sparse Normal-Gamma table ordered by voxel."""
    if not isinstance(smap, SemanticMap):
        smap = load_map(smap)
    keys, buf = smap.active_blocks()
    order = np.lexsort(keys.T[::-1])
    res = smap.settings.block_resolution
    per = smap.voxels_per_block
    flat = (buf[order, None] * per + np.arange(per)).ravel()
    idx = np.arange(per)
    local = np.stack([idx % res, idx // res % res, idx // (res * res)], axis=1)  # Open3D's order: x fastest
    out = {"keys": keys[order], "voxels": (keys[order, None, :].astype(np.int64) * res + local).reshape(-1, 3)}
    for name in smap.channels:
        out[name] = smap.read_attribute(name, flat)
    if hasattr(smap.ng, "export"):
        ng_keys, values = smap.ng.export()
        o = np.lexsort(ng_keys.T[::-1])
        out["ng_keys"] = ng_keys[o]
        for name, v in zip(("ng_a", "ng_kappa", "ng_b", "ng_gamma"), values):
            out[name] = v[o]
    return out


def canonical(mesh) -> tuple:
    """Vertices sorted by position (Open3D's extraction order is not deterministic), triangles as sorted
    vertex triples in that order, properties in that order, colours in that order."""
    order = np.lexsort(mesh.vertices.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tri = np.sort(rank[mesh.triangles], axis=1)
    tri = tri[np.lexsort(tri.T[::-1])]
    return mesh.vertices[order], tri, {k: v[order] for k, v in mesh.properties.items()}, mesh.colors[order]


def world_points(frame, intr) -> np.ndarray:
    """(H, W, 3) world point of each pixel's depth (a frame with ``depth`` and camera-to-world ``pose``)."""
    v, u = np.mgrid[:intr.height, :intr.width]
    z = frame.depth
    pc = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], -1)
    return pc @ frame.pose[:3, :3].T + frame.pose[:3, 3]
