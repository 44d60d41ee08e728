"""Bad input gets one `error: ...` line, exit status 2, no traceback, and no output appears or changes."""
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import app
from fusion import save_map

ROOT = Path(__file__).resolve().parents[1]


def snapshot(folder: Path) -> dict:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def expect_error(capsys, args, watch: Path, contains: str) -> str:
    before = snapshot(watch)
    rc = app.main([str(a) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert contains.lower() in err[0].lower(), err[0]
    assert snapshot(watch) == before
    return err[0]


@pytest.fixture
def seq(cone_small, tmp_path) -> Path:
    folder = tmp_path / "seq"
    shutil.copytree(cone_small, folder)
    return folder


def process(seq: Path, out: Path, *extra) -> list:
    return ["process", seq, "--out", out, "--segmenter", "labels", "--no-render", *extra]


def _write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data))


def _set_intrinsics(seq: Path, **changes) -> None:
    d = json.loads((seq / "intrinsics.json").read_text())
    d.update(changes)
    _write_json(seq / "intrinsics.json", d)


def _pose_lines(seq: Path) -> list[str]:
    return (seq / "poses.txt").read_text().splitlines()


CASES = {
    "missing folder": (lambda s: shutil.rmtree(s), "no such"),
    "empty folder": (lambda s: [shutil.rmtree(s), s.mkdir()], "empty"),
    "unknown format": (lambda s: [shutil.rmtree(s), s.mkdir(), (s / "notes.txt").write_text("hi")], "unknown sequence layout"),
    "color without depth": (lambda s: shutil.rmtree(s / "depth"), "depth"),
    "depth without color": (lambda s: shutil.rmtree(s / "color"), "color"),
    "depth images 8-bit": (lambda s: [cv2.imwrite(str(p), np.zeros((120, 160), np.uint8))
                                      for p in (s / "depth").iterdir()], "8-bit"),
    "colour images as depth": (lambda s: [cv2.imwrite(str(p), np.zeros((120, 160, 3), np.uint16))
                                          for p in sorted((s / "depth").iterdir())[1:]], "depth"),
    "not images": (lambda s: [p.write_text("hello") for p in (s / "color").iterdir()], "png"),
    "every pose NaN": (lambda s: (s / "poses.txt").write_text("\n".join(
        " ".join(l.split()[:4] + ["nan"] + l.split()[5:]) for l in _pose_lines(s))), "every one of"),
    "fewer poses than frames": (lambda s: (s / "poses.txt").write_text("\n".join(_pose_lines(s)[:-2])), "poses"),
    "intrinsics missing": (lambda s: (s / "intrinsics.json").unlink(), "intrinsics"),
    "zero focal length": (lambda s: _set_intrinsics(s, fx=0), "focal"),
    "negative focal length": (lambda s: _set_intrinsics(s, fy=-5), "focal"),
    "principal point outside": (lambda s: _set_intrinsics(s, cx=500.0), "principal point"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_sequence_gets_one_error_line_and_writes_nothing(case, seq, tmp_path, capsys):
    mutate, contains = CASES[case]
    mutate(seq)
    out = tmp_path / "out"
    expect_error(capsys, process(seq, out), tmp_path / "out", contains)
    assert not out.exists()


def test_every_frame_without_valid_depth_is_an_error(seq, tmp_path, capsys):
    for p in (seq / "depth").iterdir():
        cv2.imwrite(str(p), np.full((120, 160), 65535 if p.stem.endswith(("1", "3")) else 0, np.uint16))
    expect_error(capsys, process(seq, tmp_path / "out"), tmp_path / "out", "no frame")


def test_bad_frames_are_skipped_and_counted(seq, tmp_path):
    cv2.imwrite(str(seq / "depth" / "000004.png"), np.zeros((120, 160), np.uint16))
    data = (seq / "color" / "000007.png").read_bytes()
    (seq / "color" / "000007.png").write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    assert app.main([str(a) for a in process(seq, out)]) == 0
    skipped = json.loads((out / "summary.json").read_text())["frames"]["skipped"]
    assert [s["frame"] for s in skipped] == [4, 7]
    assert "depth" in skipped[0]["reason"] and "000007.png" in skipped[1]["reason"]


def test_a_probe_placed_by_a_skipped_frame_is_left_out_and_the_others_applied(seq, tmp_path, capsys):
    """A pixel probe needs its frame's pose; when that frame is skipped the probe goes with it (reported, with
    the frame's reason, and warned of), and the run and its other probes go on."""
    (seq / "color" / "000004.png").write_bytes(b"")  # a recording cut off mid-write
    probes = tmp_path / "probes.json"
    _write_json(probes, [{"pixel": [80, 60], "frame": 3, "friction": [0.6] * 5},
                         {"pixel": [80, 60], "frame": 4, "friction": [0.6] * 5}])
    out = tmp_path / "out"
    assert app.main([str(a) for a in process(seq, out, "--probes", probes)]) == 0
    reports = json.loads((out / "summary.json").read_text())["probes"]
    assert [r["hit"] for r in reports] == [True, False] and reports[1]["samples"] == 5
    assert "frame 4" in reports[1]["reason"] and "000004.png" in reports[1]["reason"]
    assert "the probe is left out" in capsys.readouterr().err


ONE_FRAME_CASES = {
    "an image of another size": (lambda s: cv2.imwrite(str(s / "color" / "000003.png"),
                                                       np.zeros((60, 80, 3), np.uint8)), 3, "80x60"),
    "a NaN pose": (lambda s: (s / "poses.txt").write_text("\n".join(
        l if i != 2 else " ".join(l.split()[:4] + ["nan"] + l.split()[5:]) for i, l in enumerate(_pose_lines(s)))),
        1, "nan"),  # poses.txt's line 2 (after its header) is frame 1
    "a pose that is not a rotation": (lambda s: (s / "poses.txt").write_text("\n".join(
        l if i != 2 else " ".join(l.split()[:4] + ["0.9", "0.9", "0.9", "0.9"]) for i, l in
        enumerate(_pose_lines(s)))), 1, "quaternion"),
    "an 8-bit depth image": (lambda s: cv2.imwrite(str(s / "depth" / "000002.png"), np.zeros((120, 160), np.uint8)),
                             2, "8-bit"),
    "a colour image as depth": (lambda s: cv2.imwrite(str(s / "depth" / "000002.png"),
                                                      np.zeros((120, 160, 3), np.uint16)), 2, "depth images must"),
    "a file that is not an image": (lambda s: (s / "color" / "000001.png").write_text("hello"), 1, "not a png"),
    "an empty file, cut off mid-write": (lambda s: (s / "color" / "000004.png").write_bytes(b""), 4, "not a png"),
    "a label index outside the library": (lambda s: cv2.imwrite(str(s / "labels" / "000005.png"),
                                                                np.full((120, 160), 200, np.uint8)), 5, "not an index"),
}


@pytest.mark.parametrize("case", list(ONE_FRAME_CASES))
def test_a_fault_of_one_frame_skips_that_frame_with_its_reason(case, seq, tmp_path):
    """Issue 13 item 5: a fault confined to one frame skips it; the others are mapped."""
    damage, frame, contains = ONE_FRAME_CASES[case]
    damage(seq)
    out = tmp_path / "out"
    assert app.main([str(a) for a in process(seq, out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    skipped = summary["frames"]["skipped"]
    assert [s["frame"] for s in skipped] == [frame]
    assert contains in skipped[0]["reason"].lower()
    assert summary["frames"]["used"] == summary["frames"]["total"] - 1


def test_index_path_leading_outside_the_sequence(cone_small, tmp_path, capsys):
    from scenes import read_sequence, write_tum

    tum = tmp_path / "tum"
    write_tum(read_sequence(cone_small), tum)
    lines = (tum / "rgb.txt").read_text().splitlines()
    lines[-1] = lines[-1].split()[0] + " ../../etc/passwd"
    (tum / "rgb.txt").write_text("\n".join(lines) + "\n")
    expect_error(capsys, process(tum, tmp_path / "out"), tmp_path / "out", "outside")


@pytest.fixture(scope="module")
def mapped(cone_small, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("mapped") / "out"
    assert app.main([str(a) for a in process(cone_small, out)]) == 0
    return out


PROBE_CASES = {
    "NaN friction": (["--friction", "nan", "--point", "0", "0", "0"], "finite"),
    "negative friction": (["--friction", "-0.2", "--point", "0", "0", "0"], "between 0 and 3"),
    "absurd friction": (["--friction", "4.5", "--point", "0", "0", "0"], "between 0 and 3"),
    "zero-length ray": (["--friction", "0.5", "--ray", "0", "0", "1", "0", "0", "0"], "zero"),
    "point far from any surface": (["--friction", "0.5", "--point", "9", "9", "9"], "no surface"),
    "pixel without sequence": (["--friction", "0.5", "--pixel", "3", "3"], "--seq"),
}


@pytest.mark.parametrize("case", list(PROBE_CASES))
def test_bad_probe_gets_one_error_line_and_leaves_the_map(case, mapped, tmp_path, capsys):
    args, contains = PROBE_CASES[case]
    m = tmp_path / "map.npz"
    shutil.copy(mapped / "map.npz", m)
    expect_error(capsys, ["probe", m, *args], tmp_path, contains)


def test_pixel_probe_with_a_sequence_without_poses(mapped, cone_small, tmp_path, capsys):
    seq = tmp_path / "unposed"
    shutil.copytree(cone_small, seq)
    (seq / "poses.txt").unlink()
    m = tmp_path / "map.npz"
    shutil.copy(mapped / "map.npz", m)
    expect_error(capsys, ["probe", m, "--friction", "0.5", "--pixel", "80", "60", "--frame", "1", "--seq", seq],
                 tmp_path, "no camera poses")


def test_probe_on_an_empty_map(tmp_path, capsys):
    from fusion import SemanticMap
    from inference.library import default_library

    m = tmp_path / "empty.npz"
    save_map(SemanticMap(default_library(), block_count=4), m)
    expect_error(capsys, ["probe", m, "--friction", "0.5", "--point", "0", "0", "0"], tmp_path, "empty")


def test_bad_probes_file(cone_small, tmp_path, capsys):
    p = tmp_path / "probes.json"
    _write_json(p, [{"point": [0, 0, 0], "friction": [0.5, float("nan")]}])
    assert "NaN" in p.read_text()  # Python's json writes (and reads) the bare NaN token
    expect_error(capsys, process(cone_small, tmp_path / "out", "--probes", p), tmp_path, "friction")


def _unknown_segment(m: Path) -> None:
    """Rewrite the map with one voxel naming a segment the table does not have."""
    arrays = dict(np.load(m))
    arrays["segment"] = arrays["segment"].copy()
    arrays["segment"][0, 0] = len(arrays["seg_parent"]) + 7
    with open(m, "wb") as f:
        np.savez(f, **arrays)


MAP_CASES = {
    "unknown segment id": (_unknown_segment, ""),
    "truncated map": (lambda m: m.write_bytes(m.read_bytes()[: m.stat().st_size // 2]), ""),
    "corrupt map": (lambda m: m.write_bytes(b"PK\x03\x04" + bytes(200)), ""),
    "not a map": (lambda m: m.write_text("hello"), ""),
}


@pytest.mark.parametrize("case", list(MAP_CASES))
def test_bad_map_file(case, mapped, tmp_path, capsys):
    m = tmp_path / "map.npz"
    shutil.copy(mapped / "map.npz", m)
    MAP_CASES[case][0](m)
    expect_error(capsys, ["query", m, "--point", "0", "0", "0"], tmp_path, str(m))


def test_map_of_another_version(mapped, tmp_path, capsys):
    import zipfile

    m = tmp_path / "map.npz"
    with zipfile.ZipFile(mapped / "map.npz") as src, zipfile.ZipFile(m, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename.startswith("meta"):
                arr = np.load(__import__("io").BytesIO(data), allow_pickle=False)
                meta = json.loads(bytes(arr).decode() if arr.dtype == np.uint8 else str(arr))
                meta["version"] = 999
                buf = __import__("io").BytesIO()
                np.save(buf, np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
                data = buf.getvalue()
            dst.writestr(item, data)
    expect_error(capsys, ["query", m, "--point", "0", "0", "0"], tmp_path, "version")


def test_model_file_missing_or_wrong_layout(cone_small, tmp_path, capsys):
    expect_error(capsys, ["process", cone_small, "--out", tmp_path / "out", "--fastsam", tmp_path / "nope.onnx",
                          "--segformer", tmp_path / "nope2.onnx"], tmp_path, "nope")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    expect_error(capsys, ["process", cone_small, "--out", tmp_path / "out", "--fastsam", bad,
                          "--segformer", bad], tmp_path, "bad.onnx")


def test_usage_errors_are_one_line_too(capsys, tmp_path):
    expect_error(capsys, ["process"], tmp_path, "required")
    expect_error(capsys, ["process", tmp_path, "--out", tmp_path / "o", "--voxel-size", "-1"], tmp_path, "> 0")


def test_no_traceback_from_a_real_process(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "app.py"), "process", str(tmp_path / "missing"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip().startswith("error: ") and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
