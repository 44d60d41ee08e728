"""Checking what callers hand the map: camera, pose, depth, colour, semantics, points, rays, friction samples.

Every check raises ``InputError`` with a message that names the argument and says what is wrong; the
returned arrays have the dtype and layout the map works in.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from inference.errors import InputError


class Camera(NamedTuple):
    """A pinhole camera: 3x3 matrix ``K`` (float64) and the image size in pixels."""

    K: np.ndarray
    width: int
    height: int


def as_camera(intrinsics: Any, width: int | None = None, height: int | None = None) -> Camera:
    """An intrinsics object (``width, height, fx, fy, cx, cy``, e.g. ``scenes.camera.Intrinsics``) or a 3x3
    matrix with ``width`` and ``height``."""
    if all(hasattr(intrinsics, a) for a in ("width", "height", "fx", "fy", "cx", "cy")):
        w, h = intrinsics.width, intrinsics.height
        fx, fy, cx, cy = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    else:
        try:
            K = np.asarray(intrinsics, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("intrinsics must be an Intrinsics object or a 3x3 camera matrix") from None
        if K.shape != (3, 3):
            raise InputError(f"intrinsics: expected a 3x3 camera matrix, got shape {K.shape}")
        if width is None or height is None:
            raise InputError("intrinsics given as a matrix need width and height")
        w, h = width, height
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise InputError("intrinsics: the camera matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    for name, v in (("width", w), ("height", h)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise InputError(f"intrinsics: {name} must be a positive integer, got {v!r}")
    vals = np.array([fx, fy, cx, cy], dtype=np.float64)
    if not np.all(np.isfinite(vals)) or fx <= 0 or fy <= 0:
        raise InputError(f"intrinsics: fx, fy must be finite and > 0, cx, cy finite (got {vals.tolist()})")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Camera(K, int(w), int(h))


def as_pose(T_wc: Any, name: str = "T_wc") -> np.ndarray:
    """A camera-to-world rigid transform as a 4x4 float64 array (rotation orthonormal to 1e-4)."""
    try:
        T = np.asarray(T_wc, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a 4x4 matrix") from None
    if T.shape != (4, 4):
        raise InputError(f"{name}: expected a 4x4 camera-to-world matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{name} must be finite")
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-9:
        raise InputError(f"{name}: the last row must be [0, 0, 0, 1]")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
        raise InputError(f"{name}: the upper 3x3 block must be a rotation")
    return T


def as_depth(depth: Any, camera: Camera, depth_scale: float | None) -> np.ndarray:
    """(H, W) float32 metres with 0 where invalid, from float metres or uint16 units of ``depth_scale``.

    ``depth_scale`` (units per metre) defaults to 1 for float depth and 1000 for uint16; non-finite and
    negative values count as invalid. Valid float32 metres are returned as they are (not copied).
    """
    d = np.asarray(depth)
    if d.shape != (camera.height, camera.width):
        raise InputError(f"depth: expected shape ({camera.height}, {camera.width}) from the intrinsics, "
                         f"got {d.shape}")
    if d.dtype == np.uint16:
        scale = 1000.0 if depth_scale is None else depth_scale
    elif d.dtype.kind == "f":
        scale = 1.0 if depth_scale is None else depth_scale
    else:
        raise InputError(f"depth must be float (metres) or uint16, got {d.dtype}")
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise InputError(f"depth_scale must be a positive number, got {depth_scale!r}")
    if d.dtype == np.float32 and scale == 1.0 and d.size and d.min() >= 0 and np.isfinite(d.max()):
        return d
    out = d.astype(np.float32, copy=True)
    if scale != 1.0:
        out *= np.float32(1.0 / scale)
    out[~np.isfinite(out) | (out < 0)] = 0.0
    return out


def as_color(color: Any, camera: Camera) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""
    c = np.asarray(color)
    if c.shape != (camera.height, camera.width, 3):
        raise InputError(f"color: expected shape ({camera.height}, {camera.width}, 3), got {c.shape}")
    if c.dtype != np.uint8:
        raise InputError(f"color must be uint8 RGB, got {c.dtype}")
    return c


class Semantics(NamedTuple):
    """Per-pixel class evidence: ``labels`` (H, W) uint8 (255 = none) or ``probs`` (H, W, k) float32."""

    labels: np.ndarray | None
    probs: np.ndarray | None


UNKNOWN_LABEL = 255


def as_instances(instances: Any, camera: Camera) -> np.ndarray | None:
    """None or an (H, W) non-negative integer instance-id image (0 = no instance), as int64."""
    if instances is None:
        return None
    s = np.asarray(instances)
    if s.shape != (camera.height, camera.width) or s.dtype.kind not in "ui":
        raise InputError(f"instances: expected an integer image of shape {(camera.height, camera.width)}, got "
                         f"{s.dtype} {s.shape}")
    if s.dtype.kind == "i" and (s < 0).any():
        raise InputError("instances: ids must be >= 0 (0 = no instance)")
    if s.size and int(s.max()) >= 65536:
        raise InputError("instances: ids must be below 65536")
    return s.astype(np.int64, copy=False)


def as_semantics(semantics: Any, camera: Camera, k: int) -> Semantics | None:
    """None (geometry only), an (H, W) integer label image (255 = unknown) or an (h, w, k) probability map.

    Probability rows need not sum to 1 (they are normalised per pixel); rows of zeros carry no evidence. A
    map of another size than the image's (a segmenter's inference size) is read at the pixel holding each
    image pixel's centre (``fusion.integrate.covering_pixels``): the map integrates as its nearest upsampling
    to the image would, without making it.
    """
    if semantics is None:
        return None
    s = np.asarray(semantics)
    hw = (camera.height, camera.width)
    if s.ndim == 2:
        if s.shape != hw:
            raise InputError(f"semantics: expected a label image of shape {hw}, got {s.shape}")
        if s.dtype.kind not in "ui":
            raise InputError(f"semantics: a label image must be integer (uint8), got {s.dtype}")
        # uint8 (the usual case) in one pass: adding 1 wraps UNKNOWN_LABEL (255) to 0, classes to 1..k.
        if s.dtype != np.uint8 or (s + np.uint8(1) > k).any():
            out_of_range = s[(s >= k) | (s < 0)]
            bad = out_of_range[out_of_range != UNKNOWN_LABEL]
        else:
            bad = s[:0]
        if bad.size:
            raise InputError(f"semantics: labels must be 0..{k - 1} (the library's classes) or "
                             f"{UNKNOWN_LABEL} (unknown); found {int(bad[0])}")
        return Semantics(s.astype(np.uint8, copy=False), None)
    if s.ndim == 3:
        if s.shape[2] != k or not min(s.shape[:2]):
            raise InputError(f"semantics: expected a probability map of shape (h, w, {k}) (the image's size "
                             f"{hw} or any other), got {s.shape}")
        if s.dtype.kind != "f":
            raise InputError(f"semantics: a probability map must be float, got {s.dtype}")
        p = s.astype(np.float32, copy=False)
        if not _finite_nonnegative(p):
            raise InputError("semantics: probabilities must be finite and >= 0")
        return Semantics(None, p)
    raise InputError(f"semantics: expected an (H, W) label image or (H, W, k) probabilities, got {s.shape}")


FLOAT32_INFINITY_BITS = 0x7F800000
"""A float32 read as an unsigned integer is below this exactly when it is a finite number with its sign bit
clear (every NaN and infinity has all exponent bits set; negatives and -0.0 the sign bit)."""


def _finite_nonnegative(p: np.ndarray) -> bool:
    """Whether every value of the float32 array ``p`` is finite and >= 0: one pass over its bits (a frame's
    640x480x15 probabilities in 1.3 ms against 2.5 for its min and max), and the comparisons only when that
    fails (for -0.0, which is >= 0 but has its sign bit set)."""
    if not p.size:
        return True
    if int(np.ascontiguousarray(p).view(np.uint32).max()) < FLOAT32_INFINITY_BITS:
        return True
    lo, hi = p.min(), p.max()
    return bool(lo >= 0 and hi < np.inf)  # NaN fails both comparisons


def as_points(points: Any, name: str = "points") -> np.ndarray:
    """(N, 3) float64 finite points; a single (3,) point becomes (1, 3)."""
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be numeric (N, 3)") from None
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3) or (3,), got {np.shape(points)}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name} must be finite")
    return p


def as_direction(direction: Any) -> np.ndarray:
    """A (3,) unit vector from any non-zero finite 3-vector."""
    d = as_points(direction, "direction")
    if len(d) != 1:
        raise InputError("direction must be one 3-vector")
    n = np.linalg.norm(d[0])
    if n < 1e-12:
        raise InputError("direction must be non-zero")
    return d[0] / n


def as_samples(samples: Any) -> np.ndarray:
    """(n,) float64 friction samples, n >= 1, finite."""
    try:
        s = np.atleast_1d(np.asarray(samples, dtype=np.float64))
    except (TypeError, ValueError):
        raise InputError("friction samples must be a number or a list of numbers") from None
    if s.ndim != 1 or s.size == 0:
        raise InputError("friction samples: give one value or a non-empty 1-D list")
    if not np.all(np.isfinite(s)):
        raise InputError("friction samples must be finite")
    return s


def positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    return v
