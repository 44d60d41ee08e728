"""Camera tracking without poses at 640x480: milliseconds per frame and trajectory error (ATE, RMS of camera
positions) on the room and on a close-range recording with poor depth, the tracker against its depth-only,
full-resolution settings (``TrackingSettings.before()``) in the same run.

Before issue 13 (commit e465f53, the same rows measured on this machine on 2026-12-16): room 670 ms per frame,
ATE 6.6 cm, 60/60 frames tracked; close range 1/60 frames tracked."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from fusion import map_sequence
from fusion.tracking import TrackingSettings
from scenes import make_scene
from scenes.sequence import LazyFrames
from scenes.synthetic.conditions import close_range

BEFORE = {"room": "670 ms a frame, ATE 6.6 cm, 60/60 tracked", "close": "1/60 frames tracked"}
"""The same rows before issue 13 (commit e465f53), measured on this machine on 2026-12-16."""
ROOM_FRAMES = 60
"""The first 60 frames of the room's 180-frame loop: 4 cm and 2 degrees a frame, a third of the loop."""
CLOSE_FRAMES = 60


def _unposed(seq, n: int):
    return replace(seq, frames=LazyFrames(np.full((n, 4, 4), np.nan), seq.timestamps[:n], lambda i: seq.frames[i]))


def _measure(seq, n: int, settings: TrackingSettings) -> tuple[float, float, int]:
    """(ms per tracked frame, ATE in metres, frames tracked) of mapping ``seq``'s first ``n`` frames."""
    run = map_sequence(_unposed(seq, n), segmenter="none", tracking=settings)
    idx = sorted(run.trajectory)
    est = seq.poses[0] @ np.stack([run.trajectory[i] for i in idx])
    ate = float(np.sqrt(np.mean(np.sum((est[:, :3, 3] - seq.poses[idx, :3, 3]) ** 2, axis=1))))
    return 1e3 * run.seconds["tracking"] / max(1, len(run.used) - 1), ate, len(run.used)


def run() -> list[dict]:
    rows = []
    room = make_scene("room", noise=True, frames=180)
    close = close_range(CLOSE_FRAMES)
    for key, label, seq, n, target in (("room", "room", room, ROOM_FRAMES, None),
                                       ("close", "close range, 60% depth dropout, 7 mm a frame", close, CLOSE_FRAMES,
                                        0.01)):
        ms, ate, used = _measure(seq, n, TrackingSettings())
        ms0, ate0, used0 = _measure(seq, n, TrackingSettings.before())
        rows.append({"name": f"tracking {label}: ms per frame", "value": ms, "unit": "ms",
                     "note": f"{ms / ms0:.2f}x the depth-only full-resolution settings ({ms0:.0f} ms)"})
        rows.append({"name": f"tracking {label}: ATE", "value": ate * 100, "unit": "cm",
                     **({"target": f"<= {target * 100:g}, >= 95% tracked", "ok": ate <= target and used >= 0.95 * n}
                        if target else {}),
                     "note": f"{used}/{n} frames tracked; depth-only full-resolution: ATE {ate0 * 100:.2f} cm, "
                             f"{used0}/{n} tracked; before issue 13: {BEFORE[key]}"})
    return rows
