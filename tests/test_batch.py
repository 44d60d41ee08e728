"""`app.py batch` without Ray, and which recordings a batch finds and what it names their folders (the Ray
engine itself: tests/test_batch_ray.py)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import app
from fusion.collection import find_recordings, unique_names
from helpers import voxel_table
from inference.errors import InputError
from scenes import make_scene, write_sequence

MAPPING = ["--segmenter", "none", "--voxel-size", "0.04", "--no-render"]


def test_without_ray_installed_the_batch_maps_one_after_another_says_so_and_matches_process(
        tmp_path, monkeypatch, capsys):
    for name in ("cone", "ice"):
        write_sequence(make_scene(name, frames=4, width=160, height=120), tmp_path / "col" / name)
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert app.main(["batch", str(tmp_path / "col"), "--out", str(tmp_path / "maps"), *MAPPING]) == 0
    said = capsys.readouterr().out
    assert "2 to map one after another in this process (Ray is not installed; pip install 'touchmap[cluster]'" in said
    batch = json.loads((tmp_path / "maps" / "batch.json").read_text())
    assert batch["engine"]["kind"] == "sequential" and batch["counts"] == {"done": 2, "failed": 0, "skipped": 0,
                                                                           "pending": 0}
    assert app.main(["process", str(tmp_path / "col" / "ice"), "--out", str(tmp_path / "ice"), *MAPPING]) == 0
    a, b = voxel_table(tmp_path / "ice" / "map.npz"), voxel_table(tmp_path / "maps" / "ice" / "map.npz")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert app.main(["batch", str(tmp_path / "col"), "--out", str(tmp_path / "m2"), "--ray", "10.0.0.1:6379"]) == 2
    assert "error: --ray 10.0.0.1:6379 needs Ray: pip install 'touchmap[cluster]'" in capsys.readouterr().err


def test_recordings_sharing_a_folder_name_are_told_apart_by_their_parents():
    paths = [Path("/d/chess/seq-01"), Path("/d/fire/seq-01"), Path("/d/fire/seq-02"), Path("/bags/run.bag")]
    assert unique_names(paths) == ["chess_seq-01", "fire_seq-01", "seq-02", "run"]
    with pytest.raises(InputError, match="given twice"):
        unique_names([Path("/a/x"), Path("/a/x")])


def test_a_collection_is_folders_of_recordings_list_files_or_recordings_each_once(tmp_path):
    for name in ("b", "a"):
        write_sequence(make_scene("cone", frames=1, width=32, height=24), tmp_path / "col" / name)
    (tmp_path / "col" / "notes.txt").write_text("not a recording")
    (tmp_path / "list.txt").write_text("# the same two, and one missing\ncol/a\n\ncol/b\n")
    got = find_recordings([tmp_path / "col", tmp_path / "list.txt"])
    assert [(r.name, r.path) for r in got] == [(n, str(tmp_path / "col" / n)) for n in ("a", "b")]
    (tmp_path / "list.txt").write_bytes(b"\xef\xbb\xbfcol/a\r\ncol/b\r\n")  # saved by a Windows editor
    assert [r.name for r in find_recordings([tmp_path / "list.txt"])] == ["a", "b"]
    (tmp_path / "list.txt").write_text("col/a\ncol/missing\n")
    with pytest.raises(InputError, match=r"col/missing: no such recording.*\(listed in .*list.txt\)"):
        find_recordings([tmp_path / "list.txt"])
