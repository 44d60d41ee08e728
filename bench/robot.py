"""Touch as a robot would (issue 12): the touch model alone, then whole maps of random scenes never used for
tuning.

The touch model: a segment that vision sees as the look-alike (90%) gets 3 drags of 20 consecutive held-out
samples of the true material; corrected when the true class ends on top (and, for correctly seen segments,
kept when it stays). Then the maps:

Each scene ``random:SEED`` (a quarter of its objects wear another material's look) is rendered at 320x240,
mapped with the bundled ONNX models (the mask model's instances become segments) and touched by
``fusion.robot.touch_segments``: every segment large enough gets at most 3 drags of 20 consecutive held-out
samples of the material actually under each contact, ``REALIZATIONS`` times (each realization of the
robot's random contacts on a fresh copy of the map: a trial is an object in one realization). Scored per
object against the scene's surfaces:
- camouflaged objects corrected: at least 90% of their vertices carry the true class after touch;
- correctly seen objects kept: of those whose vertices were mostly right before, at least 95% unchanged;
- spill: of the objects no drag touched, the share of their vertices whose label changed;
all split by material pair (true material, look).

The issue's look-alike pairs, in maps: the first ``PAIR_TRIALS`` random scenes from seed ``PAIR_SEEDS_FROM``
on whose layout an object of the pair's true material wears the other's look (the experimenter picks the
scenes from the layout; the robot, as above, knows only its map), mapped and touched the same way; a trial
is corrected when that object ends with at least 90% of its vertices true after at most 3 drags on it (an object
that the map split over two segments can get more: those trials count as not corrected).
"""
from __future__ import annotations

import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from fusion.demo import CORRECTED, KEPT
from fusion.pipeline import map_sequence
from fusion.robot import DRAG_SAMPLES, DRAGS, SimulatedProbe, score_objects, touch_segments
from fusion.store import load_map, save_map
from inference.library import default_library
from inference.touch import TouchModel
from scenes import make_scene
from scenes.synthetic.layouts import random_scene
from scenes.synthetic.make import RANDOM_CAMOUFLAGE

SEEDS = range(2000, 2030)
"""Scene seeds: never used while building or tuning the touch model (seeds 1000-1009 were, during its
development)."""
PAIRS = [("ice", "flooring"), ("wood", "rocks"), ("hard_rubber", "concrete")]
"""The issue's look-alike pairs: (true material, what vision sees)."""
VISION = 0.9
"""The segment-level protocol's vision belief in what it sees (the rest spread evenly)."""
PAIR_TRIALS = 8
PAIR_SEEDS_FROM = 6000
"""Scenes for the pairs are looked for from this seed on (seeds 5000-5599 were looked at while building the
drag allocation)."""
TRIALS = 400
WIDTH, HEIGHT, FRAMES = 320, 240, 40
REALIZATIONS = 3
"""Realizations of the robot's drags per map (where it touches is random): one realization's shares moved by
several points with nothing but the order of the voxels changed (spill 0.65% in one, 5.2% in another)."""


def run_scene(seed: int, segmenter, library, realizations: int = REALIZATIONS) -> list[dict]:
    """Per object of ``random:SEED`` and per realization of the robot's drags (its generator seeded with
    (seed, realization), each on a fresh copy of the map): the ``score_objects`` row with the object's
    materials."""
    seq = make_scene(f"random:{seed}", noise=True, frames=FRAMES, width=WIDTH, height=HEIGHT)
    run = map_sequence(seq, segmenter=segmenter, library=library, voxel_size=0.01)
    truth = seq.scene.closest
    before = run.map.extract_mesh("class")
    objects = {o["id"]: o for o in seq.instances}

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        untouched = save_map(run.map, Path(tmp) / "map.npz", exact=True)
        for k in range(realizations):
            smap = run.map if k == 0 else load_map(untouched)
            world = SimulatedProbe(seq.scene, smap)
            drags = touch_segments(smap, world, np.random.default_rng([seed, k]))
            after = smap.extract_mesh("class")
            for r in score_objects(before, after, truth, drags, 0.03, world.instance):
                o = objects.get(r["instance"])
                if o is not None:
                    rows.append(dict(r, seed=seed, realization=k, true_name=o["true_material"],
                                     look=o["looks_like"], camouflaged=o["true_material"] != o["looks_like"]))
    return rows


def pair_seeds(true: str, look: str, n: int = PAIR_TRIALS) -> list[int]:
    """The first ``n`` seeds from ``PAIR_SEEDS_FROM`` whose ``random:SEED`` layout has an object of material
    ``true`` that looks like ``look`` (layouts only: nothing is rendered)."""
    out, seed = [], PAIR_SEEDS_FROM
    while len(out) < n:
        if any((o.material, o.look) == (true, look) for o in random_scene(seed, RANDOM_CAMOUFLAGE).objects):
            out.append(seed)
        seed += 1
    return out


def pair_rows(segmenter, library) -> list[dict]:
    """Per look-alike pair: the share of its trials (maps) in which the object was corrected."""
    out = []
    for true, look in PAIRS:
        seeds = pair_seeds(true, look)
        trials = [r for seed in seeds for r in run_scene(seed, segmenter, library)
                  if (r["true_name"], r["look"]) == (true, look)]
        ok = [r["after"] >= CORRECTED and r["drags"] <= DRAGS for r in trials]  # the target's budget per object
        target = {} if true == "hard_rubber" else {"target": ">= 90", "ok": float(np.mean(ok)) >= 0.9}
        out.append({"name": f"maps: {true} seen as {look}, corrected", "value": 100 * float(np.mean(ok)),
                    "unit": "%", **target,
                    "note": f"{sum(ok)}/{len(ok)} trials ({len(ok) // REALIZATIONS} objects x {REALIZATIONS} "
                            f"realizations of the drags) in scenes {seeds[0]}-{seeds[-1]} (the first {len(seeds)} "
                            "with the pair from seed " + f"{PAIR_SEEDS_FROM}): " + ", ".join(
                                f"{r['before']:.0%}->{r['after']:.0%} ({r['drags']})" for r in trials)})
    return out


def segment_trials(library, true: str, seen: str, rng: np.random.Generator, rho: float | None = None,
                   together: bool = True) -> float:
    """Share of trials in which a segment that vision sees as ``seen`` (VISION) ends with ``true`` on top after
    DRAGS drags of DRAG_SAMPLES samples of ``true`` as the simulated world answers them
    (``scenes.synthetic.groundtruth.friction_truth``: consecutive held-out samples from a random held-out run;
    an unmeasured class's surface one level from its prior, each drag that level, its spot and noise): the
    touch model alone, without segmentation's errors; ``rho`` replaces the model's drag correlation (0: samples
    counted as independent); ``together=False`` multiplies the drags' own evidence instead of their joint
    (before the surface's shared level)."""
    from dataclasses import replace

    from inference.touch import drag_log_evidence, drag_statistics, segment_posterior, surface_log_evidence
    from scenes.synthetic.groundtruth import friction_truth, instance_level

    model = TouchModel.from_library(library)
    if rho is not None:
        model = replace(model, rho=rho)
    material = library.materials[library.index(true)]
    p = np.full(library.k, (1 - VISION) / (library.k - 1))
    p[library.index(seen)] = VISION
    hits = 0
    for _ in range(TRIALS):
        level = None if material.measured else instance_level(material, rng)
        drags = [friction_truth(material, rng, DRAG_SAMPLES, level)[1] for _ in range(DRAGS)]
        log_z = [drag_log_evidence(d, model) for d in drags]
        log_l = surface_log_evidence([drag_statistics(d)[0] for d in drags], [len(d) for d in drags], log_z,
                                     model) if together else np.sum(log_z, axis=0)
        hits += int(np.argmax(segment_posterior(p, log_l))) == library.index(true)
    return hits / TRIALS


def model_rows(library) -> list[dict]:
    rng = np.random.default_rng(0)
    out = []
    for true, seen in PAIRS:
        v = segment_trials(library, true, seen, rng)
        target = {"hard_rubber": None}.get(true, 0.9)
        out.append({"name": f"touch model: {true} seen as {seen}, corrected", "value": 100 * v, "unit": "%",
                    **({"target": ">= 90", "ok": v >= 0.9} if target else {}),
                    "note": f"one segment, vision {VISION:.0%} on {seen}, {DRAGS} held-out drags x {DRAG_SAMPLES}"})
    measured = [m.name for m in library.materials if m.measured]
    independent = [segment_trials(library, n, n, rng, rho=0.0) for n in measured]
    out.append({"name": "false flips, samples counted as independent", "unit": "%",
                "value": 100 * (1 - float(np.mean(independent))),
                "note": "correctly seen segments whose class touch changed, rho = 0 (before the drag model); worst "
                        + ", ".join(f"{n} {1 - k:.0%}" for n, k in sorted(zip(measured, independent),
                                                                         key=lambda x: x[1])[:3])})
    kept = [segment_trials(library, n, n, rng) for n in measured]
    out.append({"name": "false flips, correlated drag model", "unit": "%", "value": 100 * (1 - float(np.mean(kept))),
                "note": f"the same with rho = {TouchModel.from_library(library).rho:.2f} (after)"})
    out.append({"name": "touch model: correctly seen segment kept", "value": 100 * float(np.mean(kept)), "unit": "%",
                "target": ">= 98", "ok": float(np.mean(kept)) >= 0.98,
                "note": "mean over the 12 measured classes; lowest " + ", ".join(
                    f"{n} {k:.0%}" for n, k in sorted(zip(measured, kept), key=lambda x: x[1])[:3])})
    unmeasured = [m.name for m in library.materials if not m.measured]
    alone = [segment_trials(library, n, n, rng, together=False) for n in unmeasured]
    shared = [segment_trials(library, n, n, rng) for n in unmeasured]
    out.append({"name": "touch model: correctly seen segment of an unmeasured class kept, drags each alone",
                "value": 100 * float(np.mean(alone)), "unit": "%",
                "note": ", ".join(f"{n} {k:.0%}" for n, k in zip(unmeasured, alone))
                        + "; the product of the drags' own evidence (before the surface's shared level)"})
    out.append({"name": "touch model: correctly seen segment of an unmeasured class kept", "unit": "%",
                "value": 100 * float(np.mean(shared)),
                "note": ", ".join(f"{n} {k:.0%}" for n, k in zip(unmeasured, shared))
                        + "; the drags' joint evidence (one level per surface): the prior's +-0.2 counted once"})
    return out


def spill_of(rows: list[dict]) -> float:
    """Share of the rows' vertices (objects no drag touched) whose label changed."""
    return sum(r["changed"] * r["vertices"] for r in rows) / max(sum(r["vertices"] for r in rows), 1)


def run() -> list[dict]:
    from segmentation import Segmenter

    library = default_library()
    head = model_rows(library)
    segmenter = Segmenter.from_default(library)
    head += pair_rows(segmenter, library)
    t0 = time.perf_counter()
    rows = [r for seed in SEEDS for r in run_scene(seed, segmenter, library)]
    seconds = time.perf_counter() - t0
    camo = [r for r in rows if r["camouflaged"]]
    seen = [r for r in rows if not r["camouflaged"] and r["before"] >= 0.5]
    untouched = [r for r in rows if r["drags"] == 0]
    corrected = [r["after"] >= CORRECTED for r in camo]
    kept = [r["changed"] <= 1 - KEPT for r in seen]
    unmeasured = [m.name for m in library.materials if not m.measured]
    kept_measured = [r["changed"] <= 1 - KEPT for r in seen if r["true_name"] not in unmeasured]
    spill = spill_of(untouched)
    n = f"{len(SEEDS)} random scenes ({SEEDS[0]}-{SEEDS[-1]}), {WIDTH}x{HEIGHT}, {FRAMES} frames, bundled models"

    def each(share) -> str:
        """A share over the rows, per realization of the drags."""
        return "per realization " + " / ".join(f"{100 * share(k):.1f}%" for k in range(REALIZATIONS))
    out = head + [{"name": "camouflaged objects corrected (>= 90% of vertices true)",
                   "value": 100 * float(np.mean(corrected)),
            "unit": "%", "note": f"{sum(corrected)}/{len(camo)} trials ({REALIZATIONS} realizations of the drags per "
                                 f"map); at most {DRAGS} drags x {DRAG_SAMPLES} samples per "
                                 f"segment; {n}; {seconds:.0f} s; " + each(
                lambda k: np.mean([r["after"] >= CORRECTED for r in camo if r["realization"] == k]))},
           {"name": "correctly seen objects kept (>= 95% unchanged)", "value": 100 * float(np.mean(kept)),
            "unit": "%", "target": ">= 98", "ok": float(np.mean(kept)) >= 0.98,
            "note": f"{sum(kept)}/{len(seen)} trials of objects mostly right before touch; " + each(
                lambda k: np.mean([r["changed"] <= 1 - KEPT for r in seen if r["realization"] == k]))
                + "; of those not kept, " + str(sum(r["changed"] > 1 - KEPT and r["after"] > r["before"] for r in seen))
                + " ended with more of their vertices true than before"},
           {"name": "  of them, objects of a measured material", "value": 100 * float(np.mean(kept_measured)),
            "unit": "%", "note": f"{sum(kept_measured)}/{len(kept_measured)}; the others ("
                                 f"{', '.join(unmeasured)}) have a hand-chosen friction prior that touch cannot "
                                 f"confirm; not kept (vertices changed, true before -> after): " + ", ".join(
                                f"{r['true_name']} {r['changed']:.0%} ({r['before']:.0%} -> {r['after']:.0%})"
                                for r in seen if r["changed"] > 1 - KEPT)},
           {"name": "spill: vertices of untouched objects that changed", "value": 100 * spill, "unit": "%",
            "target": "<= 1", "ok": spill <= 0.01, "note": f"{len(untouched)} trials of objects no drag touched; "
                                                            + each(lambda k: spill_of([r for r in untouched
                                                                                      if r["realization"] == k]))}]
    touched_camo = [r for r in camo if r["drags"] > 0]
    out.append({"name": "camouflaged objects with a drag on them, corrected", "unit": "%",
                "value": 100 * float(np.mean([r["after"] >= CORRECTED for r in touched_camo])) if touched_camo else 0.0,
                "note": f"{len(touched_camo)}/{len(camo)} camouflaged objects got a drag (the rest: no segment of "
                        f"their own large enough, or merged into a neighbour's)"})
    pairs: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in camo:
        pairs[(r["true_name"], r["look"])].append(r)
    for (true, look), rs in sorted(pairs.items()):
        ok = sum(r["after"] >= CORRECTED for r in rs)
        out.append({"name": f"  {true} seen as {look}", "value": ok, "unit": f"of {len(rs)}",
                    "note": "before " + ", ".join(f"{r['before']:.0%}->{r['after']:.0%} ({r['drags']} drags)"
                                                  for r in rs)})
    return out
