"""The compiled semantic update (``fusion.kernels``) against the numpy reference
(``fusion.integrate.semantic_update_numpy``) on random frames: the same voxels, beta to float32 rounding,
the same segments."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import SemanticMap, integrate
from fusion.inputs import UNKNOWN_LABEL
from inference.library import default_library
from helpers import voxel_table

LIB = default_library()
W, H = 96, 72
K = np.array([[80.0, 0, 47.5], [0, 80.0, 35.5], [0, 0, 1]])


def random_frames(seed: int, n: int = 6):
    """Frames of a random bumpy surface 0.4-1.2 m away, seen from poses jittered around one view; labels
    with 10% unknown, unnormalised probability maps with some all-zero pixels, instances 0..5."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yy, xx = np.mgrid[0:H, 0:W]
        depth = (0.8 + 0.2 * np.sin(xx / rng.uniform(5, 15)) * np.cos(yy / rng.uniform(5, 15))
                 + rng.normal(0, 0.005, (H, W))).astype(np.float32)
        depth[rng.random((H, W)) < 0.05] = 0
        labels = rng.integers(0, LIB.k, (H, W)).astype(np.uint8)
        labels[rng.random((H, W)) < 0.1] = UNKNOWN_LABEL
        probs = rng.random((H, W, LIB.k)).astype(np.float32) ** 4
        probs[rng.random((H, W)) < 0.05] = 0
        instances = rng.integers(0, 6, (H, W)).astype(np.int32)
        T = np.eye(4)
        a = rng.normal(0, 0.05, 3)
        T[:3, :3] = np.array([[1, -a[2], a[1]], [a[2], 1, -a[0]], [-a[1], a[0], 1]])
        T[:3, :3], _ = np.linalg.qr(T[:3, :3])
        T[:3, :3] *= np.sign(np.diag(T[:3, :3]))
        T[:3, 3] = rng.normal(0, 0.02, 3)
        yield depth, rng.integers(0, 255, (H, W, 3)).astype(np.uint8), labels, probs, instances, T


def build(monkeypatch, compiled: bool, kind: str, seed: int, **settings) -> SemanticMap:
    monkeypatch.setattr(integrate, "COMPILED", compiled)
    m = SemanticMap(LIB, voxel_size=0.01, **settings)
    for depth, color, labels, probs, instances, T in random_frames(seed):
        m.integrate(depth, color, labels if kind == "labels" else probs, K, T, instances=instances)
    return m


@pytest.mark.parametrize("kind, seed, settings", [("labels", 1, {}), ("probs", 2, {}),
                                                  ("labels", 3, {"semantic_band": 0.02, "pixel_stride": 1}),
                                                  ("probs", 4, {"semantic_band": 0.01, "pixel_stride": 2}),
                                                  ("labels", 5, {"block_resolution": 5})])
def test_compiled_update_equals_the_numpy_reference_on_random_frames(monkeypatch, kind, seed, settings):
    ref = voxel_table(build(monkeypatch, False, kind, seed, **settings))
    fast = voxel_table(build(monkeypatch, True, kind, seed, **settings))
    np.testing.assert_array_equal(ref["voxels"], fast["voxels"])
    seen = ref["beta"][:, 0] > 0
    assert seen.sum() > 2000
    np.testing.assert_array_equal(seen, fast["beta"][:, 0] > 0)
    np.testing.assert_allclose(fast["beta"], ref["beta"], rtol=2e-6, atol=1e-30)
    np.testing.assert_array_equal(fast["segment"], ref["segment"])
    np.testing.assert_array_equal(fast["tsdf"], ref["tsdf"])


@pytest.mark.parametrize("kind", ["labels", "probs"])
def test_the_compiled_update_does_not_depend_on_how_many_threads_share_a_frame(monkeypatch, kind):
    """The frame's blocks are split over ``SEMANTIC_THREADS`` (disjoint voxels): the map is bit for bit the
    same with one thread and with three."""
    maps = []
    for threads in (1, 3):
        monkeypatch.setattr(integrate, "SEMANTIC_THREADS", threads)
        maps.append(voxel_table(build(monkeypatch, True, kind, 6)))
    for name in ("voxels", "beta", "segment"):
        np.testing.assert_array_equal(maps[0][name], maps[1][name])


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("size", [(W // 2, H // 2), (31, 23)], ids=["half", "odd"])
def test_a_probability_map_of_another_size_integrates_as_its_nearest_upsampling(monkeypatch, compiled, size):
    """A segmenter's probabilities at its inference size are read at the pixel that holds each image pixel's
    centre: the map is the one their upsampling by OpenCV's exact nearest resize gives, bit for bit."""
    import cv2

    monkeypatch.setattr(integrate, "COMPILED", compiled)
    maps = []
    for upsample in (False, True):
        m = SemanticMap(LIB, voxel_size=0.01)
        for depth, color, _, probs, instances, T in random_frames(7, n=3):
            coarse = np.ascontiguousarray(probs[:size[1], :size[0]])
            given = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_NEAREST_EXACT) if upsample else coarse
            m.integrate(depth, color, given, K, T, instances=instances)
        maps.append(voxel_table(m))
    np.testing.assert_array_equal(maps[0]["voxels"], maps[1]["voxels"])
    assert (maps[0]["beta"][:, 0] > 0).sum() > 2000
    for name in ("beta", "segment"):
        np.testing.assert_array_equal(maps[0][name], maps[1][name])


# -- depth and colour (fusion.kernels.integrate_tsdf against Open3D's own integrate) --------------------------

@pytest.mark.parametrize("settings", [{}, {"block_resolution": 5, "depth_max": 0.9, "sdf_trunc": 0.03}])
def test_compiled_integrate_is_open3ds_bit_for_bit(monkeypatch, settings):
    """Random frames (holes, depths beyond depth_max with the second settings, random colours, jittered
    poses) into one map by Open3D's integrate and into another by the compiled kernel: the same blocks and
    every voxel's TSDF, weight and colour identical, with one thread or three."""
    def grid(kernel: str, threads: int) -> dict:
        monkeypatch.setattr(integrate, "TSDF_KERNEL", kernel)
        monkeypatch.setattr(integrate, "SEMANTIC_THREADS", threads)
        m = SemanticMap(LIB, voxel_size=0.01, **settings)
        for depth, color, _, _, _, T in random_frames(7):
            m.integrate(depth, color, None, K, T)
        return voxel_table(m)

    ref = grid("open3d", 1)
    assert (ref["weight"] > 0).sum() > 20000 and ref["weight"].max() >= 5
    for threads in (1, 3):
        fast = grid("compiled", threads)
        for name in ("voxels", "tsdf", "weight", "color"):
            np.testing.assert_array_equal(fast[name], ref[name], err_msg=name)


def test_an_unknown_tsdf_kernel_is_a_user_error_naming_the_variable(monkeypatch):
    from inference.errors import InputError

    monkeypatch.setattr(integrate, "TSDF_KERNEL", "fast")
    depth, color, _, _, _, T = next(random_frames(8, 1))
    with pytest.raises(InputError, match="TOUCHMAP_TSDF must be compiled or open3d, got 'fast'"):
        SemanticMap(LIB, voxel_size=0.01).integrate(depth, color, None, K, T)


# -- the point query (fusion.kernels.point_beliefs against fusion.query's numpy reference) -----------------

@pytest.fixture(scope="module")
def cone_map(cone_small):
    from fusion.pipeline import map_sequence

    return map_sequence(cone_small, segmenter="labels").map


def same_beliefs(a, b, labels_a, labels_b, probs_b) -> None:
    """Equal up to float32 rounding: labels equal except at the reference's ties (top two within 1e-6)."""
    top = np.sort(probs_b, axis=1)
    tie = top[:, -1] - top[:, -2] <= 1e-6
    assert np.array_equal(labels_a[~tie], labels_b[~tie])
    for name in a:
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=2e-6, err_msg=name)


def test_compiled_query_of_a_touched_map_equals_the_numpy_reference(cone_small):
    """Touch evidence applied by the compiled query as the numpy reference applies it: a segment with two
    agreeing drags (its surface's evidence), another with two that disagree (each kept to its contact's ball);
    the beliefs agree at the mesh's vertices and around them, and touch changed them on both. The summary's
    segment tallies of the touched map, compiled, are numpy's too, and not those before touch."""
    from fusion import query as Q
    from fusion.pipeline import map_sequence
    from inference.library import heldout_samples

    from fusion.outputs import map_tallies

    m = map_sequence(cone_small, segmenter="labels").map
    mesh = m.extract_mesh()
    v = mesh.vertices.astype(np.float64)
    before = Q.query(m, v)
    before_tallies = map_tallies(m)
    seg = mesh.properties["segment"]
    ids, counts = np.unique(seg[seg > 0], return_counts=True)
    big, other = ids[np.argsort(-counts)[:2]]
    runs = {name: [r[:20] for r in heldout_samples(name) if len(r) >= 20] for name in ("ice", "wood")}
    rng = np.random.default_rng(4)
    for segment, materials in ((big, ("ice", "ice")), (other, ("ice", "wood"))):
        at = np.flatnonzero(seg == segment)
        for name, i in zip(materials, rng.choice(at, 2, replace=False)):
            assert m.probe_point(v[i], runs[name][0]).hit
    assert Q.compiles(m) and len(m.segments.drag_segment) == 4
    keys, _, _, local_point, _, _ = m.segments.touch_tables()
    assert len(keys) >= 1 and len(local_point) >= 2  # a surface's evidence, drags kept to their contacts
    pts = np.concatenate([v, v[:3000] + rng.normal(0, 0.03, (3000, 3))])
    a, b = Q.query(m, pts), Q.query(m, pts, compiled=False)
    assert np.array_equal(a.observed, b.observed) and np.array_equal(a.segment, b.segment)
    fields = ("probs", "confidence", "entropy", "friction_mean", "friction_std")
    same_beliefs({f: getattr(a, f) for f in fields}, {f: getattr(b, f) for f in fields}, a.label, b.label, b.probs)
    moved = np.abs(a.probs[:len(v)] - before.probs).max(axis=1) > 0.05
    assert moved[seg == big].mean() > 0.5 and moved[seg == other].any() and not moved[seg == other].all()
    same_tallies(m, untouched=before_tallies)


def test_compiled_query_equals_the_numpy_reference_at_vertices_and_around_them(cone_map):
    from fusion import query as Q

    assert Q.compiles(cone_map)
    v = cone_map.extract_mesh().vertices.astype(np.float64)
    rng = np.random.default_rng(3)
    pts = np.concatenate([v, v[:3000] + rng.normal(0, 0.03, (3000, 3)), rng.uniform(-1, 1, (500, 3))])
    a, b = Q.query(cone_map, pts), Q.query(cone_map, pts, compiled=False)
    assert np.array_equal(a.observed, b.observed) and a.observed.any() and not a.observed.all()
    assert np.array_equal(a.segment, b.segment) and (a.segment > 0).any()
    fields = ("probs", "confidence", "entropy", "friction_mean", "friction_std")
    same_beliefs({f: getattr(a, f) for f in fields}, {f: getattr(b, f) for f in fields}, a.label, b.label, b.probs)


@pytest.mark.parametrize("threads", [1, 3])
def test_a_query_over_many_chunks_is_the_queries_of_its_points_one_chunk_each(cone_map, monkeypatch, threads):
    from fusion import query as Q

    v = cone_map.extract_mesh().vertices.astype(np.float64)
    pts = np.concatenate([v[::97], np.random.default_rng(5).uniform(-1, 1, (40, 3))])
    monkeypatch.setattr(Q, "CHUNK", 7)
    monkeypatch.setattr(Q, "QUERY_THREADS", threads)
    whole = Q.query(cone_map, pts)
    for i in range(0, len(pts), 5):  # parts that straddle the chunks' ends
        part = Q.query(cone_map, pts[i:i + 5])
        for name in Q.QueryResult.__dataclass_fields__:
            assert getattr(whole, name).dtype == getattr(part, name).dtype
            np.testing.assert_array_equal(getattr(whole, name)[i:i + 5], getattr(part, name), err_msg=name)
    assert whole.observed.any() and not whole.observed.all() and len(whole.label) == len(pts) > 7 * 3


def test_a_query_holds_its_result_once_not_its_chunks_and_then_their_join(cone_map, monkeypatch):
    """The chunks' results go straight into the whole result: the memory numpy allocates (traced) stays under
    1.5 times the result, where gathering the chunks and joining them takes twice it."""
    import tracemalloc

    from fusion import query as Q

    pts = np.repeat(cone_map.extract_mesh().vertices.astype(np.float64), 4, axis=0)
    monkeypatch.setattr(Q, "CHUNK", 2048)
    Q.query(cone_map, pts[:10])  # compiled and warmed up outside the trace
    tracemalloc.start()
    try:
        result = Q.query(cone_map, pts)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    size = sum(getattr(result, f).nbytes for f in Q.QueryResult.__dataclass_fields__)
    assert len(pts) > 20 * 2048 and peak < 1.5 * size + pts.nbytes, (peak, size)


def test_mesh_semantics_are_those_of_the_numpy_query(cone_map, monkeypatch):
    from fusion import query as Q
    from helpers import canonical

    _, _, fast, _ = canonical(cone_map.extract_mesh())
    monkeypatch.setattr(Q, "kernels", None)
    _, _, ref, _ = canonical(cone_map.extract_mesh())
    assert np.array_equal(fast["segment"], ref["segment"])
    assert np.array_equal(fast["label"] == 255, ref["label"] == 255)
    probs = Q.query(cone_map, canonical(cone_map.extract_mesh())[0].astype(np.float64)).probs
    fields = ("confidence", "friction_mean", "friction_std", "entropy")
    same_beliefs({f: fast[f] for f in fields}, {f: ref[f] for f in fields}, fast["label"], ref["label"], probs)


def test_a_map_without_class_evidence_answers_every_vertex_with_the_prior_of_one_query(cone_small, monkeypatch):
    """Fused without a segmenter, every point holds the prior: the mesh's vertices get the answer at one point,
    the same as querying each; a drag on such a map brings back the query of every vertex."""
    from fusion.inputs import UNKNOWN_LABEL
    from fusion.mesh import vertex_query
    from fusion.pipeline import map_sequence
    from fusion.query import QueryResult

    smap = map_sequence(cone_small, segmenter="none").map
    calls = []
    query = smap.query
    monkeypatch.setattr(smap, "query", lambda p: calls.append(len(p)) or query(p))
    mesh = smap.extract_mesh()
    assert calls == [1] and len(mesh.vertices) > 0
    assert (mesh.properties["label"] == UNKNOWN_LABEL).all()
    v = mesh.vertices.astype(np.float64)
    each, once = query(v), vertex_query(smap, mesh.vertices, mesh.normals)
    for name in QueryResult.__dataclass_fields__:
        a, b = getattr(each, name), getattr(once, name)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=0, err_msg=name)
    smap.segments.add_drag(0, 0, v[0], 0.05, np.zeros(smap.k), np.full(smap.k, 1 / smap.k), 0.4, 20)
    calls.clear()
    vertex_query(smap, mesh.vertices, mesh.normals)
    assert calls == [len(v)]


def same_tallies(smap, untouched=None) -> None:
    """``map_tallies`` compiled and in numpy give the same counts and segment rows (confidence to 1e-4);
    ``untouched``: tallies the compiled ones must differ from (the map's before touch)."""
    from fusion.outputs import map_tallies

    fast, ref = map_tallies(smap), map_tallies(smap, compiled=False)
    assert fast["by_material"] == ref["by_material"] and sum(fast["by_material"].values()) > 0
    assert len(fast["segments"]) == len(ref["segments"]) >= 3
    for a, b in zip(fast["segments"], ref["segments"]):
        assert a == dict(b, confidence=a["confidence"]) and abs(a["confidence"] - b["confidence"]) <= 1e-4
    if untouched is not None:
        assert fast["segments"] != untouched["segments"]


def test_compiled_map_tallies_equal_the_numpy_ones(cone_map):
    """summary.json's voxel counts per material and segment rows, from one compiled pass over the voxels and
    from numpy, on a map with merged segments."""
    table = cone_map.segments
    saved = table.parent.copy()
    try:
        table.merge(1, 2)
        assert (table.parent != np.arange(len(table.parent))).any()
        same_tallies(cone_map)
    finally:
        table.parent[:] = saved


# -- the segments' overlaps (fusion.kernels.instance_overlaps against np.unique) ------------------------------

@pytest.mark.parametrize("seed, top_segment", [(0, 40), (1, 3), (2, 5000), (3, 1 << 23)])
def test_compiled_overlaps_are_numpys_counts(seed, top_segment):
    """A frame's voxels (instances 1..60, segments 0..top, a third without one): instance counts, the
    (instance, segment) pairs and their counts in numpy's sorted order, and the segments in view, the same as
    np.unique's; segment ids beyond the dense tables (2^23) fall back to numpy with the same answer."""
    from fusion.segments import _overlaps

    rng = np.random.default_rng(seed)
    n = 20000
    instance = rng.integers(1, 61, n)
    segment = np.where(rng.random(n) < 0.33, 0, rng.integers(1, top_segment + 1, n))
    fast = _overlaps(instance, segment)
    ref = _overlaps(instance, segment, compiled=False)
    assert len(ref[2][0]) > 50
    for a, b in zip(fast[:4], ref[:4]):
        np.testing.assert_array_equal(a, b)
    assert fast[4] == ref[4]
