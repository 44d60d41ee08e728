"""Interrupted runs: SIGKILL at random points, --resume, and the map equals an uninterrupted run's; a kill
during a save leaves the previous map loadable."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest


from fusion import load_map, read_ply, save_map
from helpers import voxel_table
from scenes import make_scene, write_sequence

ROOT = Path(__file__).resolve().parents[1]


def app_cmd(*args) -> list[str]:
    return [sys.executable, str(ROOT / "app.py"), *map(str, args)]


@pytest.fixture(scope="module")
def reference(cone_small, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "out"
    subprocess.run(app_cmd("process", cone_small, "--out", out, "--segmenter", "labels", "--no-render",
                           "--checkpoint-every", "0"), check=True, capture_output=True, cwd=ROOT)
    return out / "map.npz"


def checkpoint_frame(out: Path) -> int:
    try:
        return json.loads((out / "checkpoint.json").read_text())["next_frame"]
    except (OSError, ValueError, KeyError):
        return -1


def kill_mid_run(args: tuple, out: Path, rng: np.random.Generator) -> None:
    """Start ``app.py *args``, wait until its checkpoint has passed a random frame, wait a random moment more
    and SIGKILL it; the run must still have been going (no map written yet)."""
    target = int(rng.integers(3, 8))
    proc = subprocess.Popen(app_cmd(*args), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while checkpoint_frame(out) < target and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    time.sleep(float(rng.uniform(0.0, 0.05)))
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "map.npz").exists() and checkpoint_frame(out) >= target


def resume(args: tuple, out: Path) -> None:
    r = subprocess.run(app_cmd(*args, "--resume"), cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "resuming at frame" in r.stdout


OUTPUTS = {"mesh.ply", "mesh_friction.ply", "map.npz", "summary.json"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sigkill_mid_run_then_resume_gives_the_same_map(seed, cone_small, reference, tmp_path):
    out = tmp_path / "out"
    args = ("process", cone_small, "--out", out, "--segmenter", "labels", "--no-render", "--checkpoint-every", "2")
    kill_mid_run(args, out, np.random.default_rng(seed))
    resume(args, out)
    a, b = voxel_table(reference), voxel_table(out / "map.npz")
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert {p.name for p in out.iterdir()} == OUTPUTS  # no checkpoint and no temporary file left, dot-files too


def test_sigkill_then_resume_without_poses_tracks_on_to_the_same_trajectory_and_surface(tmp_path):
    """Tracking is not bit-reproducible (Open3D's odometry sums in parallel: the same frame twice differs by
    about 1e-7 m), so two uninterrupted runs already differ a little: the resumed run must agree with an
    uninterrupted one as closely as two uninterrupted runs do here (within 1 mm, under a tenth of a voxel)."""
    seq = tmp_path / "seq"
    write_sequence(make_scene("cone", noise=False, frames=30, width=320, height=240), seq)
    (seq / "poses.txt").unlink()
    base = ("process", seq, "--segmenter", "labels", "--no-render", "--voxel-size", "0.02")
    subprocess.run(app_cmd(*base, "--out", tmp_path / "ref", "--checkpoint-every", "0"), check=True,
                   capture_output=True, cwd=ROOT)
    out = tmp_path / "out"
    args = (*base, "--out", out, "--checkpoint-every", "1")  # tracked: rounded up to the model view's refresh
    kill_mid_run(args, out, np.random.default_rng(5))
    resume(args, out)
    a, b = (np.loadtxt(d / "trajectory.txt") for d in (tmp_path / "ref", out))
    assert a.shape == b.shape == (30, 8)
    assert np.abs(a[:, 1:4] - b[:, 1:4]).max() < 1e-3
    ma, mb = read_ply(tmp_path / "ref" / "mesh.ply"), read_ply(out / "mesh.ply")
    assert abs(len(ma.vertices) - len(mb.vertices)) <= 0.01 * len(ma.vertices)
    pa, pb = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(m.vertices.astype(np.float64))) for m in (ma, mb))
    assert np.mean(pa.compute_point_cloud_distance(pb)) < 0.002 and np.mean(pb.compute_point_cloud_distance(pa)) < 0.002
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tracked"] and summary["frames"]["used"] == 30
    assert {p.name for p in out.iterdir()} == OUTPUTS | {"trajectory.txt"}


def test_kill_during_save_leaves_the_previous_map_loadable(reference, tmp_path):
    target = tmp_path / "map.npz"
    target.write_bytes(reference.read_bytes())
    loop = ("import sys; from fusion import load_map, save_map\n"
            "m = load_map(sys.argv[1])\n"
            "while True: save_map(m, sys.argv[2])\n")
    for delay in (0.3, 0.7, 1.1, 1.6):
        proc = subprocess.Popen([sys.executable, "-c", loop, str(reference), str(target)], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay + 1.5)  # past the imports, into the save loop
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        load_map(target)
    # A kill mid-save leaves a temporary file (nothing catches SIGKILL); the next save of the map removes it.
    save_map(load_map(target), target)
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]


def test_resume_without_a_checkpoint_says_there_is_none(cone_small, tmp_path, capsys):
    """--resume into a folder no run wrote: one error line that says so (it used to call the missing file
    "not a checkpoint written by this program"), and nothing is written."""
    import app

    out = tmp_path / "fresh"
    assert app.main(["process", str(cone_small), "--out", str(out), "--segmenter", "none", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {out / 'checkpoint.json'}: no checkpoint to resume from (run without --resume)"], err
    assert not out.exists()
