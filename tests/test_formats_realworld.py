"""Real recordings (issue 13): the 7-Scenes / 3DMatch layout, TUM index files whose times do not increase or
whose files are absent, one bad frame (pose, size, label image) skipped instead of ending the read, and the
depth scale given by the user."""
from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from inference.errors import InputError
from scenes import (FrameError, Intrinsics, Sequence, detect_format, has_poses, make_scene, read_any, read_report,
                    read_sequence, write_sequence, write_sevenscenes, write_tum)
from scenes.formats.sevenscenes import KINECT_V1, read_sevenscenes
from scenes.formats.tum import read_tum

W, H = 80, 60
N = 4


@pytest.fixture(scope="module")
def scene() -> Sequence:
    """The noise-free cone, 4 frames at 80x60, rendered once and held in memory."""
    s = make_scene("cone", noise=False, frames=N, width=W, height=H)
    return replace(s, frames=list(s.frames))


@pytest.fixture(scope="module")
def canonical(scene: Sequence, tmp_path_factory) -> Path:
    return write_sequence(scene, tmp_path_factory.mktemp("canonical") / "cone")


@pytest.fixture(scope="module")
def tum(scene: Sequence, tmp_path_factory) -> Path:
    return write_tum(scene, tmp_path_factory.mktemp("tum") / "cone")


@pytest.fixture(scope="module")
def sevenscenes(scene: Sequence, tmp_path_factory) -> Path:
    return write_sevenscenes(scene, tmp_path_factory.mktemp("sevenscenes") / "seq-01")


def _matrix_lines(m: np.ndarray) -> str:
    return "".join(" ".join(f"{x:.12g}" for x in row) + "\n" for row in m)


@pytest.fixture(scope="module")
def redwood(scene: Sequence, tmp_path_factory) -> Path:
    """The Redwood layout: color/, depth/ (millimetres), trajectory.log, camera.json."""
    root = tmp_path_factory.mktemp("redwood") / "cone"
    for sub in ("color", "depth"):
        (root / sub).mkdir(parents=True)
    log = []
    for i, f in enumerate(scene.frames):
        _imwrite(root / "color" / f"{i:05d}.png", f.color[..., ::-1])
        _imwrite(root / "depth" / f"{i:05d}.png", np.rint(f.depth * 1000).astype(np.uint16))
        log.append(f"{i} {i} {i + 1}\n" + _matrix_lines(f.pose))
    (root / "trajectory.log").write_text("".join(log))
    intr = scene.intrinsics
    (root / "camera.json").write_text(json.dumps({"width": W, "height": H, "fx": intr.fx, "fy": intr.fy,
                                                  "cx": intr.cx, "cy": intr.cy}))
    return root


@pytest.fixture(scope="module")
def scannet(scene: Sequence, tmp_path_factory) -> Path:
    """A ScanNet export: color/N.jpg, depth/N.png, pose/N.txt, intrinsic/intrinsic_depth.txt."""
    root = tmp_path_factory.mktemp("scannet") / "scene0000_00"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    for i, f in enumerate(scene.frames):
        _imwrite(root / "color" / f"{i}.jpg", f.color[..., ::-1])
        _imwrite(root / "depth" / f"{i}.png", np.rint(f.depth * 1000).astype(np.uint16))
        (root / "pose" / f"{i}.txt").write_text(_matrix_lines(f.pose))
    K = np.eye(4)
    K[:3, :3] = scene.intrinsics.matrix()
    (root / "intrinsic" / "intrinsic_depth.txt").write_text(_matrix_lines(K))
    return root


def _imwrite(path: Path, image: np.ndarray) -> None:
    assert cv2.imwrite(str(path), image)


def _copy(folder: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(folder, tmp_path / folder.name))


def _data_lines(path: Path) -> tuple[list[str], list[int]]:
    """(all lines, indices of the data lines: not blank, not '#' comments)."""
    lines = path.read_text().splitlines()
    return lines, [i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")]


def _set_line(path: Path, k: int, text: str) -> None:
    """Replace the k-th data line."""
    lines, data = _data_lines(path)
    lines[data[k]] = text
    path.write_text("\n".join(lines) + "\n")


def _set_stamps(path: Path, stamps: list[str]) -> None:
    """Replace the timestamp of each data line, keeping its file."""
    lines, data = _data_lines(path)
    for i, t in zip(data, stamps):
        lines[i] = f"{t} {lines[i].split()[1]}"
    path.write_text("\n".join(lines) + "\n")


def _skipped(seq: Sequence) -> dict[str, str]:
    return {s.item: s.reason for s in read_report(seq).skipped}


# ------------------------------------------------------------------------------------ 7-Scenes / 3DMatch

def test_sevenscenes_round_trip_and_detection(sevenscenes: Path, scene: Sequence, tmp_path: Path) -> None:
    names = sorted(p.name for p in sevenscenes.iterdir())
    assert names == sorted(["camera-intrinsics.txt", *(f"frame-{i:06d}.{kind}" for i in range(N)
                                                       for kind in ("color.png", "depth.png", "pose.txt"))])
    assert cv2.imread(str(sevenscenes / "frame-000001.depth.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert detect_format(sevenscenes) == "sevenscenes"
    seq, fmt = read_any(sevenscenes)
    assert fmt == "sevenscenes" and seq.intrinsics == scene.intrinsics and seq.depth_scale == 1000
    assert has_poses(seq) and np.abs(seq.poses - scene.poses).max() <= 1e-12
    assert np.allclose(seq.timestamps, np.arange(N) / 30.0) and read_report(seq).skipped == ()
    assert any("camera-intrinsics.txt" in n for n in read_report(seq).notes)
    for a, b in zip(scene.frames, seq.frames):
        assert np.array_equal(a.color, b.color) and b.labels is None
        assert np.abs(a.depth - b.depth).max() <= 0.5 / 1000 + 1e-6
    dst = _copy(sevenscenes, tmp_path)
    write_sevenscenes(replace(scene, frames=scene.frames[:2]), dst)
    assert len(read_sevenscenes(dst).frames) == 2 and not (dst / "frame-000003.pose.txt").exists()


def test_sevenscenes_jpg_colour_and_no_depth_marker(sevenscenes: Path, scene: Sequence, tmp_path: Path) -> None:
    dst = _copy(sevenscenes, tmp_path)
    for i, f in enumerate(scene.frames):
        (dst / f"frame-{i:06d}.color.png").unlink()
        _imwrite(dst / f"frame-{i:06d}.color.jpg", f.color[..., ::-1])
    raw = cv2.imread(str(dst / "frame-000002.depth.png"), cv2.IMREAD_UNCHANGED)
    raw[:10] = 65535  # 7-Scenes' "no depth"
    _imwrite(dst / "frame-000002.depth.png", raw)
    seq = read_sevenscenes(dst)
    assert len(seq.frames) == N
    jpg = cv2.imread(str(dst / "frame-000001.color.jpg"))[..., ::-1]
    assert np.array_equal(seq.frames[1].color, jpg) and np.abs(jpg.astype(int) - scene.frames[1].color).mean() < 5
    depth = seq.frames[2].depth
    assert (depth[:10] == 0).all() and np.array_equal(depth[10:], raw[10:].astype(np.float32) / 1000)


def _blank_frames(root: Path, n: int, width: int, height: int) -> Path:
    """``n`` frames of black colour and 1 m depth, no pose files, no camera-intrinsics.txt."""
    root.mkdir(parents=True)
    for i in range(n):
        _imwrite(root / f"frame-{i:06d}.color.png", np.zeros((height, width, 3), np.uint8))
        _imwrite(root / f"frame-{i:06d}.depth.png", np.full((height, width), 1000, np.uint16))
    return root


def test_sevenscenes_without_intrinsics_is_the_kinect(tmp_path: Path) -> None:
    seq, fmt = read_any(_blank_frames(tmp_path / "chess" / "seq-01", 2, 640, 480))
    assert fmt == "sevenscenes" and seq.intrinsics == KINECT_V1 == Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
    assert any("Microsoft Research 7-Scenes" in n and "no camera-intrinsics.txt" in n for n in read_report(seq).notes)
    assert np.allclose(seq.frames[1].depth, 1.0)
    small = _blank_frames(tmp_path / "small", 2, W, H)
    with pytest.raises(InputError, match=f"is {W}x{H} but the intrinsics from the Kinect v1 camera"):
        read_any(small)


def test_sevenscenes_intrinsics_of_the_3dmatch_scene_folder(tmp_path: Path) -> None:
    """3DMatch keeps camera-intrinsics.txt in the scene folder above its seq-NN folders."""
    seq_dir = _blank_frames(tmp_path / "sun3d-home" / "seq-01", 2, W, H)
    (tmp_path / "sun3d-home" / "camera-intrinsics.txt").write_text("70 0 39.5\n0 71 29.5\n0 0 1\n")
    seq = read_sevenscenes(seq_dir)
    assert seq.intrinsics == Intrinsics(W, H, 70.0, 71.0, 39.5, 29.5)
    with pytest.raises(InputError, match=r"sun3d-home: no frame-NNNNNN.color.png .* they are in seq-01/"):
        read_any(tmp_path / "sun3d-home")


def test_sevenscenes_without_pose_files_has_unknown_poses(sevenscenes: Path, tmp_path: Path) -> None:
    dst = _copy(sevenscenes, tmp_path)
    for p in dst.glob("*.pose.txt"):
        p.unlink()
    seq = read_sevenscenes(dst)
    assert len(seq.frames) == N and not has_poses(seq) and np.isnan(seq.poses).all()
    assert any("poses unknown" in n for n in read_report(seq).notes)
    (dst / "frame-000002.color.png").unlink()
    assert _skipped(read_sevenscenes(dst)) == {"frame-000002.depth.png": "frame 2 has no colour image"}


# ------------------------------------------------------------------------------------------ TUM timestamps

def test_tum_interval_timestamps_are_refused_with_the_cause(tum: Path, tmp_path: Path) -> None:
    """A recorder wrote each frame's gap to the previous one instead of its time."""
    dst = _copy(tum, tmp_path)
    for index in ("rgb.txt", "depth.txt"):
        _set_stamps(dst / index, ["0.033", "0.034", "0.033", "0.034"])
    with pytest.raises(InputError) as e:
        read_tum(dst)
    text = str(e.value)
    assert text.startswith(f"{dst / 'rgb.txt'}: line 5: timestamp 0.033000 does not come after the 0.034000 of "
                           f"line 4"), text
    assert "per-frame intervals, not times" in text and "running sum" in text and "\n" not in text


def test_tum_shuffled_or_millisecond_timestamps_are_refused(tum: Path, tmp_path: Path) -> None:
    dst = _copy(tum, tmp_path)
    _set_stamps(dst / "rgb.txt", ["3.0", "2.0", "1.0", "4.0"])
    with pytest.raises(InputError, match="line 4: .*2 of 4 lines would have to be left out.*sort the lines by time"):
        read_tum(dst)
    _set_stamps(dst / "rgb.txt", ["1000", "1033", "1066", "1100"])
    with pytest.raises(InputError, match="median time between lines is 33 s; .* look like milliseconds"):
        read_tum(dst)


def test_tum_one_out_of_order_line_is_left_out(tum: Path, scene: Sequence, tmp_path: Path) -> None:
    dst = _copy(tum, tmp_path)
    _set_line(dst / "rgb.txt", 1, "9.000000 rgb/0.033333.png")  # one line's time is wrong
    seq = read_tum(dst)
    assert len(seq.frames) == N - 1 and np.abs(seq.poses - scene.poses[[0, 2, 3]]).max() <= 1e-6
    assert _skipped(seq) == {"rgb/0.033333.png": "rgb.txt line 4: timestamp 9.000000 is out of time order or "
                                                 "repeated",
                             "depth/0.033333.png": "no colour image within 0.02 s"}
    dst = _copy(tum, tmp_path / "repeated")
    lines = (dst / "depth.txt").read_text().splitlines()
    (dst / "depth.txt").write_text("\n".join(lines[:4] + lines[3:]) + "\n")  # a line written twice
    seq = read_tum(dst)
    assert len(seq.frames) == N
    assert [s.reason for s in read_report(seq).skipped] == ["depth.txt line 5: timestamp 0.033333 is out of time "
                                                            "order or repeated"]


# ------------------------------------------------------------------------------- index files, absent files

def test_tum_index_of_1000_lines_with_18_files_present(tmp_path: Path) -> None:
    root = tmp_path / "recording"
    for sub in ("rgb", "depth"):
        (root / sub).mkdir(parents=True)
    stamps = [f"{k / 30:.6f}" for k in range(1000)]
    present = sorted(range(0, 1000, 56))
    assert len(present) == 18
    for k in present:
        _imwrite(root / "rgb" / f"{stamps[k]}.png", np.zeros((H, W, 3), np.uint8))
        _imwrite(root / "depth" / f"{stamps[k]}.png", np.full((H, W), 5000, np.uint16))
    for sub in ("rgb", "depth"):
        (root / f"{sub}.txt").write_text("".join(f"{t} {sub}/{t}.png\n" for t in stamps))
    seq = read_tum(root, intrinsics=Intrinsics(W, H, 70.0, 70.0, 39.5, 29.5))
    assert len(seq.frames) == 18 and np.allclose(seq.timestamps, np.array(present) / 30, atol=1e-6)
    reasons = _skipped(seq)
    assert len(reasons) == 2 * 982 and reasons["rgb/0.033333.png"] == "missing (listed in rgb.txt line 2)"
    assert reasons["depth/33.300000.png"] == "missing (listed in depth.txt line 1000)"
    assert seq.frames[17].depth.shape == (H, W)
    for k in present:
        (root / "rgb" / f"{stamps[k]}.png").unlink()
    with pytest.raises(InputError, match=r"rgb.txt: none of the 1000 files it lists exists \(the first: "):
        read_tum(root)


# --------------------------------------------------------------------------------------------- bad poses

def _pose_file(root: Path, name: str, change: Callable[[np.ndarray], None]) -> None:
    T = np.loadtxt(root / name)
    change(T)
    (root / name).write_text(_matrix_lines(T))


def _log_row(root: Path, pose: int, row: int, text: str) -> None:
    lines = (root / "trajectory.log").read_text().splitlines()
    lines[5 * pose + 1 + row] = text
    (root / "trajectory.log").write_text("\n".join(lines) + "\n")


def _nan(T: np.ndarray) -> None:
    T[0, 3] = np.nan


def _reflect(T: np.ndarray) -> None:
    T[:3, 0] *= -1


BAD_POSES: dict[str, tuple[str, Callable[[Path], object], int, str, str]] = {
    # base, breaker, frame, skipped item, reason (after the file)
    "tum nan": ("tum", lambda f: _set_line(f / "groundtruth.txt", 1, "0.033333 nan 0 0 0 0 0 1"), 1,
                "rgb/0.033333.png", "groundtruth.txt: line 4: NaN or infinite value in the pose"),
    "tum non-unit quaternion": ("tum", lambda f: _set_line(f / "groundtruth.txt", 2, "0.066667 0 0 0 0 0 0.5 0.5"),
                                2, "rgb/0.066667.png", "groundtruth.txt: line 5: the quaternion has norm 0.707107"),
    "redwood nan": ("redwood", lambda f: _log_row(f, 1, 0, "nan 0 0 0"), 1, "color/00001.png",
                    "trajectory.log: pose 1 (line 6): NaN or infinite value in the pose"),
    "redwood inf": ("redwood", lambda f: _log_row(f, 2, 2, "0 0 1 inf"), 2, "color/00002.png",
                    "trajectory.log: pose 2 (line 11): NaN or infinite"),
    "redwood scaled rotation": ("redwood", lambda f: _log_row(f, 0, 0, "1.1 0 0 0"), 0, "color/00000.png",
                                "pose 0 (line 1): the rotation is not orthonormal"),
    "redwood bottom row": ("redwood", lambda f: _log_row(f, 3, 3, "0 0 1 1"), 3, "color/00003.png",
                           "pose 3 (line 16): the pose's bottom row is not 0 0 0 1"),
    "scannet nan": ("scannet", lambda f: _pose_file(f, "pose/1.txt", _nan), 1, "pose/1.txt",
                    "pose/1.txt: NaN or infinite value in the pose"),
    "scannet reflection": ("scannet", lambda f: _pose_file(f, "pose/2.txt", _reflect), 2, "pose/2.txt",
                           "pose/2.txt: the rotation is not orthonormal with determinant +1"),
    "sevenscenes nan": ("sevenscenes", lambda f: _pose_file(f, "frame-000001.pose.txt", _nan), 1,
                        "frame-000001.color.png", "frame-000001.pose.txt: NaN or infinite value in the pose"),
    "sevenscenes reflection": ("sevenscenes", lambda f: _pose_file(f, "frame-000003.pose.txt", _reflect), 3,
                               "frame-000003.color.png", "frame-000003.pose.txt: the rotation is not orthonormal"),
}


@pytest.mark.parametrize("case", sorted(BAD_POSES))
def test_one_bad_pose_leaves_out_that_frame(case: str, request: pytest.FixtureRequest, scene: Sequence,
                                            tmp_path: Path) -> None:
    base, breaker, frame, item, reason = BAD_POSES[case]
    dst = _copy(request.getfixturevalue(base), tmp_path)
    breaker(dst)
    seq, fmt = read_any(dst)
    others = [i for i in range(N) if i != frame]
    assert fmt == base and len(seq.frames) == N - 1 and has_poses(seq)
    assert np.abs(seq.poses - scene.poses[others]).max() <= 1e-6, "the other frames keep their poses"
    skipped = read_report(seq).skipped
    assert [s.item for s in skipped] == [item] and reason in skipped[0].reason, skipped
    assert np.abs(seq.frames[-1].depth - scene.frames[others[-1]].depth).max() <= 0.5 / 1000 + 1e-6


@pytest.mark.parametrize("line", ["0.033333 nan 2 3 0 0 0 1", "0.033333 1 2 3 0 0 0.5 0.5"])
def test_canonical_bad_pose_is_a_fault_that_keeps_frame_numbers(canonical: Path, scene: Sequence, line: str,
                                                                  tmp_path: Path) -> None:
    dst = _copy(canonical, tmp_path)
    _set_line(dst / "poses.txt", 1, line)
    seq = read_sequence(dst)
    assert len(seq.frames) == N and list(seq.frames.faults) == [1] and has_poses(seq)
    assert np.isnan(seq.poses[1]).all() and np.abs(seq.poses[[0, 2, 3]] - scene.poses[[0, 2, 3]]).max() <= 1e-8
    with pytest.raises(FrameError, match=f"^{dst / 'poses.txt'}: line 3: "):
        seq.frames[1]
    assert np.array_equal(seq.frames[2].color, scene.frames[2].color)
    assert "skipped when loaded: 1" in read_report(seq).notes[-1]


def test_the_pipeline_skips_a_faulty_frame(canonical: Path, tmp_path: Path) -> None:
    from fusion.pipeline import map_sequence

    dst = _copy(canonical, tmp_path)
    _set_line(dst / "poses.txt", 2, "0.066667 nan 2 3 0 0 0 1")
    run = map_sequence(dst, segmenter="none")
    assert not run.tracked and run.used == [0, 1, 3]
    assert run.skipped == [{"frame": 2, "reason": f"{dst / 'poses.txt'}: line 4: NaN or infinite value in the pose"}]


ALL_POSES_BAD: dict[str, tuple[Callable[[Path], object], str]] = {
    "canonical": (lambda f: [_set_line(f / "poses.txt", k, f"{k} nan 0 0 0 0 0 1") for k in range(N)],
                  "poses.txt: line 2: NaN or infinite value in the pose"),
    "tum": (lambda f: [_set_line(f / "groundtruth.txt", k, f"{k / 30:.6f} 0 0 0 0 0 0 2") for k in range(N)],
            "groundtruth.txt: line 3: the quaternion has norm 2, so the rotation is not orthonormal"),
    "redwood": (lambda f: [_log_row(f, k, 0, "nan 0 0 0") for k in range(N)],
                "trajectory.log: pose 0 (line 1): NaN or infinite value in the pose"),
    "scannet": (lambda f: [_pose_file(f, f"pose/{k}.txt", _nan) for k in range(N)],
                "pose/0.txt: NaN or infinite value in the pose"),
    "sevenscenes": (lambda f: [_pose_file(f, f"frame-{k:06d}.pose.txt", _reflect) for k in range(N)],
                    "frame-000000.pose.txt: the rotation is not orthonormal"),
}


@pytest.mark.parametrize("base", sorted(ALL_POSES_BAD))
def test_every_pose_bad_is_an_input_error(base: str, request: pytest.FixtureRequest, tmp_path: Path) -> None:
    breaker, message = ALL_POSES_BAD[base]
    dst = _copy(request.getfixturevalue(base), tmp_path)
    breaker(dst)
    with pytest.raises(InputError) as e:
        read_any(dst)
    text = str(e.value)
    assert message in text and "every one of the 4 poses is bad, so there is nothing to map" in text, text
    assert text.startswith(str(dst)) and "\n" not in text, text


# ---------------------------------------------------------------------------------- one image of another size

SMALL = np.zeros((H // 2, W // 2, 3), np.uint8)
ODD_SIZES: dict[str, tuple[str, int, str]] = {
    # image replaced by a half-size one, its frame, the skipped item
    "tum": ("rgb/0.066667.png", 2, "rgb/0.066667.png"),
    "redwood": ("depth/00001.png", 1, "color/00001.png"),
    "scannet": ("color/3.jpg", 3, "color/3.jpg"),
    "sevenscenes": ("frame-000000.depth.png", 0, "frame-000000.color.png"),
}


@pytest.mark.parametrize("base", sorted(ODD_SIZES))
def test_one_image_of_another_size_leaves_out_that_frame(base: str, request: pytest.FixtureRequest,
                                                         scene: Sequence, tmp_path: Path) -> None:
    image, frame, item = ODD_SIZES[base]
    dst = _copy(request.getfixturevalue(base), tmp_path)
    _imwrite(dst / image, SMALL[..., 0].astype(np.uint16) if "depth" in image else SMALL)
    seq = read_any(dst)[0]
    assert len(seq.frames) == N - 1 and (seq.intrinsics.width, seq.intrinsics.height) == (W, H)
    assert np.abs(seq.poses - np.delete(scene.poses, frame, axis=0)).max() <= 1e-6
    assert _skipped(seq) == {item: f"{dst / image}: is 40x30 but most images of the sequence are 80x60; this "
                                   f"frame is left out"}


def test_canonical_image_of_another_size_is_a_fault(canonical: Path, tmp_path: Path) -> None:
    dst = _copy(canonical, tmp_path)
    _imwrite(dst / "instances/000003.png", SMALL[..., 0].astype(np.uint16))
    seq = read_sequence(dst)
    assert len(seq.frames) == N and list(seq.frames.faults) == [3] and has_poses(seq)
    with pytest.raises(FrameError, match="instances/000003.png: is 40x30 but most images of the sequence are 80x60"):
        seq.frames[3]
    for i in range(N):  # most images of another size than intrinsics.json says: the folder is wrong
        _imwrite(dst / f"depth/{i:06d}.png", SMALL[..., 0].astype(np.uint16))
    with pytest.raises(InputError, match="depth: most images are 40x30 but intrinsics.json says 80x60"):
        read_sequence(dst)


# ---------------------------------------------------------------------------------- label and instance images

def test_bad_label_or_instance_image_is_a_frame_error(canonical: Path, tmp_path: Path) -> None:
    dst = _copy(canonical, tmp_path)
    _imwrite(dst / "labels/000001.png", np.full((H, W), 200, np.uint8))
    raw = (dst / "instances/000002.png").read_bytes()
    (dst / "instances/000002.png").write_bytes(raw[:60])  # header intact, pixels gone
    seq = read_sequence(dst)
    with pytest.raises(FrameError, match="labels/000001.png: label 200 is not an index into materials.json"):
        seq.frames[1]
    with pytest.raises(FrameError, match="instances/000002.png: cannot decode"):
        seq.frames[2]
    assert seq.frames[3].instances.dtype == np.uint16


def test_instance_image_that_decodes_wrongly_is_a_frame_error(canonical: Path, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """A header that says 16-bit grey over pixels that decode otherwise (a broken writer) skips the frame."""
    import scenes.formats.canonical as canonical_module

    dst = _copy(canonical, tmp_path)
    seq = read_sequence(dst)
    decode = canonical_module.decode_image
    monkeypatch.setattr(canonical_module, "decode_image",
                        lambda p: np.zeros((H, W, 3), np.uint8) if p.parent.name == "instances" else decode(p))
    with pytest.raises(FrameError, match=f"instances/000000.png: decoded as uint8 \\({H}, {W}, 3\\)"):
        seq.frames[0]


# ------------------------------------------------------------------------------------------------ depth scale

@pytest.mark.parametrize("base,default", [("canonical", 1000), ("tum", 5000), ("redwood", 1000), ("scannet", 1000),
                                          ("sevenscenes", 1000)])
def test_depth_scale_given_replaces_the_formats(base: str, default: float, request: pytest.FixtureRequest,
                                                scene: Sequence) -> None:
    folder = request.getfixturevalue(base)
    plain, _ = read_any(folder)
    seq, fmt = read_any(folder, depth_scale=2 * default)
    assert fmt == base and plain.depth_scale == default and seq.depth_scale == 2 * default
    assert np.allclose(seq.frames[1].depth * 2, plain.frames[1].depth)
    assert any(f"depth scale: {2 * default:g} units per metre as given, instead of {default:g}" in n
               for n in read_report(seq).notes)
    assert not any("depth scale" in n for n in read_report(plain).notes)
    for bad in (0, -5.0, float("nan"), "1000"):
        with pytest.raises(InputError, match="depth scale: must be a finite number > 0"):
            read_any(folder, depth_scale=bad)
