"""Camera tracking KinectFusion-style, for recordings without a trajectory.

Each new frame is aligned to a view of the map from the previous pose (frame to model) with Open3D's tensor
RGB-D odometry, multi-scale and coarse to fine on images reduced so their long side is at most
``TrackingSettings.max_side`` pixels. Where depth is poor (fewer than ``TrackingSettings.poor_depth`` of the
pixels have it: close range, dark or shiny surfaces) the method is Open3D's hybrid one, depth point-to-plane
plus photometric intensity, so colour carries the alignment; elsewhere depth alone, which tracked the
noise-free room better (1.1 against 1.9 cm RMSE: the fused colour is blurred). Where frame to model fails (too few pixels match, a singular system, an implausible jump), the
frame is aligned to the previous frame's own image (frame to frame) before it is given up; a lost frame's
reason names both attempts.

The model view ray-casts a mesh of the map's blocks near the previous view (those the previous frame's depth
falls in), not the grid itself: Open3D 0.20's CPU ``VoxelBlockGrid.ray_cast`` puts a flat surface 0.25-0.7
voxels too far (measured; tests/test_tracking.py pins the difference), which frame-to-model tracking turns
into drift; and meshing only the blocks in view keeps its cost flat as the map grows, where meshing the whole
room took seconds. Its colour is the mesh's vertex colour at each hit, interpolated.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from inference.errors import InputError
from fusion.layout import o3c_dtype
from fusion.marching import surface
from fusion.query import kernels

_ODOMETRY = o3d.t.pipelines.odometry
METHODS = {"hybrid": _ODOMETRY.Method.Hybrid, "point_to_plane": _ODOMETRY.Method.PointToPlane}


@dataclass(frozen=True)
class TrackingSettings:
    """How frames are aligned; the defaults are the project's (``TrackingSettings.before()`` is the benchmark's
    peer: depth only at full resolution without the fallback, the method of the tracker this replaced)."""

    method: str = "auto"
    """``hybrid`` (depth and intensity), ``point_to_plane`` (depth only), or ``auto``: hybrid for frames with
    poor depth (see ``poor_depth``), depth only for the others."""
    poor_depth: float = 0.5
    """``auto`` uses colour too for a frame with depth on fewer than this share of its pixels."""
    max_side: int = 320
    """Images are reduced by an integer factor until their long side is at most this many pixels."""
    iterations: tuple[int, ...] = (10, 6, 4)
    """Odometry iterations per pyramid level, coarse to fine."""
    depth_outlier: float = 0.07
    """Depth differences beyond this (m) are not correspondences."""
    min_overlap: float = 0.1
    """Share of the frame's valid depth pixels that must land on the target's valid depth once aligned."""
    min_agree: float = 0.75
    """Share of those overlapping pixels whose depths must agree within ``depth_outlier``."""
    max_step: float = 0.5
    """Largest camera translation between consecutive frames (m) accepted as plausible."""
    max_turn_deg: float = 30.0
    """Largest camera rotation between consecutive frames (degrees) accepted as plausible."""
    frame_to_frame: bool = True
    """Whether a frame that frame to model cannot align is aligned to the previous frame instead."""

    @classmethod
    def before(cls) -> "TrackingSettings":
        """Depth only, full resolution, no frame-to-frame fallback: the old tracker's method (its model view and
        acceptance check are this module's), the benchmark's peer."""
        return cls(method="point_to_plane", max_side=1 << 16, iterations=(20, 10, 5), frame_to_frame=False)

    def __post_init__(self) -> None:
        if self.method not in ("auto", *METHODS):
            raise InputError(f"tracking method must be auto, {' or '.join(METHODS)}; got {self.method!r}")

    def method_for(self, depth: np.ndarray) -> str:
        """The odometry method for a frame with this depth image (see ``method``)."""
        if self.method != "auto":
            return self.method
        return "hybrid" if np.count_nonzero(depth > 0) < self.poor_depth * depth.size else "point_to_plane"


@dataclass(frozen=True)
class TrackResult:
    """A tracked pose and how it was found: ``mode`` "model" or "frame"; ``agree`` the share of the
    overlapping depth that agrees (see ``agreement``)."""

    T_wc: np.ndarray
    agree: float
    inlier_rmse: float
    mode: str


def reduction(width: int, height: int, max_side: int) -> int:
    """The integer factor that brings the long side of a ``width`` x ``height`` image to at most ``max_side``."""
    return max(1, -(-max(width, height) // max_side))


def reduce_frame(depth: np.ndarray, color: np.ndarray, K: np.ndarray,
                 factor: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth, colour, K) at 1/``factor`` resolution, all three sampled at the same pixel centres: depth
    subsampled (never averaged across holes and edges), colour smoothed (Gaussian, sigma ``factor`` / 2) then
    subsampled, the camera matrix moved to those centres. A colour image averaged over blocks instead would
    sit half a pixel off the depth, which the photometric term turns into a rotation bias every frame."""
    if factor == 1:
        return depth, color, np.asarray(K, dtype=np.float64)
    o = factor // 2
    h, w = depth.shape[0] // factor, depth.shape[1] // factor
    d = np.ascontiguousarray(depth[o::factor, o::factor][:h, :w])
    c = np.ascontiguousarray(cv2.GaussianBlur(color, (0, 0), factor / 2.0)[o::factor, o::factor][:h, :w])
    Kr = np.array(K, dtype=np.float64)
    Kr[:2, :2] /= factor
    Kr[:2, 2] = (Kr[:2, 2] - o) / factor
    return d, c, Kr


class ModelView:
    """Depth and colour of the map's surface seen from a pose (see the module docstring): a mesh of the
    blocks that a depth image seen from that pose falls in, kept until ``invalidate``."""

    def __init__(self) -> None:
        self._scene: o3d.t.geometry.RaycastingScene | None = None
        self._colors: np.ndarray | None = None
        self._triangles: np.ndarray | None = None

    def invalidate(self) -> None:
        """Rebuild the mesh at the next ``render`` (the map has changed)."""
        self._scene = None

    def _build(self, smap, K: np.ndarray, T_wc: np.ndarray, depth: np.ndarray) -> None:
        if smap.block_count() == 0:
            raise InputError("tracking needs a map with a surface; nothing has been integrated")
        s = smap.settings
        img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, dtype=np.float32), device=smap.device))
        blocks = smap.grid.compute_unique_block_coordinates(img, o3c.Tensor(K), o3c.Tensor(np.linalg.inv(T_wc)),
                                                            1.0, s.depth_max, s.trunc_voxel_multiplier)
        vertices, triangles, colors = view_mesh(smap, blocks)
        if not len(triangles):
            raise InputError("tracking needs a map with a surface; the frames so far gave none")
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3c.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                                  o3c.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)))
        self._colors = colors.astype(np.float32)  # RGB 0..255 (fusion.layout)
        self._triangles = triangles.astype(np.int64)

    def render(self, smap, K: np.ndarray, T_wc: np.ndarray, depth: np.ndarray, width: int, height: int,
               color: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """((H, W) float32 z-depth, 0 where no surface; (H, W, 3) uint8 colour, or None unless ``color``) of
        the map from ``T_wc``; ``depth``, seen from ``T_wc``, picks the blocks meshed when the mesh is
        (re)built."""
        if self._scene is None:
            self._build(smap, K, T_wc, depth)
        rays = self._scene.create_rays_pinhole(o3c.Tensor(np.asarray(K, dtype=np.float64)),
                                               o3c.Tensor(np.linalg.inv(T_wc)), width, height)
        hit = self._scene.cast_rays(rays)
        t = hit["t_hit"].numpy()
        z = np.where(np.isfinite(t), t * (rays.numpy()[..., 3:] @ T_wc[:3, 2]), 0.0).astype(np.float32)
        if not color:
            return z, None
        ids = hit["primitive_ids"].numpy().astype(np.int64)
        ok = np.isfinite(t)
        uv = hit["primitive_uvs"].numpy()
        tri = self._triangles[np.where(ok, ids, 0)]
        w = np.stack([1.0 - uv[..., 0] - uv[..., 1], uv[..., 0], uv[..., 1]], axis=-1)[..., None]
        rgb = (self._colors[tri] * w).sum(axis=-2)
        return z, np.where(ok[..., None], np.clip(rgb + 0.5, 0, 255), 0).astype(np.uint8)


def view_mesh(smap, blocks: o3c.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (n, 3) float32, triangles (t, 3), colours (n, 3) float32 RGB 0..255) of marching cubes over the
    map's voxels in ``blocks`` (block coordinates) seen at least once, those blocks taken as the whole map:
    compiled over them in place on a CPU map (``fusion.marching.surface``), else by Open3D on a small grid
    holding copies of their TSDF, weight and colour. (Meshing every n-th voxel instead was 4-8x cheaper on the
    room but tracked 2-8x worse: measured, not kept.)"""
    s = smap.settings
    keys = blocks.to(o3c.int32)
    src, found = smap.grid.hashmap().find(keys)
    keys = keys[found]
    src = src[found].cpu().numpy().astype(np.int64)
    if smap.on_cpu and kernels is not None:
        vertices, triangles, _, colors = surface(smap, s.open3d_weight_threshold, (keys.numpy(), src))
        return vertices, triangles, colors
    names = ("tsdf", "weight", "color")
    sub = o3d.t.geometry.VoxelBlockGrid(names, tuple(o3c_dtype(n) for n in names), (1, 1, 3), s.voxel_size,
                                        s.block_resolution, max(16, 2 * len(src)), smap.device)
    dst, _ = sub.hashmap().activate(keys)
    dst = dst.cpu().numpy().astype(np.int64)
    for name in names:
        a, b = smap.grid.attribute(name).numpy(), sub.attribute(name).numpy()
        b.reshape(len(b), -1)[dst] = a.reshape(len(a), -1)[src]
    m = sub.extract_triangle_mesh(s.open3d_weight_threshold).cpu()
    return m.vertex.positions.numpy(), m.triangle.indices.numpy(), m.vertex.colors.numpy()


def _rgbd(depth: np.ndarray, color: np.ndarray | None, device: o3c.Device) -> o3d.t.geometry.RGBDImage:
    d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, dtype=np.float32), device=device))
    if color is None:
        return o3d.t.geometry.RGBDImage(d, d)
    c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(color, dtype=np.uint8), device=device))
    return o3d.t.geometry.RGBDImage(c, d)


def agreement(source: np.ndarray, target: np.ndarray, K: np.ndarray, T: np.ndarray,
              outlier: float) -> tuple[float, float]:
    """How well depth image ``source`` placed by ``T`` (source camera to target camera) agrees with
    ``target``, both seen through ``K``: (overlap, agree), overlap the share of the source's valid pixels
    that land on a valid target pixel, agree the share of those whose depths differ by at most ``outlier``.
    Independent of holes in either image, unlike Open3D's fitness (matches over all pixels)."""
    v, u = np.nonzero(source > 0)
    if not len(u):
        return 0.0, 0.0
    z = source[v, u].astype(np.float64)
    p = np.linalg.inv(K) @ np.vstack([u * z, v * z, z])
    q = K @ (T[:3, :3] @ p + T[:3, 3:4])
    front = q[2] > 1e-6
    uq = np.rint(q[0, front] / q[2, front]).astype(np.int64)
    vq = np.rint(q[1, front] / q[2, front]).astype(np.int64)
    h, w = target.shape
    inside = (uq >= 0) & (uq < w) & (vq >= 0) & (vq < h)
    zt = target[vq[inside], uq[inside]]
    seen = zt > 0
    overlap = int(np.count_nonzero(seen))
    if not overlap:
        return 0.0, 0.0
    close = np.abs(q[2, front][inside][seen] - zt[seen]) <= outlier
    return overlap / len(u), float(np.count_nonzero(close)) / overlap


def _align(source: tuple[np.ndarray, np.ndarray | None], target: tuple[np.ndarray, np.ndarray | None],
           K: np.ndarray, init: np.ndarray, depth_max: float, method: str, settings: TrackingSettings,
           device: o3c.Device) -> tuple[np.ndarray, float, float] | str:
    """(T_target_source, agree, inlier rmse) by odometry with ``method``, or the reason it failed."""
    if not np.any((source[0] > 0) & (source[0] <= depth_max)):
        return "no valid depth"
    criteria = [_ODOMETRY.OdometryConvergenceCriteria(n) for n in settings.iterations]
    params = _ODOMETRY.OdometryLossParams(settings.depth_outlier, 0.05, 0.1)
    try:
        r = _ODOMETRY.rgbd_odometry_multi_scale(
            _rgbd(*source, device), _rgbd(*target, device), o3c.Tensor(K), o3c.Tensor(init), 1.0, depth_max,
            criteria, METHODS[method], params)
    except RuntimeError as e:
        text = str(e)
        return "the alignment is singular (too little structure)" if "6x6" in text else text.splitlines()[0][:80]
    T = r.transformation.cpu().numpy()
    if not np.isfinite(T).all():
        return "the alignment diverged"
    turn = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
    if np.linalg.norm(T[:3, 3]) > settings.max_step or turn > settings.max_turn_deg:
        return f"implausible jump ({np.linalg.norm(T[:3, 3]) * 100:.0f} cm, {turn:.0f} deg in one frame)"
    overlap, agree = agreement(source[0], target[0], K, T, settings.depth_outlier)
    if overlap < settings.min_overlap:
        return f"only {overlap:.0%} of the valid depth overlaps"
    if agree < settings.min_agree:
        return f"only {agree:.0%} of the overlapping depth agrees"
    return T, agree, float(r.inlier_rmse)


class Tracker:
    """Tracks a recording frame after frame: ``track(depth, color)`` gives a new frame's pose or raises
    ``InputError`` with the reason it is lost; ``accept(T_wc, depth, color)`` records a frame whose pose is
    known (the first, or one just tracked and fused), and ``processed(i)`` is called after every frame.

    The state is the last two accepted frames (their poses give the constant-velocity first guess) and the
    model view, which is rebuilt after frames ``i`` with ``i % refresh == 0``: accepting the same frames
    again after a resume gives the same poses as the uninterrupted run."""

    def __init__(self, smap, K: np.ndarray, width: int, height: int,
                 settings: TrackingSettings = TrackingSettings(), refresh: int = 5) -> None:
        self.smap, self.settings, self.refresh = smap, settings, refresh
        self.factor = reduction(width, height, settings.max_side)
        self.K = np.asarray(K, dtype=np.float64)
        self.view = ModelView()
        self.poses: list[np.ndarray] = []
        self.last: tuple[np.ndarray, np.ndarray] | None = None

    def accept(self, T_wc: np.ndarray, depth: np.ndarray, color: np.ndarray) -> None:
        """Make the frame (depth in metres, colour RGB) at ``T_wc`` the one the next frame is aligned to."""
        d, c, _ = reduce_frame(depth, color, self.K, self.factor)
        self.last = (d, c)
        self.poses = [*self.poses[-1:], np.asarray(T_wc, dtype=np.float64)]

    def processed(self, index: int) -> None:
        """Tell the tracker that frame ``index`` was handled (fused or skipped)."""
        if index % self.refresh == 0:
            self.view.invalidate()

    def track(self, depth: np.ndarray, color: np.ndarray) -> TrackResult:
        """The pose of a new frame, aligned to the map seen from the previous pose and, failing that, to the
        previous frame's own image."""
        if self.last is None:
            raise InputError("tracking needs a first frame with a known pose")
        d, c, K = reduce_frame(depth, color, self.K, self.factor)
        s, dev, depth_max = self.settings, self.smap.device, self.smap.settings.depth_max
        prev = self.poses[-1]
        init = np.linalg.inv(self.poses[-2]) @ prev if len(self.poses) == 2 else np.eye(4)
        method = s.method_for(d)
        colour = method == "hybrid"
        model = self.view.render(self.smap, K, prev, self.last[0], d.shape[1], d.shape[0], colour)
        got = _align((d, c if colour else None), model, K, init, depth_max, method, s, dev)
        mode = "model"
        if isinstance(got, str) and s.frame_to_frame:
            first = got
            got = _align((d, c if colour else None), (self.last[0], self.last[1] if colour else None), K, init,
                         depth_max, method, s, dev)
            mode = "frame"
            if isinstance(got, str):
                raise InputError(f"tracking lost: against the map, {first}; against the previous frame, {got}")
        elif isinstance(got, str):
            raise InputError(f"tracking lost: {got}")
        T, agree, rmse = got
        return TrackResult(prev @ T, agree, rmse, mode)
