"""Size a map's voxel-block grid before integrating, from the frames it will see.

Open3D grows a ``VoxelBlockGrid`` by rehashing to twice the capacity, which copies every attribute array: at
1 cm in a 4 m room each growth step took 4-5 s (measured), longer than the frames around it. Counting the
blocks that the depth of a sample of frames falls in (with one block of margin for the truncation band)
gives a capacity that rarely needs to grow.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from fusion.grid import DEFAULT_BLOCK_COUNT
from fusion.settings import MapSettings

MARGIN = 1.3
"""Headroom over the estimate for the frames that were not sampled."""
SAMPLES = 12
"""Frames sampled (evenly over the recording) to estimate its extent."""
TRACKED_ROOM = 4
"""A recording without poses is sized from its first frame (the only pose known), times this."""


def estimate_block_count(views: Iterable[tuple[np.ndarray, np.ndarray]], K: np.ndarray, voxel_size: float,
                         block_resolution: int, depth_max: float, pixel_step: int = 8) -> int:
    """Blocks touched by the surfaces in ``views`` ((depth (H, W) metres, T_wc) pairs), dilated by one block,
    times ``MARGIN``."""
    block = voxel_size * block_resolution
    keys = []
    for depth, T in views:
        d = depth[::pixel_step, ::pixel_step]
        v, u = np.nonzero((d > 0) & (d <= depth_max))
        z = d[v, u].astype(np.float64)
        x = (u * pixel_step - K[0, 2]) / K[0, 0] * z
        y = (v * pixel_step - K[1, 2]) / K[1, 1] * z
        pts = np.stack([x, y, z], axis=1) @ T[:3, :3].T + T[:3, 3]
        keys.append(np.floor(pts / block).astype(np.int64))
    if not keys:
        return 1
    base = np.unique(np.concatenate(keys), axis=0)
    offsets = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])
    dilated = np.unique((base[:, None, :] + offsets[None]).reshape(-1, 3), axis=0)
    return max(int(len(dilated) * MARGIN), 1)


def presize(seq: Any, settings: MapSettings, tracked: bool) -> int:
    """Initial block capacity for mapping ``seq`` (a ``scenes.Sequence``): from ``SAMPLES`` frames spread over
    it when its poses are known, else from its first frame times ``TRACKED_ROOM``; frames that cannot be
    decoded are left out."""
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
    estimate = estimate_block_count(views, seq.intrinsics.matrix(), settings.voxel_size,
                                    settings.block_resolution, settings.depth_max)
    return max(estimate * (TRACKED_ROOM if tracked else 1), DEFAULT_BLOCK_COUNT)
