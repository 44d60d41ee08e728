"""The in-memory form of an RGB-D recording: ``Frame``, a lazily loaded list of frames, and ``Sequence``."""
from __future__ import annotations

from collections.abc import Callable, Iterator
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np

from scenes.camera import Intrinsics
from scenes.formats.files import FrameError


@dataclass
class Frame:
    """One RGB-D frame.

    ``color`` (H, W, 3) uint8 RGB; ``depth`` (H, W) float32 z-depth in metres, 0 where invalid; ``labels``
    (H, W) uint8 material index (255 = unknown) and ``instances`` (H, W) uint16 (0 = background) when known;
    ``pose`` the camera-to-world 4x4 float64 ``T_wc``; ``timestamp`` in seconds.
    """

    color: np.ndarray
    depth: np.ndarray
    labels: np.ndarray | None
    instances: np.ndarray | None
    pose: np.ndarray
    timestamp: float

    @property
    def T_wc(self) -> np.ndarray:
        """The camera-to-world pose (the same array as ``pose``)."""
        return self.pose


class LazyFrames(SequenceABC):
    """A read-only list of frames produced on access by ``load(i)``; poses and timestamps are known upfront.

    ``faults`` {index: reason} names frames known to be bad before any pixel is decoded (a bad pose, an image
    of the wrong size): accessing one raises ``FrameError(reason)``, so that a caller skips it as it skips a
    frame that cannot be decoded, while the other frames keep their indices.

    Nothing is cached: iterating twice loads (or renders) every frame twice, and memory stays flat.
    """

    def __init__(self, poses: np.ndarray, timestamps: np.ndarray, load: Callable[[int], Frame],
                 faults: dict[int, str] | None = None):
        self.poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        self.timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
        if len(self.poses) != len(self.timestamps):
            raise ValueError("LazyFrames: poses and timestamps differ in length")
        self.faults = dict(faults or {})
        if any(not 0 <= i < len(self.poses) for i in self.faults):
            raise ValueError("LazyFrames: a fault names a frame index out of range")
        self._decode = load

    def _load(self, i: int) -> Frame:
        if i in self.faults:
            raise FrameError(self.faults[i])
        return self._decode(i)

    def __len__(self) -> int:
        return len(self.poses)

    @overload
    def __getitem__(self, i: int) -> Frame: ...

    @overload
    def __getitem__(self, i: slice) -> list[Frame]: ...

    def __getitem__(self, i: int | slice) -> Frame | list[Frame]:
        if isinstance(i, slice):
            return [self._load(j) for j in range(*i.indices(len(self)))]
        n = len(self)
        j = int(i) + n if int(i) < 0 else int(i)
        if not 0 <= j < n:
            raise IndexError(f"frame index {i} out of range for {n} frames")
        return self._load(j)

    def __iter__(self) -> Iterator[Frame]:
        return (self._load(j) for j in range(len(self)))


@dataclass
class Sequence:
    """A recording with what is known about it.

    ``materials`` names the label indices; ``instances`` is the per-object ground truth (dicts with id, name,
    true_material, looks_like, friction, probe_point), empty when unknown; ``probes`` are touch measurements
    as in ``probes.json``; ``scene`` is the synthetic scene (with ``raycast``) or None for recordings read
    from disk; ``depth_scale`` the stored depth units per metre used when writing; ``synthetic`` whether
    the frames were rendered by ``scenes.synthetic`` (in memory, or a folder it wrote), which is what the
    bundled segmentation models were trained on.
    """

    intrinsics: Intrinsics
    frames: SequenceABC[Frame]
    materials: list[str] = field(default_factory=list)
    instances: list[dict[str, Any]] = field(default_factory=list)
    probes: list[dict[str, Any]] = field(default_factory=list)
    scene: Any = None
    name: str = ""
    depth_scale: float = 1000.0
    synthetic: bool = False

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) camera-to-world poses, without loading any image where the frames allow."""
        if isinstance(self.frames, LazyFrames):
            return self.frames.poses
        return np.stack([f.pose for f in self.frames]) if len(self.frames) else np.zeros((0, 4, 4))

    @property
    def timestamps(self) -> np.ndarray:
        """(N,) frame timestamps in seconds."""
        if isinstance(self.frames, LazyFrames):
            return self.frames.timestamps
        return np.array([f.timestamp for f in self.frames], dtype=np.float64)
