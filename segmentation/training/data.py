"""Training frames from the randomised synthetic scenes (``scenes.training_frames``), cached as .npz files.

``training_frames`` draws random scenes only (never the named ones) and without camouflage, so every pixel's
material label is also the material it looks like: exactly what an appearance model can learn.
"""
from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes import training_frames

CACHE = Path(os.environ.get("TOUCHMAP_SEG_CACHE", "/tmp/touchmap_seg"))
"""Where rendered frames are cached (outside the repository)."""
WIDTH, HEIGHT = 320, 240
GENERATOR = 2
"""Version of ``scenes.training_frames`` in the cache's file names (2: indoor rooms joined the ground scenes)."""


@dataclass(frozen=True)
class FrameArrays:
    """``color`` [N, H, W, 3] uint8, ``labels`` [N, H, W] uint8 (255: no surface), ``instances`` [N, H, W]
    uint16 (0: no surface)."""

    color: np.ndarray
    labels: np.ndarray
    instances: np.ndarray


def load_frames(seeds: int | Sequence[int], n: int, width: int = WIDTH, height: int = HEIGHT,
                cache: Path = CACHE) -> FrameArrays:
    """``n`` training frames for each seed of ``seeds``, rendered once per seed and then read from ``cache``."""
    parts = [_seed_frames(seed, n, width, height, cache) for seed in ([seeds] if isinstance(seeds, int) else seeds)]
    return FrameArrays(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("color", "labels", "instances")))


def _seed_frames(seed: int, n: int, width: int, height: int, cache: Path) -> FrameArrays:
    path = cache / f"frames_v{GENERATOR}_seed{seed}_n{n}_{width}x{height}.npz"
    if not path.is_file():
        t0 = time.monotonic()
        frames = list(training_frames(seed, n, width, height))
        cache.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, color=np.stack([f.color for f in frames]), labels=np.stack([f.labels for f in frames]),
                 instances=np.stack([f.instances for f in frames]))
        tmp.replace(path)
        print(f"rendered {n} frames in {time.monotonic() - t0:.0f}s -> {path}", flush=True)
    with np.load(path) as z:
        return FrameArrays(z["color"], z["labels"], z["instances"])
