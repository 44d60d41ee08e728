"""Ground truth per instance: true and apparent material, friction, and a touch probe with its samples.

Friction of a measured material: one of its held-out runs (``inference.library.heldout_samples``, contiguous
stretches of one drag, never used to fit the priors) is picked at random; the instance's friction is that
run's mean and its probe reads ``PROBE_SAMPLES`` consecutive values of it. An unmeasured material (no data)
draws its friction, one level for the whole instance (one wall is one paint), from its broad prior
N(mean, std^2), clipped at ``MIN_FRICTION`` (``instance_level``); a probe on it reads that level moved by the
spot's own offset, N(0, ``UNMEASURED_SPOT_STD``^2) (the measured classes' median spread between runs), plus
independent noise of ``UNMEASURED_RUN_STD`` (their median spread within a run).
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from inference.library import Material, heldout_samples
from scenes.synthetic.scene import SyntheticScene

PROBE_SAMPLES = 20
PROBE_RADIUS = 0.03
MIN_FRICTION = 0.05
UNMEASURED_RUN_STD = 0.045
UNMEASURED_SPOT_STD = 0.04
"""The median, over the measured classes, of the std of their held-out runs' means (0.040)."""
_GRID = 15
_STANDOFF = 0.15


def instance_level(material: Material, rng: np.random.Generator) -> float:
    """The friction level of one instance of an unmeasured ``material``: drawn from its prior, clipped."""
    return max(float(rng.normal(material.friction.mean, material.friction.std)), MIN_FRICTION)


def friction_truth(material: Material, rng: np.random.Generator, n_samples: int = PROBE_SAMPLES,
                   level: float | None = None) -> tuple[float, np.ndarray]:
    """(friction, probe samples) of one drag on an instance of ``material`` (see the module docstring); an
    unmeasured material's instance has the friction ``level`` (drawn here when None: a new instance)."""
    if material.measured:
        runs = [r for r in heldout_samples(material.name) if len(r) >= n_samples]
        if not runs:
            raise ValueError(f"no held-out run of {material.name!r} has {n_samples} samples")
        run = runs[int(rng.integers(len(runs)))]
        start = int(rng.integers(len(run) - n_samples + 1))
        return float(np.mean(run)), np.asarray(run[start:start + n_samples], dtype=np.float64)
    friction = instance_level(material, rng) if level is None else level
    spot = friction + float(rng.normal(0.0, UNMEASURED_SPOT_STD))
    samples = np.maximum(spot + rng.normal(0.0, UNMEASURED_RUN_STD, n_samples), 0.0)
    return friction, samples


_FALLBACK_DIRECTIONS = ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0))


def probe_point(scene: SyntheticScene, instance: int) -> np.ndarray:
    """A point on the surface of ``instance`` that a probe coming along its ``probe_direction`` can touch
    (failing that, along the first of down, +x, -x, +y, -y that can: furniture crowded by other things).

    Rays along that direction are cast on a grid over the object's extent from just before it; among the
    rays whose first hit is the object (and whose start is in free space), the one farthest from any ray
    that misses it is chosen, so the probe lands well inside a face and clear of other objects.
    """
    obj = scene.objects[instance - 1]
    for direction in (obj.probe_direction, *_FALLBACK_DIRECTIONS):
        point = _probe_along(scene, instance, np.asarray(direction, dtype=np.float64))
        if point is not None:
            return point
    raise RuntimeError(f"scene {scene.name!r}: no probe can reach {obj.name!r}")


def _probe_along(scene: SyntheticScene, instance: int, d: np.ndarray) -> np.ndarray | None:
    d = d / np.linalg.norm(d)
    a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    v = scene.objects[instance - 1].world_mesh().vertices
    pa, pb, pd = v @ a, v @ b, v @ d
    ga = np.linspace(pa.min(), pa.max(), _GRID + 2)[1:-1]
    gb = np.linspace(pb.min(), pb.max(), _GRID + 2)[1:-1]
    A, B = np.meshgrid(ga, gb, indexing="ij")
    origins = A.reshape(-1, 1) * a + B.reshape(-1, 1) * b + (pd.min() - _STANDOFF) * d
    hits = scene.raycast(origins, d)
    ok = (hits.instance == instance) & ~scene.inside(origins)
    if not ok.any():
        return None
    mask = np.pad(ok.reshape(_GRID, _GRID).astype(np.uint8), 1)
    clearance = cv2.distanceTransform(mask, cv2.DIST_L2, 3)[1:-1, 1:-1].reshape(-1)
    best = int(np.argmax(clearance))
    return origins[best] + hits.t_hit[best] * d


def ground_truth(scene: SyntheticScene, rng: np.random.Generator,
                 n_samples: int = PROBE_SAMPLES) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(instances, probes) of ``scene``: one ground-truth dict and one point probe per object.

    Instance dicts: id, name, true_material, looks_like, friction, probe_point. Probe dicts (as in
    ``probes.json``): point, friction (the list of samples), radius.
    """
    instances, probes = [], []
    for inst, obj in zip(scene.instance_ids, scene.objects):
        friction, samples = friction_truth(scene.library.materials[scene.library.index(obj.material)], rng,
                                           n_samples)
        point = [round(float(x), 6) for x in probe_point(scene, inst)]
        instances.append({"id": inst, "name": obj.name, "true_material": obj.material,
                          "looks_like": obj.look, "friction": friction, "probe_point": point})
        probes.append({"point": point, "friction": [float(x) for x in samples], "radius": PROBE_RADIUS})
    return instances, probes
