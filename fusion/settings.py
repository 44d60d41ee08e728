"""The map's fixed settings, checked once, stored with a saved map: the one place for their defaults."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from inference.errors import InputError

NG_LAYOUTS = ("sparse", "dense")
TRUNC_VOXELS = 4.0
"""Default truncation distance in voxels."""


def open3d_weight(minimum: float) -> float:
    """The threshold to give Open3D's mesh extraction and ray casts for a minimum weight ``minimum``: they keep
    weights strictly above their threshold, and a voxel seen ``minimum`` times must count (so a map of one
    frame has a surface)."""
    return minimum * (1.0 - 1e-4)


@dataclass(frozen=True)
class MapSettings:
    """Geometry and semantic-update settings of a ``SemanticMap``; lengths in metres, and these defaults are
    the project's (the command line and the pipeline take theirs from here).

    - ``voxel_size`` (1 cm); ``block_resolution`` voxels per block edge (Open3D's voxel blocks).
    - ``sdf_trunc``: TSDF truncation distance (Open3D's ``trunc_voxel_multiplier`` * voxel_size); None (the
      default) makes it 4 voxels, Open3D's and KinectFusion's usual choice.
    - ``semantic_band``: a pixel's class evidence goes to the voxels nearest the points of its ray within
      +-band of the measured depth, one voxel apart (0: only the voxel nearest the surface point).
    - ``depth_max``: depths beyond it are ignored (geometry and semantics alike); 5 m, about the range of
      the common RGB-D sensors (RealSense D4xx, Kinect, Azure Kinect).
    - ``weight_threshold``: minimum TSDF weight (frames) for ray casts and mesh extraction.
    - ``pixel_stride``: every n-th pixel in both directions feeds the semantic update; 0 picks the largest
      stride whose pixel spacing at the near (5th percentile) depth is at most half a voxel.
    - ``contact_radius``: probe contact radius, 2 cm (a fingertip-sized patch), whatever the voxel size; a
      contact always includes the voxel it lands in, however coarse the voxels.
    - ``ng_layout``: 'sparse' keeps Normal-Gamma parameters only for probed voxels (others have the library
      prior), 'dense' stores them in every voxel of the grid; both behave identically.
    """

    voxel_size: float = 0.01
    block_resolution: int = 8
    sdf_trunc: float | None = None
    semantic_band: float = 0.0
    depth_max: float = 5.0
    weight_threshold: float = 1.0
    pixel_stride: int = 0
    contact_radius: float = 0.02
    ng_layout: str = "sparse"

    def __post_init__(self) -> None:
        v = self.voxel_size
        if self.sdf_trunc is None and not isinstance(v, bool) and isinstance(v, (int, float)):
            object.__setattr__(self, "sdf_trunc", TRUNC_VOXELS * v)
        for f in ("voxel_size", "sdf_trunc", "depth_max", "weight_threshold", "contact_radius"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v == float("inf"):
                raise InputError(f"map setting {f} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, f, float(v))  # Open3D takes floats only (depth_max=6 would be refused)
        for f, lo, hi in (("block_resolution", 2, 32), ("pixel_stride", 0, 64)):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise InputError(f"map setting {f} must be an integer {lo}..{hi}, got {v!r}")
        b = self.semantic_band
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not 0 <= b <= self.sdf_trunc:
            raise InputError(f"map setting semantic_band must be a number 0..sdf_trunc ({self.sdf_trunc}), "
                             f"got {b!r}")
        if self.sdf_trunc < self.voxel_size:
            raise InputError(f"map setting sdf_trunc ({self.sdf_trunc}) must be at least one voxel "
                             f"({self.voxel_size})")
        if self.ng_layout not in NG_LAYOUTS:
            raise InputError(f"map setting ng_layout must be one of {', '.join(NG_LAYOUTS)}, "
                             f"got {self.ng_layout!r}")

    @property
    def trunc_voxel_multiplier(self) -> float:
        """``sdf_trunc`` in voxels, as Open3D's integrate and ray_cast take it."""
        return self.sdf_trunc / self.voxel_size

    @property
    def open3d_weight_threshold(self) -> float:
        """``weight_threshold`` as Open3D takes it (see ``open3d_weight``)."""
        return open3d_weight(self.weight_threshold)

    @property
    def band_steps(self) -> int:
        """How many one-voxel steps on each side of the surface point the semantic band covers."""
        return int(self.semantic_band / self.voxel_size + 1e-6)

    @classmethod
    def with_overrides(cls, settings: "MapSettings | None", overrides: dict[str, Any]) -> "MapSettings":
        """``settings`` (or the defaults) with fields replaced by ``overrides``; an unknown name raises
        ``InputError``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise InputError(f"unknown map setting {', '.join(unknown)}; the settings are "
                             f"{', '.join(sorted(known))}")
        if settings is None:
            return cls(**overrides)
        if not isinstance(settings, cls):
            raise InputError(f"settings must be a MapSettings, got {type(settings).__name__}")
        return replace(settings, **overrides)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: object, origin: str = "settings") -> "MapSettings":
        """Settings from ``to_dict`` output; unknown or missing fields raise ``InputError`` naming ``origin``."""
        if not isinstance(d, dict):
            raise InputError(f"{origin}: map settings must be an object")
        names = {f.name for f in fields(cls)}
        extra = set(d) - names
        if extra:
            raise InputError(f"{origin}: unknown map settings {', '.join(sorted(extra))}")
        missing = names - set(d)
        if missing:
            raise InputError(f"{origin}: missing map settings {', '.join(sorted(missing))}")
        return cls(**d)
