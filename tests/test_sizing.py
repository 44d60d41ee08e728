"""Sizing the grid: the pre-sized capacity (``fusion.sizing``) holds every block Open3D allocates for the
recording, without the 26-neighbour dilation's near doubling; a full grid grows 1.5-fold
(``fusion.grid.GROWTH``)."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from fusion.settings import MapSettings
from fusion.sizing import presize
from scenes import make_scene


def allocated_blocks(seq, s: MapSettings) -> int:
    """Blocks Open3D's integration would allocate over all of ``seq``'s frames (their union)."""
    grid = o3d.t.geometry.VoxelBlockGrid(("tsdf",), (o3c.float32,), (1,), s.voxel_size, s.block_resolution, 1000,
                                         o3c.Device("CPU:0"))
    K = o3c.Tensor(seq.intrinsics.matrix(), o3c.float64)
    blocks = set()
    for f in seq.frames:
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.depth, dtype=np.float32)))
        keys = grid.compute_unique_block_coordinates(depth, K, o3c.Tensor(np.linalg.inv(f.pose), o3c.float64), 1.0,
                                                     s.depth_max, s.trunc_voxel_multiplier).numpy()
        blocks.update(map(tuple, keys))
    return len(blocks)


def test_presized_capacity_holds_the_rooms_blocks_with_little_to_spare():
    seq = make_scene("room", noise=True, frames=8, width=160, height=120)
    s = MapSettings(voxel_size=0.02)
    used = allocated_blocks(seq, s)
    capacity = presize(seq, s, False)
    assert used <= capacity <= 1.5 * used


def test_a_full_map_grows_by_half_its_capacity_keeping_its_blocks():
    from fusion import SemanticMap
    from inference.library import default_library

    seq = make_scene("cone", noise=False, frames=1, width=80, height=60)
    f = seq.frames[0]
    m = SemanticMap(default_library(), voxel_size=0.02)
    m.integrate(f.depth, f.color, None, seq.intrinsics, f.pose)
    used, capacity = m.block_count(), m.capacity()
    keys = {tuple(k) for k in m.active_blocks()[0]}
    m.make_room(capacity - used + 1)
    assert m.capacity() == int(1.5 * capacity)
    assert {tuple(k) for k in m.active_blocks()[0]} == keys
