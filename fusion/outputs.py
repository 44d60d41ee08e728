"""The files a mapping run gives, and its summary.

``write_outputs(run, folder)`` writes ``mesh.ply`` (class colours and per-vertex semantics),
``mesh_friction.ply`` (the same surface coloured by friction mean), ``map.npz`` (the whole map),
``render.png`` (three panels: material, friction, colour), ``trajectory.txt`` when the camera was tracked,
and last ``summary.json``, which ``summary`` builds. Every file is written atomically.
"""
from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fusion.blas import one_blas_thread
from fusion.evaluation import label_accuracy
from fusion.heap import release_freed_memory
from fusion.inputs import UNKNOWN_LABEL
from fusion.mesh import SemanticMesh, recolor
from fusion.ply import write_ply
from fusion.query import compiles, kernels
from fusion.segments import LOOKS, segment_summary
from fusion.store import save_map
from scenes.formats.files import atomic_write

if TYPE_CHECKING:
    from fusion.grid import SemanticMap
    from fusion.pipeline import MapRun
    from inference.library import MaterialLibrary

SUMMARY_MIN_VOXELS = 50
"""summary.json lists the segments of at least this many observed voxels."""
TRUTH_TOLERANCE_VOXELS = 3
"""A vertex takes a kept view's label where its depth agrees with that view's within this many voxels."""


def write_outputs(run: "MapRun", folder: str | Path, *, render: bool = True) -> dict:
    """Write the run's files into ``folder`` (created if missing); returns the summary written."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    smap = run.map
    release_freed_memory()  # what fusion freed, before the export allocates on top of it
    t0 = time.perf_counter()
    with one_blas_thread(), ThreadPoolExecutor(max_workers=4) as pool:
        # The map is only read from here on. map.npz (ISA-L's deflate and array copies), the map's tallies
        # (numpy), the picture (VTK) and the PLYs release the GIL for most of their work: they run beside the
        # mesh, whose marching cubes on a CPU map release it too (fusion.marching; Open3D's own extraction
        # held it for all of its 1.4-1.9 s) (fusion.blas: without OpenBLAS's spinning threads).
        saved = pool.submit(save_map, smap, out / "map.npz")
        tallies = pool.submit(_tallies_then_warm_up, smap, render)
        mesh = smap.extract_mesh("class")
        picture = pool.submit(_picture, smap, mesh, out / "render.png") if render and len(mesh.triangles) else None
        friction = recolor(mesh, "friction", smap.library.colors())
        plys = [pool.submit(write_ply, out / name, m) for name, m in (("mesh.ply", mesh),
                                                                       ("mesh_friction.ply", friction))]
        accuracy = mesh_label_accuracy(run, mesh)  # numpy, beside the picture that VTK draws without the GIL
        for job in (saved, picture, *plys):
            if job is not None:
                job.result()
        counted = tallies.result()
    if run.tracked:
        write_trajectory(out / "trajectory.txt", run)
    result = summary(run, mesh, counted, accuracy, time.perf_counter() - t0)
    atomic_write(out / "summary.json", lambda f: f.write((json.dumps(result, indent=1) + "\n").encode()))
    return result


def _picture(smap: "SemanticMap", mesh: SemanticMesh, path: Path) -> Path:
    """render.png: the class, friction and colour panels of ``mesh``, seen from the map's cameras (started as
    soon as the mesh is there: its panels are made in this job, beside the PLYs)."""
    from fusion.render import mesh_panel, render_panels

    return render_panels([mesh_panel(mesh, smap.library, "material (class)"),
                          mesh_panel(mesh, smap.library, "friction mean", "friction"),
                          mesh_panel(recolor(mesh, "rgb", smap.library.colors()), smap.library, "colour", "rgb")],
                         path, cameras=smap.cameras)


def _tallies_then_warm_up(smap: "SemanticMap", render: bool) -> dict:
    """``map_tallies``, then (when a picture is due) VTK's import, done while the mesh is extracted rather
    than on the picture's path."""
    from fusion.render import _vtk

    counted = map_tallies(smap)
    if render:
        _vtk()
    return counted


def map_tallies(smap: "SemanticMap", compiled: bool = True) -> dict:
    """What summary.json counts over the map's voxels: observed voxels per material (``by_material``) and the
    segments of at least ``SUMMARY_MIN_VOXELS`` (``segments``). A CPU map is counted in one compiled pass
    (``fusion.kernels.voxel_tallies``, touch evidence included; the room at 1 cm took 3.5 s in numpy), others
    by ``voxel_counts`` and ``segment_summary``'s own tally, which ``compiled=False`` forces."""
    if not (compiled and compiles(smap)):
        return {"by_material": voxel_counts(smap), "segments": segment_summary(smap, SUMMARY_MIN_VOXELS)}
    keys, buf = smap.active_blocks()
    by_class, *tallies = kernels.voxel_tallies(
        smap.attribute_view("beta"), smap.attribute_view("segment"), smap.attribute_view("weight"),
        smap.segments.parent, buf, keys.astype(np.int64), smap.settings.block_resolution, smap.initial_beta,
        smap.settings.voxel_size, LOOKS, *smap.segments.touch_tables())
    return {"by_material": {name: int(c) for name, c in zip(smap.library.names, by_class) if c},
            "segments": segment_summary(smap, SUMMARY_MIN_VOXELS, tuple(tallies))}


def summary(run: "MapRun", mesh: SemanticMesh, tallies: dict, accuracy: float | None,
            export_seconds: float) -> dict:
    """What ``summary.json`` holds: materials, frames used and skipped, voxels and vertices per material,
    label accuracy against the recording's label images (``accuracy``, the mesh's ``mesh_label_accuracy``), the
    map's segments (id, voxels, label, confidence, drags; ``tallies``, the map's ``map_tallies``), probes,
    timings, fps, and what is known of the input and the settings."""
    smap = run.map
    secs = dict(run.seconds, export=export_seconds)
    return {
        "materials": smap.library.names,
        "frames": {"total": len(run.sequence.frames), "used": len(run.used), "skipped": run.skipped},
        "voxels": {"allocated": smap.block_count() * smap.voxels_per_block, "by_material": tallies["by_material"]},
        "vertices": {"total": int(len(mesh.vertices)), "by_material": vertex_counts(mesh, smap.library)},
        "label_accuracy": accuracy,
        "segments": tallies["segments"],
        "tracked": run.tracked,
        "probes": run.probes,
        "timings_s": {k: round(v, 3) for k, v in secs.items()},
        "fps": round(run.fps, 2),
        "sequence": run.source,
        "warnings": run.warnings,
        "segmenter": run.segmenter,
        "segment_every": run.segment_every,
        "preset": smap.preset.name,
        "voxel_size": smap.settings.voxel_size,
    }


def mesh_label_accuracy(run: "MapRun", mesh: SemanticMesh) -> float | None:
    """Share of the mesh's vertices whose label equals the recording's label images (each vertex takes the
    label of the first kept view that sees it); None without label images."""
    if run.truth is None or not len(run.truth):
        return None
    truth, _ = run.truth.vertex_truth(mesh.vertices, TRUTH_TOLERANCE_VOXELS * run.map.settings.voxel_size)
    return label_accuracy(mesh.properties["label"], truth)


def voxel_counts(smap: "SemanticMap") -> dict[str, int]:
    """Observed voxels (those with class evidence) per most likely material."""
    _, buf = smap.active_blocks()
    counts = np.zeros(smap.k, dtype=np.int64)
    per = smap.voxels_per_block
    for s in range(0, len(buf), 1024):
        flat = (buf[s:s + 1024, None] * per + np.arange(per)).ravel()
        beta = smap.read_attribute("beta", flat)
        seen = beta.any(axis=1)
        counts += np.bincount(beta[seen].argmax(axis=1), minlength=smap.k)
    return {name: int(c) for name, c in zip(smap.library.names, counts) if c}


def vertex_counts(mesh: SemanticMesh, library: "MaterialLibrary") -> dict[str, int]:
    """Vertices per label; those without class evidence as ``unobserved``."""
    c = np.bincount(mesh.properties["label"].astype(np.int64), minlength=256)
    out = {name: int(n) for name, n in zip(library.names, c) if n}
    if c[UNKNOWN_LABEL]:
        out["unobserved"] = int(c[UNKNOWN_LABEL])
    return out


def write_trajectory(path: Path, run: "MapRun") -> None:
    """The run's camera-to-world poses in the TUM trajectory format, at the frames' timestamps."""
    from scenes.formats.canonical import pose_line

    stamps = run.sequence.timestamps
    lines = "".join(pose_line(f"{float(stamps[i]):.6f}", run.trajectory[i]) for i in sorted(run.trajectory))
    header = "# estimated camera-to-world trajectory (TUM format: timestamp tx ty tz qx qy qz qw)\n"
    atomic_write(path, lambda f: f.write((header + lines).encode("ascii")))
