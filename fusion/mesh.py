"""The map's surface as a triangle mesh with per-vertex semantics, coloured for people to look at.

Geometry is marching cubes on the TSDF: ``fusion.marching.surface`` on a CPU map (Open3D's mesh, computed
without holding the GIL), Open3D's ``extract_triangle_mesh`` on another device; each vertex then gets the
point query of ``fusion.query`` (trilinear over the voxels around it): ``label`` (the most likely class;
a vertex without class evidence in its cell or a step or two along its normal, see ``vertex_query``, is
``UNKNOWN_LABEL`` 255 with confidence 0, drawn grey, unless a neighbour a few edges away has some:
``fill_from_neighbours``),
``confidence``, ``friction_mean``,
``friction_std``, ``entropy`` and ``segment`` (int32: the map segment of the nearest voxel, 0 = none; see
``fusion.segments``). Colours: ``class`` (the library colour of the label),
``friction`` (the mean on a colour ramp over ``friction_range``), ``entropy`` (entropy / log k on the ramp)
or ``rgb`` (the fused image colour).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from inference.errors import InputError
from fusion.inputs import UNKNOWN_LABEL, positive
from fusion.marching import surface
from fusion.query import kernels
from fusion.settings import open3d_weight

if TYPE_CHECKING:
    from fusion.grid import SemanticMap
    from fusion.query import QueryResult

COLOR_MODES = ("class", "friction", "entropy", "rgb")
FRICTION_RANGE = (0.0, 1.2)
"""Friction coefficients mapped to the ends of the colour ramp by default."""
PROPERTIES = ("label", "confidence", "friction_mean", "friction_std", "entropy", "segment")
_DTYPES = {"label": np.uint8, "segment": np.int32}
"""Property dtypes other than float32."""

UNKNOWN_COLOR = (64, 64, 64)
"""Colour of vertices without class evidence in the class colouring: a dark grey, apart from concrete's (150) and
the other library colours."""
_RAMP = np.array([[40, 20, 90], [45, 90, 150], [30, 150, 140], [100, 200, 90], [245, 225, 50]], dtype=np.float32)
"""Dark violet -> blue -> teal -> green -> yellow: light increases monotonically, readable in grey."""


def ramp(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(n, 3) uint8 colours of values on the ramp, lo -> first colour, hi -> last (clipped; NaN -> grey). In
    float32, a channel at a time (a room mesh's 1.36 M vertices: 0.06 s, 0.12-0.2 s in float64 (n, 3) at once;
    9 of them a level apart)."""
    v = np.asarray(values, dtype=np.float32)
    bad = ~np.isfinite(v)
    t = np.clip((v - np.float32(lo)) * np.float32((len(_RAMP) - 1) / (hi - lo)), 0.0, len(_RAMP) - 1)
    t[bad] = 0.0
    i = np.minimum(t.astype(np.intp), len(_RAMP) - 2)
    f = t - i
    out = np.empty((len(t), 3), dtype=np.uint8)
    for c in range(3):
        start = _RAMP[:, c][i]
        out[:, c] = np.rint(start + (_RAMP[:, c][i + 1] - start) * f)
    out[bad] = 128
    return out


@dataclass
class SemanticMesh:
    """A triangle mesh: ``vertices`` (V, 3) float32, ``triangles`` (T, 3) int32, ``normals`` (V, 3) float32
    or None, ``colors`` (V, 3) uint8, and per-vertex ``properties`` (name -> (V,) array), by default
    ``label`` (uint8, index into the library), ``confidence``, ``friction_mean``, ``friction_std``,
    ``entropy`` (float32, nats)."""

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray
    normals: np.ndarray | None = None
    properties: dict[str, np.ndarray] = field(default_factory=dict)
    rgb: np.ndarray | None = None
    """(V, 3) uint8 fused image colour, kept so the mesh can be recoloured without extracting it again."""


def extract_mesh(smap: "SemanticMap", color_by: str = "class", weight_threshold: float | None = None,
                 friction_range: tuple[float, float] = FRICTION_RANGE) -> SemanticMesh:
    """The map's surface (voxels with weight >= ``weight_threshold``, default the map's) with semantics."""
    if color_by not in COLOR_MODES:
        raise InputError(f"color_by must be one of {', '.join(COLOR_MODES)}, got {color_by!r}")
    lo, hi = friction_range
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise InputError(f"friction_range must be two finite numbers, low < high, got {friction_range!r}")
    threshold = smap.settings.weight_threshold if weight_threshold is None else positive(
        "weight_threshold", weight_threshold)
    if smap.block_count() == 0:
        v = np.zeros((0, 3), dtype=np.float32)
        empty = {p: np.zeros(0, dtype=_DTYPES.get(p, np.float32)) for p in PROPERTIES}
        none = np.zeros((0, 3), dtype=np.uint8)
        return SemanticMesh(v, np.zeros((0, 3), dtype=np.int32), none, v.copy(), empty, none)
    vertices, triangles, normals, colors = _surface(smap, open3d_weight(threshold))
    rgb = np.clip(colors, 0.0, 255.0).round().astype(np.uint8)  # RGB 0..255 (fusion.layout)
    del colors
    q = vertex_query(smap, vertices, normals)
    label = np.where(q.observed, q.label, UNKNOWN_LABEL).astype(np.uint8)
    props = {"label": label, "confidence": np.where(q.observed, q.confidence, 0.0).astype(np.float32),
             "friction_mean": q.friction_mean,
             "friction_std": q.friction_std, "entropy": q.entropy, "segment": q.segment.astype(np.int32)}
    fill_from_neighbours(props, vertices, triangles)
    mesh = SemanticMesh(vertices, triangles, rgb, normals, props, rgb)
    return recolor(mesh, color_by, smap.library.colors(), friction_range)


def _surface(smap: "SemanticMap", threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """(vertices float32, triangles int32, normals float32 or None, colours float32 RGB 0..255) of the map's
    surface over weights above Open3D's ``threshold``."""
    if smap.on_cpu and kernels is not None:
        return surface(smap, threshold)
    m = smap.grid.extract_triangle_mesh(threshold)
    normals = m.vertex.normals.cpu().numpy().astype(np.float32) if "normals" in m.vertex else None
    return (m.vertex.positions.cpu().numpy().astype(np.float32),
            m.triangle.indices.cpu().numpy().astype(np.int32).reshape(-1, 3), normals, m.vertex.colors.cpu().numpy())


NORMAL_REACH = (1, -1, 2, -2)
"""Steps (in voxels) along its normal at which a vertex without class evidence in its own cell looks for it."""


def vertex_query(smap: "SemanticMap", vertices: np.ndarray, normals: np.ndarray | None) -> "QueryResult":
    """The point query at each vertex; a vertex whose cell has no class evidence takes the query at the first
    of ``NORMAL_REACH`` steps along its normal that has some. Depth noise puts a pixel's surface point, which
    receives its evidence, a voxel or two off the fused surface along the view, outside the vertex's cell:
    the cone scene mapped at 1 cm (12 frames, 160x120) had 13% of its vertices without evidence in their own
    cell, 4% after the steps. Vertices with evidence in their cell take no steps, and none does when the map
    holds no class evidence at all (the steps could find none).

    A map with no class evidence, no touched friction and no drag (one fused without a segmenter) holds the
    same belief, the prior, at every point: its vertices take the answer at one point where no block is
    allocated rather than each its own query (the room: 0.7 s of the export with ``--segmenter none``)."""
    from fusion.query import QueryResult

    evidence = smap.has_class_evidence()
    if not evidence and not smap.ng.may_hold() and not len(smap.segments.drag_segment):
        return _everywhere(smap.query(_outside(smap)), len(vertices))
    q = smap.query(vertices.astype(np.float64))
    if normals is None or q.observed.all() or not evidence:
        return q
    fields = {name: getattr(q, name) for name in QueryResult.__dataclass_fields__}  # q's own arrays, filled in
    for step in NORMAL_REACH:
        todo = np.flatnonzero(~fields["observed"])
        if not len(todo):
            break
        moved = vertices[todo].astype(np.float64) + step * smap.settings.voxel_size * normals[todo]
        r = smap.query(moved)
        got = todo[r.observed]
        for name in fields:
            fields[name][got] = getattr(r, name)[r.observed]
    return QueryResult(**fields)


FILL_RINGS = 3
"""Edges of the mesh across which a vertex without class evidence takes a neighbour's semantics."""


def fill_from_neighbours(props: dict[str, np.ndarray], vertices: np.ndarray, triangles: np.ndarray,
                         rings: int = FILL_RINGS) -> None:
    """Vertices without class evidence even a few steps along their normals (``vertex_query``; a thin edge or
    tip whose voxels no pixel's surface point reached) take, ring by ring up to ``rings`` edges out, the
    semantics (label, confidence, friction, entropy; not the segment, which is the voxels') of their nearest
    neighbour on the mesh that has some (ties to the lowest coordinates: the choice rests on the geometry only,
    so float rounding in the beliefs cannot change it), in place. A vertex farther from any evidence stays
    ``UNKNOWN_LABEL``; a map without class evidence stays without."""
    unknown = props["label"] == UNKNOWN_LABEL
    if not unknown.any() or unknown.all():
        return
    names = [n for n in PROPERTIES if n != "segment"]
    near = triangles[unknown[triangles].any(axis=1)]  # the only triangles with an edge to fill across
    for _ in range(rings):
        u = unknown[near]
        t = near[u.any(axis=1) & ~u.all(axis=1)]
        if not len(t):
            break
        edge = np.concatenate([t[:, [a, b]] for a, b in ((0, 1), (1, 2), (2, 0), (1, 0), (2, 1), (0, 2))])
        edge = edge[~unknown[edge[:, 0]] & unknown[edge[:, 1]]]  # (known source, unknown vertex)
        src = vertices[edge[:, 0]]
        length = np.linalg.norm(src - vertices[edge[:, 1]], axis=1)
        edge = edge[np.lexsort((src[:, 2], src[:, 1], src[:, 0], length, edge[:, 1]))]
        first = np.r_[True, edge[1:, 1] != edge[:-1, 1]]
        src, dst = edge[first, 0], edge[first, 1]
        for name in names:
            props[name][dst] = props[name][src]
        unknown[dst] = False


def _outside(smap: "SemanticMap") -> np.ndarray:
    """(1, 3) a world point whose 8 corner voxels lie in no allocated block (two blocks beyond the highest)."""
    keys, _ = smap.active_blocks()
    top = keys.max(axis=0) if len(keys) else np.zeros(3)
    return ((top + 2.5) * smap.settings.block_resolution * smap.settings.voxel_size)[None].astype(np.float64)


def _everywhere(one: "QueryResult", n: int) -> "QueryResult":
    """The one-point query ``one`` repeated for n points."""
    from fusion.query import QueryResult

    return QueryResult(**{name: np.repeat(getattr(one, name), n, axis=0)
                          for name in QueryResult.__dataclass_fields__})


def recolor(mesh: SemanticMesh, color_by: str, class_colors: np.ndarray,
            friction_range: tuple[float, float] = FRICTION_RANGE) -> SemanticMesh:
    """The same mesh with vertex colours by ``color_by`` (see the module docstring), from its properties and
    its ``rgb``; ``class_colors`` (k, 3) uint8 are the library's colours."""
    if color_by not in COLOR_MODES:
        raise InputError(f"color_by must be one of {', '.join(COLOR_MODES)}, got {color_by!r}")
    p = mesh.properties
    k = len(class_colors)
    if color_by == "class":
        table = np.full((256, 3), UNKNOWN_COLOR, dtype=np.uint8)
        table[:k] = class_colors
        colors = table[p["label"]]
    elif color_by == "friction":
        colors = ramp(p["friction_mean"], *friction_range)
    elif color_by == "entropy":
        colors = ramp(p["entropy"] / np.log(k) if k > 1 else np.zeros(len(mesh.vertices)), 0.0, 1.0)
    else:
        if mesh.rgb is None:
            raise InputError("this mesh carries no image colour (it was not extracted from a map)")
        colors = mesh.rgb
    return replace(mesh, colors=np.ascontiguousarray(colors, dtype=np.uint8))
