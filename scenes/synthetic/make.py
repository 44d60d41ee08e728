"""Synthetic sequences: ``make_scene`` for the named and random scenes, ``training_frames`` for training."""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.sequence import Frame, LazyFrames, Sequence
from scenes.synthetic.groundtruth import ground_truth
from scenes.synthetic.layouts import NAMED_LAYOUTS, NAMED_SCENES, Layout, random_room, random_scene
from scenes.synthetic.render import render
from scenes.synthetic.scene import SyntheticScene
from scenes.synthetic.sensor import DepthNoise, d435_intrinsics

FPS = 30.0
"""Frame rate of the timestamps."""
RANDOM_CAMOUFLAGE = 0.25
"""Probability that an object of a ``random:SEED`` scene looks like another material (training uses 0)."""
TRAINING_FRAMES_PER_SCENE = 8
TRAINING_ROOM_SHARE = 0.5
"""Share of the training scenes that are ``random_room`` rooms (the rest ``random_scene`` ground scenes)."""


MAX_SIDE = 4096
"""The largest image side (pixels) a synthetic sequence renders (a 4096x4096 frame's float buffers take
about 1 GB)."""


def _check_int(name: str, value: object, minimum: int, maximum: int | None = None) -> int:
    if (not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum
            or (maximum is not None and value > maximum)):
        bound = f">= {minimum}" if maximum is None else f"{minimum}..{maximum}"
        raise InputError(f"{name} must be an integer {bound}, got {value!r}")
    return int(value)


def _layout(name: str) -> Layout:
    if not isinstance(name, str):
        raise InputError(f"scene name must be a string, got {name!r}")
    if name in NAMED_LAYOUTS:
        return NAMED_LAYOUTS[name]()
    for prefix, make in (("random:", random_scene), ("random-room:", random_room)):
        if name.startswith(prefix):
            tail = name[len(prefix):]
            if not (tail.isascii() and tail.isdigit()):
                raise InputError(f"scene {name!r}: expected {prefix}SEED with SEED a non-negative integer")
            return make(int(tail), camouflage=RANDOM_CAMOUFLAGE)
    raise InputError(f"unknown scene {name!r}; choose one of {', '.join(NAMED_SCENES)}, random:SEED (ground) "
                     "or random-room:SEED (indoor)")


def _frame_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, index, 0xD435])


def make_scene(name: str, *, noise: bool = True, frames: int | None = None, width: int = 640,
               height: int = 480, seed: int = 0) -> Sequence:
    """A synthetic sequence of the scene ``name`` (cone, board, ice, room, random:SEED or random-room:SEED).

    ``frames`` samples the scene's default trajectory that many times (None: its default count); ``seed``
    drives the hand-held shake, the sensor noise (``noise`` switches it) and the ground-truth friction
    draws. Frames are rendered when accessed; the same arguments always give the same frames.
    """
    layout = _layout(name)
    n = layout.default_frames if frames is None else _check_int("frames", frames, 1)
    intr = d435_intrinsics(_check_int("width", width, 1, MAX_SIDE), _check_int("height", height, 1, MAX_SIDE))
    seed = _check_int("seed", seed, 0)
    scene = SyntheticScene(layout.name, layout.objects, lighting=layout.lighting)
    poses = layout.trajectory(n, seed)
    timestamps = np.arange(n) / FPS
    model = DepthNoise() if noise else None

    def load(i: int) -> Frame:
        return render(scene, intr, poses[i], noise=model, rng=_frame_rng(seed, i), timestamp=timestamps[i])

    instances, probes = ground_truth(scene, np.random.default_rng([seed, 0x6717]))
    return Sequence(intrinsics=intr, frames=LazyFrames(poses, timestamps, load), materials=scene.library.names,
                    instances=instances, probes=probes, scene=scene, name=layout.name, synthetic=True)


def training_frames(seed: int, n: int, width: int, height: int) -> Iterator[Frame]:
    """``n`` noisy frames with labels and instances from random scenes (never the named layouts, no
    camouflage): ground scenes and, a ``TRAINING_ROOM_SHARE`` of them, indoor rooms;
    ``TRAINING_FRAMES_PER_SCENE`` views of each, all determined by ``seed``. Arguments are
    checked at the call; frames are rendered as the iterator is consumed."""
    seed = _check_int("seed", seed, 0)
    n = _check_int("n", n, 0)
    intr = d435_intrinsics(_check_int("width", width, 1, MAX_SIDE), _check_int("height", height, 1, MAX_SIDE))
    return _training_frames(seed, n, intr)


def _training_frames(seed: int, n: int, intr: Intrinsics) -> Iterator[Frame]:
    model = DepthNoise()
    produced = 0
    k = 0
    while produced < n:
        scene_seed = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
        rooms = np.random.default_rng([seed, k, 0x4004]).uniform() < TRAINING_ROOM_SHARE
        layout = (random_room if rooms else random_scene)(scene_seed)
        scene = SyntheticScene(layout.name, layout.objects, lighting=layout.lighting)
        for i, pose in enumerate(layout.trajectory(TRAINING_FRAMES_PER_SCENE, scene_seed)):
            if produced == n:
                return
            yield render(scene, intr, pose, noise=model, rng=_frame_rng(scene_seed, i), timestamp=i / FPS)
            produced += 1
        k += 1
