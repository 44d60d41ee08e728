"""The demo: the built-in scenes mapped with the bundled models, then touched where vision is wrong.

For each scene (``cone``, ``board``, ``ice``, with sensor noise): map it (``map_sequence``), export the
vision-only mesh, drag friction probes (held-out measured data of the true material) over each object
whose vision label is wrong, export the corrected mesh, and draw colour, vision-only and after-probes
panels. ``run_demo`` returns the per-object rows that ``demo_table`` prints.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fusion.evaluation import label_accuracy
from fusion.inputs import UNKNOWN_LABEL
from fusion.mesh import SemanticMesh, recolor
from fusion.outputs import TRUTH_TOLERANCE_VOXELS
from fusion.pipeline import map_sequence
from fusion.ply import write_ply
from fusion.store import save_map
from inference.library import MaterialLibrary, default_library
from scenes.formats.files import atomic_write

DEMO_SCENES = ("cone", "board", "ice")
DEMO_VOXEL = 0.01
DEMO_CONTACT_RADIUS = 0.05
DEMO_CONTACT_SPACING = 0.04
DEMO_DRAG_SAMPLES = 60
"""One drag per contact: a contiguous held-out run of the true material (a 60-line block of the data)."""


def _objects(mesh: SemanticMesh, truth_label: np.ndarray, truth_inst: np.ndarray, seq: Any) -> list[dict]:
    """Per ground-truth object: its vertices' indices, true material, and the map's label and confidence."""
    out = []
    for inst in seq.instances:
        sel = np.flatnonzero(truth_inst == inst["id"])
        if len(sel) < 20:
            continue
        labels = mesh.properties["label"][sel]
        known = labels[labels != UNKNOWN_LABEL]
        if not len(known):
            continue
        top = int(np.bincount(known).argmax())
        out.append({"id": inst["id"], "name": inst["name"], "true": inst["true_material"],
                    "looks_like": inst["looks_like"], "vertices": sel, "label": top,
                    "share": float(np.mean(labels == top)),
                    "confidence": float(mesh.properties["confidence"][sel][labels == top].mean())})
    return out


def _contact_points(points: np.ndarray, spacing: float) -> np.ndarray:
    """One contact per ``spacing`` cell over an object's surface points (the point nearest each cell's mean)."""
    cells = np.floor(points / spacing).astype(np.int64)
    _, inv = np.unique(cells, axis=0, return_inverse=True)
    inv = inv.ravel()
    mean = np.zeros((inv.max() + 1, 3))
    np.add.at(mean, inv, points)
    mean /= np.bincount(inv)[:, None]
    d = np.linalg.norm(points - mean[inv], axis=1)
    order = np.lexsort((d, inv))
    first = order[np.r_[True, inv[order][1:] != inv[order][:-1]]]
    return points[first]


def demo_scene(name: str, segmenter: Any, library: MaterialLibrary, out: Path, rng: np.random.Generator,
               progress: Callable[[int, int], None] | None = None) -> dict:
    """Map, touch and draw one built-in scene into ``out``; returns its rows and label accuracies."""
    from fusion.render import mesh_panel, render_panels
    from scenes import make_scene
    from scenes.synthetic.groundtruth import friction_truth

    seq = make_scene(name, noise=True)
    run = map_sequence(seq, segmenter=segmenter, library=library, voxel_size=DEMO_VOXEL, progress=progress)
    smap = run.map
    tolerance = TRUTH_TOLERANCE_VOXELS * smap.settings.voxel_size
    before = smap.extract_mesh("class")
    truth_label, truth_inst = run.truth.vertex_truth(before.vertices, tolerance)
    objs = _objects(before, truth_label, truth_inst, seq)
    write_ply(out / f"{name}_vision.ply", before)
    contacts_all, rows = [], []
    for o in objs:
        o["probes"], o["samples"] = 0, 0
        if library.names[o["label"]] == o["true"]:
            continue
        contacts = _contact_points(before.vertices[o["vertices"]].astype(np.float64), DEMO_CONTACT_SPACING)
        material = library.materials[library.index(o["true"])]
        for c in contacts:
            samples = friction_truth(material, rng, DEMO_DRAG_SAMPLES)[1]
            r = smap.probe_point(c, samples, DEMO_CONTACT_RADIUS)
            if r.hit:
                o["probes"] += 1
                o["samples"] += len(samples)
                contacts_all.append(r.point)
    after = smap.extract_mesh("class")
    truth_after, inst_after = run.truth.vertex_truth(after.vertices, tolerance)
    objs_after = {o["id"]: o for o in _objects(after, truth_after, inst_after, seq)}
    for o in objs:
        a = objs_after.get(o["id"])
        rows.append({"scene": name, "object": o["name"], "true": o["true"],
                     "vision": library.names[o["label"]], "vision_p": o["confidence"],
                     "after": library.names[a["label"]] if a else "-", "after_p": a["confidence"] if a else 0.0,
                     "probes": o["probes"], "samples": o["samples"], "camouflaged": o["true"] != o["looks_like"]})
    write_ply(out / f"{name}_corrected.ply", after)
    save_map(smap, out / f"{name}_map.npz")
    markers = np.array(contacts_all) if contacts_all else None
    render_panels([mesh_panel(recolor(before, "rgb", library.colors()), library, f"{name}: colour", "rgb"),
                   mesh_panel(before, library, f"{name}: vision only"),
                   mesh_panel(after, library, f"{name}: after {len(contacts_all)} touch probes", markers=markers)],
                  out / f"{name}.png")
    return {"rows": rows, "accuracy_before": label_accuracy(before.properties["label"], truth_label),
            "accuracy_after": label_accuracy(after.properties["label"], truth_after),
            "frames": len(run.used)}


def run_demo(out: Path, scenes: tuple[str, ...] = DEMO_SCENES, seed: int = 0, threads: int | None = None,
             progress: Callable[[str], Callable[[int, int], None] | None] | None = None) -> dict:
    """Every scene of ``scenes`` into ``out`` (created), then ``demo.json``; ``progress(scene)`` gives each
    scene's progress callback. Returns scene -> result, plus ``seconds``."""
    from segmentation import Segmenter

    out.mkdir(parents=True, exist_ok=True)
    library = default_library()
    segmenter = Segmenter.from_default(library, threads=threads)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    results = {name: demo_scene(name, segmenter, library, out, rng, progress(name) if progress else None)
               for name in scenes}
    atomic_write(out / "demo.json", lambda f: f.write((json.dumps(results, indent=1) + "\n").encode()))
    return {"scenes": results, "seconds": time.perf_counter() - t0}


def demo_table(results: dict[str, dict]) -> list[str]:
    """The before/after table of ``run_demo``'s scenes, line by line, with the accuracies and the tally."""
    head = f"{'scene':6s} {'object':18s} {'true':12s} {'vision (p)':22s} {'after probes (p)':22s} probes"
    lines = [head, "-" * len(head)]
    for name, res in results.items():
        for r in res["rows"]:
            mark = " <- camouflaged" if r["camouflaged"] else ""
            probes = f"{r['probes']} x {r['samples'] // max(r['probes'], 1)} samples" if r["probes"] else "-"
            lines.append(f"{name:6s} {r['object'][:18]:18s} {r['true']:12s} {r['vision']:>12s} ({r['vision_p']:.2f})"
                         f"        {r['after']:>12s} ({r['after_p']:.2f})        {probes}{mark}")
    lines.append("")
    for name, res in results.items():
        lines.append(f"{name:6s} mesh label accuracy: vision only {res['accuracy_before']:.1%}, "
                     f"after probes {res['accuracy_after']:.1%}")
    camo = [r for res in results.values() for r in res["rows"] if r["camouflaged"]]
    fixed = sum(r["after"] == r["true"] for r in camo)
    lines.append(f"\ncamouflaged objects corrected: {fixed}/{len(camo)}")
    return lines
