"""Where the per-voxel Normal-Gamma parameters (a, kappa, b, gamma; k each) live: two layouts, one behaviour.

Until a probe touches it, every voxel holds the library prior ``preset.normal_gamma_prior(library)``
(eq. 8 for the seed's preset). ``DenseNormalGamma`` stores all four arrays in every voxel of the grid
(4k float32 per voxel, allocated with each block; zeros mark "still the prior"); ``SparseNormalGamma`` keeps
them only for probed voxels in an Open3D hash map on the grid's device, keyed by integer voxel coordinates.
Both return the prior for voxels they hold nothing for, so a map behaves the same with either.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np
import open3d.core as o3c

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

NG_NAMES = ("a", "kappa", "b", "gamma")


class NormalGammaStore(Protocol):
    def read(self, flat: np.ndarray, voxels: np.ndarray) -> tuple[np.ndarray, ...]:
        """(a, kappa, b, gamma), each (n, k) float32, of voxels given by flat grid index (-1 = none) and
        integer coordinates (n, 3)."""

    def own(self, flat: np.ndarray, voxels: np.ndarray) -> np.ndarray:
        """(n,) bool: which of the voxels hold parameters of their own (not the prior)."""

    def write(self, flat: np.ndarray, voxels: np.ndarray, params: tuple[np.ndarray, ...]) -> None:
        """Store (a, kappa, b, gamma) for voxels that exist in the grid (flat >= 0)."""

    def entries(self) -> int:
        """How many voxels hold parameters of their own."""

    def may_hold(self) -> bool:
        """Whether any voxel may hold parameters of its own, answered without a scan (False: none does)."""

    def nbytes(self) -> int:
        """Bytes of memory this layout holds beyond the grid's own attributes."""


def _prior_rows(prior: tuple[np.ndarray, ...], n: int) -> list[np.ndarray]:
    return [np.broadcast_to(p, (n, p.shape[0])).copy() for p in prior]


class DenseNormalGamma:
    """Parameters as grid attributes ``a``, ``kappa``, ``b``, ``gamma``; kappa = 0 (a new block) = prior
    (kappa is positive once set: the priors' and ``bmm_update``'s)."""

    def __init__(self, smap: "SemanticMap", prior: tuple[np.ndarray, ...]):
        self._map = smap
        self.prior = prior

    def read(self, flat: np.ndarray, voxels: np.ndarray) -> tuple[np.ndarray, ...]:
        out = _prior_rows(self.prior, len(flat))
        ok = flat >= 0
        if ok.any():
            rows = [self._map.read_attribute(name, flat[ok]) for name in NG_NAMES]
            own = rows[1][:, 0] > 0
            idx = np.flatnonzero(ok)[own]
            for o, r in zip(out, rows):
                o[idx] = r[own]
        return tuple(out)

    def own(self, flat: np.ndarray, voxels: np.ndarray) -> np.ndarray:
        out = np.zeros(len(flat), dtype=bool)
        ok = flat >= 0
        out[ok] = self._map.read_attribute("kappa", flat[ok])[:, 0] > 0
        return out

    def write(self, flat: np.ndarray, voxels: np.ndarray, params: tuple[np.ndarray, ...]) -> None:
        ok = flat >= 0
        for name, p in zip(NG_NAMES, params):
            self._map.write_attribute(name, flat[ok], np.asarray(p, dtype=np.float32)[ok])

    def may_hold(self) -> bool:
        return True  # only a scan of the grid's kappa could tell

    def entries(self) -> int:
        keys, buf = self._map.active_blocks()
        if len(buf) == 0:
            return 0
        r3 = self._map.settings.block_resolution ** 3
        flat = (buf[:, None] * r3 + np.arange(r3)).ravel()
        return int(self._map.read_attribute("kappa", flat).any(axis=1).sum())

    def nbytes(self) -> int:
        return 0


class SparseNormalGamma:
    """Parameters of probed voxels in an ``open3d.core.HashMap`` (int32 voxel key -> four (k,) float32)."""

    def __init__(self, k: int, prior: tuple[np.ndarray, ...], device: o3c.Device, capacity: int = 1024):
        self.k = k
        self.prior = prior
        self.device = device
        self.table = o3c.HashMap(capacity, o3c.int32, (3,), [o3c.float32] * 4, [(k,)] * 4, device)

    def _keys(self, voxels: np.ndarray) -> o3c.Tensor:
        return o3c.Tensor.from_numpy(np.ascontiguousarray(voxels, dtype=np.int32)).to(self.device)

    def read(self, flat: np.ndarray, voxels: np.ndarray) -> tuple[np.ndarray, ...]:
        out = _prior_rows(self.prior, len(voxels))
        if len(voxels) == 0 or self.table.size() == 0:
            return tuple(out)
        buf, mask = self.table.find(self._keys(voxels))
        found = mask.cpu().numpy()
        if found.any():
            idx = buf[mask].to(o3c.int64)
            for i, o in enumerate(out):
                o[found] = self.table.value_tensor(i)[idx].cpu().numpy()
        return tuple(out)

    def own(self, flat: np.ndarray, voxels: np.ndarray) -> np.ndarray:
        if len(voxels) == 0 or self.table.size() == 0:
            return np.zeros(len(voxels), dtype=bool)
        return self.table.find(self._keys(voxels))[1].cpu().numpy()

    def write(self, flat: np.ndarray, voxels: np.ndarray, params: tuple[np.ndarray, ...]) -> None:
        ok = np.asarray(flat) >= 0
        if not ok.any():
            return
        keys = self._keys(np.asarray(voxels)[ok])
        values = [o3c.Tensor.from_numpy(np.ascontiguousarray(np.asarray(p)[ok], dtype=np.float32)).to(self.device)
                  for p in params]
        buf, mask = self.table.find(keys)
        if mask.cpu().numpy().any():
            idx = buf[mask].to(o3c.int64)
            for i, v in enumerate(values):
                t = self.table.value_tensor(i)
                t[idx] = v[mask]
        new = mask.logical_not()
        if new.cpu().numpy().any():
            self.table.insert(keys[new], [v[new] for v in values])

    def entries(self) -> int:
        return int(self.table.size())

    def may_hold(self) -> bool:
        return self.entries() > 0

    def nbytes(self) -> int:
        """Key and value buffers at the table's capacity (what it holds allocated)."""
        return int(self.table.capacity()) * (3 * 4 + 4 * self.k * 4)

    def export(self) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """(keys (m, 3) int32, (a, kappa, b, gamma) each (m, k) float32) of every stored voxel."""
        idx = self.table.active_buf_indices().to(o3c.int64)
        keys = self.table.key_tensor()[idx].cpu().numpy()
        return keys, tuple(self.table.value_tensor(i)[idx].cpu().numpy() for i in range(4))
