"""``SemanticMap``: a TSDF on Open3D's ``VoxelBlockGrid`` whose voxels also carry class and friction beliefs.

Seed paper section III-A: a KinectFusion-style signed distance field that also stores semantics. Grid
attributes per voxel: ``tsdf`` and ``weight`` (Open3D's, tsdf in units of ``sdf_trunc``), ``color`` (RGB
0..255 times ``fusion.layout.COLOR_UNIT``), ``beta`` (k, the Dirichlet of eq. 4-5), ``segment`` (id,
confidence; ``fusion.segments``) and, with the dense layout, ``a``, ``kappa``, ``b``, ``gamma`` (k each, the
Normal-Gamma of every class; see ``fusion.ng_store``). Float32, except ``weight`` and ``color``
(``fusion.layout.STORED_DTYPES``).

A voxel's integer coordinates ``v`` put it at ``v * voxel_size`` in the world (Open3D's convention); block
``floor(v / res)`` holds it at local index ``x + res * y + res^2 * z``. A stored ``beta`` is either all zeros
(the voxel has had no class evidence yet; it then holds the preset's ``initial_beta``) or all positive
(``initial_beta`` is positive, vision evidence is non-negative, ``bmm_update`` keeps beta positive, and
storage floors it at ``BETA_FLOOR``).

The grid grows by itself before a frame needs more blocks (``SemanticMap.make_room``), so ``block_count``
is only the initial capacity; attribute arrays are fetched afresh for every operation because growth
replaces them. On the CPU they are read and written through numpy views of
Open3D's buffers; elsewhere through Open3D tensor indexing on the grid's device.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import open3d as o3d
import open3d.core as o3c

from inference.errors import InputError
from inference.library import MaterialLibrary
from inference.presets import Preset, get_preset
from fusion import integrate as _integrate
from fusion.blas import one_blas_thread
from fusion import mesh as _mesh
from fusion import probe as _probe
from fusion import query as _query
from inference.touch import TouchModel
from fusion.segments import Segments
from fusion.ng_store import DenseNormalGamma, NormalGammaStore, SparseNormalGamma
from fusion.layout import attribute_channels, attribute_dtype, o3c_dtype
from fusion.settings import MapSettings

DEFAULT_BLOCK_COUNT = 1024
FIRST_FRAME_ROOM = 8
"""An empty map makes room for this many times the blocks of its first frame (a room-sized recording at 1 cm
touches 4-5 times its first frame's blocks)."""
GROWTH = 1.5
"""A full grid grows to this many times its capacity (or to what the frame needs, if more): growing holds the old
and the new grid at once, 2.5 times the old one's memory where doubling held 3 times."""
BLOCK_TABLE_CELLS = 1 << 24
"""Largest box of block coordinates ``SemanticMap.block_table`` lays out densely (128 MiB of int64); the room
at 1 cm spans 52 x 52 x 18 blocks."""
BETA_FLOOR = float(np.finfo(np.float32).tiny)
"""Smallest stored Dirichlet parameter (float32's smallest normal number)."""


def parse_device(device: str | o3c.Device) -> o3c.Device:
    """An Open3D device from "CPU:0" / "CUDA:0" (or a device); ``InputError`` for anything else or a CUDA
    device this machine lacks."""
    if isinstance(device, o3c.Device):
        return device
    if not isinstance(device, str):
        raise InputError(f"device must be a string like 'CPU:0' or 'CUDA:0', got {device!r}")
    kind, _, idx = device.partition(":")
    if kind.upper() not in ("CPU", "CUDA") or not (idx or "0").isdigit():
        raise InputError(f"device must look like 'CPU:0' or 'CUDA:0', got {device!r}")
    if kind.upper() == "CUDA" and not o3d.core.cuda.is_available():
        raise InputError(f"device {device!r}: this Open3D build or machine has no CUDA device")
    return o3c.Device(f"{kind.upper()}:{idx or '0'}")


class SemanticMap:
    """A semantic TSDF map: integrate RGB-D frames with class evidence, probe friction, query, export.

    ``library`` fixes the classes (k = len(library)); ``preset`` (a name or a ``Preset``) the priors: fresh
    voxels start at ``preset.initial_beta(k)``, unprobed voxels have ``preset.normal_gamma_prior(library)``,
    and each frame adds evidence with ``preset.frame_weight`` up to ``preset.concentration_cap``.
    ``settings`` (default ``MapSettings()``, which documents each field and its default) with any field
    overridden by keyword, e.g. ``SemanticMap(library, voxel_size=0.02, depth_max=4.0)``.

    ``block_count`` is the initial capacity in blocks (None: ``DEFAULT_BLOCK_COUNT``, and the first frame
    sizes the map, see ``make_room``); the map grows by itself, so it only saves the growth steps when the
    extent is known (``fusion.sizing``).
    """

    def __init__(self, library: MaterialLibrary, preset: str | Preset = "default",
                 settings: MapSettings | None = None, *, block_count: int | None = None,
                 device: str = "CPU:0", **overrides: Any):
        if not isinstance(library, MaterialLibrary):
            raise InputError("library must be a MaterialLibrary (see inference.library)")
        self.library = library
        self.preset = get_preset(preset) if isinstance(preset, str) else preset
        if not isinstance(self.preset, Preset):
            raise InputError(f"preset must be a preset name or a Preset, got {preset!r}")
        self.settings = MapSettings.with_overrides(settings, overrides)
        self._sized = block_count is not None
        """Whether the initial capacity was chosen (then the first frame does not resize the map)."""
        block_count = DEFAULT_BLOCK_COUNT if block_count is None else block_count
        if isinstance(block_count, bool) or not isinstance(block_count, int) or block_count < 1:
            raise InputError(f"block_count must be a positive integer, got {block_count!r}")
        self.device = parse_device(device)
        self.k = library.k
        self.initial_beta = self.preset.initial_beta(self.k).astype(np.float32)
        if not np.all(self.initial_beta > 0):
            raise InputError(f"preset {self.preset.name!r}: prior_concentration must be > 0")
        self.ng_prior = tuple(p.astype(np.float32) for p in self.preset.normal_gamma_prior(library))
        dense = self.settings.ng_layout == "dense"
        self.channels = attribute_channels(self.k, self.settings.ng_layout)
        """Grid attribute name -> channels."""
        self.grid = self._new_grid(block_count)
        self.ng: NormalGammaStore = (DenseNormalGamma(self, self.ng_prior) if dense
                                     else SparseNormalGamma(self.k, self.ng_prior, self.device))
        self.touch_model = TouchModel.from_library(library)
        """How a drag's friction speaks for each class (``inference.touch``)."""
        self.segments = Segments(self.k, self.touch_model)
        """Segment table and drag records (``fusion.segments``)."""
        self.frames_integrated = 0
        self.cameras: list[np.ndarray] = []
        """Camera-to-world pose (4, 4) float64 of each integrated frame, in order: pictures of the map look
        from where they looked (``fusion.render.view_from_cameras``)."""
        self.last_block_coords: o3c.Tensor | None = None
        """Block coordinates the last integrated frame touched (e.g. for ray-casting a model view)."""

    # -- voxel access -------------------------------------------------------------------------------------

    @property
    def on_cpu(self) -> bool:
        return self.device.get_type() == o3c.Device.DeviceType.CPU

    def active_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """(keys (m, 3) int32 block coordinates, buffer indices (m,) int64) of every allocated block."""
        hm = self.grid.hashmap()
        buf = hm.active_buf_indices().to(o3c.int64)
        return hm.key_tensor()[buf].cpu().numpy(), buf.cpu().numpy()

    def flat_indices(self, voxels: np.ndarray) -> np.ndarray:
        """(n,) int64 row of each integer voxel coordinate (n, 3) in the attribute arrays; -1 where its block
        is not allocated."""
        voxels = np.asarray(voxels, dtype=np.int64).reshape(-1, 3)
        if len(voxels) == 0 or self.grid.hashmap().size() == 0:
            return np.full(len(voxels), -1, dtype=np.int64)
        res = self.settings.block_resolution
        block = np.floor_divide(voxels, res)
        local = voxels - block * res
        keys = o3c.Tensor.from_numpy(np.ascontiguousarray(block, dtype=np.int32)).to(self.device)
        buf, mask = self.grid.hashmap().find(keys)
        buf = buf.cpu().numpy().astype(np.int64)
        flat = buf * res ** 3 + local[:, 0] + res * local[:, 1] + res * res * local[:, 2]
        return np.where(mask.cpu().numpy(), flat, -1)

    def block_table(self, max_cells: int = BLOCK_TABLE_CELLS) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(table, lo, dims): the buffer index (int64, -1 = none) of every block coordinate in the box ``lo`` +
        [0, dims) that holds the allocated blocks, flattened with z fastest, for compiled look-ups without
        the hash map; None when the map is empty or the box has more than ``max_cells`` cells."""
        keys, buf = self.active_blocks()
        if not len(keys):
            return None
        lo = keys.min(axis=0).astype(np.int64)
        dims = keys.max(axis=0).astype(np.int64) - lo + 1
        if int(np.prod(dims)) > max_cells:
            return None
        table = np.full(int(np.prod(dims)), -1, dtype=np.int64)
        table[np.ravel_multi_index((keys - lo).T, dims)] = buf
        return table, lo, dims

    def _rows(self, name: str) -> o3c.Tensor:
        return self.grid.attribute(name).reshape((-1, self.channels[name]))

    def attribute_view(self, name: str) -> np.ndarray:
        """(rows, channels) numpy view of attribute ``name`` in the grid's own memory, in its stored dtype
        (``attribute_dtype``; CPU maps only; valid until the grid grows)."""
        view = self._rows(name).numpy()
        if not (view.flags.c_contiguous and view.flags.writeable):
            raise RuntimeError(f"attribute {name!r} is not a writable contiguous view")  # Open3D's are
        return view

    def read_attribute(self, name: str, flat: np.ndarray) -> np.ndarray:
        """(n, channels) float32 copy of attribute ``name`` at flat indices (all >= 0), in stored units."""
        flat = np.asarray(flat, dtype=np.int64)
        if self.on_cpu:
            rows = np.take(self._rows(name).numpy(), flat, axis=0)
        else:
            rows = self._rows(name)[o3c.Tensor.from_numpy(flat).to(self.device)].cpu().numpy()
        return rows.astype(np.float32, copy=False)

    def write_attribute(self, name: str, flat: np.ndarray, values: np.ndarray) -> None:
        """Set attribute ``name`` at flat indices (all >= 0, no repeats) to ``values`` (n, channels), in stored
        units (rounded and clipped to the range of an integer dtype)."""
        flat = np.asarray(flat, dtype=np.int64)
        ch = self.channels[name]
        dtype = np.dtype(attribute_dtype(name))
        if dtype.kind == "u":
            values = np.clip(np.rint(values), 0, np.iinfo(dtype).max)
        values = np.ascontiguousarray(values, dtype=dtype).reshape(len(flat), ch)
        if self.on_cpu:
            # Rows as single records: numpy's scatter moves each row at once instead of element by element.
            record = np.dtype((np.void, dtype.itemsize * ch))
            self._rows(name).numpy().view(record)[flat, 0] = values.view(record)[:, 0]
            return
        rows = self._rows(name)
        rows[o3c.Tensor.from_numpy(flat).to(self.device)] = o3c.Tensor.from_numpy(values).to(self.device)

    def write_beta(self, flat: np.ndarray, beta: np.ndarray) -> None:
        """Store Dirichlet parameters floored at ``BETA_FLOOR`` (``beta`` itself is floored in place): the
        concentration cap shrinks an unseen class's beta by cap / (cap + 1) every frame, which in float32
        ends in denormals (slow, one rounding from 0, where ``bmm_update`` would refuse the voxel) after
        some 600 frames of one surface."""
        self.write_attribute("beta", flat, np.maximum(beta, BETA_FLOOR, out=beta))

    def read_beta(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(beta (n, k) float32, has_evidence (n,) bool): stored beta, or ``initial_beta`` for voxels with no
        class evidence yet and for flat = -1."""
        flat = np.asarray(flat, dtype=np.int64)
        ok = flat >= 0
        if ok.all():
            beta = self.read_attribute("beta", flat)
        else:
            beta = np.zeros((len(flat), self.k), dtype=np.float32)
            beta[ok] = self.read_attribute("beta", flat[ok])
        has = beta[:, 0] > 0
        if not has.all():
            beta[np.flatnonzero(~has)] = self.initial_beta
        return beta, has

    def has_class_evidence(self) -> bool:
        """Whether any voxel holds class evidence (a stored beta; a map fused without a segmenter has none).
        CPU maps are scanned a million rows at a time, stopping at the first with evidence (a whole scan of
        the room's grid takes 0.35 s)."""
        if not self.on_cpu:
            return bool((self._rows("beta")[:, 0] > 0).any())
        first = self.attribute_view("beta")[:, 0]
        return any(bool((first[s:s + (1 << 20)] > 0).any()) for s in range(0, len(first), 1 << 20))

    # -- sizes ----------------------------------------------------------------------------------------------

    @property
    def voxels_per_block(self) -> int:
        return self.settings.block_resolution ** 3

    def block_count(self) -> int:
        """Allocated (active) blocks."""
        return int(self.grid.hashmap().size())

    def capacity(self) -> int:
        """Blocks the grid has memory for (grows by itself)."""
        return int(self.grid.hashmap().capacity())

    def grid_bytes_per_voxel(self) -> int:
        """Bytes of grid attributes per voxel (every voxel of every block of the capacity holds them)."""
        return sum(np.dtype(attribute_dtype(name)).itemsize * ch for name, ch in self.channels.items())

    def memory(self) -> dict[str, int]:
        """Bytes held: ``grid`` (attributes at capacity), ``normal_gamma_table`` (sparse layout's table),
        and the voxel counts ``allocated_voxels`` (active blocks) and ``capacity_voxels``."""
        return {"grid": self.capacity() * self.voxels_per_block * self.grid_bytes_per_voxel(),
                "normal_gamma_table": self.ng.nbytes(),
                "allocated_voxels": self.block_count() * self.voxels_per_block,
                "capacity_voxels": self.capacity() * self.voxels_per_block}

    # -- growth ---------------------------------------------------------------------------------------------

    def make_room(self, new_blocks: int) -> None:
        """Make sure ``new_blocks`` more blocks fit before a frame allocates them: Open3D rehashes (slowly)
        when its blocks and all of a frame's, allocated or not, exceed the capacity. An empty map whose
        capacity was not chosen sizes itself to at least ``FIRST_FRAME_ROOM`` times its first frame's blocks
        (the default capacity says nothing of a recording's extent; growing an empty grid copies nothing); a
        full one grows ``GROWTH``-fold through ``reserve``, so Open3D never rehashes mid-frame."""
        if self.block_count() == 0 and not self._sized:
            self.reserve(FIRST_FRAME_ROOM * int(new_blocks))
            return
        need = self.block_count() + int(new_blocks)
        if need > self.capacity():
            self.reserve(max(need, int(GROWTH * self.capacity())))

    def reserve(self, blocks: int) -> None:
        """Grow the capacity to at least ``blocks``, keeping every block and attribute. On the CPU the grid is
        rebuilt and its block rows copied with numpy: Open3D 0.20's CPU rehash took 3.2-3.6 s to double a
        room map from 11k to 22k blocks, the copy 1.3-2.2 s (mostly the new memory's first touch)."""
        blocks = int(blocks)
        if blocks <= self.capacity():
            return
        if not self.on_cpu:
            self.grid.hashmap().reserve(blocks)
            return
        old = self.grid
        hm = old.hashmap()
        buf = hm.active_buf_indices().to(o3c.int64)
        keys = hm.key_tensor()[buf]
        grid = self._new_grid(blocks)
        new_buf, _ = grid.hashmap().activate(keys)
        src, dst = buf.numpy(), new_buf.numpy().astype(np.int64)
        for name in self.channels:
            a, b = old.attribute(name).numpy(), grid.attribute(name).numpy()
            b.reshape(len(b), -1)[dst] = a.reshape(len(a), -1)[src]
        self.grid = grid

    def _new_grid(self, blocks: int) -> o3d.t.geometry.VoxelBlockGrid:
        s = self.settings
        return o3d.t.geometry.VoxelBlockGrid(
            tuple(self.channels), tuple(o3c_dtype(name) for name in self.channels), tuple(self.channels.values()),
            s.voxel_size, s.block_resolution, int(blocks), self.device)

    # -- operations (each lives in its own module) ----------------------------------------------------------

    def integrate(self, depth: np.ndarray, color: np.ndarray, semantics: np.ndarray | None, intrinsics: Any,
                  T_wc: np.ndarray, depth_scale: float | None = None,
                  instances: np.ndarray | None = None) -> _integrate.FrameStats:
        """Fuse one RGB-D frame, its class evidence and its instance masks; see
        ``fusion.integrate.integrate_frame``. OpenBLAS runs one thread meanwhile (``fusion.blas``: the band's
        rotation woke its workers, which spun on the cores of the next frame's Open3D integrate; 40 room frames
        with labels, 106-119 -> 70-78 ms a frame)."""
        with one_blas_thread():
            return _integrate.integrate_frame(self, depth, color, semantics, intrinsics, T_wc, depth_scale,
                                              instances)

    def probe_ray(self, origin: np.ndarray, direction: np.ndarray, samples: Any,
                  contact_radius: float | None = None, max_distance: float | None = None) -> _probe.ProbeResult:
        """Touch the first surface along a world ray; see ``fusion.probe.probe_ray``."""
        return _probe.probe_ray(self, origin, direction, samples, contact_radius, max_distance)

    def probe_pixel(self, T_wc: np.ndarray, intrinsics: Any, u: float, v: float, samples: Any,
                    contact_radius: float | None = None, width: int | None = None,
                    height: int | None = None) -> _probe.ProbeResult:
        """Touch the surface seen at pixel (u, v) of a camera; see ``fusion.probe.probe_pixel``."""
        return _probe.probe_pixel(self, T_wc, intrinsics, u, v, samples, contact_radius, width, height)

    def probe_point(self, point: np.ndarray, samples: Any,
                    contact_radius: float | None = None) -> _probe.ProbeResult:
        """Touch the surface at (near) a world point; see ``fusion.probe.probe_point``."""
        return _probe.probe_point(self, point, samples, contact_radius)

    def query(self, points: np.ndarray) -> _query.QueryResult:
        """Class and friction beliefs at world points; see ``fusion.query.query``."""
        return _query.query(self, points)

    def extract_mesh(self, color_by: str = "class", weight_threshold: float | None = None,
                     friction_range: tuple[float, float] = _mesh.FRICTION_RANGE) -> _mesh.SemanticMesh:
        """The surface with per-vertex semantics; see ``fusion.mesh.extract_mesh``."""
        return _mesh.extract_mesh(self, color_by, weight_threshold, friction_range)
