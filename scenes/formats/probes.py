"""``probes.json``: touch measurements, each located by a point, a ray or a pixel of a frame.

An entry is one of {"point": [x, y, z]}, {"ray": [ox, oy, oz, dx, dy, dz]} or {"pixel": [u, v], "frame": i}
(world coordinates in metres, pixel coordinates of frame i's image), with "friction": a value or a non-empty
list of samples, and optionally "radius" (metres, > 0 and at most ``MAX_RADIUS``).
"""
from __future__ import annotations

import math
from typing import Any

from inference.errors import InputError

_LOCATORS = {"point": 3, "ray": 6, "pixel": 2}
_KEYS = {"point", "ray", "pixel", "frame", "friction", "radius"}
MAX_FRICTION = 3.0
"""Larger coefficients of friction are not physical for the terrain this maps (the data's maximum is 0.82)."""
MAX_RADIUS = 1.0
"""The largest contact radius (m): a probe's contact is fingertip- to hand-sized, and a metre already reaches
some four million voxels of a 1 cm map."""


def _numbers(value: object, n: int, where: str, key: str) -> list[float]:
    if (not isinstance(value, list) or len(value) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
        raise InputError(f"{where}: {key!r} must be a list of {n} numbers")
    if not all(math.isfinite(x) for x in value):
        raise InputError(f"{where}: {key!r} contains NaN or infinity")
    return [float(x) for x in value]


def _friction(value: object, where: str) -> float | list[float]:
    values = value if isinstance(value, list) else [value]
    if not values or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in values):
        raise InputError(f"{where}: 'friction' must be a number or a non-empty list of numbers")
    if not all(math.isfinite(x) and 0 <= x <= MAX_FRICTION for x in values):
        bad = next(x for x in values if not (math.isfinite(x) and 0 <= x <= MAX_FRICTION))
        raise InputError(f"{where}: friction values must be finite and between 0 and {MAX_FRICTION:g} "
                         f"(coefficients of friction), got {bad!r}")
    return [float(x) for x in values] if isinstance(value, list) else float(value)


def parse_probe(entry: object, where: str, n_frames: int, width: int, height: int) -> dict[str, Any]:
    """Check one probe entry (see the module docstring) and return a clean copy."""
    if not isinstance(entry, dict):
        raise InputError(f"{where}: expected an object")
    unknown = set(entry) - _KEYS
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(sorted(map(repr, unknown)))}; "
                         f"allowed: {', '.join(sorted(_KEYS))}")
    locators = [k for k in _LOCATORS if k in entry]
    if len(locators) != 1:
        raise InputError(f"{where}: needs exactly one of 'point', 'ray' or 'pixel', got {locators or 'none'}")
    key = locators[0]
    out: dict[str, Any] = {key: _numbers(entry[key], _LOCATORS[key], where, key)}
    if key == "ray" and not any(out["ray"][3:]):
        raise InputError(f"{where}: the ray direction is zero")
    if key == "pixel":
        frame = entry.get("frame")
        if not isinstance(frame, int) or isinstance(frame, bool) or not 0 <= frame < n_frames:
            raise InputError(f"{where}: 'frame' must be a frame index 0..{n_frames - 1}, got {frame!r}")
        u, v = out["pixel"]
        if not (0 <= u <= width - 1 and 0 <= v <= height - 1):
            raise InputError(f"{where}: pixel ({u}, {v}) is outside the {width}x{height} image")
        out["frame"] = frame
    elif "frame" in entry:
        raise InputError(f"{where}: 'frame' only goes with 'pixel'")
    if "friction" not in entry:
        raise InputError(f"{where}: missing 'friction'")
    out["friction"] = _friction(entry["friction"], where)
    if "radius" in entry:
        r = entry["radius"]
        if not isinstance(r, (int, float)) or isinstance(r, bool) or not math.isfinite(r) or not 0 < r <= MAX_RADIUS:
            raise InputError(f"{where}: 'radius' must be a number > 0 and at most {MAX_RADIUS:g} (metres), got {r!r}")
        out["radius"] = float(r)
    return out


def parse_probes(data: object, origin: str, n_frames: int, width: int, height: int) -> list[dict[str, Any]]:
    """Check a parsed ``probes.json`` (a list of entries); ``origin`` names the file in messages."""
    if not isinstance(data, list):
        raise InputError(f"{origin}: expected a list of probes")
    return [parse_probe(e, f"{origin}: probe {i}", n_frames, width, height) for i, e in enumerate(data)]
