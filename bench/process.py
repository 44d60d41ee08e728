"""`process` end to end at room scale, as a user runs it: the room scene at 640x480, 1 cm, one `app.py
process` command per segmenter (``none``: depth and colour alone; ``labels``; ``onnx``, the bundled models),
each a fresh process (start-up, numba's cached kernels and export included), all in one run, and ``none`` once
more with Open3D's own integrate (``TOUCHMAP_TSDF=open3d``), the peer: fusion ratios against it; ``onnx``
once more segmenting every second frame (``--segment-every 2``); the five commands in turns, ``ROUNDS``
times; peak memory of each command (its own ``VmHWM``, see ``bench.peak``). And tracking accuracy without
poses."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import app
from scenes import make_scene, write_sequence

ROOM_FRAMES = 90
"""Room frames: the scene's whole 90-frame walk, as the speed issue measures it (until this version 45, the
walk at twice the step, which counts the start-up costs inside fusion, numba's first call, twice a frame)."""
ROUNDS = 2
"""Each command runs this many times, in turns; a row gives the better round (the least time, the most frames
a second) and its note both: this host's speed moves by 20-30% within minutes. Peak memory is the larger."""
ROOT = Path(__file__).resolve().parents[1]
SPARSE = "onnx, --segment-every 2"
COMMANDS = (("peer", "none", "open3d"), ("none", "none", "compiled"), ("labels", "labels", "compiled"),
            ("onnx", "onnx", "compiled"), (SPARSE, "onnx", "compiled", "--segment-every", "2"))
"""(row key, --segmenter, TOUCHMAP_TSDF, further options) of each command of a round: Open3D's own integrate
(the peer), the three segmenters, and the bundled models segmenting every second frame (the speed option;
the targets are the default's, every frame)."""


def _command(seq_dir: Path, out: Path, segmenter: str, tsdf: str = "compiled",
             *extra: str) -> tuple[dict, float, float]:
    """(summary, wall seconds, peak RSS in MiB) of one ``app.py process`` in a fresh Python, depth and colour
    fused by ``tsdf`` (``TOUCHMAP_TSDF``: ``open3d`` is Open3D's own integrate); the peak is the command's own
    (``bench.peak``), not counting this process's memory."""
    peak = out.parent / f"peak_{out.name}.txt"
    cmd = [sys.executable, "-m", "bench.peak", str(peak), str(ROOT / "app.py"), "process", str(seq_dir),
           "--out", str(out), "--segmenter", segmenter, "--checkpoint-every", "0", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          env={**os.environ, "TOUCHMAP_TSDF": tsdf})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"process --segmenter {segmenter} failed: {proc.stderr.decode(errors='replace')[-500:]}")
    return json.loads((out / "summary.json").read_text()), wall, int(peak.read_text()) / 1024


def _room_rows(tmp: Path) -> list[dict]:
    write_sequence(make_scene("room", noise=True, frames=ROOM_FRAMES), tmp / "room")
    rounds: dict[str, list[tuple[dict, float, float]]] = {}
    loads = []
    for _ in range(ROUNDS):
        for key, seg, tsdf, *extra in COMMANDS:
            loads.append(os.getloadavg()[0])
            rounds.setdefault(key, []).append(_command(tmp / "room", tmp / f"out_{key}", seg, tsdf, *extra))
    load = f"load average {', '.join(f'{x:.1f}' for x in loads)} before each command, {os.cpu_count()} CPUs"
    each = {key: [1e3 * s["timings_s"]["fusion"] / s["frames"]["used"] for s, _, _ in r] for key, r in rounds.items()}
    per = {key: min(v) for key, v in each.items()}
    runs = {key: min(r, key=lambda x: x[1])[:2] + (max(x[2] for x in r),) for key, r in rounds.items()}
    both = {key: " / ".join(f"{v:.1f}" for v in each[key]) for key in each}
    walls = {key: " / ".join(f"{w:.1f}" for _, w, _ in r) for key, r in rounds.items()}
    n = runs["peer"][0]["frames"]["used"]
    rows = [{"name": "room: fusion per frame, --segmenter none, Open3D's own integrate (the peer)",
             "value": per["peer"], "unit": "ms",
             "note": f"{n} frames 640x480, 1 cm, the room scene's walk, TOUCHMAP_TSDF=open3d; the better of "
                     f"{ROUNDS} rounds ({both['peer']} ms); {load}"},
            {"name": "room: fusion per frame, --segmenter none (the compiled integrate)", "value": per["none"],
             "unit": "ms", "note": f"{per['none'] / per['peer']:.2f}x Open3D's own integrate; rounds {both['none']} ms"}]
    for seg, target in (("labels", 1.25), ("onnx", 1.5)):
        ratio = per[seg] / per["peer"]
        rows.append({"name": f"room: fusion per frame, {seg}", "value": per[seg], "unit": "ms",
                     "note": f"{ratio:.2f}x Open3D's own integrate (target <= {target}x), "
                             f"{per[seg] / per['none']:.2f}x none with the compiled integrate; rounds {both[seg]} ms"})
        rows.append({"name": f"room: fusion {seg} / Open3D's integrate", "value": ratio, "unit": "x",
                     "target": f"<= {target}", "ok": ratio <= target,
                     "note": "the same run, each command's better round"})
    s, wall, _ = runs["onnx"]
    rows.append({"name": "room: segmentation per frame (bundled models)", "value":
                 1e3 * s["timings_s"]["segmentation"] / s["frames"]["used"], "unit": "ms",
                 "note": "overlapped with fusion (a worker thread segments frame i+1 while frame i is fused)"})
    s, wall, _ = runs[SPARSE]
    fps, acc = s["frames"]["used"] / wall, 100 * s["label_accuracy"]
    rows.append({"name": f"room: end to end, {SPARSE}", "value": fps, "unit": "fps",
                 "note": f"whole command {wall:.1f} s (rounds {walls[SPARSE]} s); fusion "
                         f"{per[SPARSE]:.1f} ms a frame; label accuracy per vertex {acc:.2f}%; the frames' class "
                         f"evidence and segments from every second frame (the targets are every frame's)"})
    for seg in ("none", "labels", "onnx"):
        s, wall, peak = runs[seg]
        size = (tmp / f"out_{seg}" / "map.npz").stat().st_size / 2 ** 20
        rows.append({"name": f"room: export, {seg}", "value": s["timings_s"]["export"], "unit": "s",
                     "target": "<= 4", "ok": s["timings_s"]["export"] <= 4,
                     "note": "two PLYs, map.npz, summary, render.png; of the shorter command"})
        rows.append({"name": f"room: map.npz, {seg}", "value": size, "unit": "MiB", "target": "<= 120",
                     "ok": size <= 120, "note": f"{s['voxels']['allocated']:,} voxels allocated"})
        rows.append({"name": f"room: peak memory, {seg}", "value": peak / 1024, "unit": "GiB", "target": "<= 2",
                     "ok": peak <= 2048, "note": "max RSS of the whole command, the larger of the rounds"})
        fps = s["frames"]["used"] / wall
        rows.append({"name": f"room: end to end, {seg}", "value": fps, "unit": "fps",
                     **({"target": ">= 8", "ok": fps >= 8} if seg == "onnx" else {}),
                     "note": f"whole command {wall:.1f} s incl. start-up, numba's first call and export (rounds "
                             f"{walls[seg]} s)" + (f"; the segments settled by their planes "
                                                  f"{s['timings_s']['settle']:.2f} s" if seg != "none" else "")})
        if s["label_accuracy"] is not None and seg != "none":
            target = {"labels": 99.0, "onnx": 92.9}[seg]
            acc = 100 * s["label_accuracy"]
            rows.append({"name": f"room: label accuracy per vertex, {seg}", "value": acc, "unit": "%",
                         "target": f">= {target}", "ok": acc >= target, "note": "against the labels/ images"})
    return rows


def _process(seq_dir: Path, out: Path, *extra: str) -> dict:
    rc = app.main(["process", str(seq_dir), "--out", str(out), "--no-render", "--checkpoint-every", "0", *extra])
    if rc != 0:
        raise RuntimeError(f"process failed with status {rc}")
    return json.loads((out / "summary.json").read_text())


def run() -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows += _room_rows(tmp)
        seq = make_scene("room", noise=False, frames=180, width=320, height=240)
        write_sequence(seq, tmp / "room_unposed")
        (tmp / "room_unposed" / "poses.txt").unlink()
        s = _process(tmp / "room_unposed", tmp / "out_tracked", "--segmenter", "labels", "--voxel-size", "0.02",
                     "--depth-max", "6")
        lines = [l.split() for l in (tmp / "out_tracked" / "trajectory.txt").read_text().splitlines()
                 if not l.startswith("#")]
        est = np.array([[float(x) for x in l[1:4]] for l in lines])
        gt = seq.poses
        est_w = est @ gt[0][:3, :3].T + gt[0][:3, 3]
        rmse = float(np.sqrt(np.mean(np.sum((est_w - gt[:, :3, 3]) ** 2, axis=1))))
        rows.append({"name": "tracking without poses: room, noise off, 180 frames 320x240", "value": rmse * 100,
                     "unit": "cm RMSE", "target": "<= 2", "ok": rmse <= 0.02,
                     "note": f"label accuracy {s['label_accuracy']:.1%}, {s['frames']['used']} frames tracked, "
                             f"{s['timings_s']['tracking'] / s['frames']['used'] * 1e3:.0f} ms/frame tracking"})
    return rows
