"""Segments that meet along a seam merge (``fusion.seams``): an object the masks cut in two becomes one segment;
what lies on the floor, or beside another object, stays apart."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import SemanticMap
from fusion.planes import _surface_voxels, settle_segments
from fusion.seams import VoxelIndex
from helpers import world_points
from test_planes import LIB, VOXEL, cone_scene, object_id, spilled_map, vertices_of


def cut_map(target: str, height: float, label: str | None = None) -> tuple:
    """The cone scene mapped from its label and instance images, object ``target``'s pixels above ``height``
    (m) in an instance of their own (the mask model cutting it in two in every frame), all of it seen as
    ``label`` (None: its own class): (map, sequence, that object's id)."""
    seq, frames = cone_scene()
    obj = object_id(seq, target)
    m = SemanticMap(LIB, voxel_size=VOXEL)
    for f in frames:
        labels, inst = f.labels.copy(), f.instances.copy()
        h = world_points(f, seq.intrinsics)[..., 2]
        if label is not None:
            labels[inst == obj] = LIB.index(label)
        inst[(inst == obj) & (h > height)] = 99
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=inst)
    return m, seq, obj


def roots(m: SemanticMap, seq, obj: int, low: float, high: float) -> set[int]:
    segment, _ = vertices_of(m, seq, obj, low, high)
    return set(m.segments.resolve(segment[segment > 0]).tolist())


def floor_root(m: SemanticMap, seq) -> int:
    """The root segment most of the floor's vertices carry."""
    segment, _ = vertices_of(m, seq, object_id(seq, "floor"), -1.0, 10.0)
    return int(np.bincount(m.segments.resolve(segment[segment > 0])).argmax())


def test_an_object_the_masks_cut_in_two_becomes_one_segment():
    """The concrete block's top half in an instance of its own in every frame: two segments that meet along the
    block's whole girth, seen as one class, so they merge; the floor stays its own."""
    m, seq, block = cut_map("concrete block", 0.1)
    lower, upper = roots(m, seq, block, 0.04, 0.08), roots(m, seq, block, 0.13, 10.0)
    assert len(lower) == 1 and len(upper) == 1 and lower != upper

    done = settle_segments(m)

    assert done["merged"] >= 1
    lower, upper = roots(m, seq, block, 0.04, 0.08), roots(m, seq, block, 0.13, 10.0)
    assert lower == upper and floor_root(m, seq) not in upper


def test_an_object_seen_as_the_floor_does_not_merge_into_it():
    """The same cut block, all of it seen as the floor (carpet): its base meets the floor all round, but it
    stands off the floor's plane, so it does not merge into the floor (its halves still merge)."""
    m, seq, block = cut_map("concrete block", 0.1, "carpet")

    settle_segments(m)

    lower, upper = roots(m, seq, block, 0.04, 0.08), roots(m, seq, block, 0.13, 10.0)
    assert lower == upper and floor_root(m, seq) not in upper


def test_two_halves_seen_as_two_classes_stay_apart():
    """The cut block's lower half seen as plywood: touch takes a segment to be one material, so halves that
    vision tells apart do not merge, however long their seam."""
    seq, frames = cone_scene()
    block = object_id(seq, "concrete block")
    m = SemanticMap(LIB, voxel_size=VOXEL)
    for f in frames:
        labels, inst = f.labels.copy(), f.instances.copy()
        low = (inst == block) & (world_points(f, seq.intrinsics)[..., 2] <= 0.1)
        labels[low], inst[(inst == block) & ~low] = LIB.index("plywood"), 99
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=inst)

    settle_segments(m)

    assert not roots(m, seq, block, 0.04, 0.08) & roots(m, seq, block, 0.13, 10.0)


@pytest.mark.parametrize("what", ["neighbours", "seams", "a ball", "a ball wider than a block"])
def test_the_compiled_voxel_index_matches_the_sorted_reference(what):
    m, _, _ = spilled_map("traffic cone", 0.35, 10.0, "carpet", "floor")
    rows, vox, seg, _, _ = _surface_voxels(m)
    compiled, reference = VoxelIndex(m, vox, rows), VoxelIndex(m, vox, rows, compiled=False)
    assert compiled.table is not None and reference.table is None
    if what == "neighbours":
        a = np.arange(0, len(vox), 3)
        got, want = compiled.neighbours(a), reference.neighbours(a)
        assert len(got[0]) > 5 * len(a)
        assert set(zip(*(x.tolist() for x in got))) == set(zip(*(x.tolist() for x in want)))
    elif what.startswith("a ball"):  # the robot's contacts: no other segment within 2 (or 9) voxels
        span = np.arange(-9, 10, 3) if what.endswith("block") else np.arange(-2, 3)
        ball = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
        got, want = compiled.beside_other(seg, ball), reference.beside_other(seg, ball)
        assert 0 < got.sum() < len(got) and np.array_equal(got, want)
    else:
        got, want = compiled.seam_lengths(seg), reference.seam_lengths(seg)
        assert len(got[0]) >= 2
        for g, w in zip(got, want):
            assert np.array_equal(g, w)


def test_the_sorted_reference_finds_exactly_the_neighbours_a_wide_ball_reaches():
    """The reference packs voxels into one code over their box: an offset of 3 (a 2 cm contact at 0.7 cm voxels)
    from a voxel near the box's face must reach nothing, not wrap onto a voxel of the next row (checked against
    every pair by distance, on random sets of voxels)."""
    span = np.arange(-3, 4)
    ball = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    ball = ball[(ball ** 2).sum(axis=1) <= 9]
    for seed in range(20):
        rng = np.random.default_rng(seed)
        vox = np.unique(rng.integers(0, 9, (40, 3)), axis=0)
        label = rng.integers(0, 3, len(vox))
        got = VoxelIndex(None, vox, np.arange(len(vox)), compiled=False).beside_other(label, ball)
        d = ((vox[:, None, :] - vox[None]) ** 2).sum(axis=2)
        np.testing.assert_array_equal(got, ((d <= 9) & (label[:, None] != label[None])).any(axis=1))
