"""app.py end to end: process, probe, query, export, scene, view; readers agree; tracking without poses."""
import json
import shutil

import numpy as np
import open3d as o3d
import pytest

import app
from fusion import read_ply
from scenes import make_scene, read_sequence, write_sequence, write_tum


def run(*args: str) -> int:
    return app.main([str(a) for a in args])


@pytest.fixture(scope="module")
def processed(cone_clean, tmp_path_factory):
    out = tmp_path_factory.mktemp("processed") / "out"
    assert run("process", cone_clean, "--out", out, "--segmenter", "labels") == 0
    return out


def test_process_with_label_images_reaches_97_percent_label_accuracy(processed):
    summary = json.loads((processed / "summary.json").read_text())
    assert summary["label_accuracy"] >= 0.97
    assert summary["frames"] == {"total": 20, "used": 20, "skipped": []}
    assert summary["materials"][summary["materials"].index("hard_rubber")] == "hard_rubber"
    assert summary["vertices"]["by_material"]["hard_rubber"] > 0
    assert set(summary["timings_s"]) >= {"io", "segmentation", "fusion", "export"}


def test_process_writes_every_output(processed):
    for name in ("mesh.ply", "mesh_friction.ply", "map.npz", "summary.json", "render.png"):
        assert (processed / name).stat().st_size > 0
    assert not list(processed.glob("checkpoint*")) and not list(processed.glob(".*tmp*"))


def test_mesh_ply_carries_per_vertex_properties_readable_by_open3d(processed):
    mesh = read_ply(processed / "mesh.ply")
    assert {"label", "confidence", "friction_mean", "friction_std"} <= set(mesh.properties)
    o3 = o3d.io.read_triangle_mesh(str(processed / "mesh.ply"))
    assert len(o3.vertices) == len(mesh.vertices) and len(o3.triangles) == len(mesh.triangles)


def test_probe_query_export_round_trip(processed, tmp_path, capsys):
    map_path = tmp_path / "map.npz"
    shutil.copy(processed / "map.npz", map_path)
    point = [0.1, 0.05, 0.53]  # on the traffic cone
    assert run("query", map_path, "--point", *point) == 0
    before = json.loads(capsys.readouterr().out)
    samples = ["0.62", "0.60", "0.63", "0.61", "0.64", "0.62", "0.60", "0.61", "0.63", "0.62"]
    assert run("probe", map_path, "--friction", *samples, "--point", *point, "--radius", "0.04") == 0
    out = capsys.readouterr().out
    assert "hit" in out and "before" in out and "after" in out
    assert run("export", map_path, "--out", tmp_path / "f.ply", "--color", "friction") == 0
    assert read_ply(tmp_path / "f.ply").vertices.shape[0] > 0
    assert before["friction_mean"] is not None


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


def test_tracking_without_poses_on_noise_free_room(tmp_path):
    """KinectFusion-style tracking: trajectory RMSE <= 2 cm against ground truth and label accuracy >= 95%."""
    seq = make_scene("room", noise=False, frames=180, width=320, height=240)
    folder = tmp_path / "room"
    write_sequence(seq, folder)
    (folder / "poses.txt").unlink()
    frame, (u, v) = 150, (160, 150)
    probes = tmp_path / "probes.json"
    probes.write_text(json.dumps([{"pixel": [u, v], "frame": frame, "friction": [0.5, 0.52]}]))
    out = tmp_path / "out"
    assert run("process", folder, "--out", out, "--segmenter", "labels", "--voxel-size", "0.02",
               "--depth-max", "6", "--no-render", "--checkpoint-every", "0", "--probes", probes) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tracked"] and summary["frames"]["used"] == 180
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


def test_demo_corrects_the_ice_patch_and_draws_it(tmp_path, capsys):
    assert run("demo", "--scenes", "ice", "--out", tmp_path) == 0
    out = capsys.readouterr().out
    assert "camouflaged objects corrected: 1/1" in out
    report = json.loads((tmp_path / "demo.json").read_text())["ice"]
    patch = next(r for r in report["rows"] if r["camouflaged"])
    assert patch["vision"] == "flooring" and patch["after"] == "ice"
    assert report["accuracy_after"] > report["accuracy_before"]
    assert (tmp_path / "ice.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("ice_vision.ply", "ice_corrected.ply", "ice_map.npz"):
        assert (tmp_path / name).stat().st_size > 0
