"""Synthetic scenes (issue 4): geometry and label consistency, trajectories, the depth-noise model, ground
truth, textures, random scenes and the in-memory API."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from inference.errors import InputError
from inference.library import default_library, heldout_samples
from scenes import Intrinsics, NAMED_SCENES, make_scene, random_scene, training_frames
from scenes.synthetic.layouts import random_room
from scenes.poses import matrix_to_quaternion, quaternion_to_matrix, rotation_error
from scenes.synthetic import textures
from scenes.synthetic.groundtruth import MIN_FRICTION, PROBE_SAMPLES
from scenes.synthetic.layouts import NAMED_LAYOUTS
from scenes.synthetic.meshes import box, plane
from scenes.synthetic.render import render
from scenes.synthetic.scene import SceneObject, SyntheticScene
from scenes.synthetic.sensor import DepthNoise, d435_intrinsics
from scenes.synthetic.trajectory import look_at

LIB = default_library()


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of ``img`` at (u, v) and whether all four neighbours were valid (> 0)."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    q = [img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]]
    ok = np.all([x > 0 for x in q], axis=0)
    val = (q[0] * (1 - a) * (1 - b) + q[1] * a * (1 - b) + q[2] * (1 - a) * b + q[3] * a * b)
    return val, ok


def _reprojection(fi, fj, K: np.ndarray) -> tuple[float, float]:
    """(median |z_j - depth_j| of frame i's points seen in frame j, fraction of them compared)."""
    v, u = np.nonzero(fi.depth > 0)
    z = fi.depth[v, u].astype(np.float64)
    pc = (np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)) * z
    pw = fi.pose[:3, :3] @ pc + fi.pose[:3, 3:4]
    Tjw = np.linalg.inv(fj.pose)
    pj = Tjw[:3, :3] @ pw + Tjw[:3, 3:4]
    zj = pj[2]
    front = zj > 0.05
    uj = K[0, 0] * pj[0] / np.where(front, zj, 1) + K[0, 2]
    vj = K[1, 1] * pj[1] / np.where(front, zj, 1) + K[1, 2]
    h, w = fj.depth.shape
    inside = front & (uj >= 0) & (uj < w - 1) & (vj >= 0) & (vj < h - 1)
    dj, ok = _bilinear(fj.depth.astype(np.float64), uj[inside], vj[inside])
    err = np.abs(zj[inside][ok] - dj[ok])
    return float(np.median(err)), ok.sum() / len(z)


# ------------------------------------------------------------------------------------------ noise off

@pytest.mark.parametrize("name,pairs", [("cone", [(0, 1), (10, 12), (38, 39)]), ("room", [(0, 1), (45, 47)])])
def test_depth_reprojects_between_frames(name: str, pairs: list) -> None:
    seq = make_scene(name, noise=False, width=320, height=240)
    K = seq.intrinsics.matrix()
    for i, j in pairs:
        med, frac = _reprojection(seq.frames[i], seq.frames[j], K)
        assert med < 0.01, (name, i, j, med)
        assert frac > 0.3, (name, i, j, frac)


def test_labels_and_instances_match_mesh_at_ray_hits() -> None:
    seq = make_scene("cone", noise=False, width=160, height=120, frames=8)
    scene = seq.scene
    # An independent index of the world meshes: the closest triangle to each back-projected pixel.
    rc = o3d.t.geometry.RaycastingScene()
    for obj in scene.objects:
        m = obj.world_mesh()
        rc.add_triangles(o3d.core.Tensor(m.vertices.astype(np.float32)),
                         o3d.core.Tensor(m.triangles.astype(np.uint32)))
    material_of = np.array([LIB.index(o.material) for o in scene.objects])
    for k in (0, 3, 7):
        f = seq.frames[k]
        hit = f.depth > 0
        assert np.array_equal(hit, f.labels != 255) and np.array_equal(hit, f.instances > 0)
        v, u = np.nonzero(hit)
        rays = seq.intrinsics.pixel_rays()[v, u].astype(np.float64) * f.depth[v, u, None]
        pw = rays @ f.pose[:3, :3].T + f.pose[:3, 3]
        closest = rc.compute_closest_points(o3d.core.Tensor(pw.astype(np.float32)))
        gid = closest["geometry_ids"].numpy().astype(int)
        assert np.mean(material_of[gid] == f.labels[v, u]) > 0.995
        assert np.mean(gid + 1 == f.instances[v, u]) > 0.995
        # And the public raycast agrees pixel for pixel with the rendered labels.
        dirs = seq.intrinsics.pixel_rays()[v, u] @ f.pose[:3, :3].T
        hits = scene.raycast(f.pose[:3, 3], dirs)
        assert np.array_equal(hits.material, f.labels[v, u])
        assert np.allclose(hits.t_hit, f.depth[v, u], atol=1e-4)


@pytest.mark.parametrize("name", NAMED_SCENES)
def test_default_trajectory_keeps_scene_in_view(name: str) -> None:
    seq = make_scene(name, noise=False, width=64, height=48)
    assert len(seq.frames) >= 30
    camouflaged = [g["id"] for g in seq.instances if g["looks_like"] != g["true_material"]]
    assert camouflaged, "every named scene has a camouflaged object"
    seen = np.zeros(len(seq.instances) + 1, dtype=int)
    for f in seq.frames:
        assert (f.depth > 0).mean() > (0.95 if name == "room" else 0.5)
        present = np.bincount(f.instances.ravel(), minlength=len(seen)) > 0
        seen += present
        if name != "room":
            assert all(present[c] for c in camouflaged), "the camouflaged object stays in view"
    unseen = [g["name"] for g in seq.instances if seen[g["id"]] == 0]
    assert unseen in ([], ["ceiling"]), f"objects never in view: {unseen}"  # the room's cameras look down
    steps = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 0.35, "consecutive frames are close enough to track"


def test_named_scenes_are_small_and_the_room_larger() -> None:
    for name in NAMED_SCENES:
        lo, hi = make_scene(name, frames=1, width=16, height=12).scene.bounds()
        extent = (hi - lo)[:2]
        if name == "room":
            assert np.all(extent >= 4.0) and hi[2] >= 2.5
        else:
            assert np.all(extent <= 2.2 + 1e-9) and hi[2] < 1.0


def test_any_resolution() -> None:
    seq = make_scene("board", frames=2, width=97, height=61)
    f = seq.frames[1]
    assert f.color.shape == (61, 97, 3) and f.color.dtype == np.uint8
    assert f.depth.shape == (61, 97) and f.depth.dtype == np.float32
    assert f.labels.dtype == np.uint8 and f.instances.dtype == np.uint16
    assert f.pose.shape == (4, 4) and f.pose.dtype == np.float64
    assert seq.intrinsics.fx == pytest.approx(615.0 * 97 / 640)
    assert rotation_error(f.pose[:3, :3]) < 1e-9


# ------------------------------------------------------------------------------------------- noise on

def _floor_scene() -> SyntheticScene:
    return SyntheticScene("floor", [SceneObject("floor", plane(60.0, 60.0), "concrete")])


def test_axial_noise_grows_with_z_squared_as_documented() -> None:
    model = DepthNoise()
    scene = _floor_scene()
    intr = d435_intrinsics(160, 120)
    heights = np.array([1.0, 1.5, 2.0, 3.0, 4.0])
    stds = []
    for k, z in enumerate(heights):
        T = look_at([0.0, 0.0, z], [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0))
        errs = [render(scene, intr, T, noise=model, rng=np.random.default_rng([k, s])).depth for s in range(2)]
        d = np.concatenate([e[e > 0] for e in errs]) - z
        assert len(d) > 0.95 * 2 * 160 * 120
        stds.append(d.std())
    stds = np.array(stds)
    ratio = stds / model.axial_std(heights)
    assert np.all(np.abs(ratio - 1) < 0.07), ratio
    slope = np.polyfit(np.log(heights), np.log(stds), 1)[0]
    assert abs(slope - 2.0) < 0.1, slope
    c = np.sum(stds * heights ** 2) / np.sum(heights ** 4)
    assert c == pytest.approx(model.axial_coefficient, rel=0.06)
    assert 0.001 <= model.axial_coefficient <= 0.003


def test_noise_switch_and_dropouts() -> None:
    intr = d435_intrinsics(160, 120)
    wall = SceneObject("wall", box(20.0, 0.1, 6.0), "painted_wall", _pose(0.0, 3.05, -3.0))
    block = SceneObject("block", box(0.4, 0.4, 0.8), "concrete", _pose(0.0, 1.2, -0.4))
    scene = SyntheticScene("shadow", [wall, block])
    T = look_at([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    clean = render(scene, intr, T)
    assert np.array_equal(clean.depth, render(scene, intr, T).depth)
    noisy = [render(scene, intr, T, noise=DepthNoise(), rng=np.random.default_rng(s)) for s in range(4)]
    # Stereo shadow: the second imager sits to the right, so background just left of the block is invalid.
    row = 60
    cols = np.nonzero(clean.instances[row] == 2)[0]
    left, right = cols.min(), cols.max()
    width = intr.fx * DepthNoise().baseline_m * (1 / 1.0 - 1 / 3.0)  # ~5 px
    band_left = slice(left - int(width) + 1, left - 1)
    band_right = slice(right + 3, right + 3 + int(width) - 2)
    invalid_left = np.mean([(f.depth[40:80, band_left] == 0).mean() for f in noisy])
    invalid_right = np.mean([(f.depth[40:80, band_right] == 0).mean() for f in noisy])
    assert invalid_left > 0.95 and invalid_right < 0.05, (invalid_left, invalid_right)
    # Grazing incidence drops out; a frontal surface hardly does.
    floor = _floor_scene()
    T = look_at([0.0, 0.0, 1.0], [0.0, 3.0, 0.0])
    dirs = intr.pixel_rays().reshape(-1, 3) @ T[:3, :3].T
    hits = floor.raycast(T[:3, 3], dirs)
    cos = np.abs(np.sum(hits.normals * dirs, axis=1)) / np.linalg.norm(dirs, axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, 0, 1))).reshape(120, 160)
    f = render(floor, intr, T, noise=DepthNoise(), rng=np.random.default_rng(0))
    valid = np.isfinite(hits.t_hit).reshape(120, 160)
    grazing = valid & (angle > 86)
    frontal = valid & (angle < 65)
    assert grazing.sum() > 100 and frontal.sum() > 100
    assert (f.depth[grazing] == 0).mean() > 0.7 and (f.depth[frontal] == 0).mean() < 0.02
    # Output is quantised to the depth unit and colour gets read noise.
    q = f.depth[f.depth > 0] / 0.001
    assert np.allclose(q, np.rint(q), atol=1e-2)
    assert not np.array_equal(f.color, render(floor, intr, T).color)


def test_same_seed_same_frames_other_seed_differs() -> None:
    a = make_scene("ice", frames=3, width=80, height=60, seed=3).frames[2]
    b = make_scene("ice", frames=3, width=80, height=60, seed=3).frames[2]
    c = make_scene("ice", frames=3, width=80, height=60, seed=4).frames[2]
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.color, b.color)
    assert not np.array_equal(a.depth, c.depth)


# --------------------------------------------------------------------------------------- ground truth

@pytest.mark.parametrize("name,obj,true,looks", [("cone", "traffic cone", "hard_rubber", "concrete"),
                                                 ("board", "wooden board", "wood", "rocks"),
                                                 ("ice", "ice patch", "ice", "flooring")])
def test_named_failure_cases(name: str, obj: str, true: str, looks: str) -> None:
    seq = make_scene(name, frames=1, width=32, height=24)
    gt = {g["name"]: g for g in seq.instances}
    assert gt[obj]["true_material"] == true and gt[obj]["looks_like"] == looks
    normal = [g for g in seq.instances if g["looks_like"] == g["true_material"] and g["name"] != "floor"]
    assert len(normal) >= 2
    assert all(g["true_material"] in LIB.names for g in seq.instances)


def test_camouflaged_object_wears_the_other_texture() -> None:
    seq = make_scene("cone", noise=False, width=160, height=120, frames=4)
    f = seq.frames[1]
    cone = f.color[f.instances == 2].astype(float).mean(axis=0)
    means = {m: textures.texture(m, LIB.materials[LIB.index(m)].color)[0].reshape(-1, 3).mean(axis=0)
             for m in ("concrete", "hard_rubber")}
    dist = {m: np.linalg.norm(cone / cone.sum() - v / v.sum()) for m, v in means.items()}
    assert dist["concrete"] < dist["hard_rubber"]


@pytest.mark.parametrize("name", ["cone", "room"])
def test_probes_come_from_heldout_runs_and_touch_their_instance(name: str) -> None:
    seq = make_scene(name, frames=1, width=32, height=24, seed=5)
    assert len(seq.probes) == len(seq.instances)
    for g, p in zip(seq.instances, seq.probes):
        mat = LIB.materials[LIB.index(g["true_material"])]
        samples = np.array(p["friction"])
        assert len(samples) == PROBE_SAMPLES and p["point"] == g["probe_point"] and p["radius"] > 0
        if mat.measured:
            runs = [r for r in heldout_samples(mat.name) if len(r) >= PROBE_SAMPLES]
            match = [r for r in runs if any(np.array_equal(r[s:s + PROBE_SAMPLES], samples)
                                            for s in range(len(r) - PROBE_SAMPLES + 1))]
            assert match, f"{g['name']}: probe samples are a contiguous stretch of a held-out run"
            assert any(g["friction"] == pytest.approx(r.mean()) for r in match)
        else:
            assert g["friction"] >= MIN_FRICTION
        obj = seq.scene.objects[g["id"] - 1]
        d = np.asarray(obj.probe_direction, float)
        d /= np.linalg.norm(d)
        hit = seq.scene.raycast(np.array(g["probe_point"]) - 0.1 * d, d)
        assert hit.instance[0] == g["id"] and hit.t_hit[0] == pytest.approx(0.1, abs=1e-4)
    unmeasured = [g for g in seq.instances if not LIB.materials[LIB.index(g["true_material"])].measured]
    assert bool(unmeasured) == (name == "room")


def test_ground_truth_depends_on_seed_only() -> None:
    a, b = make_scene("board", frames=1, seed=1), make_scene("board", frames=1, seed=1)
    c = make_scene("board", frames=1, seed=2)
    assert a.instances == b.instances and a.probes == b.probes
    assert a.probes != c.probes


# ------------------------------------------------------------------------------------------- textures

def _patch_features(img: np.ndarray) -> np.ndarray:
    x = img.astype(np.float32) / 255.0
    gx = np.abs(np.diff(x, axis=1)).mean()
    gy = np.abs(np.diff(x, axis=0)).mean()
    return np.concatenate([x.mean(axis=(0, 1)), x.std(axis=(0, 1)), [gx, gy]])


def test_material_textures_are_distinguishable() -> None:
    """A nearest-centroid classifier on 8 simple patch statistics separates the materials' looks."""
    rng = np.random.default_rng(0)
    feats, labels = [], []
    for k, m in enumerate(LIB.materials):
        img = textures.texture(m.name, m.color)[1]
        for _ in range(16):
            r, c = rng.integers(0, img.shape[0] - 32, size=2)
            feats.append(_patch_features(img[r:r + 32, c:c + 32]))
            labels.append(k)
    feats, labels = np.array(feats), np.array(labels)
    train = np.arange(len(labels)) % 2 == 0
    scale = feats[train].std(axis=0)
    centroids = np.array([feats[train & (labels == k)].mean(axis=0) for k in range(len(LIB))]) / scale
    pred = np.argmin(np.linalg.norm(feats[~train, None] / scale - centroids[None], axis=2), axis=1)
    assert (pred == labels[~train]).mean() > 0.9
    assert set(textures.RECIPES) == set(LIB.names)


# ------------------------------------------------------------------------------------ random / training

def _signature(layout) -> list:
    return [(o.material, o.look, np.round(o.world_mesh().bounds()[0], 4).tolist(),
             np.round(o.world_mesh().bounds()[1], 4).tolist()) for o in layout.objects]


def test_random_scenes_are_seeded_and_never_named() -> None:
    named = [_signature(f()) for f in NAMED_LAYOUTS.values()]
    sigs = [_signature(random_scene(s)) for s in range(12)]
    assert sigs[3] == _signature(random_scene(3))
    assert len({repr(s) for s in sigs}) == len(sigs)
    assert not any(s == n for s in sigs for n in named)
    seq = make_scene("random:3", frames=2, width=48, height=36)
    assert seq.name == "random:3" and seq.frames[1].labels is not None


def test_random_rooms_are_seeded_closed_rooms_seen_from_inside_at_indoor_distances() -> None:
    named = [_signature(f()) for f in NAMED_LAYOUTS.values()]
    sigs = [_signature(random_room(s)) for s in range(8)]
    assert sigs[2] == _signature(random_room(2)) and len({repr(s) for s in sigs}) == len(sigs)
    assert not any(s == n for s in sigs for n in named)
    depths = []
    for seed in range(4):
        seq = make_scene(f"random-room:{seed}", frames=6, width=64, height=48)
        names = [o.name for o in seq.scene.objects]
        assert sum(n.startswith("wall") for n in names) == 4 and len(names) >= 5 + 6
        lo, hi = seq.scene.bounds()
        for frame in seq.frames:
            eye = frame.pose[:3, 3]
            assert (lo[:2] < eye[:2]).all() and (eye[:2] < hi[:2]).all() and 0.3 < eye[2] < 2.0
            assert (frame.labels < 255).all(), "a closed room leaves no pixel without a surface"
            depths.append(frame.depth[frame.depth > 0])
        assert len(seq.instances) == len(names), "every object has a reachable probe point"
    d = np.concatenate(depths)
    assert np.percentile(d, 5) < 1.0 and np.percentile(d, 95) > 2.0


def test_training_frames() -> None:
    frames = list(training_frames(seed=1, n=10, width=48, height=36))
    assert len(frames) == 10
    again = list(training_frames(seed=1, n=10, width=48, height=36))
    assert all(np.array_equal(a.color, b.color) and np.array_equal(a.labels, b.labels)
               for a, b in zip(frames, again))
    for f in frames:
        assert f.color.shape == (36, 48, 3) and f.labels.shape == (36, 48) and f.instances.dtype == np.uint16
        assert np.isin(f.labels, [*range(len(LIB)), 255]).all()
    assert len({f.labels.tobytes() for f in frames}) == 10
    assert len(set().union(*(set(np.unique(f.labels)) for f in frames)) - {255}) >= 5
    rooms = [f for f in training_frames(seed=1, n=48, width=48, height=36) if (f.labels < 255).all()]
    assert 8 <= len(rooms) <= 40, "indoor rooms (no sky) and ground scenes are both drawn"


# ------------------------------------------------------------------------------------------------- API

def test_make_scene_rejects_bad_arguments() -> None:
    for kwargs in ({"name": "castle"}, {"name": "random:x"}, {"name": "random-room:-1"}, {"name": "cone", "frames": 0},
                   {"name": "cone", "width": 0}, {"name": "cone", "seed": -1},
                   {"name": "cone", "width": 100_000, "height": 100_000}):  # not a 112 GiB frame buffer
        with pytest.raises(InputError):
            make_scene(**kwargs)
    with pytest.raises(InputError):
        training_frames(seed=0, n=-1, width=32, height=24)


def test_lazy_frames_and_poses() -> None:
    seq = make_scene("cone", frames=5, width=32, height=24, noise=False)
    assert len(seq.frames) == 5 and seq.poses.shape == (5, 4, 4)
    assert np.array_equal(seq.frames[-1].pose, seq.poses[4])
    assert [f.timestamp for f in seq.frames[1:3]] == pytest.approx([1 / 30, 2 / 30])
    first = seq.frames[0]
    assert first.T_wc is first.pose and np.array_equal(first.T_wc, seq.poses[0])
    with pytest.raises(IndexError):
        seq.frames[5]
    assert seq.materials == LIB.names


def test_intrinsics_and_quaternions() -> None:
    intr = Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    assert np.allclose(intr.matrix(), [[2, 0, 1.5], [0, 2, 1], [0, 0, 1]])
    assert np.allclose(intr.pixel_rays()[1, 3], [0.75, 0.0, 1.0])
    for bad in ({"width": 0}, {"fx": -1.0}, {"cy": float("nan")}):
        with pytest.raises(InputError):
            Intrinsics(**{**intr.__dict__, **bad})
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q[:4] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # 180-degree turns and identity
    R = quaternion_to_matrix(q)
    assert rotation_error(R).max() < 1e-12
    assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-12)


def test_a_probe_touches_the_thin_patch_that_covers_a_floor_not_the_floor_beneath_it() -> None:
    """A 4.5 mm ice patch on a concrete floor: at a point a millimetre above the floor, inside the patch (where
    a 1 cm voxel's centre can lie), the covered floor's top is as near as any face of the patch (the patch's
    bottom lies on it); a probe coming down along the normal meets the patch's top."""
    floor = SceneObject("floor", box(2.0, 2.0, 0.02), "concrete", _pose(z=-0.02))
    patch = SceneObject("patch", box(0.4, 0.4, 0.0045), "ice", _pose())
    scene = SyntheticScene("patch", [floor, patch])
    lib = scene.library
    points = np.array([[0.05, 0.05, 0.001], [0.6, 0.6, 0.001], [0.05, 0.05, 0.001]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    closest = scene.closest(points)[0]
    material, instance, distance = scene.touched(points, normals, approach=0.02)
    assert [lib.names[m] for m in material[:2]] == ["ice", "concrete"] and instance[:2].tolist() == [2, 1]
    assert material[2] == closest[2]  # no normal: the closest surface
    np.testing.assert_allclose(distance[:2], [0.0035, 0.001], atol=1e-5)
