"""Size a map's voxel-block grid before integrating, from the frames it will see.

Open3D grows a ``VoxelBlockGrid`` by rehashing to twice the capacity, which copies every attribute array: at
1 cm in a 4 m room each growth step took 4-5 s (measured), longer than the frames around it. Counting the
blocks that the truncation band of a sample of frames falls in gives a capacity that rarely needs to grow.
The blocks Open3D allocates for a pixel lie along its ray within ``sdf_trunc`` of its depth; the estimate counts
the blocks of the two ends of that band and of the surface point, for every ``pixel_step``-th pixel, and
adds a frame's blocks: Open3D activates a frame's blocks only while the grid could hold all of them, allocated
or not, besides its own. The room at 1 cm (45 frames, 640x480) allocates 18,354 blocks, up to 3,700 a frame;
this estimate gives 26,828 (it gave 21,730 without the frame's, so the map grew to 28,840 at the end; and
34,139 when every surface block was dilated to its 26 neighbours). The compiled integrate (``fusion.integrate``)
activates only the blocks a frame adds, which need no such room: on the CPU a recording with poses is sized
without the frame's blocks (the room's 90 frames: 21,720 blocks for the 18,634 it allocates, 26,795 with
them), and as Open3D fills every block of its capacity when the grid is made, that is memory the map no longer
holds (40 KB a block of 8³ voxels with the 15 classes of the default library).
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

import open3d.core as o3c

from fusion.grid import DEFAULT_BLOCK_COUNT, parse_device
from fusion.integrate import compiled_tsdf
from fusion.settings import MapSettings

MARGIN = 1.3
"""Headroom over the estimate for the frames that were not sampled."""
SAMPLES = 12
"""Frames sampled (evenly over the recording) to estimate its extent."""
TRACKED_ROOM = 4
"""A recording without poses is sized from its first frame (the only pose known), times this."""


def estimate_block_count(views: Iterable[tuple[np.ndarray, np.ndarray]], K: np.ndarray, voxel_size: float,
                         block_resolution: int, depth_max: float, sdf_trunc: float, pixel_step: int = 4,
                         frame_room: bool = True) -> int:
    """Blocks of the truncation bands of ``views`` ((depth (H, W) metres, T_wc) pairs): those holding each
    sampled pixel's surface point and the two ends of its band along the ray, and, with ``frame_room``, the
    most blocks of one view (Open3D's integrate activates a frame's blocks only while the grid could hold all
    of them besides its own), times ``MARGIN``."""
    block = voxel_size * block_resolution
    keys = []
    largest = 0
    for depth, T in views:
        d = depth[::pixel_step, ::pixel_step]
        v, u = np.nonzero((d > 0) & (d <= depth_max))
        z = d[v, u].astype(np.float64)
        ray = np.stack([(u * pixel_step - K[0, 2]) / K[0, 0], (v * pixel_step - K[1, 2]) / K[1, 1],
                        np.ones_like(z)], axis=1) @ T[:3, :3].T
        view = np.unique(np.concatenate([_packed(np.floor((ray * t[:, None] + T[:3, 3]) / block))
                                         for t in (z - sdf_trunc, z, z + sdf_trunc)]))
        keys.append(view)
        largest = max(largest, len(view))
    if not keys:
        return 1
    return max(int((len(np.unique(np.concatenate(keys))) + (largest if frame_room else 0)) * MARGIN), 1)


def _packed(blocks: np.ndarray) -> np.ndarray:
    """(n,) int64 keys of integer block coordinates (n, 3), 21 bits each (a million blocks either way of
    the origin): one 1-D sort finds the distinct ones, ten times faster than ``np.unique(axis=0)``."""
    b = blocks.astype(np.int64) + (1 << 20)
    return (b[:, 0] << 42) | (b[:, 1] << 21) | b[:, 2]


def presize(seq: Any, settings: MapSettings, tracked: bool, decoded: dict[int, Any] | None = None,
            device: str | o3c.Device = "CPU:0") -> int:
    """Initial block capacity for mapping ``seq`` (a ``scenes.Sequence``) into a map on ``device``: from
    ``SAMPLES`` frames spread over it when its poses are known (room for a frame's blocks only where Open3D's
    own integrate fuses them), else from its first frame, its blocks and the frame's, times ``TRACKED_ROOM``;
    frames that cannot be decoded are left out. The frames it decoded are put into ``decoded`` (index ->
    frame), when given, so that mapping need not decode them again (a synthetic frame is rendered anew at each read: 0.5 s at
    640x480)."""
    from scenes import FrameError

    n = len(seq.frames)
    picks = np.array([0]) if tracked else np.linspace(0, n - 1, min(SAMPLES, n)).astype(int)
    views = []
    for i in picks:
        try:
            f = seq.frames[int(i)]
        except FrameError:
            continue
        views.append((f.depth, np.eye(4) if tracked else f.pose))
        if decoded is not None:
            decoded[int(i)] = f
    frame_room = tracked or not compiled_tsdf(parse_device(device).get_type() == o3c.Device.DeviceType.CPU)
    estimate = estimate_block_count(views, seq.intrinsics.matrix(), settings.voxel_size,
                                    settings.block_resolution, settings.depth_max, settings.sdf_trunc,
                                    frame_room=frame_room)
    return max(estimate * (TRACKED_ROOM if tracked else 1), DEFAULT_BLOCK_COUNT)
