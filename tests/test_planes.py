"""Segments settled by the planes they stand on (``fusion.planes``): a floor's masks and look that spilled onto
what stands on it go back to the object, and what is not a spill stays."""
from __future__ import annotations

from collections import deque
from functools import lru_cache

import numpy as np
import pytest

from fusion import SemanticMap
from fusion.planes import BAND, BASE_LOW, OFF_PLANE, fit_plane, settle_segments
from helpers import world_points
from inference.library import default_library

LIB = default_library()
VOXEL = 0.02


@lru_cache(maxsize=None)
def cone_scene():
    from scenes import make_scene

    seq = make_scene("cone", noise=False, frames=10, width=160, height=120)
    return seq, tuple(seq.frames)




def object_id(seq, name: str) -> int:
    return next(o["id"] for o in seq.instances if o["name"] == name)


def spilled_map(target: str, low: float, high: float, label: str, instance: str | None) -> tuple:
    """The cone scene mapped from its label and instance images, where the pixels of object ``target``
    between heights ``low`` and ``high`` (m) carry class ``label`` and the instance of ``instance`` (None:
    their own): (map, sequence, that object's id)."""
    seq, frames = cone_scene()
    obj = object_id(seq, target)
    m = SemanticMap(LIB, voxel_size=VOXEL)
    for f in frames:
        labels, inst = f.labels.copy(), f.instances.copy()
        h = world_points(f, seq.intrinsics)[..., 2]  # height above the floor
        spill = (inst == obj) & (h > low) & (h < high)
        labels[spill] = LIB.index(label)
        if instance is not None:
            inst[spill] = object_id(seq, instance)
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=inst)
    return m, seq, obj


def vertices_of(m: SemanticMap, seq, obj: int, low: float, high: float) -> tuple[np.ndarray, np.ndarray]:
    """(segment, label) of the mesh vertices on object ``obj`` between heights ``low`` and ``high``."""
    mesh = m.extract_mesh()
    _, inst, dist = seq.scene.closest(mesh.vertices)
    z = mesh.vertices[:, 2]
    sel = (inst == obj) & (dist < VOXEL) & (z > low) & (z < high)
    assert sel.sum() > 20
    return mesh.properties["segment"][sel], mesh.properties["label"][sel]


def segment_of(m: SemanticMap, seq, obj: int) -> int:
    """The segment most of object ``obj``'s vertices carry."""
    segment, _ = vertices_of(m, seq, obj, -1.0, 10.0)
    return int(np.bincount(segment).argmax())


def test_fit_plane_ignores_an_object_standing_on_the_floor():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-1, 1, (4000, 2)), 0.1 + rng.normal(0, 0.002, 4000)])
    box = np.column_stack([rng.uniform(0.2, 0.4, (1500, 2)), rng.uniform(0.1, 0.4, 1500)])
    centre, normal = fit_plane(np.vstack([floor, box]))
    assert abs(abs(normal[2]) - 1) < 1e-3
    assert abs(centre[2] - 0.1) < 0.005


def test_connected_parts_are_the_graphs_components_in_order_of_first_node():
    from fusion.kernels import connected_parts

    rng = np.random.default_rng(1)
    n = 300
    a, b = rng.integers(0, n, 240), rng.integers(0, n, 240)
    got = connected_parts(n, a, b)
    near = [[] for _ in range(n)]
    for x, y in zip(a.tolist(), b.tolist()):
        near[x].append(y)
        near[y].append(x)
    want, parts = np.full(n, -1), 0
    for start in range(n):  # breadth-first search from each node not reached yet, in node order
        if want[start] >= 0:
            continue
        want[start], todo = parts, deque([start])
        while todo:
            for y in near[todo.popleft()]:
                if want[y] < 0:
                    want[y] = parts
                    todo.append(y)
        parts += 1
    assert np.array_equal(got, want)


def test_a_tip_the_floors_masks_took_joins_its_object_and_takes_its_look():
    """The cone's tip (its top third, 52 cm tall) carries the floor's instance and class in every frame (the
    floor's mask and look spilled onto it): once settled it is in the cone's segment and has the cone's class;
    the floor keeps its own."""
    m, seq, cone = spilled_map("traffic cone", 0.35, 10.0, "carpet", "floor")
    floor = object_id(seq, "floor")
    own, floor_segment = segment_of(m, seq, cone), segment_of(m, seq, floor)
    segment, label = vertices_of(m, seq, cone, 0.38, 10.0)
    assert np.mean(segment == floor_segment) > 0.8 and np.mean(label == LIB.index("carpet")) > 0.8
    _, floor_before = vertices_of(m, seq, floor, -1.0, 10.0)

    done = settle_segments(m)

    segment, label = vertices_of(m, seq, cone, 0.38, 10.0)
    assert np.mean(segment == own) > 0.9
    assert np.mean(label == LIB.index("hard_rubber")) > 0.9
    assert done["joined"] > 0 and done["relooked"] > 0
    floor_segment_after, floor_after = vertices_of(m, seq, floor, -1.0, 10.0)
    assert np.mean(floor_after != floor_before) < 0.01
    assert np.mean(floor_segment_after == floor_segment) > 0.98


def test_an_object_the_floors_masks_took_whole_stays_when_it_looks_like_neither():
    """The same tip in the floor's instance, but seen as metal: not the floor's look spilled, nor the cone's,
    so it joins neither; under ``MIN_VOXELS`` at this voxel size, it is no segment of its own either, and stays
    in the floor's with its look."""
    m, seq, cone = spilled_map("traffic cone", 0.35, 10.0, "metal", "floor")
    floor_segment = segment_of(m, seq, object_id(seq, "floor"))
    settle_segments(m)
    segment, label = vertices_of(m, seq, cone, 0.38, 10.0)
    assert np.mean(segment == floor_segment) > 0.8
    assert np.mean(label == LIB.index("metal")) > 0.8


@pytest.mark.parametrize("top, relooked", [(0.07, True), (BAND * VOXEL + 0.02, False)])
def test_the_floors_look_on_an_objects_base_is_taken_off_unless_it_is_the_objects_own(top, relooked):
    """The concrete block's pixels between 3 cm above the floor and ``top`` seen as carpet (the floor's look),
    in its own instance: a part of its band above the floor takes the block's look; the whole band seen so is
    the block's own look there (an object of the floor's material) and stays. (Vertices on its sides a voxel or
    two from the voxels they read keep some carpet: heights are taken along the plane's normal.)"""
    m, seq, block = spilled_map("concrete block", OFF_PLANE * VOXEL, top, "carpet", None)
    low, high = (OFF_PLANE + 0.5) * VOXEL, min(top, BAND * VOXEL) - 0.005
    _, label = vertices_of(m, seq, block, low, high)
    assert np.mean(label == LIB.index("carpet")) > 0.7
    settle_segments(m)
    _, label = vertices_of(m, seq, block, low, high)
    if relooked:
        assert np.mean(label == LIB.index("concrete")) > 0.8
    else:
        assert np.mean(label == LIB.index("carpet")) > 0.7


def test_map_sequence_settles_the_segments_once_the_frames_are_fused(monkeypatch):
    import fusion.pipeline as pipeline
    from scenes import make_scene

    settled = []
    monkeypatch.setattr(pipeline, "settle_segments", lambda smap: settled.append(smap) or {})
    run = pipeline.map_sequence(make_scene("cone", noise=False, frames=3, width=80, height=60),
                                segmenter="labels", voxel_size=0.04)
    assert settled == [run.map]


def test_the_compiled_surface_voxels_match_the_numpy_reference():
    from fusion.planes import _surface_voxels

    m, _, _ = spilled_map("traffic cone", 0.35, 10.0, "carpet", "floor")
    got, want = _surface_voxels(m), _surface_voxels(m, compiled=False)
    order_got, order_want = np.argsort(got[0]), np.argsort(want[0])
    assert len(got[0]) > 1000
    for g, w in zip(got, want):
        assert np.allclose(g[order_got], w[order_want], atol=1e-6)


def test_a_planes_sample_is_the_same_voxels_in_any_order():
    """Open3D keeps a map's blocks in another buffer order each time a process loads it: a plane's sample
    (and so the settled map) must be the same voxels whatever order they come in."""
    from fusion.planes import _sample

    rng = np.random.default_rng(2)
    vox = np.unique(rng.integers(-300, 300, (20000, 3)), axis=0)
    order = rng.permutation(len(vox))
    a, b = _sample(np.arange(len(vox)), vox, 500), _sample(order, vox, 500)
    assert 300 < len(a) < 800
    assert set(a.tolist()) == set(b.tolist())


def test_an_object_the_floors_masks_took_in_whole_becomes_a_segment_of_its_own():
    """The concrete block in the floor's instance and seen as the floor (carpet) in every frame: its own look
    and mask never reach the map, so no drag could tell it from the floor; standing off the floor's plane and
    touching no other segment, it becomes a segment of its own (its look stays: only touch can change it), and
    the floor keeps the rest."""
    m, seq, block = spilled_map("concrete block", -1.0, 10.0, "carpet", "floor")
    floor_segment = segment_of(m, seq, object_id(seq, "floor"))
    top = (OFF_PLANE + 0.5) * VOXEL
    segment, _ = vertices_of(m, seq, block, top, 10.0)
    assert np.mean(segment == floor_segment) > 0.9

    settle_segments(m)

    segment, label = vertices_of(m, seq, block, top, 10.0)
    assert np.mean(segment != floor_segment) > 0.9
    assert len(np.unique(segment)) <= 3 and np.bincount(segment).max() > 0.8 * len(segment)
    assert np.mean(label == LIB.index("carpet")) > 0.9
    floor_segment_after, _ = vertices_of(m, seq, object_id(seq, "floor"), -1.0, 10.0)
    assert np.mean(floor_segment_after == floor_segment) > 0.98


def test_an_object_of_its_own_look_in_the_floors_segment_takes_its_base_along():
    """The block in the floor's instance but seen as concrete: the part off the floor's plane becomes a segment
    of its own, and the block's base within ``OFF_PLANE`` of the floor, of the block's look, comes with it (a
    drag on the new segment then speaks for the whole block)."""
    m, seq, block = spilled_map("concrete block", -1.0, 10.0, "concrete", "floor")
    floor_segment = segment_of(m, seq, object_id(seq, "floor"))

    settle_segments(m)

    own = segment_of(m, seq, block)
    assert own != floor_segment
    segment, label = vertices_of(m, seq, block, 0.005, OFF_PLANE * VOXEL)
    concrete = label == LIB.index("concrete")
    assert concrete.mean() > 0.5 and np.mean(segment[concrete] == own) > 0.9


def test_two_objects_the_floors_masks_took_in_become_two_segments():
    """The concrete block and the plywood crate both in the floor's instance and look: each off-plane part is its
    own object, so each becomes a segment of its own, and neither holds the other's voxels."""
    seq, frames = cone_scene()
    floor, block, crate = (object_id(seq, n) for n in ("floor", "concrete block", "plywood crate"))
    m = SemanticMap(LIB, voxel_size=VOXEL)
    for f in frames:
        labels, inst = f.labels.copy(), f.instances.copy()
        taken = np.isin(inst, [block, crate])
        labels[taken], inst[taken] = LIB.index("carpet"), floor
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=inst)
    floor_segment = segment_of(m, seq, floor)

    done = settle_segments(m)

    top = (OFF_PLANE + 0.5) * VOXEL
    (a, _), (b, _) = vertices_of(m, seq, block, top, 10.0), vertices_of(m, seq, crate, top, 10.0)
    sa, sb = int(np.bincount(a).argmax()), int(np.bincount(b).argmax())
    assert done["made"] >= 2 and len({sa, sb, floor_segment}) == 3
    assert np.mean(a == sa) > 0.8 and np.mean(b == sb) > 0.8
    assert not np.isin(b, sa).any() and not np.isin(a, sb).any()


def test_the_half_of_an_object_the_floors_masks_took_joins_the_other_half():
    """The concrete block's lower half in the floor's instance (its own look), its upper half its own: the
    lower half, as large as the upper, is no fringe of it, but the two meet along the block's whole girth, so it
    joins the upper half's segment rather than becoming a segment of its own (a drag on either half then speaks
    for the whole block; vertices a voxel from the floor's plane read some of the floor's voxels)."""
    m, seq, block = spilled_map("concrete block", -1.0, 0.1, "concrete", "floor")
    upper = segment_of_between(m, seq, block, 0.14, 10.0)
    segment, _ = vertices_of(m, seq, block, (OFF_PLANE + 0.5) * VOXEL, 0.08)
    assert np.mean(segment == upper) < 0.1

    done = settle_segments(m)

    segment, label = vertices_of(m, seq, block, (OFF_PLANE + 0.5) * VOXEL, 0.08)
    assert np.mean(segment == m.segments.resolve(np.array([upper]))[0]) > 0.8
    assert np.mean(label == LIB.index("concrete")) > 0.9
    assert done["made"] == 0


def segment_of_between(m: SemanticMap, seq, obj: int, low: float, high: float) -> int:
    """The segment most of object ``obj``'s vertices between heights ``low`` and ``high`` carry."""
    segment, _ = vertices_of(m, seq, obj, low, high)
    return int(np.bincount(segment).argmax())


def test_an_objects_base_within_a_voxel_of_the_floor_joins_the_object():
    """The concrete block's pixels up to ``OFF_PLANE`` voxels above the floor in the floor's instance and look:
    its voxels there lie within ``OFF_PLANE`` of the floor's plane, so rule 1 leaves them; those above
    ``BASE_LOW`` touch the block's voxels just off the plane, and join the block's segment and take its look,
    so most of the block's side there reads the block (vertices under a voxel up read the floor's voxels
    too); the floor's own vertices stay the floor's."""
    low, high = BASE_LOW * VOXEL + 0.005, OFF_PLANE * VOXEL
    m, seq, block = spilled_map("concrete block", -1.0, high, "carpet", "floor")
    floor = object_id(seq, "floor")
    own, floor_segment = segment_of(m, seq, block), segment_of(m, seq, floor)
    segment, label = vertices_of(m, seq, block, low, high)
    assert np.mean(segment == own) < 0.1 and np.mean(label == LIB.index("concrete")) < 0.1
    _, floor_before = vertices_of(m, seq, floor, -1.0, 10.0)

    settle_segments(m)

    segment, label = vertices_of(m, seq, block, low, high)
    assert np.mean(segment == own) > 0.6 and np.mean(label == LIB.index("concrete")) > 0.6
    floor_segment_after, floor_after = vertices_of(m, seq, floor, -1.0, 10.0)
    assert np.mean(floor_after != floor_before) < 0.01
    assert np.mean(floor_segment_after == floor_segment) > 0.98


@pytest.fixture(scope="module")
def noisy_floor_map():
    """``random:18160`` (a development scene, never the bench's) mapped with the bundled models, unsettled: its
    floor's fused surface is noisy far from the cameras, and the floor's masks took in an ice rock that looks
    like flooring."""
    import fusion.pipeline as pipeline
    from scenes import make_scene
    from segmentation import Segmenter

    seq = make_scene("random:18160", noise=True, frames=40, width=320, height=240)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "settle_segments", lambda smap: {})
        run = pipeline.map_sequence(seq, segmenter=Segmenter.from_default(LIB), library=LIB, voxel_size=0.01)
    return run.map, seq


def test_a_floor_whose_fused_surface_is_noisy_is_still_a_plane(noisy_floor_map):
    """Of the floor's voxels within 2 of its surface, about two thirds lie within a voxel of its plane (their
    heights, through the signed distance, err by up to 2 where the surface is noisy); of those within 1, which
    the plane is fitted to, more than three quarters do. So it is a plane, and the rock the floor's masks took
    in leaves the floor's segment (for the sliver of a segment of its own it meets along a seam)."""
    m, seq = noisy_floor_map
    rock = next(o["id"] for o in seq.instances if o["name"] == "rock 3")
    mesh = m.extract_mesh()
    _, inst, dist = seq.scene.closest(mesh.vertices)
    segment = m.segments.resolve(mesh.properties["segment"])
    on_rock, on_floor = (inst == rock) & (dist < 0.01), (inst == object_id(seq, "floor")) & (dist < 0.01)
    floor = np.bincount(segment[on_floor]).argmax()
    assert np.mean(segment[on_rock] == floor) > 0.9

    done = settle_segments(m)

    mesh = m.extract_mesh()
    segment = m.segments.resolve(mesh.properties["segment"])
    assert done["joined"] > 1000 and np.mean(segment[on_rock] == floor) < 0.2
