"""Readers of the TUM, Redwood and ScanNet layouts, the TUM writer, and format detection (issues 6 and 7)."""
from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from inference.errors import InputError
from scenes import Intrinsics, Sequence, make_scene, read_sequence, write_sequence
from scenes.formats.common import read_report
from scenes.formats.detect import detect_format, has_poses, read_any
from scenes.formats.files import FrameError
from scenes.formats.redwood import read_redwood
from scenes.formats.scannet import read_scannet
from scenes.formats.tum import TUM_CAMERAS, associate, interpolate_poses, read_tum, tum_camera, write_tum

W, H = 160, 120
SCANNET_NUMBERS = (0, 10, 20)
"""ScanNet exports keep every k-th frame under its original number."""


# ------------------------------------------------------------------------------------------ the layouts

@pytest.fixture(scope="module")
def scene() -> Sequence:
    """The noise-free cone, rendered once and held in memory."""
    s = make_scene("cone", noise=False, frames=3, width=W, height=H)
    return replace(s, frames=list(s.frames))


@pytest.fixture(scope="module")
def canonical(scene: Sequence, tmp_path_factory) -> Path:
    return write_sequence(scene, tmp_path_factory.mktemp("canonical") / "cone")


@pytest.fixture(scope="module")
def tum(canonical: Path, tmp_path_factory) -> Path:
    return write_tum(read_sequence(canonical), tmp_path_factory.mktemp("tum") / "cone")


def _write_redwood(seq: Sequence, root: Path, color_dir: str = "color", ext: str = ".png") -> Path:
    """The Redwood / Open3D layout, trajectory and camera written by Open3D itself."""
    for sub in (color_dir, "depth"):
        (root / sub).mkdir(parents=True)
    intr = seq.intrinsics
    camera = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    params = []
    for i, f in enumerate(seq.frames):
        cv2.imwrite(str(root / color_dir / f"{i:05d}{ext}"), f.color[..., ::-1])
        cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), np.rint(f.depth * 1000).astype(np.uint16))
        p = o3d.camera.PinholeCameraParameters()
        p.intrinsic, p.extrinsic = camera, np.linalg.inv(f.pose)
        params.append(p)
    trajectory = o3d.camera.PinholeCameraTrajectory()
    trajectory.parameters = params
    assert o3d.io.write_pinhole_camera_trajectory(str(root / "trajectory.log"), trajectory)
    assert o3d.io.write_pinhole_camera_intrinsic(str(root / "camera.json"), camera)
    return root


@pytest.fixture(scope="module")
def redwood(scene: Sequence, tmp_path_factory) -> Path:
    return _write_redwood(scene, tmp_path_factory.mktemp("redwood") / "cone")


def _camera_matrix(intr: Intrinsics, scale: float = 1.0) -> np.ndarray:
    K = np.eye(4)
    K[:3, :3] = intr.matrix()
    K[:2] *= scale
    return K


@pytest.fixture(scope="module")
def scannet(scene: Sequence, tmp_path_factory) -> Path:
    """A SensReader export: colour JPEGs at twice the depth size, numbered frames, and one frame more
    whose pose is ScanNet's invalid marker."""
    root = tmp_path_factory.mktemp("scannet") / "scene0000_00"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    frames = list(scene.frames)
    for n, f in [*zip(SCANNET_NUMBERS, frames), (30, frames[0])]:
        big = cv2.resize(f.color, (2 * W, 2 * H), interpolation=cv2.INTER_LINEAR)
        cv2.imwrite(str(root / "color" / f"{n}.jpg"), big[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(root / "depth" / f"{n}.png"), np.rint(f.depth * 1000).astype(np.uint16))
        np.savetxt(root / "pose" / f"{n}.txt", f.pose if n != 30 else np.full((4, 4), -np.inf))
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", _camera_matrix(scene.intrinsics))
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", _camera_matrix(scene.intrinsics, 2.0))
    return root


def _copy(folder: Path, tmp_path: Path, name: str | None = None) -> Path:
    return Path(shutil.copytree(folder, tmp_path / (name or folder.name)))


# --------------------------------------------------------------------------------------------- round trips

def test_tum_layout(tum: Path) -> None:
    names = sorted(p.name for p in tum.iterdir())
    assert names == ["depth", "depth.txt", "groundtruth.txt", "intrinsics.json", "rgb", "rgb.txt"]
    assert json.loads((tum / "intrinsics.json").read_text())["depth_scale"] == 5000
    entries = [l.split() for l in (tum / "rgb.txt").read_text().splitlines() if not l.startswith("#")]
    assert [e[1] for e in entries] == ["rgb/0.000000.png", "rgb/0.033333.png", "rgb/0.066667.png"]
    assert cv2.imread(str(tum / "depth/0.033333.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert not list(tum.rglob("*.tmp"))


def test_tum_gives_the_frames_of_canonical(canonical: Path, tum: Path, scene: Sequence) -> None:
    a, b = read_sequence(canonical), read_tum(tum)
    assert b.intrinsics == a.intrinsics and b.depth_scale == 5000 and has_poses(b)
    assert np.abs(b.poses - a.poses).max() <= 1e-6
    assert np.abs(b.timestamps - a.timestamps).max() <= 1e-6
    assert read_report(b).skipped == ()
    for i, (fa, fb, f0) in enumerate(zip(a.frames, b.frames, scene.frames)):
        assert np.array_equal(fa.color, fb.color)
        assert fb.depth.dtype == np.float32 and fb.labels is None and fb.instances is None
        assert np.abs(fa.depth - fb.depth).max() <= 0.5 / 5000 + 1e-6
        assert np.abs(f0.depth - fb.depth).max() <= 0.5 / 1000 + 1e-6
        assert np.array_equal(fb.pose, b.poses[i]) and fb.timestamp == b.timestamps[i]


def test_tum_rewrite_and_unknown_poses(tum: Path, tmp_path: Path) -> None:
    dst = _copy(tum, tmp_path)
    (dst / "groundtruth.txt").unlink()
    seq = read_tum(dst)
    assert not has_poses(seq) and np.isnan(seq.poses).all() and len(seq.frames) == 3
    assert np.isnan(seq.frames[1].pose).all() and seq.frames[1].color.shape == (H, W, 3)
    assert any("poses unknown" in n for n in read_report(seq).notes)
    shorter = Sequence(intrinsics=seq.intrinsics, frames=seq.frames[:2])
    write_tum(shorter, dst)
    assert sorted(p.name for p in (dst / "rgb").iterdir()) == ["0.000000.png", "0.033333.png"]
    assert not (dst / "groundtruth.txt").exists() and len(read_tum(dst).frames) == 2


def test_redwood_round_trip(redwood: Path, scene: Sequence) -> None:
    seq, fmt = read_any(redwood)
    assert fmt == "redwood" and seq.intrinsics == scene.intrinsics and seq.depth_scale == 1000
    assert np.abs(seq.poses - scene.poses).max() <= 1e-6
    assert np.allclose(seq.timestamps, np.arange(3) / 30.0)
    for a, b in zip(scene.frames, seq.frames):
        assert np.array_equal(a.color, b.color)
        assert np.abs(a.depth - b.depth).max() <= 0.5 / 1000 + 1e-6


def test_redwood_jpeg_image_folder_without_trajectory(scene: Sequence, tmp_path: Path) -> None:
    root = _write_redwood(scene, tmp_path / "living", color_dir="image", ext=".jpg")
    (root / "trajectory.log").unlink()
    seq = read_redwood(root)
    assert not has_poses(seq) and len(seq.frames) == 3
    assert np.abs(seq.frames[2].color.astype(int) - scene.frames[2].color).mean() < 3


def test_scannet_round_trip(scannet: Path, scene: Sequence) -> None:
    seq, fmt = read_any(scannet)
    assert fmt == "scannet" and len(seq.frames) == 3 and seq.depth_scale == 1000
    assert [(s.item, "invalid pose" in s.reason) for s in read_report(seq).skipped] == [("pose/30.txt", True)]
    assert np.allclose(seq.intrinsics.matrix(), scene.intrinsics.matrix()) and seq.intrinsics.width == W
    assert np.abs(seq.poses - scene.poses).max() <= 1e-9
    assert np.allclose(seq.timestamps, np.array(SCANNET_NUMBERS) / 30.0)
    for n, a, b in zip(SCANNET_NUMBERS, scene.frames, seq.frames):
        jpg = cv2.imread(str(scannet / "color" / f"{n}.jpg"))[..., ::-1]
        assert np.array_equal(b.color, cv2.resize(jpg, (W, H), interpolation=cv2.INTER_AREA))
        assert np.abs(b.color.astype(int) - a.color).mean() < 3
        assert np.abs(a.depth - b.depth).max() <= 0.5 / 1000 + 1e-6


# ------------------------------------------------------------------------------------- detection, matching

def test_detect_and_read_any(canonical: Path, tum: Path, redwood: Path, scannet: Path, tmp_path: Path) -> None:
    for folder, fmt in ((canonical, "canonical"), (tum, "tum"), (redwood, "redwood"), (scannet, "scannet")):
        assert detect_format(folder) == fmt
        seq, said = read_any(folder, format=fmt)
        assert said == fmt and len(seq.frames) == 3
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="unknown sequence layout; looked for intrinsics.json"):
        read_any(tmp_path)
    with pytest.raises(InputError, match="unknown format 'kitti'"):
        read_any(tum, format="kitti")
    with pytest.raises(InputError, match="has its own intrinsics"):
        read_any(canonical, intrinsics=TUM_CAMERAS["ros"])
    lost = _copy(canonical, tmp_path / "lost")
    (lost / "intrinsics.json").unlink()  # a canonical folder that lost its intrinsics is told so, not read as Redwood
    assert detect_format(lost) == "canonical"
    with pytest.raises(InputError, match="intrinsics.json: missing"):
        read_any(lost)


def _greedy(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """The TUM tools' association written plainly: all pairs within max_dt, closest first, each stamp once."""
    pairs = sorted((abs(a - b), i, j) for i, a in enumerate(t_a) for j, b in enumerate(t_b) if abs(a - b) <= max_dt)
    used_a, used_b, out = set(), set(), []
    for _, i, j in pairs:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j))
    return sorted(out)


def test_associate_pairs_closest_first() -> None:
    ia, ib = associate(np.array([0.0, 0.033, 0.066, 0.1, 0.2]), np.array([0.005, 0.03, 0.07, 0.15]), 0.02)
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [0, 1, 2]
    ia, ib = associate(np.array([0.0, 0.01]), np.array([0.006]), 0.02)
    assert ia.tolist() == [1] and ib.tolist() == [0], "one depth image serves one colour image"
    assert associate(np.array([0.0]), np.zeros(0), 0.02)[0].size == 0
    rng = np.random.default_rng(3)
    for offset in (0.0, 0.008, 0.016):  # depth stream offset from colour by up to half a frame
        t_a = np.sort(np.arange(200) / 30 + rng.normal(0, 0.003, 200))
        t_b = np.delete(np.sort(np.arange(200) / 30 + offset + rng.normal(0, 0.003, 200)), [5, 60, 61])
        ia, ib = associate(t_a, t_b, 0.02)
        assert list(zip(ia.tolist(), ib.tolist())) == _greedy(t_a, t_b, 0.02)


def test_interpolate_poses() -> None:
    def pose(deg: float, x: float) -> np.ndarray:
        T = np.eye(4)
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3] = x
        return T

    t_ref = np.array([0.0, 0.01, 0.02])
    poses, found = interpolate_poses(t_ref, np.stack([pose(0, 0), pose(10, 1), pose(20, 2)]),
                                     np.array([0.005, 0.02, 0.5, 0.031]), 0.02)
    assert found.tolist() == [True, True, False, True]
    assert np.allclose(poses[0], pose(5, 0.5)) and np.allclose(poses[1], pose(20, 2))
    assert np.allclose(poses[3], pose(20, 2)) and np.isnan(poses[2]).all()


def test_index_and_json_files_saved_by_a_windows_editor_read_the_same(tum: Path, tmp_path: Path) -> None:
    """A byte-order mark before the text and CRLF line ends, as Windows editors save them."""
    dst = _copy(tum, tmp_path)
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "intrinsics.json"):
        text = (dst / name).read_text()
        (dst / name).write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    clean, edited = read_tum(tum), read_tum(dst)
    assert len(edited.frames) == len(clean.frames) and np.array_equal(edited.poses, clean.poses)
    assert edited.intrinsics == clean.intrinsics


def test_tum_leaves_out_unmatched_frames(tum: Path, canonical: Path, tmp_path: Path) -> None:
    dst = _copy(tum, tmp_path)
    _drop_line(dst / "depth.txt", 1)
    _drop_line(dst / "groundtruth.txt", 2)
    seq = read_tum(dst)
    assert len(seq.frames) == 1 and np.abs(seq.poses[0] - read_sequence(canonical).poses[0]).max() <= 1e-6
    reasons = {s.item: s.reason for s in read_report(seq).skipped}
    assert reasons == {"rgb/0.033333.png": "no depth image within 0.02 s",
                       "rgb/0.066667.png": "no ground-truth pose within 0.02 s"}


def _tum_folder(root: Path, width: int, height: int) -> Path:
    """Two black frames in TUM layout, without intrinsics.json."""
    for sub in ("rgb", "depth"):
        (root / sub).mkdir(parents=True)
    for t in ("1.000000", "1.033333"):
        cv2.imwrite(str(root / "rgb" / f"{t}.png"), np.zeros((height, width, 3), np.uint8))
        cv2.imwrite(str(root / "depth" / f"{t}.png"), np.full((height, width), 5000, np.uint16))
    for sub in ("rgb", "depth"):
        (root / f"{sub}.txt").write_text(f"# {sub}\n1.000000 {sub}/1.000000.png\n1.033333 {sub}/1.033333.png\n")
    return root


def test_tum_intrinsics_by_name_file_or_argument(tmp_path: Path) -> None:
    assert tum_camera("rgbd_dataset_freiburg1_xyz") == "freiburg1" and tum_camera("fr3_office") == "freiburg3"
    assert tum_camera("fresh_kitchen") is None
    named = read_tum(_tum_folder(tmp_path / "rgbd_dataset_freiburg2_desk", 640, 480))
    assert named.intrinsics == TUM_CAMERAS["freiburg2"] and "freiburg2" in read_report(named).notes[-1]
    assert np.allclose(named.frames[0].depth, 1.0) and not has_poses(named)
    plain = _tum_folder(tmp_path / "mine", 640, 480)
    assert read_tum(plain).intrinsics == TUM_CAMERAS["ros"]
    mine = Intrinsics(640, 480, 600.0, 601.0, 320.0, 240.0)
    assert read_tum(plain, intrinsics=mine).intrinsics == mine
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"width": 640, "height": 480,
                                  "intrinsic_matrix": [600.0, 0, 0, 0, 601.0, 0, 320.0, 240.0, 1]}))
    seq, fmt = read_any(plain, intrinsics=camera)
    assert fmt == "tum" and seq.intrinsics == mine and seq.depth_scale == 5000
    small = _tum_folder(tmp_path / "rgbd_dataset_freiburg1_360", W, H)
    with pytest.raises(InputError, match=f"is {W}x{H} but the intrinsics from the TUM freiburg1 camera"):
        read_tum(small)


# ------------------------------------------------------------------------------------------ bad input

def _drop_line(path: Path, k: int) -> None:
    """Remove the k-th data line (comments not counted)."""
    lines = path.read_text().splitlines()
    data = [i for i, l in enumerate(lines) if l.strip() and not l.startswith("#")]
    del lines[data[k]]
    path.write_text("\n".join(lines) + "\n")


def _set_line(path: Path, k: int, text: str) -> None:
    """Replace the k-th data line (comments not counted)."""
    lines = path.read_text().splitlines()
    data = [i for i, l in enumerate(lines) if l.strip() and not l.startswith("#")]
    lines[data[k]] = text
    path.write_text("\n".join(lines) + "\n")


def _edit_json(path: Path, change: Callable[[dict], None]) -> None:
    d = json.loads(path.read_text())
    change(d)
    path.write_text(json.dumps(d))


def _set(key: str, value: object) -> Callable[[dict], None]:
    return lambda d: d.__setitem__(key, value)


def _set_matrix(index: int, value: float) -> Callable[[dict], None]:
    return lambda d: d["intrinsic_matrix"].__setitem__(index, value)


def _log_row(root: Path, pose: int, row: int, text: str) -> None:
    path = root / "trajectory.log"
    lines = path.read_text().splitlines()
    lines[5 * pose + 1 + row] = text
    path.write_text("\n".join(lines) + "\n")


def _scannet_intrinsic(root: Path, i: int, j: int, value: float) -> None:
    K = np.loadtxt(root / "intrinsic" / "intrinsic_depth.txt")
    K[i, j] = value
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", K)


def _imwrite(path: Path, image: np.ndarray) -> None:
    assert cv2.imwrite(str(path), image)


def _no_association(root: Path) -> None:
    """depth.txt keeps one entry, a second after every colour image."""
    (root / "depth.txt").write_text("9.0 depth/0.000000.png\n")


def _float_depth(root: Path) -> None:
    """The second frame's depth is a float32 TIFF."""
    _imwrite(root / "depth/f.tiff", np.ones((H, W), np.float32))
    _set_line(root / "depth.txt", 1, "0.033333 depth/f.tiff")


def _fewer_poses(root: Path) -> None:
    """trajectory.log keeps its first two poses."""
    path = root / "trajectory.log"
    path.write_text("\n".join(path.read_text().splitlines()[:10]) + "\n")


TUM_IMG = "0.033333.png"
BREAKS: dict[str, tuple[str, Callable[[Path], object], str]] = {
    # missing partners and counts
    "tum rgb without depth": ("tum", lambda f: (f / "depth.txt").unlink(), "depth.txt: missing"),
    "tum depth without rgb": ("tum", lambda f: (f / "rgb.txt").unlink(), "rgb.txt: missing"),
    "tum nothing associates": ("tum", _no_association, "no colour image has a depth image"),
    "redwood fewer depth": ("redwood", lambda f: (f / "depth/00001.png").unlink(), "2 depth images but"),
    "redwood depth without colour": ("redwood", lambda f: shutil.rmtree(f / "color"), "no colour folder"),
    "redwood colour without depth": ("redwood", lambda f: shutil.rmtree(f / "depth"), "depth: missing"),
    "redwood two colour folders": ("redwood", lambda f: (f / "image").mkdir(), "several colour folders"),
    "scannet colour without depth": ("scannet", lambda f: (f / "depth/10.png").unlink(),
                                     "frame 10 has no depth image"),
    "scannet depth without colour": ("scannet", lambda f: (f / "color/10.jpg").unlink(),
                                     "frame 10 has no colour image"),
    # image sizes and kinds
    "redwood depth size differs": ("redwood", lambda f: [_imwrite(p, np.zeros((60, 80), np.uint16))
                                                         for p in (f / "depth").iterdir()],
                                   "registered at the same size"),
    "redwood float depth file": ("redwood", lambda f: _imwrite(f / "depth/00003.tiff", np.ones((H, W), np.float32)),
                                 "depth/ must hold only .png images"),
    # poses
    "redwood bad log": ("redwood", lambda f: _log_row(f, 0, 0, "1 0 0"), "line 2: expected 4 numbers"),
    "redwood fewer poses": ("redwood", _fewer_poses, "2 poses but"),
    "redwood two logs": ("redwood", lambda f: shutil.copy(f / "trajectory.log", f / "other.log"),
                         "several .log trajectories"),
    "scannet fewer poses": ("scannet", lambda f: (f / "pose/20.txt").unlink(), "frame 20 has no pose"),
    "scannet all poses invalid": ("scannet", lambda f: [np.savetxt(f / "pose" / f"{n}.txt", np.full((4, 4), -np.inf))
                                                        for n in SCANNET_NUMBERS], "every pose is invalid"),
    # intrinsics
    "redwood intrinsics missing": ("redwood", lambda f: (f / "camera.json").unlink(), "intrinsics missing"),
    "redwood zero focal": ("redwood", lambda f: _edit_json(f / "camera.json", _set_matrix(0, 0.0)),
                           "focal lengths must be > 0"),
    "redwood principal point": ("redwood", lambda f: _edit_json(f / "camera.json", _set_matrix(7, -10.0)),
                                "principal point (cx, cy) = (79.5, -10) lies outside the 160x120 image"),
    "scannet intrinsics missing": ("scannet", lambda f: (f / "intrinsic/intrinsic_depth.txt").unlink(),
                                   "intrinsic_depth.txt: missing"),
    "scannet negative focal": ("scannet", lambda f: _scannet_intrinsic(f, 1, 1, -5.0), "focal lengths must be > 0"),
    "tum negative focal": ("tum", lambda f: _edit_json(f / "intrinsics.json", _set("fx", -1)),
                           "focal lengths must be > 0"),
    "tum principal point": ("tum", lambda f: _edit_json(f / "intrinsics.json", _set("cx", 500.0)),
                            "lies outside the 160x120 image"),
    "tum intrinsics field": ("tum", lambda f: _edit_json(f / "intrinsics.json", lambda d: d.pop("cy")),
                             "missing field 'cy'"),
    # index files
    "tum path outside": ("tum", lambda f: _set_line(f / "rgb.txt", 0, "0.000000 ../outside.png"),
                         "rgb.txt: line 3: '../outside.png' leads outside the sequence folder"),
    "tum absolute path": ("tum", lambda f: _set_line(f / "depth.txt", 2, "0.066667 /etc/hostname"),
                          "depth.txt: line 5: absolute path '/etc/hostname'"),
    "tum bad timestamp": ("tum", lambda f: _set_line(f / "rgb.txt", 1, "soon rgb/0.033333.png"),
                          "line 4: 'soon' is not a timestamp"),
    "tum three fields": ("tum", lambda f: _set_line(f / "rgb.txt", 1, "0.1 rgb/a b.png"), "expected 'timestamp path'"),
}


FRAME_BREAKS: dict[str, tuple[str, Callable[[Path], object], str]] = {
    "tum 8-bit depth": ("tum", lambda f: _imwrite(f / "depth" / TUM_IMG, np.zeros((H, W), np.uint8)),
                        "depth images must be 16-bit grey"),
    "redwood RGB depth": ("redwood", lambda f: _imwrite(f / "depth/00002.png", np.zeros((H, W, 3), np.uint8)),
                          "depth images must be 16-bit grey"),
    "tum float depth": ("tum", _float_depth, "depth images must be 16-bit grey PNG files"),
    "tum grey colour": ("tum", lambda f: _imwrite(f / "rgb" / TUM_IMG, np.zeros((H, W), np.uint8)),
                        "colour images must be 8-bit RGB"),
    "redwood not a png": ("redwood", lambda f: (f / "color/00001.png").write_bytes(b"GIF89a" + bytes(40)),
                          "not a PNG file"),
    "scannet not a jpeg": ("scannet", lambda f: (f / "color/0.jpg").write_bytes(b"hello"), "not a JPEG file"),
}
"""One image that is not what its folder holds: its frame is left out with the reason, the rest is read."""


@pytest.mark.parametrize("case", sorted(FRAME_BREAKS))
def test_an_image_of_the_wrong_kind_leaves_only_its_frame_out(case: str, request: pytest.FixtureRequest,
                                                               tmp_path: Path) -> None:
    base, breaker, message = FRAME_BREAKS[case]
    clean, _ = read_any(request.getfixturevalue(base))
    dst = _copy(request.getfixturevalue(base), tmp_path)
    breaker(dst)
    seq, _ = read_any(dst)
    reasons = [s.reason for s in read_report(seq).skipped][len(read_report(clean).skipped):]
    assert len(seq.frames) == len(clean.frames) - 1 and len(reasons) == 1 and message in reasons[0], reasons


def test_most_images_of_the_wrong_kind_fail_the_read(tum: Path, tmp_path: Path) -> None:
    """Not a bad frame but a folder of the wrong kind of image: one error line naming the first."""
    dst = _copy(tum, tmp_path)
    for p in sorted((dst / "depth").iterdir())[1:]:
        _imwrite(p, np.zeros((H, W), np.uint8))
    with pytest.raises(InputError, match="depth images must be 16-bit grey") as e:
        read_any(dst)
    assert str(e.value).startswith(str(dst)) and "\n" not in str(e.value)


@pytest.mark.parametrize("case", sorted(BREAKS))
def test_bad_input_raises_one_line(case: str, request: pytest.FixtureRequest, tmp_path: Path) -> None:
    base, breaker, message = BREAKS[case]
    dst = _copy(request.getfixturevalue(base), tmp_path)
    breaker(dst)
    with pytest.raises(InputError) as e:
        read_any(dst)
    text = str(e.value)
    assert message in text, text
    assert text.startswith(str(dst)) and "\n" not in text, "one line that starts with the file"


def test_missing_or_empty_folder(tmp_path: Path) -> None:
    for reader in (read_any, read_tum, read_redwood, read_scannet, detect_format):
        with pytest.raises(InputError, match="no such directory"):
            reader(tmp_path / "nope")
        with pytest.raises(InputError, match="empty folder"):
            reader(tmp_path)


@pytest.mark.parametrize("base,image", [("tum", "depth/0.033333.png"), ("redwood", "color/00001.png"),
                                        ("scannet", "depth/10.png"), ("scannet", "color/10.jpg")])
def test_truncated_image_is_a_frame_error(base: str, image: str, request: pytest.FixtureRequest,
                                          tmp_path: Path) -> None:
    dst = _copy(request.getfixturevalue(base), tmp_path)
    raw = (dst / image).read_bytes()
    (dst / image).write_bytes(raw[:len(raw) // 2])  # the header survives, so opening succeeds
    seq, _ = read_any(dst)
    assert seq.frames[0].depth.shape == (H, W)
    with pytest.raises(FrameError, match=f"{dst / image}: (cannot decode|truncated JPEG)"):
        seq.frames[1]
    assert seq.frames[2].color.shape == (H, W, 3)
