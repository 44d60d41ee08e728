"""app.py end to end: process, probe, query, export, scene, view; readers agree; tracking without poses."""
import json
import re
import shutil

import numpy as np
import open3d as o3d
import pytest

import app
import inference
from fusion import load_map, read_ply
from inference.library import default_library
from inference.touch import drag_log_evidence
from scenes import make_scene, read_sequence, write_sequence, write_tum
from helpers import voxel_table

LIB = default_library()


def run(*args: str) -> int:
    return app.main([str(a) for a in args])


@pytest.fixture(scope="module")
def processed(cone_clean, tmp_path_factory):
    out = tmp_path_factory.mktemp("processed") / "out"
    assert run("process", cone_clean, "--out", out, "--segmenter", "labels") == 0
    return out


def test_process_with_label_images_labels_97_percent_of_vertices_with_their_true_material(processed):
    """Scored against the scene's own surfaces (the material of the triangle nearest each vertex), not
    against the label images that were fused."""
    summary = json.loads((processed / "summary.json").read_text())
    assert summary["frames"] == {"total": 20, "used": 20, "skipped": []}
    assert set(summary["timings_s"]) >= {"io", "segmentation", "fusion", "export"}
    mesh = read_ply(processed / "mesh.ply")
    truth, _, dist = make_scene("cone", noise=False, frames=20, width=320, height=240).scene.closest(mesh.vertices)
    near = dist < 0.02
    assert near.mean() > 0.99
    label = mesh.properties["label"][near]
    assert np.mean(label == truth[near]) >= 0.97
    cone = truth[near] == LIB.index("hard_rubber")
    assert cone.sum() > 1000 and np.mean(label[cone] == LIB.index("hard_rubber")) >= 0.9


def test_process_writes_every_output(processed):
    for name in ("mesh.ply", "mesh_friction.ply", "map.npz", "summary.json", "render.png"):
        assert (processed / name).stat().st_size > 0
    assert not list(processed.glob("checkpoint*")) and not list(processed.glob(".*tmp*"))


def test_mesh_ply_carries_per_vertex_properties_readable_by_open3d(processed):
    mesh = read_ply(processed / "mesh.ply")
    assert {"label", "confidence", "friction_mean", "friction_std"} <= set(mesh.properties)
    o3 = o3d.io.read_triangle_mesh(str(processed / "mesh.ply"))
    assert len(o3.vertices) == len(mesh.vertices) and len(o3.triangles) == len(mesh.triangles)


def test_probe_changes_the_contact_voxels_as_bmm_update_says_and_nothing_else(processed, tmp_path, capsys):
    map_path = tmp_path / "map.npz"
    shutil.copy(processed / "map.npz", map_path)
    smap, before = load_map(map_path), voxel_table(map_path)
    point, radius = [0.1, 0.05, 0.53], 0.04  # on the traffic cone
    samples = [0.62, 0.60, 0.63, 0.61, 0.64, 0.62, 0.60, 0.61, 0.63, 0.62]
    assert run("probe", map_path, "--friction", *samples, "--point", *point, "--radius", radius) == 0
    out = capsys.readouterr().out
    hit, count = re.match(r"hit \[(.*?)\] \((\d+) voxels updated with 10 samples\)", out).groups()
    hit, count = np.array([float(x) for x in hit.split(",")]), int(count)
    after = voxel_table(map_path)
    for name in ("keys", "voxels", "tsdf", "weight", "color", "beta", "segment"):  # vision's evidence included
        np.testing.assert_array_equal(before[name], after[name], err_msg=name)
    assert before["ng_keys"].shape == (0, 3)
    touched = after["ng_keys"]
    changed = np.flatnonzero(np.isin(before["voxels"].view([("", np.int64)] * 3),
                                     touched.astype(np.int64).view([("", np.int64)] * 3)).ravel())
    # The contact set, from the map before the probe: observed voxels within the radius of the hit point
    # and within one voxel of the surface (the printed hit point is rounded: leave the rim undecided).
    s = smap.settings
    d = np.linalg.norm(before["voxels"] * s.voxel_size - hit, axis=1)
    near_surface = (before["weight"][:, 0] > 0) & (np.abs(before["tsdf"][:, 0] * s.sdf_trunc) <= s.voxel_size)
    rim = np.abs(d - radius) < 2e-4
    inside = np.flatnonzero(near_surface & (d <= radius) & ~rim)
    assert len(changed) == count and count > 20
    assert set(inside) <= set(changed) <= set(np.flatnonzero(near_surface & ((d <= radius) | rim)))
    # Each contact voxel's friction: the ten samples, in order, through inference.bmm_update.
    beta = before["beta"][changed].astype(np.float64)
    beta[~beta.any(axis=1)] = smap.initial_beta
    state = (beta, *(np.broadcast_to(p, beta.shape).astype(np.float64) for p in smap.ng_prior))
    for x in samples:
        state = inference.bmm_update(*state, x)
    order = np.lexsort(before["voxels"][changed].T[::-1])  # the table's order
    np.testing.assert_array_equal(touched, before["voxels"][changed][order])
    for name, expect in zip(("ng_a", "ng_kappa", "ng_b", "ng_gamma"), state[1:]):
        np.testing.assert_allclose(after[name], expect[order], rtol=1e-4, err_msg=name)
    # The class: the drag is recorded on the cone's segment with its evidence (inference.touch).
    segments = load_map(map_path).segments
    cone = int(np.bincount(before["segment"][changed, 0].astype(np.int64)).argmax())
    assert segments.drag_segment.tolist() == [cone] and "segment" in out
    np.testing.assert_allclose(segments.drag_log_z[0], drag_log_evidence(samples, smap.touch_model))
    assert run("query", map_path, "--point", *point) == 0
    q = json.loads(capsys.readouterr().out)
    assert q["label"] == "hard_rubber" and q["friction_mean"] == pytest.approx(0.62, abs=0.05)
    assert run("export", map_path, "--out", tmp_path / "f.ply", "--color", "friction") == 0
    assert len(read_ply(tmp_path / "f.ply").vertices) == len(read_ply(processed / "mesh.ply").vertices)


def test_canonical_and_tum_give_the_same_mesh(cone_clean, tmp_path):
    tum = tmp_path / "tum"
    write_tum(read_sequence(cone_clean), tum)
    for name, src in (("a", cone_clean), ("b", tum)):
        assert run("process", src, "--out", tmp_path / name, "--segmenter", "none", "--no-render") == 0
    a, b = read_ply(tmp_path / "a" / "mesh.ply"), read_ply(tmp_path / "b" / "mesh.ply")
    assert len(a.vertices) == len(b.vertices)
    pa = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a.vertices.astype(np.float64)))
    pb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b.vertices.astype(np.float64)))
    chamfer = 0.5 * (np.mean(pa.compute_point_cloud_distance(pb)) + np.mean(pb.compute_point_cloud_distance(pa)))
    assert chamfer < 0.1 * 0.01


def test_scene_command_writes_a_readable_sequence(tmp_path):
    assert run("scene", "ice", "--out", tmp_path / "ice", "--frames", "3", "--width", "64", "--height", "48",
               "--no-noise") == 0
    seq = read_sequence(tmp_path / "ice")
    assert len(seq.frames) == 3 and seq.intrinsics.width == 64


def test_view_writes_a_png_without_display(processed, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    shot = tmp_path / "v.png"
    assert run("view", processed / "mesh.ply", "--screenshot", shot) == 0
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tracking_without_poses_on_noise_free_room(room_walk, tmp_path):
    """KinectFusion-style tracking (60 frames of the walk, 12 cm apart on average; the bench tracks 180): trajectory
    RMSE <= 2 cm against ground truth and label accuracy >= 95%."""
    seq = room_walk
    folder = tmp_path / "room"
    write_sequence(seq, folder)
    (folder / "poses.txt").unlink()
    frame, (u, v) = 49, (160, 150)
    probes = tmp_path / "probes.json"
    seen_id = int(seq.frames[frame].instances[v, u])  # the probe measures the friction of what it touches
    mu = next(o["friction"] for o in seq.instances if o["id"] == seen_id)
    probes.write_text(json.dumps([{"pixel": [u, v], "frame": frame, "friction": [mu, mu + 0.01]}]))
    out = tmp_path / "out"
    assert run("process", folder, "--out", out, "--segmenter", "labels", "--voxel-size", "0.02",
               "--depth-max", "6", "--no-render", "--checkpoint-every", "0", "--probes", probes) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tracked"] and summary["frames"]["used"] == 60
    rows = [l.split() for l in (out / "trajectory.txt").read_text().splitlines() if not l.startswith("#")]
    est_t = np.array([[float(x) for x in r[1:4]] for r in rows])
    gt = seq.poses
    # the tracked trajectory starts at the identity; express it in the ground truth's frame
    est_world = est_t @ gt[0][:3, :3].T + gt[0][:3, 3]
    rmse = float(np.sqrt(np.mean(np.sum((est_world - gt[:, :3, 3]) ** 2, axis=1))))
    assert rmse <= 0.02, rmse
    assert summary["label_accuracy"] >= 0.95
    # a pixel probe is placed with the tracked pose of its frame: it touches what that pixel saw
    probe = summary["probes"][0]
    assert probe["hit"]
    intr, z = seq.intrinsics, float(seq.frames[frame].depth[v, u])
    seen = gt[frame] @ np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z, 1.0])
    hit = gt[0] @ np.append(probe["point"], 1.0)
    assert np.linalg.norm(hit[:3] - seen[:3]) <= 0.05


def test_demo_touches_like_a_robot_and_corrects_the_board(tmp_path, capsys):
    """A few short drags per segment, chosen from the map: the wooden board that looks like stone is
    corrected, nothing vision got right is changed."""
    assert run("demo", "--scenes", "board", "--out", tmp_path) == 0
    out = capsys.readouterr().out
    assert "camouflaged objects corrected: 1/1" in out and "correctly seen objects kept: 3/3" in out
    report = json.loads((tmp_path / "demo.json").read_text())["board"]
    board = next(r for r in report["rows"] if r["camouflaged"])
    assert board["before"] < 0.1 and board["after"] >= 0.9 and board["drags"] >= 1
    assert 1 <= report["most_drags_on_a_segment"] <= 3  # the protocol: at most 3 drags per segment
    assert report["accuracy_after"] > report["accuracy_before"]
    assert (tmp_path / "board.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "bundles three.js r187" in (tmp_path / "board.html").read_text()[:2000]  # the web viewer of the map
    for name in ("board_vision.ply", "board_corrected.ply", "board_map.npz"):
        assert (tmp_path / name).stat().st_size > 0


# -- options given on the command line --------------------------------------------------------------------

def test_process_with_the_bundled_onnx_models_by_default(cone_small, tmp_path):
    out = tmp_path / "out"
    assert run("process", cone_small, "--out", out, "--no-render") == 0  # --segmenter onnx is the default
    summary = json.loads((out / "summary.json").read_text())
    assert summary["segmenter"] == "onnx" and summary["frames"]["used"] == 12
    mesh = read_ply(out / "mesh.ply")
    truth, _, dist = make_scene("cone", noise=False, frames=12, width=160, height=120).scene.closest(mesh.vertices)
    near = dist < 0.02
    assert np.mean(mesh.properties["label"][near] == truth[near]) >= 0.8  # the models' own labels, not fused truth
    assert len(summary["vertices"]["by_material"]) >= 3


def test_process_preset_paper_is_the_maps_preset(cone_small, tmp_path):
    for preset in ("paper", "default"):
        assert run("process", cone_small, "--out", tmp_path / preset, "--segmenter", "labels", "--no-render",
                   "--preset", preset) == 0
        assert json.loads((tmp_path / preset / "summary.json").read_text())["preset"] == preset
    paper, default = load_map(tmp_path / "paper" / "map.npz"), load_map(tmp_path / "default" / "map.npz")
    assert paper.preset.name == "paper" and paper.preset != default.preset
    assert not np.array_equal(voxel_table(paper)["beta"], voxel_table(default)["beta"])


def test_process_library_file_gives_the_maps_classes(cone_small, tmp_path):
    lib = LIB.to_dict()
    cork = dict(lib["materials"][0], name="cork", color=[190, 150, 100], aliases=["cork board"])
    lib["materials"].append(cork)
    path = tmp_path / "library.json"
    path.write_text(json.dumps(lib))
    assert run("process", cone_small, "--out", tmp_path / "out", "--segmenter", "labels", "--no-render",
               "--library", path) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["materials"] == LIB.names + ["cork"]
    assert load_map(tmp_path / "out" / "map.npz").library.names == LIB.names + ["cork"]


def test_process_intrinsics_and_format_options(cone_clean, tmp_path):
    tum = tmp_path / "tum"
    write_tum(read_sequence(cone_clean), tum)
    camera = tmp_path / "camera.json"
    (tum / "intrinsics.json").rename(camera)
    args = ("--segmenter", "none", "--no-render")
    assert run("process", tum, "--out", tmp_path / "a", "--format", "tum", "--intrinsics", camera, *args) == 0
    assert run("process", cone_clean, "--out", tmp_path / "b", *args) == 0
    a, b = read_ply(tmp_path / "a" / "mesh.ply"), read_ply(tmp_path / "b" / "mesh.ply")
    assert len(a.vertices) == len(b.vertices)
    notes = json.loads((tmp_path / "a" / "summary.json").read_text())["sequence"]["notes"]
    assert any(str(camera) in n for n in notes)
    shutil.copy(camera, tum / "intrinsics.json")  # now detected as TUM, and readable as TUM
    assert run("process", tum, "--out", tmp_path / "c", *args) == 0
    assert run("process", tum, "--out", tmp_path / "d", "--format", "canonical", *args) == 2  # not that layout
    assert not (tmp_path / "d").exists()
