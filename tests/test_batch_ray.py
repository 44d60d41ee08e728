"""`app.py batch` on a local Ray instance of 2 workers: each recording's map is the one `process` gives, a
broken recording fails alone, a worker killed mid-map is retried and resumes from its checkpoint to the same
map, and a second run skips what is done. Ray is the optional extra `[cluster]`: `make test` installs it
(requirements-cluster.txt), so under CI a missing Ray fails; a plain pytest without it skips these."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI"):
    import ray
else:
    ray = pytest.importorskip("ray")

import app  # noqa: E402
from fusion.batch import run_batch  # noqa: E402
from fusion.collection import find_recordings  # noqa: E402
from fusion.recording import RecordingOptions  # noqa: E402
from helpers import canonical, voxel_table  # noqa: E402
from fusion import read_ply  # noqa: E402
from scenes import make_scene, write_sequence  # noqa: E402

MAPPING = ["--segmenter", "labels", "--voxel-size", "0.04", "--no-render"]
OPTIONS = RecordingOptions(segmenter="labels", voxel_size=0.04, render=False)
GOOD = ("cone", "board", "random:3")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One Ray instance for the module: two worker CPUs, as the acceptance asks, on this 2-core machine."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def collection(tmp_path_factory) -> Path:
    """A folder of recordings: three small good ones and one whose intrinsics.json is corrupt."""
    root = tmp_path_factory.mktemp("collection")
    for name in GOOD:
        write_sequence(make_scene(name, frames=6, width=160, height=120), root / name.replace(":", ""))
    shutil.copytree(root / "cone", root / "broken")
    (root / "broken" / "intrinsics.json").write_text("{")
    return root


def process(seq: Path, out: Path) -> Path:
    assert app.main(["process", str(seq), "--out", str(out), *MAPPING]) == 0
    return out


def assert_same_outputs(a: Path, b: Path) -> None:
    """map.npz's voxels array-exactly in block-coordinate order (Open3D's hash order varies from run to run)
    and its other arrays (segments, drags, cameras, metadata) exactly; the meshes as geometry and per-vertex
    values (so does the extraction order); summary.json but for its timings."""
    va, vb = voxel_table(a / "map.npz"), voxel_table(b / "map.npz")
    for k in va:
        np.testing.assert_array_equal(va[k], vb[k], err_msg=k)
    with np.load(a / "map.npz") as za, np.load(b / "map.npz") as zb:
        assert sorted(za.files) == sorted(zb.files)
        for k in (k for k in za.files if k in ("cameras", "meta") or k.startswith(("seg_", "drag_"))):
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
    for mesh in ("mesh.ply", "mesh_friction.ply"):
        for x, y in zip(canonical(read_ply(a / mesh)), canonical(read_ply(b / mesh))):
            if isinstance(x, dict):
                for k in x:
                    np.testing.assert_array_equal(x[k], y[k], err_msg=k)
            else:
                np.testing.assert_array_equal(x, y)
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    for s in (sa, sb):
        del s["timings_s"], s["fps"]
    assert sa == sb


def entries(out: Path) -> dict[str, dict]:
    return {e["name"]: e for e in json.loads((out / "batch.json").read_text())["recordings"]}


@pytest.fixture(scope="module")
def batch_out(collection, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("batch") / "maps"
    assert app.main(["batch", str(collection), "--out", str(out), *MAPPING]) == 1  # one recording failed
    return out


def test_each_map_is_the_one_process_gives_and_the_broken_recording_fails_alone(batch_out, collection, tmp_path):
    got = entries(batch_out)
    assert {n: e["status"] for n, e in got.items()} == {"broken": "failed", "board": "done", "cone": "done",
                                                        "random3": "done"}
    assert got["broken"]["error"].startswith(f"{collection / 'broken' / 'intrinsics.json'}: not valid JSON")
    assert not (batch_out / "broken").exists()  # nothing half-written
    for name in ("cone", "board", "random3"):
        assert got[name]["frames_used"] == 6 and got[name]["frames_skipped"] == 0 and got[name]["fps"] > 0
        assert_same_outputs(process(collection / name, tmp_path / name), batch_out / name)
        assert {p.name for p in (batch_out / name).iterdir()} == {"mesh.ply", "mesh_friction.ply", "map.npz",
                                                                   "summary.json"}


def test_a_second_run_skips_the_finished_recordings_and_redo_maps_them_again(batch_out, collection, capsys):
    stamps = {n: (batch_out / n / "map.npz").stat().st_mtime_ns for n in ("cone", "board", "random3")}
    assert app.main(["batch", str(collection), "--out", str(batch_out), *MAPPING]) == 1
    got = entries(batch_out)
    assert {n: e["status"] for n, e in got.items()} == {"broken": "failed", "board": "skipped", "cone": "skipped",
                                                        "random3": "skipped"}
    assert got["cone"]["frames_used"] == 6
    assert stamps == {n: (batch_out / n / "map.npz").stat().st_mtime_ns for n in stamps}
    assert "3 done before (--redo maps them again), 1 to map" in capsys.readouterr().out
    listed = batch_out.parent / "list.txt"
    listed.write_text(f"# one recording, by its path\n{collection / 'cone'}\n")
    assert app.main(["batch", str(listed), "--out", str(batch_out), *MAPPING, "--redo"]) == 0
    assert entries(batch_out)["cone"]["status"] == "done"
    assert (batch_out / "cone" / "map.npz").stat().st_mtime_ns != stamps["cone"]


def checkpoint_frame(folder: Path) -> int:
    try:
        return json.loads((folder / "checkpoint.json").read_text())["next_frame"]
    except (OSError, ValueError, KeyError):
        return -1


def test_a_worker_killed_mid_map_is_retried_and_resumes_from_its_checkpoint_to_the_same_map(tmp_path):
    seq = tmp_path / "long"
    write_sequence(make_scene("board", frames=24, width=160, height=120), seq)
    reference = process(seq, tmp_path / "reference")
    out = tmp_path / "maps"
    options = RecordingOptions(segmenter="labels", voxel_size=0.04, render=False, checkpoint_every=1)
    result: dict = {}
    runner = threading.Thread(target=lambda: result.update(run_batch(find_recordings([seq]), out, options,
                                                                      log=lambda _: None)))
    runner.start()
    log, deadline, pid = out / "logs" / "long.log", time.time() + 90, None
    while time.time() < deadline and checkpoint_frame(out / "long") < 4:
        time.sleep(0.005)
    m = re.search(r"^attempt 1 on .*, pid (\d+)$", log.read_text(), re.M)
    assert m and not (out / "long" / "map.npz").exists(), "the map ended before its worker could be killed"
    killed_at = checkpoint_frame(out / "long")
    os.kill(int(m.group(1)), signal.SIGKILL)
    runner.join(120)
    entry = result["recordings"][0]
    assert entry["status"] == "done" and entry["attempts"] == 2
    assert entry["resumed_from"] >= killed_at >= 4 and entry["pid"] != int(m.group(1))
    assert f"resuming at frame {entry['resumed_from']}" in log.read_text()
    a, b = voxel_table(reference / "map.npz"), voxel_table(out / "long" / "map.npz")
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert {p.name for p in (out / "long").iterdir()} == {"mesh.ply", "mesh_friction.ply", "map.npz", "summary.json"}
