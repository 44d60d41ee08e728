"""Sizing the grid: the pre-sized capacity (``fusion.sizing``) holds every block Open3D allocates for the
recording (and a frame's more, for Open3D's own integrate), without the 26-neighbour dilation's near
doubling, and is kept; a full grid grows 1.5-fold (``fusion.grid.GROWTH``)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import open3d as o3d
import open3d.core as o3c

from fusion.settings import MapSettings
from fusion.sizing import presize
from scenes import make_scene


def allocated_blocks(seq, s: MapSettings) -> tuple[int, int]:
    """(blocks Open3D's integration would allocate over all of ``seq``'s frames (their union), the most
    blocks of one frame)."""
    grid = o3d.t.geometry.VoxelBlockGrid(("tsdf",), (o3c.float32,), (1,), s.voxel_size, s.block_resolution, 1000,
                                         o3c.Device("CPU:0"))
    K = o3c.Tensor(seq.intrinsics.matrix(), o3c.float64)
    blocks, largest = set(), 0
    for f in seq.frames:
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.depth, dtype=np.float32)))
        keys = grid.compute_unique_block_coordinates(depth, K, o3c.Tensor(np.linalg.inv(f.pose), o3c.float64), 1.0,
                                                     s.depth_max, s.trunc_voxel_multiplier).numpy()
        blocks.update(map(tuple, keys))
        largest = max(largest, len(keys))
    return len(blocks), largest


@pytest.mark.parametrize("kernel", ["compiled", "open3d"])
def test_a_presized_map_holds_the_rooms_blocks_without_growing_and_with_little_to_spare(monkeypatch, kernel):
    """Open3D's integrate activates a frame's blocks only while the grid could hold all of them besides its
    own, so its capacity must exceed the recording's blocks by a frame's; the compiled integrate activates
    only the blocks a frame adds, and its capacity holds the recording's blocks with less to spare."""
    from fusion import SemanticMap, integrate
    from inference.library import default_library

    monkeypatch.setattr(integrate, "TSDF_KERNEL", kernel)
    seq = make_scene("room", noise=True, frames=8, width=160, height=120)
    s = MapSettings(voxel_size=0.02)
    used, largest = allocated_blocks(seq, s)
    need = used + largest if kernel == "open3d" else used
    capacity = presize(seq, s, False)
    assert need <= capacity <= 1.5 * need
    if kernel == "compiled":  # no room for a frame: smaller than for Open3D's by about its blocks
        monkeypatch.setattr(integrate, "TSDF_KERNEL", "open3d")
        assert presize(seq, s, False) - capacity >= largest
        monkeypatch.setattr(integrate, "TSDF_KERNEL", kernel)
    frames = list(seq.frames)
    for frames in (frames, frames[:1] * 2):  # the same view twice: with Open3D's, twice its blocks are needed
        seq = replace(seq, frames=frames)
        capacity = presize(seq, s, False)
        m = SemanticMap(default_library(), settings=s, block_count=capacity)
        for f in seq.frames:
            m.integrate(f.depth, f.color, None, seq.intrinsics, f.pose)
        assert m.capacity() == capacity  # the presized capacity was never grown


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
