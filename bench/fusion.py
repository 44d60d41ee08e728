"""The semantic map (issue 3): integration cost against Open3D's own, memory, probes, mesh export, scaling.

One run, side by side: each frame of the ``cone`` scene (640x480, sensor noise, k = 12: the first 12 library
classes, which cover the scene's materials) goes into a plain Open3D VoxelBlockGrid (tsdf, weight, colour;
Open3D's native integrate) and into a ``SemanticMap`` (the same TSDF and colour, computed by the compiled
``fusion.kernels.integrate_tsdf`` on a CPU map, plus the semantic update),
alternately, so both see the same machine load. Reported per frame: medians over the frames after the first
(which pays for growing the grids); the ratio is the median of per-frame ratios. The label accuracy of the
same configuration is reported beside it, since the pixel stride trades one for the other.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from fusion import MapSettings, SemanticMap, load_map, save_map, write_ply
from fusion.grid import DEFAULT_BLOCK_COUNT
from fusion.sizing import presize
from fusion.layout import o3c_dtype
from fusion.inputs import UNKNOWN_LABEL
from inference.library import default_library
from scenes import make_scene

FRAMES = 16
PASSES = 2
SCALE_FRAMES = 8
PROBES = 40
TARGET_RATIO = 1.5


def _frames(n: int):
    seq = make_scene("cone", noise=True, frames=n, width=640, height=480, seed=0)
    return seq, list(seq.frames)


def _labels(frame, k: int) -> np.ndarray:
    lab = frame.labels.copy()
    lab[lab >= k] = UNKNOWN_LABEL
    return lab


class _Plain:
    """Open3D's VoxelBlockGrid with tsdf, weight and colour (in the map's dtypes), integrated the way its
    examples do."""

    def __init__(self, voxel_size: float, trunc_voxels: float, depth_max: float):
        names = ("tsdf", "weight", "color")
        self.grid = o3d.t.geometry.VoxelBlockGrid(names, tuple(o3c_dtype(n) for n in names), (1, 1, 3),
                                                  voxel_size, 8, 1024, o3c.Device("CPU:0"))
        self.trunc, self.depth_max = trunc_voxels, depth_max

    def integrate(self, depth: np.ndarray, color: np.ndarray, K: np.ndarray, T_wc: np.ndarray) -> None:
        intr, extr = o3c.Tensor(K), o3c.Tensor(np.linalg.inv(T_wc))
        # Converted as the map converts them (fusion.integrate.integrate_geometry): colour in one pass, depth
        # without a copy.
        d = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(depth)))
        c = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.asarray(color, dtype=np.float32)))
        blocks = self.grid.compute_unique_block_coordinates(d, intr, extr, 1.0, self.depth_max, self.trunc)
        self.grid.integrate(blocks, d, c, intr, extr, 1.0, self.depth_max, self.trunc)


def _side_by_side(seq, frames, lib, voxel_size: float, semantics=_labels, passes: int = PASSES,
                  **kw) -> tuple[np.ndarray, np.ndarray, SemanticMap]:
    """(native ms, full ms) per frame over ``passes`` passes through the frames (the first frame of the
    first pass, which grows both grids from empty, left out), and the semantic map."""
    smap = SemanticMap(lib, voxel_size=voxel_size, **kw)
    plain = _Plain(voxel_size, smap.settings.trunc_voxel_multiplier, smap.settings.depth_max)
    K = seq.intrinsics.matrix()
    native, full = [], []
    for _ in range(passes):
        for f in frames:
            sem = semantics(f, lib.k)
            t0 = time.perf_counter()
            plain.integrate(f.depth, f.color, K, f.pose)
            t1 = time.perf_counter()
            smap.integrate(f.depth, f.color, sem, seq.intrinsics, f.pose)
            t2 = time.perf_counter()
            native.append(t1 - t0)
            full.append(t2 - t1)
    return np.array(native[1:]) * 1e3, np.array(full[1:]) * 1e3, smap


def _ratio(native: np.ndarray, full: np.ndarray) -> float:
    """Median of the per-frame ratios (each frame's two timings are taken back to back)."""
    return float(np.median(full / native))


def _wrong_labels(share: float):
    """Semantics with ``share`` of each frame's labelled pixels replaced by a uniformly drawn wrong class."""
    def semantics(frame, k: int) -> np.ndarray:
        rng = np.random.default_rng(int(frame.timestamp * 1000))
        lab = _labels(frame, k)
        flip = (lab != UNKNOWN_LABEL) & (rng.random(lab.shape) < share)
        lab[flip] = (lab[flip].astype(np.int64) + rng.integers(1, k, flip.sum())) % k
        return lab
    return semantics


def _label_accuracy(seq, smap: SemanticMap) -> float:
    """Share of mesh vertices whose label is the material of the nearest scene triangle."""
    mesh = smap.extract_mesh()
    truth, _, _ = seq.scene.closest(mesh.vertices)
    return float(np.mean(mesh.properties["label"] == truth))


GROWTH_FRAMES = 20


def _growth_rows(lib) -> list[dict]:
    """A map created with the default capacity against one pre-sized from the recording (``fusion.sizing``),
    each fed the same room frames (640x480, 1 cm, label images): the cost of growing the grid."""
    seq = make_scene("room", noise=False, frames=GROWTH_FRAMES, width=640, height=480, seed=0)
    frames = list(seq.frames)
    settings = MapSettings()
    seconds = {}
    for name, blocks in (("default capacity", DEFAULT_BLOCK_COUNT), ("pre-sized", presize(seq, settings, False))):
        smap = SemanticMap(lib, settings=settings, block_count=blocks)
        t0 = time.perf_counter()
        for f in frames:
            smap.integrate(f.depth, f.color, _labels(f, lib.k), seq.intrinsics, f.pose)
        seconds[name] = time.perf_counter() - t0
        capacity = smap.capacity()
        del smap
    return [{"name": f"{GROWTH_FRAMES} room frames, map with the default capacity", "unit": "s",
             "value": seconds["default capacity"],
             "note": f"pre-sized from sampled frames: {seconds['pre-sized']:.2f} s (capacity {capacity}); the "
                     "map sizes itself from its first frame, then doubles ahead of need (before: 6.6 s "
                     "against 1.0 s here, Open3D rehashing mid-frame)"}]


def _probs(frame, k: int) -> np.ndarray:
    lab = _labels(frame, k)
    p = np.full(lab.shape + (k,), 0.05 / (k - 1), dtype=np.float32)
    known = lab != UNKNOWN_LABEL
    p[known, lab[known]] = 0.95
    p[~known] = 0.0
    return p


def run() -> list[dict]:
    full_lib = default_library()
    lib = full_lib.subset(full_lib.names[:12])
    growth = _growth_rows(lib)  # first, in a fresh process: after the large maps below, allocation is slower
    seq, frames = _frames(FRAMES)
    rows = []
    load = os.getloadavg()[0]

    native, full, smap = _side_by_side(seq, frames, lib, 0.01)
    ratio = _ratio(native, full)
    n = f"median of {len(full)} frames ({PASSES} passes), 640x480, 1 cm, k = 12"
    rows.append({"name": "Open3D native integrate (tsdf+color)", "value": float(np.median(native)),
                 "unit": "ms/frame", "note": f"{n}; load average {load:.1f} on {os.cpu_count()} CPUs"})
    rows.append({"name": "full semantic integrate (labels)", "value": float(np.median(full)), "unit": "ms/frame",
                 "note": f"{n}; band {smap.settings.semantic_band:g} m, auto pixel stride"})
    rows.append({"name": "ratio full / native", "value": ratio, "unit": "x", "target": f"<= {TARGET_RATIO}",
                 "ok": ratio <= TARGET_RATIO, "note": "median of per-frame ratios, the two runs back to back"})
    acc = _label_accuracy(seq, smap)
    rows.append({"name": "label accuracy per vertex, these frames", "value": acc * 100, "unit": "%",
                 "target": ">= 98", "ok": acc >= 0.98,
                 "note": "true labels; truth = material of the nearest scene triangle"})
    _, _, wrong = _side_by_side(seq, frames, lib, 0.01, semantics=_wrong_labels(0.2), passes=1)
    acc = _label_accuracy(seq, wrong)
    rows.append({"name": "label accuracy per vertex, 20% of labels wrong", "value": acc * 100, "unit": "%",
                 "target": ">= 95", "ok": acc >= 0.95, "note": f"{len(frames)} frames, each pixel's label "
                 "replaced by another class with p = 0.2; auto pixel stride"})
    for label, kw in (("semantic band 1 voxel", {"semantic_band": 0.01}),
                      ("(H, W, 12) probability maps", {"semantics": _probs})):
        nat, ful, _ = _side_by_side(seq, frames, lib, 0.01, passes=1, **kw)
        rows.append({"name": f"ratio full / native, {label}", "value": _ratio(nat, ful), "unit": "x",
                     "note": f"{np.median(ful):.1f} vs {np.median(nat):.1f} ms/frame"})

    mem = smap.memory()
    dense = SemanticMap(lib, voxel_size=0.01, ng_layout="dense", block_count=1)
    rows.append({"name": "bytes per allocated voxel, sparse Normal-Gamma", "value": smap.grid_bytes_per_voxel(),
                 "unit": "B", "note": f"tsdf, beta (k = {lib.k}), segment float32, weight and colour uint16; + "
                                      f"{3 * 4 + 4 * lib.k * 4} B per probed voxel in the side table"})
    rows.append({"name": "bytes per allocated voxel, dense Normal-Gamma", "value": dense.grid_bytes_per_voxel(),
                 "unit": "B", "note": "plus a, kappa, b, gamma (k each) in every voxel"})
    r3 = smap.voxels_per_block
    _, buf = smap.active_blocks()
    flat = (buf[:, None] * r3 + np.arange(r3)).reshape(-1)
    evidence = float((smap.read_attribute("beta", flat)[:, 0] > 0).mean())
    observed = float((smap.read_attribute("weight", flat)[:, 0] > 0).mean())
    rows.append({"name": "grid memory after the run (sparse)", "value": mem["grid"] / 2 ** 20, "unit": "MiB",
                 "note": f"{smap.block_count()} blocks allocated, capacity {smap.capacity()} (dense layout: "
                         f"{smap.capacity() * r3 * dense.grid_bytes_per_voxel() / 2 ** 20:.0f} MiB); of the "
                         f"allocated voxels {observed:.0%} observed, {evidence:.0%} with class evidence"})

    rng = np.random.default_rng(0)
    times, hits = [], 0
    for _ in range(PROBES):
        f = frames[rng.integers(len(frames))]
        v, u = np.argwhere(f.depth > 0)[rng.integers((f.depth > 0).sum())]
        t0 = time.perf_counter()
        r = smap.probe_pixel(f.pose, seq.intrinsics, float(u), float(v), [0.5, 0.55, 0.6])
        times.append(time.perf_counter() - t0)
        hits += r.hit
    rows.append({"name": "probe (ray cast + refine + bmm update of 3 samples)", "value":
                 float(np.median(times) * 1e3), "unit": "ms", "note": f"median of {PROBES}, {hits} hit, "
                 f"{smap.ng.entries()} voxels now hold their own Normal-Gamma"})

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        mesh = smap.extract_mesh()
        t1 = time.perf_counter()
        write_ply(Path(tmp) / "map.ply", mesh)
        t2 = time.perf_counter()
        saved = save_map(smap, Path(tmp) / "map.npz")
        t3 = time.perf_counter()
        load_map(saved)
        t4 = time.perf_counter()
        size = saved.stat().st_size
    rows.append({"name": "mesh export (extract + semantics + PLY)", "value": t2 - t0, "unit": "s",
                 "note": f"{len(mesh.vertices)} vertices; PLY {t2 - t1:.2f} s"})
    rows.append({"name": "save map", "value": t3 - t2, "unit": "s",
                 "note": f"{size / 2 ** 20:.1f} MiB file; load {t4 - t3:.2f} s"})

    for vs in (0.02, 0.01, 0.005):
        nat, ful, m = _side_by_side(seq, frames[:SCALE_FRAMES], lib, vs, passes=1)
        rows.append({"name": f"voxel {vs * 100:g} cm: full integrate", "value": float(np.median(ful)),
                     "unit": "ms/frame", "note": f"native {np.median(nat):.1f} ms, ratio {_ratio(nat, ful):.2f}; "
                     f"{m.block_count() * m.voxels_per_block:,} voxels allocated "
                     f"({m.memory()['grid'] / 2 ** 20:.0f} MiB), {SCALE_FRAMES} frames"})
        del m
    return growth + rows
