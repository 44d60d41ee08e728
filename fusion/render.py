"""Pictures of meshes a person can look at: pyvista off-screen renders, one or several panels side by side.

Takes plain arrays (vertices (N, 3), triangles (M, 3), per-vertex colours (N, 3) uint8) so any mesh source
can be shown. Without a display, VTK renders through OSMesa.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fusion.mesh import SemanticMesh
    from inference.library import MaterialLibrary

FRICTION_STOPS = (0.2, 0.4, 0.6, 0.8)
"""Friction values the friction panel's legend shows."""


@dataclass
class Panel:
    """One view: a coloured mesh, a title, and an optional legend of (label, RGB colour) entries."""

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray
    title: str = ""
    legend: list[tuple[str, tuple[int, int, int]]] = field(default_factory=list)
    markers: np.ndarray | None = None
    """Optional (P, 3) points drawn as spheres (e.g. probe contacts)."""


def legend(mesh: "SemanticMesh", library: "MaterialLibrary",
           min_share: float = 0.005) -> list[tuple[str, tuple[int, int, int]]]:
    """Legend entries of the materials that label at least ``min_share`` of the vertices."""
    counts = np.bincount(mesh.properties["label"].astype(np.int64), minlength=256)[:library.k]
    present = np.flatnonzero(counts >= min_share * max(counts.sum(), 1))
    return [(library.names[i], tuple(int(x) for x in library.colors()[i])) for i in present]


def mesh_panel(mesh: "SemanticMesh", library: "MaterialLibrary", title: str, color: str = "class",
               markers: np.ndarray | None = None) -> Panel:
    """A panel of a mesh as coloured (``color``: how its colours were made, class, friction or rgb), with the
    legend that explains them: the materials present, or friction values on the friction ramp."""
    from fusion.mesh import ramp

    if color == "class":
        return Panel(mesh.vertices, mesh.triangles, mesh.colors, title, legend(mesh, library), markers)
    if color == "friction":
        stops = [(f"mu {v:.1f}", tuple(int(c) for c in ramp(np.array([v]), 0.0, 1.0)[0])) for v in FRICTION_STOPS]
        return Panel(mesh.vertices, mesh.triangles, ramp(mesh.properties["friction_mean"], 0.0, 1.0), title,
                     stops, markers)
    return Panel(mesh.vertices, mesh.triangles, mesh.colors, title, [], markers)


def _pyvista():
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    import pyvista as pv

    return pv


def to_polydata(vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray | None = None):
    """A pyvista PolyData of a triangle mesh, with per-vertex RGB under 'rgb'."""
    pv = _pyvista()
    faces = np.hstack([np.full((len(triangles), 1), 3, dtype=np.int64), np.asarray(triangles, dtype=np.int64)])
    poly = pv.PolyData(np.asarray(vertices, dtype=np.float64), faces.ravel())
    if colors is not None:
        poly.point_data["rgb"] = np.asarray(colors, dtype=np.uint8)
    return poly


def _camera(vertices: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    """A three-quarter view from above that frames every vertex (world z up or y up both look right)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2 or 1.0
    up = np.array([0.0, 0.0, 1.0])
    direction = np.array([0.8, -1.0, 0.9])
    direction /= np.linalg.norm(direction)
    eye = centre + direction * radius * 2.6
    return list(eye), list(centre), list(up)


def show_window(panel: Panel) -> None:
    """Open a pyvista window on the panel's mesh (needs a display); returns when it is closed."""
    pv = _pyvista()
    plotter = pv.Plotter(title=panel.title or "touchmap")
    plotter.add_mesh(to_polydata(panel.vertices, panel.triangles, panel.colors), scalars="rgb", rgb=True)
    plotter.show()


def render_panels(panels: list[Panel], path: str | Path, panel_size: tuple[int, int] = (640, 520),
                  camera: tuple | None = None) -> Path:
    """Render the panels side by side into one PNG at ``path`` (written atomically); returns the path."""
    pv = _pyvista()
    path = Path(path)
    plotter = pv.Plotter(off_screen=True, shape=(1, len(panels)),
                         window_size=(panel_size[0] * len(panels), panel_size[1]), border=False)
    all_vertices = np.concatenate([p.vertices for p in panels if len(p.vertices)] or [np.zeros((1, 3))])
    cam = camera or _camera(all_vertices)
    for i, panel in enumerate(panels):
        plotter.subplot(0, i)
        plotter.set_background("white")
        if len(panel.triangles):
            plotter.add_mesh(to_polydata(panel.vertices, panel.triangles, panel.colors), scalars="rgb", rgb=True,
                             smooth_shading=False, lighting=True)
        if panel.markers is not None and len(panel.markers):
            plotter.add_mesh(pv.PolyData(np.asarray(panel.markers, dtype=np.float64)), color="black",
                             point_size=10, render_points_as_spheres=True)
        if panel.title:
            plotter.add_text(panel.title, position="upper_edge", font_size=11, color="black")
        if panel.legend:
            plotter.add_legend([[name, np.asarray(c) / 255.0] for name, c in panel.legend], bcolor="white",
                               face="rectangle", size=(0.34, 0.05 * min(len(panel.legend), 8) + 0.03),
                               loc="upper left")
        plotter.camera_position = cam
    tmp = path.with_name(f".{path.name}.tmp.png")
    path.parent.mkdir(parents=True, exist_ok=True)
    plotter.screenshot(str(tmp))
    plotter.close()
    os.replace(tmp, path)
    return path
