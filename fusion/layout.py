"""The grid's attribute layout: each voxel attribute's channels and the dtype it is held in (``fusion.grid``)."""
from __future__ import annotations

import numpy as np
import open3d.core as o3c

from fusion.ng_store import NG_NAMES

STORED_DTYPES = {"weight": np.uint16, "color": np.uint16}
"""Attributes held in another dtype than float32, as Open3D's reconstruction examples hold them: the weight
counts frames (whole numbers; ``MAX_WEIGHT`` keeps it in range) and the colour is an average of 8-bit values,
kept to 1/255 of a level (``COLOR_UNIT``). 8 of the room's 88 bytes a voxel; the mesh's vertices are the
same, its colours within one level (tests/test_fusion.py)."""
COLOR_UNIT = 255.0
"""Open3D integrates a colour image of RGB values (0..255, as float32) into uint16 voxels as RGB x this, and
meshes them back to RGB 0..255."""
MAX_WEIGHT = 60000
"""Weights are held at most at this (uint16 ends at 65535): a voxel seen in more frames averages like one
seen in this many, as KinectFusion's capped weight does."""


def attribute_dtype(name: str) -> type:
    """The numpy dtype the grid holds attribute ``name`` in."""
    return STORED_DTYPES.get(name, np.float32)


def o3c_dtype(name: str) -> o3c.Dtype:
    """Open3D's dtype for attribute ``name``."""
    return {np.float32: o3c.float32, np.uint16: o3c.uint16}[attribute_dtype(name)]


def attribute_channels(k: int, ng_layout: str) -> dict[str, int]:
    """Grid attribute names and channel counts for k classes and a Normal-Gamma layout."""
    channels = {"tsdf": 1, "weight": 1, "color": 3, "beta": k, "segment": 2}
    if ng_layout == "dense":
        channels.update({name: k for name in NG_NAMES})
    return channels
