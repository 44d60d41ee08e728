"""Pre-sizing the grid (``fusion.sizing``): the capacity holds every block Open3D allocates for the recording,
without the 26-neighbour dilation's near doubling."""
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
