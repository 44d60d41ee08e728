"""The semantic map (issue 3): geometry, label fusion, probes, queries, mesh export, PLY, save/load.

Frames come from ``scenes.make_scene`` (small images, a few frames); ground truth per mesh vertex is the
material of the nearest scene triangle.
"""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from functools import lru_cache
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest

from fusion import MapSettings, SemanticMap, load_map, read_ply, save_map, write_ply
from fusion.inputs import UNKNOWN_LABEL
from fusion.mesh import recolor
from fusion.query import CORNERS, query
from inference.bmm import bmm_update_sequence
from inference.dirichlet import class_probabilities
from inference.normal_gamma import friction_mean, friction_variance
from inference.errors import InputError
from inference.touch import drag_log_evidence, segment_posterior
from inference.library import default_library, heldout_samples
from scenes import make_scene
from helpers import canonical, voxel_table

LIB = default_library()
DEPTH_MAX = MapSettings().depth_max
VOXEL = 0.01
W, H = 320, 240
N_FRAMES = 12


@lru_cache(maxsize=None)
def sequence(noise: bool = False):
    seq = make_scene("cone", noise=noise, frames=N_FRAMES, width=W, height=H, seed=0)
    return seq, tuple(seq.frames)


def build(labels=None, noise: bool = False, **kw) -> SemanticMap:
    """A map of the cone scene; ``labels(i, frame)`` gives each frame's semantics (default: true labels)."""
    seq, frames = sequence(noise)
    m = SemanticMap(LIB, **{"voxel_size": VOXEL, **kw})
    for i, f in enumerate(frames):
        m.integrate(f.depth, f.color, f.labels if labels is None else labels(i, f), seq.intrinsics, f.pose)
    return m


@lru_cache(maxsize=None)
def clean_map() -> SemanticMap:
    """Shared by tests that only read it."""
    return build()


def true_materials(points: np.ndarray) -> np.ndarray:
    """Material of the scene triangle nearest each point."""
    return sequence()[0].scene.closest(points)[0]


def pixel_ray(frame, intr, u, v):
    d = frame.pose[:3, :3] @ np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
    return frame.pose[:3, 3], d / np.linalg.norm(d)


# -- geometry ------------------------------------------------------------------------------------------------

@lru_cache(maxsize=None)
def noisy_map() -> SemanticMap:
    """The map of the frames with sensor noise in depth, shared by tests that only read it."""
    return build(noise=True)


def _plain_mesh(frames, K, dtypes, color_unit: float) -> o3d.t.geometry.TriangleMesh:
    """Open3D's own grid of tsdf, weight and colour in ``dtypes``, fed colour as RGB / ``color_unit``."""
    plain = o3d.t.geometry.VoxelBlockGrid(("tsdf", "weight", "color"), dtypes, (1, 1, 3), VOXEL, 8, 1024,
                                          o3c.Device("CPU:0"))
    for f in frames:
        ext = o3c.Tensor(np.linalg.inv(f.pose))
        depth = o3d.t.geometry.Image(o3c.Tensor(f.depth))
        color = o3d.t.geometry.Image(o3c.Tensor(f.color.astype(np.float32) / np.float32(color_unit)))
        blocks = plain.compute_unique_block_coordinates(depth, K, ext, 1.0, DEPTH_MAX, 4.0)
        plain.integrate(blocks, depth, color, K, ext, 1.0, DEPTH_MAX, 4.0)
    return plain.extract_triangle_mesh(MapSettings().open3d_weight_threshold)  # a voxel seen once counts


def test_geometry_equals_plain_open3d_integration():
    """Same frames (with depth noise) into a plain Open3D grid of the map's layout (uint16 weight and colour):
    identical vertices, triangles and colours."""
    seq, frames = sequence(noise=True)
    ref = _plain_mesh(frames, o3c.Tensor(seq.intrinsics.matrix()), (o3c.float32, o3c.uint16, o3c.uint16), 1.0)
    ours = canonical(noisy_map().extract_mesh("rgb"))
    order = np.lexsort(ref.vertex.positions.numpy().T[::-1])
    assert len(ours[0]) > 10000
    assert np.array_equal(ours[0], ref.vertex.positions.numpy()[order])
    assert len(ours[1]) == len(ref.triangle.indices)
    rgb = np.clip(ref.vertex.colors.numpy()[order], 0, 255).round().astype(np.uint8)
    assert np.array_equal(ours[3], rgb)


def test_the_compact_layout_meshes_as_a_float32_grid_does():
    """uint16 weights and colours (fusion.layout) against Open3D's float32 grid of the same frames: the same
    vertices, colours within one level of 255."""
    seq, frames = sequence(noise=True)
    ref = _plain_mesh(frames, o3c.Tensor(seq.intrinsics.matrix()), (o3c.float32,) * 3, 255.0)
    ours = canonical(noisy_map().extract_mesh("rgb"))
    order = np.lexsort(ref.vertex.positions.numpy().T[::-1])
    assert np.array_equal(ours[0], ref.vertex.positions.numpy()[order])
    rgb = np.clip(ref.vertex.colors.numpy()[order] * 255, 0, 255)
    assert np.abs(ours[3].astype(np.float64) - rgb).max() <= 1.0


def test_uint16_depth_matches_float_depth():
    seq, frames = sequence()
    a = SemanticMap(LIB, voxel_size=0.02)
    b = SemanticMap(LIB, voxel_size=0.02)
    for f in frames[:3]:
        mm = np.round(f.depth * 1000).astype(np.uint16)
        a.integrate(mm.astype(np.float32) / 1000, f.color, f.labels, seq.intrinsics, f.pose)
        b.integrate(mm, f.color, f.labels, seq.intrinsics, f.pose, depth_scale=1000.0)
    sa, sb = voxel_table(a), voxel_table(b)
    for k in sa:
        np.testing.assert_allclose(sa[k], sb[k], atol=2e-5)


def test_grid_grows_beyond_initial_block_count():
    seq, frames = sequence()
    m = SemanticMap(LIB, voxel_size=VOXEL, block_count=16)
    for f in frames[:3]:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
    assert m.block_count() > 16 and m.capacity() >= m.block_count()
    mem = m.memory()
    # float32 tsdf, beta, segment; uint16 weight, colour
    assert mem["grid"] == m.capacity() * 512 * ((1 + LIB.k + 2) * 4 + (1 + 3) * 2)


# -- semantics ------------------------------------------------------------------------------------------------

def label_accuracy(m: SemanticMap) -> float:
    mesh = m.extract_mesh()
    return float(np.mean(mesh.properties["label"] == true_materials(mesh.vertices.astype(np.float64))))


def test_label_accuracy_clean():
    assert label_accuracy(clean_map()) >= 0.98


def noisy_labels(share: float, seed: int = 1):
    """Each frame's labelled pixels: ``share`` of them replaced by a uniformly drawn wrong class."""
    def labels(i, frame):
        rng = np.random.default_rng([seed, i])
        lab = frame.labels.copy()
        flip = (lab != UNKNOWN_LABEL) & (rng.random(lab.shape) < share)
        lab[flip] = (lab[flip].astype(np.int64) + rng.integers(1, LIB.k, flip.sum())) % LIB.k
        return lab
    return labels


def test_label_accuracy_with_20_percent_wrong_labels():
    assert label_accuracy(build(noisy_labels(0.2))) >= 0.95


def test_label_accuracy_with_noisy_depth():
    assert label_accuracy(noisy_map()) >= 0.98


def test_one_frame_gives_each_voxel_the_mean_label_evidence_of_its_pixels():
    """Against a direct per-pixel computation in float64: every sampled pixel's surface point, its nearest
    voxel, the share of each label among the pixels reaching a voxel, eq. (4) with the cap."""
    seq, frames = sequence()
    f = frames[4]
    rng = np.random.default_rng(5)
    labels = f.labels.copy()
    flip = (labels != UNKNOWN_LABEL) & (rng.random(labels.shape) < 0.3)
    labels[flip] = rng.integers(0, LIB.k, flip.sum())
    m = SemanticMap(LIB, voxel_size=VOXEL, pixel_stride=1)
    m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose)

    v, u = np.nonzero((f.depth > 0) & (f.depth <= m.settings.depth_max) & (labels != UNKNOWN_LABEL))
    z = f.depth[v, u].astype(np.float64)
    intr = seq.intrinsics
    cam = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])
    voxel = np.floor((f.pose[:3, :3] @ cam + f.pose[:3, 3:]) / VOXEL + 0.5).astype(np.int64).T
    keys, inverse = np.unique(voxel, axis=0, return_inverse=True)
    counts = np.zeros((len(keys), LIB.k))
    np.add.at(counts, (inverse.reshape(-1), labels[v, u]), 1.0)
    beta0 = m.preset.initial_beta(LIB.k)
    expected = beta0 + counts / counts.sum(axis=1, keepdims=True)
    cap = m.preset.concentration_cap
    expected *= np.minimum(1.0, cap / expected.sum(axis=1, keepdims=True))

    # Open3D allocates the blocks around each point's ray; a point within half a voxel of a block face
    # that its ray runs along can have its nearest voxel in a block the frame did not allocate.
    rows = m.flat_indices(keys)
    allocated = rows >= 0
    assert allocated.mean() > 0.98
    got, has = m.read_beta(rows[allocated])
    assert has.all()
    close = np.isclose(got, expected[allocated], rtol=1e-5, atol=1e-6).all(axis=1)
    assert close.mean() > 0.995  # float32 rounding may put a point on the other side of a voxel boundary
    assert np.count_nonzero(voxel_table(m)["beta"].any(axis=1)) == pytest.approx(allocated.sum(), rel=0.002)


def test_block_lookup_through_the_table_or_by_sorting_is_the_same(monkeypatch):
    from fusion import integrate
    table = voxel_table(build(voxel_size=0.02))
    monkeypatch.setattr(integrate, "TABLE_CELLS", 0)
    unique = voxel_table(build(voxel_size=0.02))
    np.testing.assert_array_equal(table["voxels"], unique["voxels"])
    np.testing.assert_array_equal(table["beta"], unique["beta"])


@pytest.mark.parametrize("band", [0.0, 0.02])
def test_probability_maps_equal_label_images(band):
    """One-hot probability maps give exactly the beta of the label images (also across a semantic band)."""
    def one_hot(i, frame):
        p = np.zeros(frame.labels.shape + (LIB.k,), dtype=np.float32)
        known = frame.labels != UNKNOWN_LABEL
        p[known, frame.labels[known]] = 1.0
        return p
    a = voxel_table(build(one_hot, voxel_size=0.02, semantic_band=band))
    b = voxel_table(build(voxel_size=0.02, semantic_band=band))
    np.testing.assert_allclose(a["beta"], b["beta"], rtol=1e-6, atol=1e-7)


def test_semantic_band_updates_more_voxels_and_stays_accurate():
    narrow = voxel_table(clean_map())
    wide = build(semantic_band=VOXEL)
    assert (voxel_table(wide)["beta"].any(axis=1).sum()) > 1.5 * narrow["beta"].any(axis=1).sum()
    assert label_accuracy(wide) >= 0.98


def test_fresh_voxels_hold_the_initial_beta_and_evidence_is_capped():
    m = clean_map()
    beta = voxel_table(m)["beta"]
    seen = beta.any(axis=1)
    assert seen.sum() > 1000
    total = beta[seen].sum(axis=1)
    cap = m.preset.concentration_cap
    assert total.max() <= cap * (1 + 1e-5)
    assert total.min() >= m.preset.prior_concentration - 1e-5
    q = m.query(np.array([[50.0, 50.0, 50.0]]))
    np.testing.assert_allclose(q.probs[0], class_probabilities(m.preset.initial_beta(LIB.k)), rtol=1e-6)
    assert not q.observed[0]


def test_beta_stays_normal_float32_over_long_recordings():
    """The cap shrinks an unseen class's beta by cap / (cap + 1) per frame: after ~600 frames of one view it
    would be a float32 denormal (slow arithmetic, one rounding from 0); stored beta is floored at float32's
    smallest normal number, and probes keep working."""
    seq, frames = sequence()
    f = frames[2]
    m = SemanticMap(LIB, voxel_size=0.04)
    depth, color, labels = f.depth[::8, ::8], f.color[::8, ::8], f.labels[::8, ::8]
    K = seq.intrinsics.matrix() / np.array([[8.0], [8.0], [1.0]])
    cap = m.preset.concentration_cap
    for _ in range(int(np.log(1e-47) / np.log(cap / (cap + 1)))):
        m.integrate(depth, color, labels, K, f.pose)
    beta = voxel_table(m)["beta"]
    seen = beta[:, 0] > 0
    assert seen.sum() > 10 and np.all(beta[seen] >= np.finfo(np.float32).tiny)
    intr, z = seq.intrinsics, float(f.depth[H // 2, W // 2])
    seen = f.pose[:3, :3] @ np.array([(W / 2 - intr.cx) / intr.fx * z, (H / 2 - intr.cy) / intr.fy * z, z])
    probe = m.probe_point(seen + f.pose[:3, 3], [0.5, 0.6])
    assert probe.hit and np.all(np.isfinite(probe.probs_after)) and probe.probs_after.sum() == pytest.approx(1.0)


# -- probes ---------------------------------------------------------------------------------------------------

PROBE_PIXELS = [(160, 140), (120, 170), (220, 150)]


def test_pixel_probe_hits_surface_and_updates_only_contact_voxels_as_bmm_says():
    seq, frames = sequence()
    m = build()
    f = frames[4]
    radius = m.settings.contact_radius
    samples = np.array([0.62, 0.58, 0.65])
    for u, v in PROBE_PIXELS:
        o, d = pixel_ray(f, seq.intrinsics, u, v)
        truth = o + seq.scene.raycast(o[None], d[None]).t_hit[0] * d
        # The state of every voxel that could be in contact, read before the probe.
        span = np.arange(-3, 4)
        near = np.round(truth / VOXEL).astype(np.int64) + np.stack(
            np.meshgrid(span, span, span, indexing="ij"), -1).reshape(-1, 3)
        near = near[m.flat_indices(near) >= 0]
        beta0, _ = m.read_beta(m.flat_indices(near))
        ng0 = m.ng.read(m.flat_indices(near), near)
        before = voxel_table(m)

        r = m.probe_pixel(f.pose, seq.intrinsics, u, v, samples)
        assert r.hit, r.reason
        assert np.linalg.norm(r.point - truth) <= VOXEL
        assert len(r.voxels) > 0
        assert np.all(np.linalg.norm(r.voxels * VOXEL - r.point, axis=1) <= radius + 1e-9)
        # Vision's evidence is untouched; only the contact voxels' Normal-Gamma changed...
        after = voxel_table(m)
        np.testing.assert_array_equal(after["beta"], before["beta"])
        changed = np.flatnonzero(np.isin(after["voxels"].view([("", np.int64)] * 3),
                                         after["ng_keys"].astype(np.int64).view([("", np.int64)] * 3)))
        new_ng = {tuple(x) for x in after["ng_keys"]} - {tuple(x) for x in before["ng_keys"]}
        assert new_ng <= {tuple(x) for x in r.voxels} and len(changed) >= len(new_ng)
        # ... and it holds the friction part of bmm_update_sequence of their previous state.
        rows = [int(np.flatnonzero((near == x).all(axis=1))[0]) for x in r.voxels]
        expect = bmm_update_sequence(beta0[rows], *(p[rows] for p in ng0), samples)
        flat = m.flat_indices(r.voxels)
        for got, want in zip(m.ng.read(flat, r.voxels), expect[1:]):
            np.testing.assert_allclose(got, want, rtol=2e-5)
        # The drag is recorded with its evidence; no segment here, so it speaks for its contact only.
        assert r.segment == 0 and r.mode == "local: no segment"
        np.testing.assert_allclose(m.segments.drag_log_z[-1], drag_log_evidence(samples, m.touch_model))
        vision = class_probabilities(beta0[rows].astype(np.float64))
        d2 = ((r.voxels[:, None, :] * VOXEL - m.segments.drag_point[None]) ** 2).sum(axis=2)
        log_l = (d2 <= m.segments.drag_radius ** 2) @ m.segments.drag_log_z  # the drags each voxel is near
        np.testing.assert_allclose(r.probs_after, r.weights @ segment_posterior(vision, log_l), rtol=1e-5)


def test_a_drag_flips_the_contact_of_an_object_vision_gets_wrong():
    """The crate is plywood; here its label images say rocks 75% of the time, plywood 20% and anything 5%.
    One held-out plywood drag of 20 samples flips its contact (no segments: the drag speaks for the contact
    only); plywood's friction is lower and steadier than rock's, so friction separates them."""
    seq, frames = sequence()
    pw, rk = LIB.index("plywood"), LIB.index("rocks")

    def camouflaged(i, frame):
        rng = np.random.default_rng([7, i])
        lab = frame.labels.copy()
        crate, u = lab == pw, rng.random(lab.shape)
        lab[crate & (u < 0.75)] = rk
        other = crate & (u >= 0.95)
        lab[other] = rng.integers(0, LIB.k, other.sum())
        return lab

    m = build(camouflaged)
    crate = np.array(next(x["probe_point"] for x in seq.instances if x["true_material"] == "plywood"))
    assert m.query(crate).label[0] == rk
    drag = next(r for r in heldout_samples("plywood") if len(r) >= 20)[:20]
    r = m.probe_point(crate, drag)
    assert r.hit, r.reason
    assert r.label_before == rk and r.label_after == pw and r.mode == "local: no segment"
    assert m.query(crate).label[0] == pw


def test_pixel_probes_touch_the_surface_of_the_extracted_mesh(room_walk):
    """Rays from the cameras of a noise-free room meet the map where they meet its mesh (within a voxel):
    Open3D's ray cast alone passes over thin surfaces and stops at dips of grazed ones (6 of 399 rays)."""
    seq = room_walk
    frames = list(seq.frames)
    voxel = 0.02
    m = SemanticMap(LIB, voxel_size=voxel, depth_max=6.0)
    for f in frames:
        m.integrate(f.depth, f.color, None, seq.intrinsics, f.pose)
    mesh = m.extract_mesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(mesh.vertices.astype(np.float32)), o3c.Tensor(mesh.triangles.astype(np.uint32)))
    rng, intr = np.random.default_rng(1), seq.intrinsics
    agree, rays = 0, 0
    for _ in range(400):
        f = frames[rng.integers(len(frames))]
        u, v = int(rng.integers(intr.width)), int(rng.integers(intr.height))
        o, d = pixel_ray(f, intr, u, v)
        t_mesh = float(scene.cast_rays(o3c.Tensor(np.r_[o, d][None].astype(np.float32)))["t_hit"].numpy()[0])
        r = m.probe_pixel(f.pose, intr, u, v, [0.5])
        if not t_mesh <= 5.5:  # inf where the ray meets no triangle; 5.5 m stays inside the probe's reach
            continue
        rays += 1
        agree += r.hit and abs(np.linalg.norm(r.point - o) - t_mesh) <= voxel
    assert rays > 350
    assert agree >= 0.995 * rays, (agree, rays)


@pytest.mark.parametrize("row", [0, 4096 * 512 - 1])  # in the first and in the last million rows scanned
def test_class_evidence_is_found_wherever_it_lies_in_the_grid(row):
    m = SemanticMap(LIB, block_count=4096)
    assert not m.has_class_evidence()
    m.write_attribute("beta", np.array([row]), np.ones((1, m.k), dtype=np.float32))
    assert m.has_class_evidence()


def test_missed_ray_changes_nothing():
    m = build(voxel_size=0.02)
    before = voxel_table(m)
    r = m.probe_ray([0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.5, 0.6])
    assert not r.hit and "no surface" in r.reason and r.point is None and len(r.voxels) == 0
    r = m.probe_point([0.0, 0.0, 2.5], 0.5)
    assert not r.hit
    after = voxel_table(m)
    assert before.keys() == after.keys()
    for k in before:
        assert np.array_equal(before[k], after[k]), k


def test_probe_empty_map_is_no_surface():
    m = SemanticMap(LIB)
    for r in (m.probe_ray([0, 0, 1], [0, 0, -1], 0.5), m.probe_point([0, 0, 0], 0.5)):
        assert not r.hit and "empty" in r.reason


def test_point_probe_snaps_to_surface():
    seq, frames = sequence()
    m = build(voxel_size=0.02)
    o, d = pixel_ray(frames[3], seq.intrinsics, 160, 150)
    surface = o + seq.scene.raycast(o[None], d[None]).t_hit[0] * d
    r = m.probe_point(surface + np.array([0.0, 0.0, 0.01]), 0.5, contact_radius=0.04)
    assert r.hit and np.linalg.norm(r.point - surface) <= 0.02
    assert r.normal is not None and r.distance is None


def test_probe_input_errors():
    seq, frames = sequence()
    m = clean_map()
    f = frames[0]
    with pytest.raises(InputError, match="pixel u"):
        m.probe_pixel(f.pose, seq.intrinsics, W + 5, 10, 0.5)
    with pytest.raises(InputError, match="samples"):
        m.probe_ray([0, 0, 1], [0, 0, -1], [])
    with pytest.raises(InputError, match="finite"):
        m.probe_ray([0, 0, 1], [0, 0, -1], [np.nan])
    with pytest.raises(InputError, match="non-zero"):
        m.probe_ray([0, 0, 1], [0, 0, 0], 0.5)
    with pytest.raises(InputError, match="contact_radius must be at most 1 m"):  # not a terabyte of voxel lists
        m.probe_point([0, 0, 0], 0.5, contact_radius=1e9)


def test_dense_and_sparse_layouts_behave_the_same():
    seq, frames = sequence()
    maps = [build(voxel_size=0.02, ng_layout=layout) for layout in ("sparse", "dense")]
    for m in maps:
        for u, v in PROBE_PIXELS:
            assert m.probe_pixel(frames[4].pose, seq.intrinsics, u, v, [0.3, 0.35], contact_radius=0.05).hit
    qa, qb = (m.extract_mesh() for m in maps)
    ca, cb = canonical(qa), canonical(qb)
    assert np.array_equal(ca[0], cb[0])
    for k in ca[2]:
        np.testing.assert_array_equal(ca[2][k], cb[2][k])
    assert maps[1].grid_bytes_per_voxel() == maps[0].grid_bytes_per_voxel() + 4 * LIB.k * 4


# -- queries, mesh, PLY, save/load ----------------------------------------------------------------------------

def test_query_fields_are_consistent():
    m = clean_map()
    mesh = m.extract_mesh()
    q = m.query(mesh.vertices[:500])
    assert q.probs.shape == (500, LIB.k) and q.probs.dtype == np.float32
    np.testing.assert_allclose(q.probs.sum(axis=1), 1.0, rtol=1e-5)
    assert np.array_equal(q.label, q.probs.argmax(axis=1))
    np.testing.assert_allclose(q.confidence, q.probs.max(axis=1))
    assert np.all(q.entropy >= 0) and np.all(q.friction_std > 0) and np.all(np.isfinite(q.friction_mean))
    with pytest.raises(InputError):
        m.query(np.zeros((3, 2)))


def test_a_point_far_beyond_the_map_is_unobserved_on_either_path():
    """Coordinates that would overflow the voxel arithmetic (1e30 m) are answered like any far point, by the
    compiled path and the numpy reference alike."""
    m = clean_map()
    points = np.array([[1e30, 0.0, 0.0], [0.0, -1e300, 5.0], [100.0, 0.0, 0.0]])
    with np.errstate(all="raise"):
        for compiled in (True, False):
            q = query(m, points, compiled=compiled)
            assert not q.observed.any() and (q.segment == 0).all()
            np.testing.assert_allclose(q.confidence, 1.0 / LIB.k, rtol=1e-5)
            assert np.isfinite(q.friction_mean).all() and np.isfinite(q.friction_std).all()


def test_query_friction_is_the_mixture_of_the_voxels_beliefs():
    seq, frames = sequence()
    m = build(voxel_size=0.02)
    r = m.probe_pixel(frames[4].pose, seq.intrinsics, *PROBE_PIXELS[0], [0.2] * 5, contact_radius=0.05)
    assert r.hit
    prior = [x.astype(np.float64) for x in m.ng_prior]
    # At a probed voxel's own position the belief is (nearly: neighbours weigh 1e-3) that voxel's; take the
    # voxels whose cell (the neighbours a query there reads) lies within the drag's reach, so all its corners
    # carry the drag's evidence.
    inner = np.all([np.linalg.norm((r.voxels + c) * 0.02 - r.point, axis=1) <= 0.05 for c in CORNERS], axis=0)
    voxels = r.voxels[inner]
    assert len(voxels) >= 3
    flat = m.flat_indices(voxels)
    beta, _ = m.read_beta(flat)
    params = [x.astype(np.float64) for x in m.ng.read(flat, voxels)]
    q = m.query(voxels * 0.02)
    d2 = ((voxels[:, None, :] * 0.02 - m.segments.drag_point[None]) ** 2).sum(axis=2)
    log_l = (d2 <= m.segments.drag_radius ** 2) @ m.segments.drag_log_z  # vision times the drag's evidence
    p = segment_posterior(class_probabilities(beta.astype(np.float64)), log_l)
    np.testing.assert_allclose(q.friction_mean, friction_mean(p, params[0]), rtol=2e-3)
    np.testing.assert_allclose(q.friction_std, np.sqrt(friction_variance(p, *params)), rtol=2e-2)
    # Far from probes every voxel holds the prior: the mixture of the point's class probabilities.
    far = m.extract_mesh().vertices[:200]
    far = far[np.linalg.norm(far - r.point, axis=1) > 0.2]
    q = m.query(far)
    np.testing.assert_allclose(q.friction_mean, friction_mean(q.probs.astype(np.float64), prior[0]), rtol=1e-5)
    np.testing.assert_allclose(q.friction_std, np.sqrt(friction_variance(q.probs.astype(np.float64), *prior)),
                               rtol=1e-4)


def test_mesh_colour_modes():
    m = clean_map()
    from fusion.mesh import UNKNOWN_COLOR

    by_class = m.extract_mesh("class")
    label = by_class.properties["label"]
    known = label < LIB.k
    assert np.array_equal(by_class.colors[known], LIB.colors()[label[known]])
    assert (by_class.colors[~known] == UNKNOWN_COLOR).all()
    for mode in ("friction", "entropy", "rgb"):
        mesh = m.extract_mesh(mode)
        assert mesh.colors.dtype == np.uint8 and len(np.unique(mesh.colors, axis=0)) > 3
        again = recolor(by_class, mode, LIB.colors())  # Open3D orders vertices differently on each extraction
        oa, om = np.lexsort(again.vertices.T), np.lexsort(mesh.vertices.T)
        assert np.array_equal(again.vertices[oa], mesh.vertices[om])
        assert np.array_equal(again.colors[oa], mesh.colors[om])
    with pytest.raises(InputError, match="color_by"):
        m.extract_mesh("nope")


def test_a_vertex_without_class_evidence_is_unknown_grey_with_confidence_zero():
    """Issue 13 item 6: no evidence is not a class (it was class 0 with confidence 1 / k)."""
    from fusion.mesh import UNKNOWN_COLOR

    seq, frames = sequence()
    m = SemanticMap(LIB, voxel_size=0.02, block_count=4096)
    for f in frames[:2]:
        m.integrate(f.depth, f.color, None, seq.intrinsics, f.pose)
    mesh = m.extract_mesh("class")
    assert len(mesh.vertices) > 100
    assert (mesh.properties["label"] == UNKNOWN_LABEL).all()
    assert (mesh.properties["confidence"] == 0).all()
    assert (mesh.colors == UNKNOWN_COLOR).all()
    seen = clean_map().extract_mesh("class")
    known = seen.properties["label"] < LIB.k
    assert known.mean() > 0.99 and seen.properties["confidence"][known].min() > 0


def test_a_vertex_without_class_evidence_takes_its_nearest_neighbours_semantics_a_few_edges_out():
    """A strip of triangles, vertices 0..11 along x: vertex 0 seen as class 3, vertex 11 as class 5, the rest
    without evidence. Ring by ring they take the semantics of a neighbour that has some; after one ring, two
    vertices from each end; after ``FILL_RINGS``, all; the segment stays each vertex's own. Of two known
    neighbours, the nearer gives."""
    from fusion.mesh import FILL_RINGS, PROPERTIES, fill_from_neighbours

    def unknown(n):
        props = {p: np.zeros(n, dtype=np.float32) for p in PROPERTIES}
        props["label"] = np.full(n, UNKNOWN_LABEL, dtype=np.uint8)
        props["segment"] = np.arange(n, dtype=np.int32)
        return props

    n = 12
    x = np.repeat(np.arange(n // 2), 2).astype(np.float32)
    vertices = np.column_stack([x, np.tile([0.0, 1.0], n // 2), np.zeros(n)]).astype(np.float32)
    triangles = np.array([[i, i + 1, i + 2] for i in range(n - 2)], dtype=np.int32)  # each vertex 1-2 edges on
    props = unknown(n)
    props["label"][[0, n - 1]] = [3, 5]
    props["confidence"][[0, n - 1]] = [0.6, 0.9]
    props["friction_mean"][[0, n - 1]] = [0.3, 0.7]
    fill_from_neighbours(props, vertices, triangles, rings=1)
    assert props["label"].tolist() == [3, 3, 3] + [UNKNOWN_LABEL] * 6 + [5, 5, 5]
    assert props["friction_mean"][[1, 2, 9, 10]].tolist() == pytest.approx([0.3, 0.3, 0.7, 0.7])
    assert props["confidence"][[1, 2, 9, 10]].tolist() == pytest.approx([0.6, 0.6, 0.9, 0.9])
    assert props["segment"].tolist() == list(range(n))
    fill_from_neighbours(props, vertices, triangles, rings=FILL_RINGS)
    assert (props["label"] != UNKNOWN_LABEL).all()

    fan = np.array([[0, 0, 0], [1, 0, 0], [0, 3, 0]], dtype=np.float32)
    props = unknown(3)
    props["label"][[1, 2]] = [5, 3]
    fill_from_neighbours(props, fan, np.array([[0, 1, 2]], dtype=np.int32))
    assert props["label"][0] == 5


def test_ply_is_readable_by_open3d_pyvista_and_read_ply(tmp_path):
    import pyvista as pv
    mesh = clean_map().extract_mesh()
    path = write_ply(tmp_path / "map.ply", mesh)
    legacy = o3d.io.read_triangle_mesh(str(path))
    assert np.array_equal(np.asarray(legacy.vertices, dtype=np.float32), mesh.vertices)
    assert np.array_equal(np.asarray(legacy.triangles), mesh.triangles)
    np.testing.assert_allclose(np.asarray(legacy.vertex_colors), mesh.colors / 255.0, atol=1e-6)
    cloud = o3d.t.io.read_point_cloud(str(path))  # Open3D's tensor reader keeps custom properties
    for name, values in mesh.properties.items():
        assert np.array_equal(cloud.point[name].numpy()[:, 0], values), name
    poly = pv.read(str(path))
    assert np.array_equal(np.asarray(poly.points, dtype=np.float32), mesh.vertices)
    assert np.array_equal(poly.faces.reshape(-1, 4)[:, 1:], mesh.triangles)
    assert np.array_equal(poly.point_data["RGB"], mesh.colors)
    back = read_ply(path)
    assert np.array_equal(back.vertices, mesh.vertices) and np.array_equal(back.triangles, mesh.triangles)
    assert np.array_equal(back.normals, mesh.normals) and np.array_equal(back.colors, mesh.colors)
    assert list(back.properties) == list(mesh.properties)
    for name in mesh.properties:
        assert back.properties[name].dtype == mesh.properties[name].dtype
        assert np.array_equal(back.properties[name], mesh.properties[name])


def test_ply_records_are_written_a_chunk_at_a_time_into_the_same_file(tmp_path, monkeypatch):
    """write_ply builds its vertex and face records a chunk at a time: the file is the one a single chunk
    gives (chunks ending mid-mesh included), and the memory it allocates (numpy's, traced) stays well below
    the records it writes."""
    import tracemalloc

    from fusion import ply
    mesh = clean_map().extract_mesh()
    monkeypatch.setattr(ply, "WRITE_CHUNK", 1 << 30)
    whole = write_ply(tmp_path / "whole.ply", mesh).read_bytes()
    records = len(whole)
    monkeypatch.setattr(ply, "WRITE_CHUNK", 777)
    tracemalloc.start()
    try:
        path = write_ply(tmp_path / "chunked.ply", mesh)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert path.read_bytes() == whole and len(mesh.vertices) > 3 * 777 and len(mesh.triangles) > 3 * 777
    assert peak < 0.25 * records, (peak, records)


HEAP_ROOT = Path(__file__).resolve().parents[1]
HEAP_SIZES = [300_000, 5_000_000, 1_200_000, 4_600_000, 900_000, 2_000_000]
"""Bytes of a frame's arrays, which HEAP_FRAMES allocates and frees 40 times."""
HEAP_FRAMES = f"""
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from fusion.heap import keep_freed_memory
    assert keep_freed_memory()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(40):
    arrays = [np.ones(s // 8) for s in {HEAP_SIZES}]
    del arrays
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def page_faults(mode: str) -> int:
    """Minor page faults of HEAP_FRAMES's loop in a fresh Python, with glibc's thresholds ("default") or kept."""
    out = subprocess.run([sys.executable, "-c", HEAP_FRAMES, mode], cwd=HEAP_ROOT, capture_output=True,
                         text=True, check=True, env={"PYTHONPATH": str(HEAP_ROOT), "PATH": "/usr/bin:/bin"})
    return int(out.stdout)


@pytest.mark.skipif(__import__("platform").libc_ver()[0] != "glibc", reason="mallopt's thresholds are glibc's")
def test_kept_freed_memory_serves_the_next_frames_arrays_without_fresh_pages() -> None:
    """In a fresh process (the setting is process-wide and stays), allocating and freeing a frame's worth of
    0.3-5 MB arrays over and over faults in fresh pages a fraction as often as with glibc's own thresholds
    (one thread: with several, glibc's own count depends on how the threads meet its arenas)."""
    default, kept = page_faults("default"), page_faults("keep")
    pages = 40 * sum(HEAP_SIZES) // 4096
    assert default > pages / 4  # glibc's own thresholds: a large share of the arrays come as fresh pages
    assert kept < default / 5 and kept < pages / 20


@pytest.mark.skipif(__import__("platform").libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_freed_heap_memory_is_handed_back_to_the_system():
    """Many small arrays freed below one still in use stay in glibc's heap (its top is pinned); releasing
    returns their pages, as ``write_outputs`` does after fusion."""
    from fusion.heap import release_freed_memory

    def rss() -> int:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) * 1024

    blocks = [np.ones(8192) for _ in range(2000)]  # 125 MiB of 64 KiB arrays, below the mmap threshold
    pinned = blocks[-1]
    del blocks
    before = rss()
    assert release_freed_memory()
    assert before - rss() > 80 * 2 ** 20 and pinned.sum() == 8192


def test_read_ply_rejects_bad_files(tmp_path):
    mesh = clean_map().extract_mesh()
    path = write_ply(tmp_path / "m.ply", mesh)
    data = path.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:len(data) // 2])
    (tmp_path / "junk.ply").write_bytes(b"hello")
    (tmp_path / "ascii.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    for name, msg in (("cut.ply", "truncated"), ("junk.ply", "not a PLY"), ("ascii.ply", "binary_little_endian"),
                      ("missing.ply", "cannot read")):
        with pytest.raises(InputError, match=msg) as e:
            read_ply(tmp_path / name)
        assert name in str(e.value)


def test_save_load_export_gives_the_same_mesh_and_properties(tmp_path):
    seq, frames = sequence()
    m = build()
    r = m.probe_pixel(frames[4].pose, seq.intrinsics, *PROBE_PIXELS[0], [0.2, 0.25])
    assert r.hit
    path = save_map(m, tmp_path / "map.npz", exact=True)
    back = load_map(path)
    assert back.settings == m.settings and back.preset == m.preset and back.library == m.library
    assert back.frames_integrated == m.frames_integrated
    a, b = canonical(m.extract_mesh()), canonical(back.extract_mesh())
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and np.array_equal(a[3], b[3])
    for k in a[2]:
        assert np.array_equal(a[2][k], b[2][k]), k
    sa, sb = voxel_table(m), voxel_table(back)
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    # The probed voxels' friction survives: a probe-touched point reads the same after loading.
    np.testing.assert_array_equal(m.query(r.point).friction_mean, back.query(r.point).friction_mean)


def test_beta_rounded_for_a_compact_file_keeps_float16s_precision_and_float32s_range():
    """Rounded to 10 mantissa bits: within 2^-11 of itself (to nearest), the low 13 bits zero, unchanged by a
    second rounding, and concentrations far below float16's smallest number stay as small and positive."""
    from fusion.grid import BETA_FLOOR
    from fusion.store import BETA_MANTISSA_BITS, round_mantissa
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.uniform(0, 100, 10000), 10.0 ** rng.uniform(-37, -5, 1000), [BETA_FLOOR, 1.0]])
    x = x.astype(np.float32)
    r = round_mantissa(x, BETA_MANTISSA_BITS)
    assert r.dtype == np.float32 and not (r.view(np.uint32) & 0x1FFF).any()
    np.testing.assert_allclose(r, x, rtol=2.0 ** -11, atol=0)
    assert (r[10000:] > 0).all() and np.array_equal(round_mantissa(r, BETA_MANTISSA_BITS), r)


def test_a_compact_map_loads_to_the_same_map(tmp_path):
    """The default (compact) file: every attribute but tsdf, colour and beta exact; those within float16's
    step (tsdf 2^-11 of the truncation distance, colour 1/16 of 255, beta 2^-11 of itself, kept float32 with
    its low mantissa bits zero); the mesh from it has the same labels and semantics per vertex and vertices
    within 0.01 voxel; its colours differ by at most 1 of 255. Reloaded and saved again, it is the same file
    (a probe that rewrites a map does not drift it)."""
    from fusion.store import COMPACT
    m = noisy_map()
    path = save_map(m, tmp_path / "map.npz")
    with np.load(path) as z:
        assert {z[n].dtype.str for n in COMPACT} == {"<u2", "<f2"}
        assert z["beta"].dtype == np.float32 and not (z["beta"].view(np.uint32) & 0x1FFF).any()
    back = load_map(path)
    sa, sb = voxel_table(m), voxel_table(back)
    assert (sa["beta"] != sb["beta"]).any()  # rounded, not kept whole
    for k in sa:
        if k == "tsdf":
            np.testing.assert_allclose(sb[k], sa[k], rtol=0, atol=2.0 ** -11)
        elif k == "beta":
            np.testing.assert_allclose(sb[k], sa[k], rtol=2.0 ** -11, atol=0)
        elif k == "color":
            np.testing.assert_allclose(sb[k], sa[k], rtol=0, atol=255 / 16)
            assert np.abs(sb[k] - sa[k]).max() <= 0.0625
        else:
            assert np.array_equal(sa[k], sb[k]), k
    a, b = m.extract_mesh(), back.extract_mesh()
    assert len(a.vertices) == len(b.vertices)
    tree = o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a.vertices.astype(float))))
    match = np.array([tree.search_knn_vector_3d(v, 1)[1][0] for v in b.vertices.astype(float)])
    assert np.abs(a.vertices[match] - b.vertices).max() <= 0.01 * VOXEL
    for k in ("label", "segment"):
        np.testing.assert_array_equal(a.properties[k][match], b.properties[k])
    np.testing.assert_allclose(a.properties["confidence"][match], b.properties["confidence"], atol=1e-3)
    assert np.abs(a.rgb[match].astype(int) - b.rgb.astype(int)).max() <= 1
    again = save_map(back, tmp_path / "again.npz")
    with np.load(path) as x, np.load(again) as y:
        for k in x.files:
            assert np.array_equal(x[k], y[k]), k


def test_map_files_store_what_does_not_compress_and_deflate_the_rest(tmp_path):
    """Colour rows (image noise in their low bits) and float16 rows are stored as they are, the members that
    shrink (beta, weight, masks, tables) deflated (by ISA-L), every member read back by the standard library's
    zlib with its CRC right: the room's colour cost half of saving its map to deflate by 15%."""
    import zipfile

    with zipfile.ZipFile(save_map(noisy_map(), tmp_path / "map.npz")) as zf:
        method = {i.filename[:-4]: i.compress_type for i in zf.infolist()}
        assert zf.testzip() is None
    assert {n for n, c in method.items() if c == zipfile.ZIP_STORED} == {"color", "tsdf"}
    assert method["beta"] == method["weight"] == method["beta_mask"] == zipfile.ZIP_DEFLATED


def members(path) -> dict[str, bytes]:
    """A map file's members, inflated (ISA-L's deflate streams depend on how the data was fed to them)."""
    import zipfile

    with zipfile.ZipFile(path) as zf:
        return {name: zf.read(name) for name in zf.namelist()}


def test_saving_holds_a_chunk_of_the_rows_not_all_of_them(tmp_path, monkeypatch):
    """save_map finds the used rows in one pass and writes them in a second, a chunk of blocks at a time: the
    memory it allocates (numpy's, traced) stays well below the rows it writes, and the file holds the same
    members; one map saved twice is the same file."""
    import tracemalloc

    from fusion import store
    m = noisy_map()
    whole = save_map(m, tmp_path / "whole.npz").read_bytes()
    assert save_map(m, tmp_path / "again.npz").read_bytes() == whole
    with np.load(tmp_path / "whole.npz") as z:
        rows = sum(z[name].nbytes for name in m.channels)
    monkeypatch.setattr(store, "CHUNK_BLOCKS", 4)
    tracemalloc.start()
    try:
        path = save_map(m, tmp_path / "chunked.npz")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert members(path) == members(tmp_path / "whole.npz")
    assert peak < 0.5 * rows, (peak, rows)
    odd = build(voxel_size=0.04, block_resolution=5)  # 125 voxels a block: chunks' masks end mid-byte
    monkeypatch.setattr(store, "CHUNK_BLOCKS", 512)
    whole = members(save_map(odd, tmp_path / "odd_whole.npz"))
    monkeypatch.setattr(store, "CHUNK_BLOCKS", 8)
    assert members(save_map(odd, tmp_path / "odd.npz")) == whole
    sa, sb = voxel_table(odd), voxel_table(load_map(tmp_path / "odd.npz"))
    assert np.array_equal(store.round_mantissa(sa["beta"], store.BETA_MANTISSA_BITS), sb["beta"])
    assert np.array_equal(sa["weight"], sb["weight"])


def test_saving_reads_the_grid_in_place_and_writes_the_file_numpy_writes(tmp_path, monkeypatch):
    """The compiled passes over the grid (``fusion.kernels.used_rows`` and ``gather_rows``) give the file the
    numpy reference (block copies, ``any`` and masks) gives, for 8^3 and odd 5^3 blocks, chunks ending
    mid-block-list included."""
    from fusion import store
    for name, m in (("noisy", noisy_map()), ("odd", build(voxel_size=0.04, block_resolution=5))):
        for chunk in (512, 8):
            monkeypatch.setattr(store, "CHUNK_BLOCKS", chunk)
            compiled = save_map(m, tmp_path / f"{name}_{chunk}.npz").read_bytes()
            with monkeypatch.context() as patch:
                patch.setattr(store, "kernels", None)
                reference = save_map(m, tmp_path / f"{name}_{chunk}_numpy.npz").read_bytes()
            assert compiled == reference, (name, chunk)


def test_ground_truth_per_vertex_is_the_same_a_chunk_of_vertices_at_a_time(monkeypatch):
    from fusion import evaluation
    seq, frames = sequence()
    views = evaluation.GroundTruthViews(seq.intrinsics.matrix(), keep_every=1)
    for i, f in enumerate(frames):
        views.add(i, f.pose, f.depth, f.labels, f.instances)
    vertices = clean_map().extract_mesh().vertices
    whole = views.vertex_truth(vertices, 3 * VOXEL, compiled=False)
    monkeypatch.setattr(evaluation, "CHUNK", 1000)
    chunked = views.vertex_truth(vertices, 3 * VOXEL, compiled=False)
    assert len(vertices) > 3000 and np.mean(whole[0] != evaluation.UNKNOWN) > 0.9
    for a, b in zip(whole, chunked):
        np.testing.assert_array_equal(a, b)


def test_ground_truth_per_vertex_compiled_is_the_numpy_reference():
    """The compiled view-at-a-time truth gives the numpy reference's labels and instances (the scene's views
    with instance images, and the same views without them), vertices nearly on a view's depth tolerance
    included."""
    from fusion import evaluation
    seq, frames = sequence()
    vertices = clean_map().extract_mesh().vertices
    for with_instances in (True, False):
        views = evaluation.GroundTruthViews(seq.intrinsics.matrix(), keep_every=2)
        for i, f in enumerate(frames):
            views.add(i, f.pose, f.depth, f.labels, f.instances if with_instances else None)
        ref = views.vertex_truth(vertices, 1.5 * VOXEL, compiled=False)
        got = views.vertex_truth(vertices, 1.5 * VOXEL)
        assert np.mean(ref[0] != evaluation.UNKNOWN) > 0.8 and (ref[1] > 0).any() == with_instances
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])


def test_a_version_2_map_still_loads(tmp_path):
    """Maps written before the compact format (version 2: every member stored, float32, colour RGB / 255) load
    as they were."""
    from fusion import store
    m = build(voxel_size=0.04)
    path = save_map(m, tmp_path / "v4.npz", exact=True)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes())
    meta["version"] = 2
    del arrays["seg_vote_looks"]  # newer than version 4
    arrays["weight"] = arrays["weight"].astype(np.float32)
    arrays["color"] = arrays["color"] / np.float32(255 * 255)  # the grid's uint16 RGB x 255 as RGB / 255
    np.savez(tmp_path / "v2.npz", **{**arrays, "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)})
    sa, sb = voxel_table(m), voxel_table(load_map(tmp_path / "v2.npz"))
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    assert store.FORMAT_VERSION == 4


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path):
    m = build(voxel_size=0.04)
    save_map(m, tmp_path / "map.npz")
    save_map(m, tmp_path / "map.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]


def test_load_rejects_damaged_or_foreign_files(tmp_path):
    m = build(voxel_size=0.04)
    good = save_map(m, tmp_path / "good.npz")
    data = good.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[:len(data) - 1000])
    (tmp_path / "junk.npz").write_bytes(b"\x00" * 100)
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes())
    meta["version"] = 99
    np.savez(tmp_path / "version.npz", **{**arrays, "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)})
    np.savez(tmp_path / "missing.npz", **{k: v for k, v in arrays.items() if k != "beta"})
    np.savez(tmp_path / "shape.npz", **{**arrays, "beta": arrays["beta"][:, :3]})
    np.savez(tmp_path / "negative.npz", **{**arrays, "beta": -arrays["beta"]})
    with zipfile.ZipFile(tmp_path / "pickle.npz", "w") as zf:
        zf.writestr("meta.npy", b"not an array")
    for name, msg in (("cut.npz", None), ("junk.npz", None), ("flipped.npz", None), ("version.npz", "version 99"),
                      ("missing.npz", "missing array 'beta'"), ("shape.npz", "'beta'"), ("pickle.npz", None),
                      ("negative.npz", "'beta' holds values <= 0"),
                      ("absent.npz", "not found")):
        with pytest.raises(InputError, match=msg) as e:
            load_map(tmp_path / name)
        assert name in str(e.value)


# -- input checking -------------------------------------------------------------------------------------------

def test_integrate_input_errors():
    seq, frames = sequence()
    f = frames[0]
    m = SemanticMap(LIB, voxel_size=0.04)
    intr = seq.intrinsics
    far = np.zeros((4, 4))
    far[0, 3] = 2e5  # metres: beyond float32-exact voxel coordinates at 4 cm
    cases = [
        ((f.depth[:10], f.color, f.labels, intr, f.pose), "depth: expected shape"),
        ((f.depth, f.color.astype(np.float32), f.labels, intr, f.pose), "uint8"),
        ((f.depth, f.color, np.full_like(f.labels, LIB.k), intr, f.pose), "labels must be"),
        ((f.depth, f.color, np.zeros((H, W, 3), np.float32), intr, f.pose), "probability map"),
        ((f.depth, f.color, -np.ones((H, W, LIB.k), np.float32), intr, f.pose), ">= 0"),
        ((f.depth, f.color, f.labels, intr, f.pose[:3]), "4x4"),
        ((f.depth, f.color, f.labels, intr, np.diag([2.0, 1, 1, 1])), "rotation"),
        ((f.depth, f.color, f.labels, np.ones((3, 3)), f.pose), "camera matrix must be"),
        ((f.depth.astype(np.int32), f.color, f.labels, intr, f.pose), "float"),
        ((f.depth, f.color, f.labels, intr, np.eye(4) + far), "world origin"),
    ]
    for args, msg in cases:
        with pytest.raises(InputError, match=msg):
            m.integrate(*args)
    assert m.frames_integrated == 0 and m.block_count() == 0
    with pytest.raises(InputError, match="semantic_band"):
        SemanticMap(LIB, voxel_size=0.01, semantic_band=1.0)
    with pytest.raises(InputError, match="preset"):
        SemanticMap(LIB, preset="nope")
    with pytest.raises(InputError, match="device"):
        SemanticMap(LIB, device="TPU:0")


def test_geometry_only_and_matrix_intrinsics():
    seq, frames = sequence()
    f = frames[0]
    a, b = SemanticMap(LIB, voxel_size=0.04), SemanticMap(LIB, voxel_size=0.04)
    stats = a.integrate(f.depth, f.color, None, seq.intrinsics.matrix(), f.pose)
    b.integrate(f.depth, f.color, None, seq.intrinsics, f.pose)
    assert stats.frustum_blocks > 0 and stats.semantic_voxels == 0
    sa, sb = voxel_table(a), voxel_table(b)
    assert not sa["beta"].any()
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    r = a.probe_pixel(f.pose, seq.intrinsics.matrix(), 160, 150, 0.5, width=W, height=H)
    assert r.hit


def test_device_tensor_path_matches_numpy_views(monkeypatch):
    """Off the CPU the map reads and writes attributes through Open3D tensor indexing instead of numpy
    views; forcing that path on the CPU gives the same map. Both take the numpy semantic update (the
    compiled one, which needs numpy views, is compared with it in test_kernels.py)."""
    from fusion import integrate
    monkeypatch.setattr(integrate, "COMPILED", False)
    seq, frames = sequence()
    def probed_map() -> SemanticMap:
        m = build(voxel_size=0.02)
        assert m.probe_pixel(frames[4].pose, seq.intrinsics, *PROBE_PIXELS[0], [0.3], contact_radius=0.05).hit
        return m

    fast = probed_map()
    monkeypatch.setattr(SemanticMap, "on_cpu", property(lambda self: False))
    slow = probed_map()
    sa, sb = voxel_table(slow), voxel_table(fast)
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k


def test_weights_stay_at_the_cap_once_a_voxel_could_pass_it():
    """uint16 weights end at 65535: a map that has integrated MAX_WEIGHT frames holds every weight there."""
    from fusion.layout import MAX_WEIGHT
    seq, frames = sequence()
    m = SemanticMap(LIB, voxel_size=VOXEL)
    m.integrate(frames[0].depth, frames[0].color, None, seq.intrinsics, frames[0].pose)
    flat = np.flatnonzero(m.attribute_view("weight")[:, 0] > 0)
    m.write_attribute("weight", flat, np.full((len(flat), 1), MAX_WEIGHT))
    m.frames_integrated = MAX_WEIGHT
    m.integrate(frames[0].depth, frames[0].color, None, seq.intrinsics, frames[0].pose)
    assert m.attribute_view("weight").max() == MAX_WEIGHT
    assert m.attribute_view("weight").dtype == np.uint16


def test_a_probability_map_with_a_nan_an_infinity_or_a_negative_value_is_refused_and_zeros_are_not():
    """Probabilities are checked on their float32 bits, then by comparison where that fails: any NaN, infinity
    or negative value anywhere is a user error; zeros (rows of no evidence) and -0.0 (which is >= 0) pass."""
    from fusion.inputs import as_camera, as_semantics

    k = default_library().k
    cam = as_camera(np.array([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]]), 16, 12)
    rng = np.random.default_rng(0)
    good = rng.random((12, 16, k)).astype(np.float32)
    good[3, 4] = 0.0
    assert as_semantics(good, cam, k).probs is not None
    assert as_semantics(good.astype(np.float64), cam, k).probs.dtype == np.float32
    signed = good.copy()
    signed[5, 6, 2] = -0.0
    assert as_semantics(signed, cam, k).probs is not None
    for bad in (np.nan, np.inf, -np.inf, -1e-30, -0.5):
        p = good.copy()
        p[rng.integers(12), rng.integers(16), rng.integers(k)] = bad
        with pytest.raises(InputError, match="probabilities must be finite and >= 0"):
            as_semantics(p, cam, k)
