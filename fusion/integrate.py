"""One RGB-D frame into the map: Open3D's TSDF + colour integration, then the semantic update.

Depth and colour go in as Open3D's ``VoxelBlockGrid.integrate`` puts them: Open3D finds and allocates the
frame's blocks, and on CPU maps ``fusion.kernels.integrate_tsdf`` updates their voxels with Open3D's arithmetic,
bit for bit (tests/test_kernels.py), in two threads (Open3D's own integrate, on both cores, took 54-80 ms a room
frame at 640x480 in the pipeline, the compiled one 45-56 ms); ``TOUCHMAP_TSDF=open3d`` selects Open3D's own.

The semantic update projects pixels into the grid instead of projecting every voxel of the frustum: each
sampled valid pixel's ray is followed to its measured depth, the points within +-``semantic_band`` of it
(one voxel apart) are rounded to their nearest voxel, and the evidence of all pixels reaching a voxel is
averaged, so each voxel gets one observation per frame: eq. (4), beta += frame_weight * mean evidence,
through ``inference.dirichlet`` with the preset's concentration cap (``add_class_shares`` for label images,
whose evidence is a few classes per voxel, ``add_vision_evidence`` for probability maps). Evidence goes
only to voxels of the blocks Open3D allocated for the frame (its truncation band), which are looked up once
per frame. Work is proportional to the sampled pixels and the voxels they reach, not to the frustum's
voxels. The default pixel stride keeps the samples at most half a voxel apart on the nearest surfaces, so
every voxel the surface crosses still gets evidence; fewer pixels per voxel average less within a frame, so
against label noise that is independent from pixel to pixel, ``pixel_stride=1`` is more robust (and slower).

On CPU maps the per-voxel part (grouping the samples by voxel, the mean evidence, eq. 4 with the cap, the
voxels' majority instance) runs compiled (``fusion.kernels``, numba), reading and writing each observed
voxel's k values once, in memory order; ``semantic_update_numpy`` is the reference it is tested against
and the path for other devices.
"""
from __future__ import annotations

import functools
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import open3d as o3d
import open3d.core as o3c

from inference.dirichlet import add_class_shares, add_vision_evidence, row_sums
from inference.errors import InputError
from fusion.inputs import (UNKNOWN_LABEL, Camera, Semantics, as_camera, as_color, as_depth, as_instances, as_pose,
                           as_semantics)
from fusion.layout import MAX_WEIGHT
from fusion.segments import fuse_majority, integrate_instances

try:
    from fusion import kernels
except ImportError:  # pragma: no cover - numba is a dependency; without it the numpy reference runs
    kernels = None
COMPILED = kernels is not None
"""Whether CPU maps use the compiled semantic update (``fusion.kernels``) rather than the numpy reference."""
TSDF_KERNELS = ("compiled", "open3d")
TSDF_KERNEL = os.environ.get("TOUCHMAP_TSDF", TSDF_KERNELS[0])
"""How a CPU map fuses depth and colour: ``compiled`` (``fusion.kernels.integrate_tsdf``: Open3D's integrate,
bit for bit, in ``SEMANTIC_THREADS`` threads over the frame's blocks) or ``open3d`` (Open3D's own
``VoxelBlockGrid.integrate``, what other devices always use; the bench's peer). Set by the environment
variable ``TOUCHMAP_TSDF``."""
INVERSE_WEIGHTS = np.float32(1.0) / (np.arange(1 << 16, dtype=np.int64) + 1).astype(np.float32)
"""1 / (w + 1) in float32 for every uint16 weight w, as Open3D's integrate divides."""

if TYPE_CHECKING:
    from fusion.grid import SemanticMap
    from fusion.settings import MapSettings


class FrameStats(NamedTuple):
    """What one integration did: blocks in the frame's truncation band, pixels that gave class evidence
    (after striding), voxels whose beta changed, and the pixel stride used."""

    frustum_blocks: int
    evidence_pixels: int
    semantic_voxels: int
    pixel_stride: int


def integrate_frame(smap: "SemanticMap", depth: np.ndarray, color: np.ndarray, semantics: np.ndarray | None,
                    intrinsics: Any, T_wc: np.ndarray, depth_scale: float | None = None,
                    instances: np.ndarray | None = None) -> FrameStats:
    """Fuse a frame: ``depth`` (H, W) float32 metres (0 = invalid) or uint16 in units of ``depth_scale``
    per metre (default 1000), ``color`` (H, W, 3) uint8, ``semantics`` None, an (H, W) uint8 label image
    (255 = unknown: no evidence) or (H, W, k) class probabilities, ``intrinsics`` an ``Intrinsics``-like
    object or a 3x3 camera matrix (the image size is then the depth's), ``T_wc`` the camera-to-world pose,
    ``instances`` None or the mask stage's (H, W) integer instance ids (0 = none), fused into the map's
    segments through the same pixel samples as the class evidence (``fusion.segments``)."""
    shape = np.shape(depth)
    cam = as_camera(intrinsics, *(shape[1::-1] if len(shape) == 2 else (None, None)))
    T = as_pose(T_wc)
    d = as_depth(depth, cam, depth_scale)
    c = as_color(color, cam)
    sem = as_semantics(semantics, cam, smap.k)
    inst = as_instances(instances, cam) if sem is not None else None
    if sem is not None:
        _check_reach(cam, T, smap.settings)
    blocks = integrate_geometry(smap, d, c, cam, T)
    smap.frames_integrated += 1
    smap.cameras.append(T.copy())
    if sem is None:
        return FrameStats(len(blocks.coords), 0, 0, 0)
    stride = smap.settings.pixel_stride or auto_stride(d, cam, smap.settings.voxel_size)
    n_pix, n_vox = integrate_semantics(smap, d, sem, cam, T, stride, smap.frames_integrated - 1, blocks, inst)
    return FrameStats(len(blocks.coords), n_pix, n_vox, stride)


class FrameBlocks(NamedTuple):
    """The blocks of a frame's truncation band, which Open3D allocated for it: (m, 3) int32 block
    coordinates and (m,) int64 buffer indices (which block of the attribute arrays holds each)."""

    coords: np.ndarray
    buffer: np.ndarray


def integrate_geometry(smap: "SemanticMap", depth: np.ndarray, color: np.ndarray, cam: Camera,
                       T_wc: np.ndarray) -> FrameBlocks:
    """Open3D's own TSDF and colour integration of the frame (RGB 0..255 into the grid's uint16 colour,
    ``fusion.layout``; weights held at ``MAX_WEIGHT`` once a voxel could pass it); returns the frame's
    blocks."""
    s = smap.settings
    dev = smap.device
    intr = o3c.Tensor(cam.K)
    extr = o3c.Tensor(np.linalg.inv(T_wc))
    d_img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(depth)).to(dev))
    blocks = smap.grid.compute_unique_block_coordinates(d_img, intr, extr, 1.0, s.depth_max,
                                                        s.trunc_voxel_multiplier)
    compiled = compiled_tsdf(smap.on_cpu)
    if compiled:  # only the blocks the grid lacks: Open3D's activate wants room for every key it is given
        new = blocks[smap.grid.hashmap().find(blocks)[1].logical_not()]
        smap.make_room(len(new))  # which may make a new grid
        smap.grid.hashmap().activate(new)
    else:
        smap.make_room(len(blocks))
        c_img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.asarray(color, dtype=np.float32)).to(dev))
        smap.grid.integrate(blocks, d_img, c_img, intr, extr, 1.0, s.depth_max, s.trunc_voxel_multiplier)
    # Looked up now, while Open3D's worker threads are awake: the same find costs ten times more later.
    buffer, _ = smap.grid.hashmap().find(blocks)
    frame = FrameBlocks(blocks.cpu().numpy(), buffer.cpu().numpy().astype(np.int64))
    if compiled:
        _integrate_compiled(smap, frame, depth, color, cam, T_wc)
    if smap.frames_integrated >= MAX_WEIGHT:  # a frame adds at most 1 to a weight
        weight = smap.grid.attribute("weight").reshape((-1,))  # a view of the grid's memory
        weight[weight > MAX_WEIGHT] = MAX_WEIGHT
    smap.last_block_coords = blocks
    return frame


def compiled_tsdf(on_cpu: bool) -> bool:
    """Whether a map (on the CPU or not) fuses depth and colour by the compiled kernel (``TSDF_KERNEL``), which
    activates only a frame's new blocks, rather than by Open3D's own integrate, which activates all of them
    and so needs room for a whole frame's besides the map's (``fusion.sizing``)."""
    if TSDF_KERNEL not in TSDF_KERNELS:
        raise InputError(f"TOUCHMAP_TSDF must be {' or '.join(TSDF_KERNELS)}, got {TSDF_KERNEL!r}")
    return COMPILED and on_cpu and TSDF_KERNEL == "compiled"


def _integrate_compiled(smap: "SemanticMap", frame: FrameBlocks, depth: np.ndarray, color: np.ndarray,
                        cam: Camera, T_wc: np.ndarray) -> None:
    """Open3D's integrate of the frame by ``fusion.kernels.integrate_tsdf``, its blocks split evenly over
    ``SEMANTIC_THREADS`` threads (each voxel is written by one of them: the grid is the same for any
    number)."""
    s = smap.settings
    order = np.lexsort(frame.coords.T[::-1])  # by coordinate, x slowest: a room frame 41 against 46 ms, one thread
    args = (smap.attribute_view("tsdf").reshape(-1), smap.attribute_view("weight"), smap.attribute_view("color"),
            frame.coords[order].astype(np.int64), frame.buffer[order])
    tail = (s.block_resolution, np.linalg.inv(T_wc)[:3].astype(np.float32), cam.K.astype(np.float32),
            np.float32(s.voxel_size), np.ascontiguousarray(depth, dtype=np.float32), np.ascontiguousarray(color),
            np.float32(1.0), np.float32(s.depth_max), np.float32(s.voxel_size) * np.float32(s.trunc_voxel_multiplier),
            INVERSE_WEIGHTS, *_colour_pixels(tuple(cam.K.ravel()), cam.width, cam.height))

    def update(lo: int, hi: int) -> None:
        kernels.integrate_tsdf(*args, lo, hi, *tail)

    in_parallel(update, np.linspace(0, len(frame.buffer), SEMANTIC_THREADS + 1).astype(np.int64))


@functools.lru_cache(maxsize=8)
def _colour_pixels(K: tuple[float, ...], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``fusion.kernels.colour_pixels`` of a camera, cached (a sequence has one)."""
    return kernels.colour_pixels(np.array(K).reshape(3, 3), width, height)


FLOAT32_EXACT = 2.0 ** 22
"""The semantic update computes voxel coordinates in float32, exact (with margin) below this magnitude."""


def _check_reach(cam: Camera, T_wc: np.ndarray, s: "MapSettings") -> None:
    """Raise ``InputError`` if points of the frame (up to depth_max) lie too far from the world origin for
    float32 voxel coordinates."""
    K = cam.K
    corner = np.hypot(max(K[0, 2], cam.width - 1 - K[0, 2]) / K[0, 0],
                      max(K[1, 2], cam.height - 1 - K[1, 2]) / K[1, 1])
    if np.abs(T_wc[:3, 3]).max() / s.voxel_size + s.depth_max / s.voxel_size * np.hypot(corner, 1.0) \
            >= FLOAT32_EXACT:
        raise InputError(f"the frame reaches more than {FLOAT32_EXACT:g} voxels from the world origin (camera "
                         f"{np.abs(T_wc[:3, 3]).max():.3g} m from it, depth_max {s.depth_max:g} m, voxels of "
                         f"{s.voxel_size:g} m); lower depth_max, move the origin near the scene or use larger "
                         "voxels")


NEAR_PERCENTILE = 5.0


def auto_stride(depth: np.ndarray, cam: Camera, voxel_size: float) -> int:
    """The largest pixel stride whose spacing at the near depth (5th percentile of valid depths) is at most
    half a voxel: stride * depth / f <= voxel_size / 2."""
    coarse = depth[::8, ::8]
    valid = coarse[coarse > 0]
    if valid.size == 0:
        return 1
    i = int(NEAR_PERCENTILE / 100 * (valid.size - 1))
    near = float(np.partition(valid, i)[i])
    f = float(min(cam.K[0, 0], cam.K[1, 1]))
    return max(1, int(0.5 * voxel_size * f / near))


def integrate_semantics(smap: "SemanticMap", depth: np.ndarray, sem: Semantics, cam: Camera,
                        T_wc: np.ndarray, stride: int, frame_index: int, blocks: FrameBlocks,
                        instances: np.ndarray | None = None) -> tuple[int, int]:
    """Add the frame's class evidence to the voxels of the semantic band that lie in the frame's
    ``blocks``; returns (pixels, voxels) used.

    The sampling lattice shifts by one pixel each frame (cycling through the stride x stride offsets), so
    over consecutive frames every pixel position contributes.
    """
    s = smap.settings
    ou, ov = frame_index % stride, (frame_index // stride) % stride
    d = depth[ov::stride, ou::stride]
    valid = (d > 0) & (d <= s.depth_max)
    if sem.labels is not None:
        valid &= sem.labels[ov::stride, ou::stride] != UNKNOWN_LABEL
    pixels = np.flatnonzero(valid)
    lattice = _lattice(tuple(cam.K[[0, 1, 0, 1], [0, 1, 2, 2]]), cam.width, *valid.shape, stride, ou, ov)
    at = np.take(lattice.image_index, pixels)
    evidence_at = at  # the samples' pixels in the class evidence's image
    if sem.probs is not None and sem.probs.shape[:2] != depth.shape:
        evidence_at = np.take(covering_pixels(cam.width, cam.height, sem.probs.shape[1], sem.probs.shape[0]), at)
    probs = None
    if sem.probs is not None and not _compiled(smap):
        probs = np.take(sem.probs.reshape(-1, smap.k), evidence_at, axis=0)
        total = row_sums(probs)
        if not (total > 0).all():
            keep = total > 0
            pixels, at, probs, total = pixels[keep], at[keep], probs[keep], total[keep]
        if len(total) and np.abs(total - 1).max() > 1e-6:  # a softmax output is normalised already
            probs /= total[:, None]
    n = len(pixels)
    if n == 0:
        return 0, 0
    m = s.band_steps
    voxels = _band_voxels(T_wc, s, lattice, pixels, np.take(depth.reshape(-1), at))
    compiled = _compiled(smap)
    flat = _voxel_rows(voxels, blocks, s.block_resolution,
                       _label_bits(smap.k) if sem.labels is not None and not compiled else 0, compiled)
    inst = None if instances is None else np.take(instances.reshape(-1), at)
    if compiled:
        return semantic_update_compiled(smap, flat, blocks, sem, evidence_at, probs, inst)
    return semantic_update_numpy(smap, flat, blocks, sem, at, probs,
                                 np.tile(inst, 2 * m + 1) if inst is not None and m else inst)


def _compiled(smap: "SemanticMap") -> bool:
    return COMPILED and smap.on_cpu


def semantic_update_numpy(smap: "SemanticMap", flat: np.ndarray, blocks: FrameBlocks, sem: Semantics,
                          at: np.ndarray, probs: np.ndarray | None,
                          instances: np.ndarray | None) -> tuple[int, int]:
    """The reference semantic update (numpy, any device): samples' grid rows ``flat`` ((2m + 1) n, j-major
    over the band; negative: none) of the n pixels ``at`` (flat image indices), their label image or their
    probability rows ``probs`` (n, k, normalised), the samples' instance ids or None. Eq. (4) with the cap
    per voxel, on the mean evidence of its samples; returns (pixels, voxels) used. ``fusion.kernels`` does
    the same compiled (``semantic_update_compiled``)."""
    w, cap = smap.preset.frame_weight, smap.preset.concentration_cap
    n = len(at)
    m = smap.settings.band_steps
    if sem.labels is not None:
        labels = np.take(sem.labels.reshape(-1), at)
        rows, (index, classes, shares) = _label_shares(flat, np.tile(labels, 2 * m + 1) if m else labels, smap.k)
        beta, _ = smap.read_beta(rows)
        beta = add_class_shares(beta, index, classes, shares, weight=w, cap=cap)
    else:
        evidence, rows = _mean_probs(flat, lambda sample: np.take(probs, sample % n if m else sample, axis=0))
        beta, _ = smap.read_beta(rows)
        beta = add_vision_evidence(beta, evidence, weight=w, cap=cap, out=beta)
    smap.write_beta(rows, beta)
    if instances is not None:
        integrate_instances(smap, flat, instances)
    return n, len(rows)


def semantic_update_compiled(smap: "SemanticMap", flat: np.ndarray, blocks: FrameBlocks, sem: Semantics,
                             at: np.ndarray, probs: np.ndarray | None,
                             instances: np.ndarray | None) -> tuple[int, int]:
    """``semantic_update_numpy`` by the compiled kernels of ``fusion.kernels``, in place in the grid's memory
    (CPU maps): probability rows are read straight from the image, at the samples' pixels ``at`` in it
    (``probs`` unused: pass None), and ``instances`` are per pixel (not tiled over the band)."""
    from fusion.grid import BETA_FLOOR

    r3 = smap.voxels_per_block
    beta = smap.attribute_view("beta")
    block_slot = np.full(int(blocks.buffer.max(initial=0)) + 1, -1, dtype=np.int64)
    block_slot[np.sort(blocks.buffer)] = np.arange(len(blocks.buffer))  # numbered in memory order
    cap = smap.preset.concentration_cap
    inst = np.zeros(0, dtype=np.int64) if instances is None else instances.astype(np.int64, copy=False)
    if sem.labels is not None:
        labels = np.take(sem.labels.reshape(-1), at)
        scale, keep, n = None, np.ones(len(at), dtype=bool), len(at)
    else:
        image = np.ascontiguousarray(sem.probs.reshape(-1, smap.k), dtype=np.float32)
        scale, keep, n = kernels.pixel_scales(image, at)
    bstart, order, buffer_of = kernels.frame_blocks(flat, keep, block_slot, r3)
    vrows = np.empty(len(order), dtype=np.int64)
    vinst = np.zeros(len(order) if len(inst) else 0, dtype=np.int64)
    nvox = np.zeros(len(buffer_of), dtype=np.int64)
    tail = (smap.initial_beta, np.float32(smap.preset.frame_weight),
            kernels.NO_CAP if cap is None else np.float32(cap), np.float32(BETA_FLOOR), vrows, vinst, nvox)

    def update(lo: int, hi: int) -> None:
        if sem.labels is not None:
            kernels.update_label_blocks(beta, flat, order, bstart, buffer_of, lo, hi, labels, inst, r3, *tail)
        else:
            kernels.update_prob_blocks(beta, flat, order, bstart, buffer_of, lo, hi, image, at, scale, inst, r3,
                                       *tail)

    in_parallel(update, kernels.split_blocks(bstart, SEMANTIC_THREADS))
    vrows, vinst = kernels.gather_voxels(vrows, vinst, bstart, nvox)
    if instances is not None:
        some = vinst > 0
        fuse_majority(smap, vrows[some], vinst[some], compiled=True)
    return int(n), len(vrows)


SEMANTIC_THREADS = max(1, min(4, os.cpu_count() or 1))
"""Threads the compiled semantic update splits a frame's blocks over: its kernels release the GIL and the
blocks are disjoint, so the map is the same for any number."""
_pool: tuple[int, ThreadPoolExecutor] | None = None


def in_parallel(update: Callable[[int, int], None], cut: np.ndarray) -> None:
    """``update(lo, hi)`` for each run of blocks between consecutive ``cut`` points, the first in this thread
    and the others in a pool of ``SEMANTIC_THREADS - 1`` threads."""
    parts = [(int(lo), int(hi)) for lo, hi in zip(cut[:-1], cut[1:]) if hi > lo]
    others = [_semantic_pool().submit(update, lo, hi) for lo, hi in parts[1:]]
    for lo, hi in parts[:1]:
        update(lo, hi)
    for f in others:
        f.result()


def _semantic_pool() -> ThreadPoolExecutor:
    """The pool ``in_parallel`` hands runs to, made on first use (and again in a forked process, which has
    none of its threads)."""
    global _pool
    if _pool is None or _pool[0] != os.getpid():
        _pool = (os.getpid(), ThreadPoolExecutor(max(1, SEMANTIC_THREADS - 1), thread_name_prefix="semantic"))
    return _pool[1]


class Lattice(NamedTuple):
    """A sampling lattice of the image (every ``stride``-th pixel from an offset), per lattice point in
    row-major order: the camera ray's x / z and y / z (float32) and the pixel's flat index in the image."""

    ray_x: np.ndarray
    ray_y: np.ndarray
    image_index: np.ndarray


@functools.lru_cache(maxsize=8)
def covering_pixels(width: int, height: int, w: int, h: int) -> np.ndarray:
    """For each pixel of a ``width`` x ``height`` image (flat), the flat index of the pixel of a ``w`` x ``h``
    image of the same view that holds its centre: column floor((x + 1/2) w / width), row likewise (OpenCV's
    ``INTER_NEAREST_EXACT`` resize of the w x h image reads the same pixels). Cached and read-only."""
    cols = np.minimum(np.floor((np.arange(width) + 0.5) * (w / width)).astype(np.int64), w - 1)
    rows = np.minimum(np.floor((np.arange(height) + 0.5) * (h / height)).astype(np.int64), h - 1)
    table = (rows[:, None] * w + cols).reshape(-1)
    table.flags.writeable = False
    return table


@functools.lru_cache(maxsize=64)
def _lattice(focal_centre: tuple[float, float, float, float], image_width: int, height: int, width: int,
             stride: int, ou: int, ov: int) -> Lattice:
    """The ``height`` x ``width`` lattice from pixel (ou, ov) every ``stride`` pixels of an image
    ``image_width`` wide, for a camera with ``focal_centre`` (fx, fy, cx, cy). Cached: a sequence reuses a
    few lattices."""
    fx, fy, cx, cy = focal_centre
    u = np.arange(width) * stride + ou
    v = np.arange(height) * stride + ov
    rx = ((u - cx) / fx).astype(np.float32)
    ry = ((v - cy) / fy).astype(np.float32)
    lattice = Lattice(np.tile(rx, height), np.repeat(ry, width), (v[:, None] * image_width + u).reshape(-1))
    for table in lattice:
        table.flags.writeable = False
    return lattice


def _band_voxels(T_wc: np.ndarray, s: "MapSettings", lattice: Lattice, pixels: np.ndarray,
                 z: np.ndarray) -> np.ndarray:
    """(3, n (2m + 1)) int32 coordinates of the voxel nearest each point at depth z + j voxels along the
    ray of each sampled pixel (flat indices ``pixels`` into the ``lattice``), for j = -m..m of the semantic
    band, j-major.

    Coordinates are float32 until they are integers (exact below 2^22 voxels, which ``_check_reach``
    ensures) and laid out one row per axis, so every step is a contiguous pass."""
    local = np.empty((3, len(pixels)), dtype=np.float32)
    np.multiply(np.take(lattice.ray_x, pixels), z, out=local[0])
    np.multiply(np.take(lattice.ray_y, pixels), z, out=local[1])
    local[2] = z
    R = (T_wc[:3, :3] / s.voxel_size).astype(np.float32)
    points = np.matmul(R, local)
    points += (T_wc[:3, 3] / s.voxel_size + 0.5).astype(np.float32)[:, None]
    m = s.band_steps
    if m:
        step = np.matmul(R * np.float32(s.voxel_size), local / np.sqrt((local ** 2).sum(axis=0)))
        points = np.concatenate([points + np.float32(j) * step for j in range(-m, m + 1)], axis=1)
    return np.floor(points, out=points).astype(np.int32)


TABLE_CELLS = 1 << 24
"""``_voxel_rows`` looks blocks up in a table over the blocks' bounding box while it has at most this many
cells (64 MiB as int32; a frame's box usually has thousands), else by sorting."""


def _voxel_rows(voxels: np.ndarray, blocks: FrameBlocks, res: int, spare_bits: int = 0,
                compiled: bool = False) -> np.ndarray:
    """(n,) grid row of each voxel (3, n), negative where it is not in ``blocks``. Rows are int32 (faster
    to sort) while shifting them left by ``spare_bits`` stays within int32, else int64. ``compiled`` looks
    them up in one pass (``fusion.kernels.voxel_rows``) where the table is dense."""
    r3 = res ** 3
    top = int(blocks.buffer.max(initial=0)) + 1
    dtype = np.int32 if (top * r3) << spare_bits < 2 ** 31 else np.int64
    # the box of the voxels' blocks and the frame's (floor division keeps the order: no per-voxel pass)
    low = np.minimum(voxels.min(axis=1) // res, blocks.coords.min(axis=0, initial=2 ** 30)).astype(np.int64)
    dims = np.maximum(voxels.max(axis=1) // res, blocks.coords.max(axis=0, initial=-2 ** 30)) - low + 1
    cells = int(np.prod(dims))
    index = np.int64 if cells >= 2 ** 31 else np.int32

    def cell_of(b: np.ndarray) -> np.ndarray:
        """Row-major index of block coordinates (3, m) in the box."""
        c = (b[0] - low[0]).astype(index)
        c *= index(dims[1])
        c += b[1] - low[1]
        c *= index(dims[2])
        c += b[2] - low[2]
        return c

    known = cell_of(blocks.coords.T)
    base = (blocks.buffer * r3).astype(dtype)
    dense = cells <= TABLE_CELLS
    if dense:
        table = np.full(cells, -r3, dtype=dtype)
        table[known] = base
        if compiled:
            return kernels.voxel_rows(voxels, table, low, dims.astype(np.int64), res)
    block = voxels // res
    if dense:
        rows = np.take(table, cell_of(block))
    else:
        order = np.argsort(known)
        known, base = known[order], base[order]
        distinct, inverse = np.unique(cell_of(block), return_inverse=True)
        at = np.minimum(np.searchsorted(known, distinct), len(known) - 1)
        rows = np.take(np.where(known[at] == distinct, base[at], dtype(-r3)), inverse)
    local = voxels - block * res
    rows += local[0] + res * local[1] + res * res * local[2]
    return rows


def _starts(sorted_keys: np.ndarray) -> np.ndarray:
    """Boolean mask of the first element of each run of equal values."""
    first = np.empty(len(sorted_keys), dtype=bool)
    first[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    return first


def _label_bits(k: int) -> int:
    """Bits that hold a class index 0..k-1."""
    return max(1, (k - 1).bit_length())


def _label_shares(rows: np.ndarray, labels: np.ndarray,
                  k: int) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The voxels' class evidence from their samples' labels, sparse: (u,) sorted distinct grid rows, and
    (index into them, class, share of the voxel's samples with that class) per distinct (voxel, class)
    pair. ``rows`` are the samples' grid rows (negative: none, left out).

    One sort of (row, label) pairs packed into one integer gives the count of every label of every voxel
    as run lengths, in memory order of the grid."""
    shift = _label_bits(k)
    key = (rows << shift) | labels
    key.sort()
    key = key[np.searchsorted(key, 0):]
    start = np.flatnonzero(_starts(key))
    run = key[start]
    vox = run >> shift
    first = _starts(vox)
    count = np.empty(len(start), dtype=np.float32)
    np.subtract(start[1:], start[:-1], out=count[:-1])
    count[-1:] = len(key) - start[-1:]
    voxel_start = start[first]
    total = np.empty(len(voxel_start), dtype=np.float32)
    np.subtract(voxel_start[1:], voxel_start[:-1], out=total[:-1])
    total[-1:] = len(key) - voxel_start[-1:]
    index = np.cumsum(first, dtype=rows.dtype)
    index -= 1
    count /= np.take(total, index)
    return vox[first], (index, (run & ((1 << shift) - 1)).astype(np.intp), count)


def _mean_probs(rows: np.ndarray, probs_of: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per voxel, the mean probability vector of its samples: ((u, k) float32, (u,) sorted grid rows), from
    the samples' grid rows (negative: none, left out). ``probs_of(indices)`` gives the samples'
    probability rows, read once, in row order.

    The sample index rides in the low bits of the key, so one value sort (faster than an argsort) orders
    both."""
    bits = max(1, (len(rows) - 1).bit_length())
    rows = rows.astype(np.int64, copy=False)
    if int(rows.max()) < 1 << (62 - bits):
        packed = (rows << bits) | np.arange(len(rows), dtype=np.int64)
        packed.sort()
        packed = packed[np.searchsorted(packed, 0):]
        order = packed & ((1 << bits) - 1)
        key = packed >> bits
    else:
        order = np.argsort(rows)
        order = order[np.searchsorted(rows[order], 0):]
        key = rows[order]
    first = _starts(key)
    sums = _run_sums(lambda i: probs_of(order[i]), first)
    count = np.diff(np.flatnonzero(first), append=len(key))
    sums /= count[:, None].astype(np.float32)
    return sums, key[first]


def _run_sums(rows_of: Callable[[np.ndarray], np.ndarray], first: np.ndarray) -> np.ndarray:
    """Sum of each run of consecutive rows (runs start where ``first``; ``rows_of(positions)`` reads rows),
    in rounds: every run's first row, then its second, and so on. A voxel gets a few samples per frame, so
    this takes a few rounds, reads each row once, and is several times faster than ``np.add.reduceat``
    over many short runs."""
    out = rows_of(np.flatnonzero(first))
    run = np.cumsum(first) - 1
    rest = np.flatnonzero(~first)
    while len(rest):
        r = run[rest]
        lead = _starts(r)
        out[r[lead]] += rows_of(rest[lead])
        rest = rest[~lead]
    return out
