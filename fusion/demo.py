"""The demo: the built-in scenes mapped with the bundled models, then touched like a robot.

For each scene (``cone``, ``board``, ``ice``, with sensor noise): map it (``map_sequence``; the mask model's
instances become map segments), export the vision-only mesh, give every segment large enough a few short
drags at random points of it (``fusion.robot``: chosen from the map, never from ground truth; each drag
measures held-out data of the material the probe meets, ``SimulatedProbe``), export the corrected mesh, and draw
colour, vision-only and after-touch panels with the contacts marked. ``run_demo`` returns the per-object
rows that ``demo_table`` prints.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fusion.mesh import recolor
from fusion.outputs import TRUTH_TOLERANCE_VOXELS
from fusion.pipeline import map_sequence
from fusion.ply import write_ply
from fusion.robot import DRAG_SAMPLES, SimulatedProbe, score_objects, touch_segments
from fusion.store import save_map
from inference.library import MaterialLibrary, default_library
from scenes.formats.files import atomic_write

DEMO_SCENES = ("cone", "board", "ice")
DEMO_VOXEL = 0.01
CORRECTED = 0.9
"""An object is corrected when at least this share of its vertices carries its true class."""
KEPT = 0.95
"""A correctly seen object is kept when at least this share of its vertices keeps its label."""


def demo_scene(name: str, segmenter: Any, library: MaterialLibrary, out: Path, rng: np.random.Generator,
               progress: Callable[[int, int], None] | None = None) -> dict:
    """Map one built-in scene, touch it like a robot (``fusion.robot``), draw it into ``out``; returns its
    per-object rows and label accuracies."""
    from fusion.render import mesh_panel, render_panels
    from fusion.web import write_page
    from scenes import make_scene

    seq = make_scene(name, noise=True)
    run = map_sequence(seq, segmenter=segmenter, library=library, voxel_size=DEMO_VOXEL, progress=progress)
    smap = run.map
    truth = seq.scene.closest
    before = smap.extract_mesh("class")
    write_ply(out / f"{name}_vision.ply", before)

    world = SimulatedProbe(seq.scene, smap)  # the world's answer to each drag: samples of what it touches
    drags = touch_segments(smap, world, rng)
    after = smap.extract_mesh("class")
    objects = {o["id"]: o for o in seq.instances}
    rows = []
    for r in score_objects(before, after, truth, drags, TRUTH_TOLERANCE_VOXELS * smap.settings.voxel_size,
                           world.instance):
        o = objects.get(r["instance"])
        if o is None:
            continue
        rows.append({"scene": name, "object": o["name"], "true": o["true_material"], "vertices": r["vertices"],
                     "before": r["before"], "after": r["after"], "changed": r["changed"], "drags": r["drags"],
                     "camouflaged": o["true_material"] != o["looks_like"]})
    write_ply(out / f"{name}_corrected.ply", after)
    save_map(smap, out / f"{name}_map.npz")
    write_page(out / f"{name}_map.npz", out / f"{name}.html")
    contacts = np.array([d["point"] for d in drags]).reshape(-1, 3)
    render_panels([mesh_panel(recolor(before, "rgb", library.colors()), library, f"{name}: colour", "rgb"),
                   mesh_panel(before, library, f"{name}: vision only"),
                   mesh_panel(after, library, f"{name}: after {len(contacts)} drags", markers=contacts)],
                  out / f"{name}.png", cameras=smap.cameras)
    mat_b, _, dist_b = truth(before.vertices)
    mat_a, _, dist_a = truth(after.vertices)
    near_b, near_a = dist_b < 0.02, dist_a < 0.02
    per_segment = np.unique([d["segment"] for d in drags], return_counts=True)[1]
    return {"rows": rows, "segments_touched": len(per_segment), "drags": len(drags),
            "most_drags_on_a_segment": int(per_segment.max()) if len(per_segment) else 0,
            "accuracy_before": float(np.mean(before.properties["label"][near_b] == mat_b[near_b])),
            "accuracy_after": float(np.mean(after.properties["label"][near_a] == mat_a[near_a])),
            "frames": len(run.used)}


def run_demo(out: Path, scenes: tuple[str, ...] = DEMO_SCENES, seed: int = 0, threads: int | None = None,
             progress: Callable[[str], Callable[[int, int], None] | None] | None = None) -> dict:
    """Every scene of ``scenes`` into ``out`` (created), then ``demo.json``; ``progress(scene)`` gives each
    scene's progress callback. Returns scene -> result, plus ``seconds``."""
    from segmentation import Segmenter

    out.mkdir(parents=True, exist_ok=True)
    library = default_library()
    segmenter = Segmenter.from_default(library, threads=threads)
    t0 = time.perf_counter()
    # Each scene draws from its own generator of ``seed``: what one scene's drags do does not depend on which
    # scenes ran before it (``--scenes board`` gives the board of the full demo).
    results = {name: demo_scene(name, segmenter, library, out, np.random.default_rng(seed),
                                progress(name) if progress else None)
               for name in scenes}
    atomic_write(out / "demo.json", lambda f: f.write((json.dumps(results, indent=1) + "\n").encode()))
    return {"scenes": results, "seconds": time.perf_counter() - t0}


def demo_table(results: dict[str, dict]) -> list[str]:
    """The before/after table of ``run_demo``'s scenes, line by line: per object the share of its vertices
    with the true class before and after touch and the drags on it, then the totals."""
    head = f"{'scene':6s} {'object':18s} {'true':12s} {'vision':>7s} {'after':>7s} {'drags':>5s}"
    lines = [head, "-" * len(head)]
    for name, res in results.items():
        for r in res["rows"]:
            mark = "  <- camouflaged" if r["camouflaged"] else ""
            lines.append(f"{name:6s} {r['object'][:18]:18s} {r['true']:12s} {r['before']:7.0%} {r['after']:7.0%} "
                         f"{r['drags']:5d}{mark}")
    rows = [r for res in results.values() for r in res["rows"]]
    camo = [r for r in rows if r["camouflaged"]]
    seen = [r for r in rows if not r["camouflaged"]]
    fixed = sum(r["after"] >= CORRECTED for r in camo)
    kept = sum(r["changed"] <= 1 - KEPT for r in seen)
    drags = sum(res["drags"] for res in results.values())
    segments = sum(res["segments_touched"] for res in results.values())
    lines.append("")
    for name, res in results.items():
        lines.append(f"{name:6s} mesh label accuracy: vision only {res['accuracy_before']:.1%}, "
                     f"after touch {res['accuracy_after']:.1%}")
    lines.append(f"\ntotal: {drags} drags of {DRAG_SAMPLES} samples on {segments} segments; camouflaged objects "
                 f"corrected: {fixed}/{len(camo)} (>= {CORRECTED:.0%} of vertices true); correctly seen objects "
                 f"kept: {kept}/{len(seen)} (>= {KEPT:.0%} of vertices unchanged)")
    return lines
