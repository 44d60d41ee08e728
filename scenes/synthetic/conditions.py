"""Real-world recording conditions reproduced on the synthetic scenes, for tests and the benchmark.

``close_range(frames)`` is a hand-held close-range recording like a RealSense held over a box on a desk:
the ``cone`` scene's concrete block seen from 0.3-0.6 m, the camera moving about ``step`` metres a frame
on a slow arc with hand shake, and ``dropout`` of the depth pixels missing in blobs (as a stereo camera
loses dark, shiny and too-near surfaces), on top of the sensor model's own holes.
"""
from __future__ import annotations

import cv2
import numpy as np

from scenes.sequence import Frame, LazyFrames, Sequence
from scenes.synthetic.layouts import cone_layout
from scenes.synthetic.make import FPS
from scenes.synthetic.render import render
from scenes.synthetic.scene import SyntheticScene
from scenes.synthetic.sensor import DepthNoise, d435_intrinsics
from scenes.synthetic.trajectory import hand_held, look_at

CLOSE_TARGET = np.array([-0.55, 0.4, 0.1])
"""The concrete block of the ``cone`` scene, which the close-range camera circles."""
HOLE_SCALE = 40
"""Blob size of the depth holes: the hole field is white noise on a grid this many pixels coarse, smoothed."""


def blob_holes(shape: tuple[int, int], fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool mask of about ``fraction`` of the pixels, in smooth blobs ``HOLE_SCALE`` pixels across."""
    h, w = shape
    coarse = rng.normal(size=(max(2, h // HOLE_SCALE + 2), max(2, w // HOLE_SCALE + 2))).astype(np.float32)
    field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    return field < np.quantile(field, fraction)


def close_range_poses(frames: int, step: float, seed: int) -> np.ndarray:
    """(frames, 4, 4) camera-to-world poses on an arc around ``CLOSE_TARGET`` whose radius sweeps 0.32-0.48 m,
    about ``step`` metres apart, with hand shake."""
    a = np.arange(frames) * step / 0.5
    radius = 0.4 + 0.08 * np.sin(a * 1.7)
    eyes = CLOSE_TARGET + np.column_stack([radius * np.cos(a + 2.2), radius * np.sin(a + 2.2),
                                           0.3 + 0.04 * np.sin(a * 2.3)])
    poses = np.stack([look_at(e, CLOSE_TARGET) for e in eyes])
    return hand_held(poses, seed, translation_std=0.0015, rotation_std_deg=0.3)


def close_range(frames: int = 60, *, width: int = 640, height: int = 480, step: float = 0.007,
                dropout: float = 0.6, seed: int = 0) -> Sequence:
    """A close-range hand-held sequence (see the module docstring) with ground-truth poses; each frame's
    depth has ``dropout`` of its pixels missing in blobs (pixels the sensor model already lost count)."""
    layout = cone_layout()
    scene = SyntheticScene("close_range", layout.objects, lighting=layout.lighting)
    intr = d435_intrinsics(width, height)
    poses = close_range_poses(frames, step, seed)
    stamps = np.arange(frames) / FPS
    noise = DepthNoise()

    def load(i: int) -> Frame:
        rng = np.random.default_rng([seed, i, 0xC105E])
        f = render(scene, intr, poses[i], noise=noise, rng=rng, timestamp=stamps[i])
        missing = max(0.0, dropout - float(np.mean(f.depth <= 0)))
        share = min(1.0, missing / max(1e-9, float(np.mean(f.depth > 0))))
        f.depth[blob_holes(f.depth.shape, share, rng)] = 0.0
        return f

    return Sequence(intrinsics=intr, frames=LazyFrames(poses, stamps, load), materials=scene.library.names,
                    scene=scene, name="close_range", synthetic=True)
