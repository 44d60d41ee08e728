"""The canonical sequence folder (issue 4): byte-identical writes, the round trip, and reader errors."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from inference.errors import InputError
from scenes import FrameError, make_scene, read_sequence, write_sequence
from scenes.formats.probes import parse_probes


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple:
    seq = make_scene("cone", frames=3, width=80, height=60, seed=7)
    folder = write_sequence(seq, tmp_path_factory.mktemp("seq") / "cone")
    return seq, folder


def _copy(folder: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(folder, dst)
    return dst


def test_layout_and_same_seed_same_bytes(written, tmp_path: Path) -> None:
    seq, folder = written
    names = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    assert names == sorted([*(f"{d}/{i:06d}.png" for d in ("color", "depth", "labels", "instances")
                              for i in range(3)),
                            "intrinsics.json", "poses.txt", "materials.json", "probes.json", "ground_truth.json"])
    again = write_sequence(make_scene("cone", frames=3, width=80, height=60, seed=7), tmp_path / "again")
    for n in names:
        assert (folder / n).read_bytes() == (again / n).read_bytes(), n
    other = write_sequence(make_scene("cone", frames=3, width=80, height=60, seed=8), tmp_path / "other")
    assert (folder / "depth/000001.png").read_bytes() != (other / "depth/000001.png").read_bytes()
    intr = json.loads((folder / "intrinsics.json").read_text())
    assert set(intr) == {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"} and intr["depth_scale"] == 1000
    depth = cv2.imread(str(folder / "depth/000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    color = cv2.imread(str(folder / "color/000000.png"))[..., ::-1]
    assert np.array_equal(color, seq.frames[0].color), "stored as RGB"
    assert not list(folder.rglob("*.tmp")), "no temporary files left behind"


def test_round_trip(written) -> None:
    seq, folder = written
    back = read_sequence(folder)
    assert back.intrinsics == seq.intrinsics and back.depth_scale == 1000
    assert back.materials == seq.materials and back.instances == seq.instances
    assert back.probes == seq.probes
    assert np.allclose(back.poses, seq.poses, atol=1e-8)
    assert np.allclose(back.timestamps, seq.timestamps, atol=1e-6)
    for a, b in zip(seq.frames, back.frames):
        assert np.array_equal(a.color, b.color)
        assert np.abs(a.depth - b.depth).max() <= 0.0005 + 1e-6
        assert np.array_equal(a.labels, b.labels) and np.array_equal(a.instances, b.instances)
        assert b.depth.dtype == np.float32 and b.instances.dtype == np.uint16


def test_rewrite_shorter_sequence_removes_stale_frames(written, tmp_path: Path) -> None:
    _, folder = written
    dst = _copy(folder, tmp_path)
    write_sequence(make_scene("ice", frames=2, width=80, height=60), dst)
    assert len(read_sequence(dst).frames) == 2


def _edit_json(path: Path, change) -> None:
    d = json.loads(path.read_text())
    change(d)
    path.write_text(json.dumps(d))


def _set(key, value):
    def change(d):
        d[key] = value
    return change


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


def _poses_line(folder: Path, line: str) -> None:
    p = folder / "poses.txt"
    lines = p.read_text().splitlines()
    lines[2] = line
    p.write_text("\n".join(lines) + "\n")


BREAKS = {
    "missing intrinsics": (lambda f: (f / "intrinsics.json").unlink(), "intrinsics.json: missing"),
    "intrinsics not json": (lambda f: (f / "intrinsics.json").write_text("{width: 3"), "not valid JSON"),
    "missing field": (lambda f: _edit_json(f / "intrinsics.json", lambda d: d.pop("fy")), "missing field 'fy'"),
    "bad width": (lambda f: _edit_json(f / "intrinsics.json", _set("width", "80")), "'width'"),
    "negative fx": (lambda f: _edit_json(f / "intrinsics.json", _set("fx", -5)), "'fx' must be > 0"),
    "zero depth scale": (lambda f: _edit_json(f / "intrinsics.json", _set("depth_scale", 0)), "depth_scale"),
    "size mismatch": (lambda f: _edit_json(f / "intrinsics.json", _set("width", 81)),
                      "intrinsics.json says 81x60"),
    "principal point outside": (lambda f: _edit_json(f / "intrinsics.json", _set("cy", 70.0)),
                                "principal point (cx, cy) = (39.5, 70) lies outside the 80x60 image"),
    "short pose line": (lambda f: _poses_line(f, "0.1 1 2 3 0 0 0"), "line 3: expected 8 numbers"),
    "word in pose": (lambda f: _poses_line(f, "0.1 x 2 3 0 0 0 1"), "line 3: not a number"),
    "extra pose": (lambda f: _append(f / "poses.txt", "9 0 0 0 0 0 0 1\n"), "3 images but"),
    "missing color image": (lambda f: (f / "color/000001.png").unlink(), "missing 000001.png"),
    "missing depth folder": (lambda f: shutil.rmtree(f / "depth"), "depth: missing"),
    "odd file": (lambda f: (f / "color/frame.jpg").write_bytes(b"x"), "frame.jpg: unexpected file"),
    "labels without materials": (lambda f: (f / "materials.json").unlink(), "need"),
    "bad materials": (lambda f: (f / "materials.json").write_text('["a", 3]'), "list of material names"),
    "bad probe": (lambda f: (f / "probes.json").write_text('[{"point": [0, 0], "friction": 0.5}]'),
                  "probe 0: 'point' must be a list of 3 numbers"),
    "bad ground truth": (lambda f: (f / "ground_truth.json").write_text("[]"), "'instances' list"),
}


@pytest.mark.parametrize("case", sorted(BREAKS))
def test_reader_rejects_bad_folders(written, tmp_path: Path, case: str) -> None:
    _, folder = written
    dst = _copy(folder, tmp_path)
    breaker, message = BREAKS[case]
    breaker(dst)
    with pytest.raises(InputError) as e:
        read_sequence(dst)
    assert message in str(e.value), str(e.value)
    assert str(dst) in str(e.value), "the message names the file"


FRAME_BREAKS = {
    "8-bit depth": (lambda f: cv2.imwrite(str(f / "depth/000002.png"), np.zeros((60, 80), np.uint8)), 2,
                    "depth images must be 16-bit"),
    "grey colour": (lambda f: cv2.imwrite(str(f / "color/000000.png"), np.zeros((60, 80), np.uint8)), 0,
                    "color images must be 8-bit RGB"),
    "not a png": (lambda f: (f / "instances/000001.png").write_bytes(b"GIF89a" + bytes(40)), 1, "not a PNG file"),
    "empty file": (lambda f: (f / "color/000002.png").write_bytes(b""), 2, "not a PNG file"),
}
"""One image that is not what its folder holds (a recording cut off mid-write leaves an empty file): (breaker,
frame, reason)."""


@pytest.mark.parametrize("case", sorted(FRAME_BREAKS))
def test_an_image_of_the_wrong_kind_leaves_only_its_frame_out(written, tmp_path: Path, case: str) -> None:
    _, folder = written
    dst = _copy(folder, tmp_path)
    breaker, frame, message = FRAME_BREAKS[case]
    breaker(dst)
    seq = read_sequence(dst)
    with pytest.raises(FrameError, match=message):
        seq.frames[frame]
    for i in set(range(len(seq.frames))) - {frame}:
        seq.frames[i]


def test_most_images_of_the_wrong_kind_fail_the_read(written, tmp_path: Path) -> None:
    """Not a bad frame but a folder of the wrong kind of image: one error naming the first."""
    _, folder = written
    dst = _copy(folder, tmp_path)
    for i in (1, 2):
        cv2.imwrite(str(dst / f"depth/00000{i}.png"), np.zeros((60, 80), np.uint8))
    with pytest.raises(InputError, match="depth/000001.png: .*depth images must be 16-bit"):
        read_sequence(dst)


def test_reader_rejects_at_frame_load(written, tmp_path: Path) -> None:
    _, folder = written
    dst = _copy(folder, tmp_path)
    raw = (dst / "depth/000001.png").read_bytes()
    (dst / "depth/000001.png").write_bytes(raw[:60])  # header intact, data truncated
    labels = cv2.imread(str(dst / "labels/000002.png"), cv2.IMREAD_UNCHANGED)
    labels[0, 0] = 200
    cv2.imwrite(str(dst / "labels/000002.png"), labels)
    seq = read_sequence(dst)
    seq.frames[0]
    with pytest.raises(FrameError, match="cannot decode"):
        seq.frames[1]
    with pytest.raises(FrameError, match="label 200"):
        seq.frames[2]
    with pytest.raises(InputError, match="no such directory"):
        read_sequence(dst / "nope")


def test_probe_forms() -> None:
    ok = parse_probes([{"point": [0, 0, 0], "friction": 0.5, "radius": 0.02},
                       {"ray": [0, 0, 1, 0, 0, -1], "friction": [0.4, 0.5]},
                       {"pixel": [10, 5], "frame": 1, "friction": 0.3}], "p.json", 2, 80, 60)
    assert ok[1]["friction"] == [0.4, 0.5] and ok[2]["frame"] == 1
    bad = [{"point": [0, 0, 0]}, {"point": [0, 0, 0], "ray": [0] * 6, "friction": 1},
           {"ray": [0, 0, 0, 0, 0, 0], "friction": 1}, {"pixel": [1, 1], "frame": 2, "friction": 1},
           {"pixel": [90, 1], "frame": 0, "friction": 1}, {"point": [0, 0, 0], "friction": -1},
           {"point": [0, 0, 0], "friction": []}, {"point": [0, 0, 0], "friction": 1, "radius": 0},
           {"point": [0, 0, 0], "friction": 1, "raduis": 1}, {"point": [0, 0, 0], "frame": 0, "friction": 1},
           {"point": [0, 0, 0], "friction": 1, "radius": 1e9}]
    for entry in bad:
        with pytest.raises(InputError, match="p.json: probe 0"):
            parse_probes([entry], "p.json", 2, 80, 60)


def test_canonical_folder_without_poses_reads_as_unposed(tmp_path):
    """No poses.txt: the frames are counted from color/ and their poses are unknown (the app tracks)."""
    from scenes import has_poses, make_scene, read_sequence, write_sequence

    write_sequence(make_scene("ice", noise=False, frames=3, width=40, height=30), tmp_path / "s")
    (tmp_path / "s" / "poses.txt").unlink()
    seq = read_sequence(tmp_path / "s")
    assert len(seq.frames) == 3 and not has_poses(seq)
    assert seq.frames[1].depth.shape == (30, 40)
