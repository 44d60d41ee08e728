"""The pipeline as a library: map_sequence and write_outputs give what `app.py process` gives; the README's
Python example runs as written; defaults live in one place; the map sizes itself; output files are ordinary."""
import json
import os
import re
import stat
import sys
from pathlib import Path

import numpy as np
import pytest

import app
import inference
from fusion import MapSettings, SemanticMap, load_map, map_sequence, read_ply, write_outputs
from fusion.demo import DEMO_VOXEL
from fusion.grid import FIRST_FRAME_ROOM
from fusion.planes import settle_segments
from inference.bmm import bmm_update as bmm_update_module
from inference.errors import InputError
from inference.library import default_library
from scenes import make_scene, read_sequence
from helpers import canonical, voxel_table

ROOT = Path(__file__).resolve().parents[1]
LIB = default_library()


def same_tables(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_map_sequence_and_write_outputs_give_the_files_of_app_process(cone_small, tmp_path):
    cli = tmp_path / "cli"
    assert app.main(["process", str(cone_small), "--out", str(cli), "--segmenter", "labels"]) == 0
    run = map_sequence(cone_small, segmenter="labels")
    lib_summary = write_outputs(run, tmp_path / "lib")
    cli_summary = json.loads((cli / "summary.json").read_text())
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == sorted(p.name for p in cli.iterdir())
    for name in ("mesh.ply", "mesh_friction.ply"):
        (va, ta, pa, ca) = canonical(read_ply(cli / name))
        (vb, tb, pb, cb) = canonical(read_ply(tmp_path / "lib" / name))
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(ca, cb)
        assert pa.keys() == pb.keys()
        for prop in pa:
            np.testing.assert_array_equal(pa[prop], pb[prop], err_msg=prop)
    same_tables(voxel_table(cli / "map.npz"), voxel_table(tmp_path / "lib" / "map.npz"))
    for key in ("materials", "frames", "voxels", "vertices", "label_accuracy", "tracked", "probes", "segmenter",
                "preset", "voxel_size"):
        assert lib_summary[key] == cli_summary[key], key
    assert cli_summary["sequence"]["format"] == lib_summary["sequence"]["format"] == "canonical"


def test_readme_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    assert "vision says rocks" in out and "now wood" in out  # what the README says it prints
    summary = json.loads((tmp_path / "out" / "board_map" / "summary.json").read_text())
    assert summary["probes"][0]["hit"] and summary["probes"][0]["after"]["label"] == "wood"
    assert (tmp_path / "out" / "board_map" / "render.png").stat().st_size > 0


def test_output_files_are_readable_by_other_users(cone_small, tmp_path):
    old = os.umask(0o022)
    try:
        assert app.main(["process", str(cone_small), "--out", str(tmp_path / "o"), "--segmenter", "labels"]) == 0
    finally:
        os.umask(old)
    for p in (tmp_path / "o").iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o644, p.name


def test_defaults_live_in_map_settings():
    d = MapSettings()
    assert (d.voxel_size, d.depth_max, d.contact_radius, d.sdf_trunc) == (0.01, 5.0, 0.02, 0.04)
    assert SemanticMap(LIB).settings == d
    assert MapSettings(voxel_size=0.05).sdf_trunc == pytest.approx(0.2)
    assert MapSettings(voxel_size=0.05).contact_radius == 0.02  # metres, not voxels
    process = app.build_parser().parse_args(["process", "seq", "--out", "o"])
    assert (process.voxel_size, process.depth_max) == (d.voxel_size, d.depth_max)
    assert DEMO_VOXEL == d.voxel_size
    with pytest.raises(InputError, match="unknown map setting"):
        SemanticMap(LIB, voxel=0.01)


def test_a_contact_smaller_than_the_voxels_touches_the_cell_it_lands_in():
    seq = make_scene("board", noise=False, frames=4, width=160, height=120)
    m = SemanticMap(LIB, voxel_size=0.05)
    for f in seq.frames:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
    r = m.probe_point([0.0, 0.1, 0.03], [0.5])  # default radius: 2 cm, under half a voxel
    assert r.hit and 1 <= len(r.voxels) <= 8
    cell = np.floor(r.point / 0.05).astype(int)
    assert np.all((r.voxels >= cell) & (r.voxels <= cell + 1))


def test_inference_exports_bmm_update():
    assert inference.bmm_update is bmm_update_module
    assert {"bmm_update", "add_vision_evidence", "class_probabilities", "friction_pdf"} <= set(inference.__all__)


def test_a_map_with_default_capacity_grows_to_the_map_a_presized_one_builds():
    seq = make_scene("room", noise=False, frames=6, width=320, height=240)
    frames = list(seq.frames)
    grown, presized = SemanticMap(LIB, voxel_size=0.02), SemanticMap(LIB, voxel_size=0.02, block_count=40000)
    capacities = []
    for i, f in enumerate(frames):
        for m in (grown, presized):
            m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
        capacities.append(grown.capacity())
        if i == 0:
            first = grown.block_count()
    assert capacities[0] >= FIRST_FRAME_ROOM * first  # sized from its first frame, not the fixed default
    assert presized.capacity() == 40000
    same_tables(voxel_table(grown), voxel_table(presized))


def test_reserve_keeps_every_block_and_attribute():
    seq = make_scene("cone", noise=False, frames=3, width=160, height=120)
    m = SemanticMap(LIB, voxel_size=0.02, ng_layout="dense")
    for f in seq.frames:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
    m.probe_point(m.extract_mesh().vertices[100], [0.4, 0.42])
    before = voxel_table(m)
    m.reserve(4 * m.capacity())
    assert m.capacity() >= 4 * len(before["keys"])
    same_tables(before, voxel_table(m))
    f = seq.frames[0]
    m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)  # the grown grid still integrates


class LabelsOf:
    """A segmenter object of the user's: the recording's own label images, looked up by colour frame."""

    def __init__(self, seq):
        self.frames = {f.color.tobytes(): f.labels for f in seq.frames}

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        return self.frames[rgb.tobytes()]


def test_a_segmenter_object_drives_the_map_like_the_labels_it_returns(cone_small, monkeypatch):
    import fusion.pipeline

    monkeypatch.setattr(fusion.pipeline, "settle_segments", lambda smap: {})  # it needs segments (tests/test_planes)
    seq = read_sequence(cone_small)
    a = map_sequence(seq, segmenter="labels", voxel_size=0.02)
    b = map_sequence(seq, segmenter=LabelsOf(seq), voxel_size=0.02)
    assert b.segmenter == "LabelsOf"
    ta, tb = voxel_table(a.map), voxel_table(b.map)
    assert ta["segment"].any() and not tb["segment"].any()  # a predict() without masks makes no segments
    same_tables({n: v for n, v in ta.items() if n != "segment"}, {n: v for n, v in tb.items() if n != "segment"})
    with pytest.raises(InputError, match="predict"):
        map_sequence(seq, segmenter=object())


def test_progress_reports_every_frame_and_checkpoints_resume_to_the_same_map(cone_small, tmp_path):
    calls = []
    whole = map_sequence(cone_small, segmenter="labels", progress=lambda d, t: calls.append((d, t)))
    assert calls == [(i + 1, 12) for i in range(12)]
    part = map_sequence(read_sequence(cone_small), segmenter="labels", checkpoint=tmp_path, checkpoint_every=4)
    assert (tmp_path / "checkpoint.json").is_file()
    state = json.loads((tmp_path / "checkpoint.json").read_text())
    assert state["next_frame"] == 9  # the last checkpoint of 12 frames every 4
    resumed = map_sequence(cone_small, segmenter="labels", checkpoint=tmp_path, resume=True)
    assert resumed.used == whole.used == part.used
    same_tables(voxel_table(whole.map), voxel_table(resumed.map))
    with pytest.raises(InputError, match="checkpoint"):
        map_sequence(cone_small, segmenter="labels", resume=True)


def test_bundled_models_on_a_recording_that_is_not_synthetic_warn(cone_small, tmp_path, capsys):
    """Issue 13 item 7: a folder the synthetic scenes wrote is known as such; any other gets the warning, in
    summary.json and on stderr, saying how to pass real exports."""
    assert read_sequence(cone_small).synthetic
    assert map_sequence(read_sequence(cone_small), segmenter="onnx").warnings == []
    real = tmp_path / "real"
    real.mkdir()
    for p in cone_small.iterdir():
        if p.is_dir():
            os.symlink(p, real / p.name)
        elif p.name != "ground_truth.json":
            (real / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "out"
    assert app.main(["process", str(real), "--out", str(out), "--no-render"]) == 0
    err = capsys.readouterr().err
    assert "warning: the bundled segmentation models were trained on synthetic scenes" in err
    assert "--fastsam" in err and "--segformer" in err
    warnings = json.loads((out / "summary.json").read_text())["warnings"]
    assert len(warnings) == 1 and "synthetic" in warnings[0]
    assert map_sequence(real, segmenter="labels").warnings == []  # not the bundled models: nothing to say


def test_a_voxel_size_given_in_other_units_warns(cone_small, tmp_path, capsys):
    """--voxel-size 1 meant as 1 cm maps metre voxels (a dozen vertices): the run says so."""
    out = tmp_path / "m"
    assert app.main(["process", str(cone_small), "--out", str(out), "--segmenter", "none", "--no-render",
                     "--voxel-size", "1"]) == 0
    assert "warning: the voxel size 1 m is outside the 0.001-0.1 m of RGB-D maps" in capsys.readouterr().err
    assert any("voxel size" in w for w in json.loads((out / "summary.json").read_text())["warnings"])
    assert app.main(["process", str(cone_small), "--out", str(tmp_path / "far"), "--segmenter", "labels",
                     "--no-render", "--depth-max", "1e9"]) == 2
    assert "depth_max 1e+09 m" in capsys.readouterr().err  # what made the frame reach that far


def test_implausible_depths_warn_and_depth_scale_fixes_them(cone_small, tmp_path, capsys):
    """Issue 13 item 8: a RealSense recording in TUM layout stores millimetres; read as TUM's 5000 units per
    metre its depths are 5x too near. Depths with a median beyond 10 m or below 0.1 m warn."""
    from scenes import write_tum
    from scenes.formats.tum import TUM_DEPTH_SCALE

    tum = tmp_path / "tum"
    write_tum(read_sequence(cone_small), tum)
    (tum / "intrinsics.json").write_text(json.dumps({**json.loads((tum / "intrinsics.json").read_text()),
                                                     "depth_scale": TUM_DEPTH_SCALE}))
    near = tmp_path / "near"
    assert app.main(["process", str(tum), "--out", str(near), "--segmenter", "none", "--no-render",
                     "--depth-scale", "100000"]) == 0  # 5000 units per metre read as 100000: 20x too near
    assert "implausible for 100000 units per metre; pass --depth-scale" in capsys.readouterr().err
    assert any("median" in w for w in json.loads((near / "summary.json").read_text())["warnings"])
    # 50x too far: every depth lies beyond depth_max, and the error says why
    assert app.main(["process", str(tum), "--out", str(tmp_path / "far"), "--segmenter", "none",
                     "--depth-scale", "100"]) == 2
    assert "implausible for 100 units per metre" in capsys.readouterr().err
    ok = tmp_path / "ok"
    assert app.main(["process", str(tum), "--out", str(ok), "--segmenter", "none", "--no-render"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert json.loads((ok / "summary.json").read_text())["warnings"] == []


class _SlowSegmenter:
    """Uniform-ish class probabilities from the image colour, at a random pace (so reading and segmenting
    the next frame overlap fusing this one by varying amounts), recording the frames it saw."""

    def __init__(self, k: int):
        self.k, self.rng, self.seen = k, np.random.default_rng(0), []

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        import time
        time.sleep(float(self.rng.uniform(0, 0.03)))
        self.seen.append(int(rgb.sum()))
        c = rgb.astype(np.float32) + 1
        p = np.concatenate([c, c[..., ::-1], c[..., :1] * 0.5] * (self.k // 7 + 1), axis=-1)[..., :self.k]
        return p / p.sum(axis=-1, keepdims=True)


def test_overlapped_stages_give_the_map_of_a_sequential_run():
    """Reading and segmenting frame i + 1 (and, with a segmenter object, reading frame i + 2) while frame i is
    fused changes nothing: the same map (bit for bit), frames used and skipped (a frame without depth among
    them), trajectory and timings' keys, with labels and with a segmenter object."""
    from dataclasses import replace

    seq = make_scene("board", frames=8, width=160, height=120, seed=3)
    frames = list(seq.frames)
    frames[4] = replace(frames[4], depth=np.zeros_like(frames[4].depth))
    seq = replace(seq, frames=frames)
    for segmenter in ("labels", None):
        runs = []
        for overlap in (True, False):
            model = _SlowSegmenter(LIB.k) if segmenter is None else segmenter
            runs.append((map_sequence(seq, segmenter=model, overlap=overlap, voxel_size=0.02), model))
        (a, ma), (b, mb) = runs
        same_tables(voxel_table(a.map), voxel_table(b.map))
        assert a.used == b.used and a.skipped == b.skipped and len(a.used) == 7 and a.skipped[0]["frame"] == 4
        assert all(np.array_equal(a.trajectory[i], b.trajectory[i]) for i in a.used)
        assert a.seconds.keys() == b.seconds.keys()
        if segmenter is None:
            assert ma.seen == mb.seen


def test_segmenting_every_nth_frame_takes_class_evidence_and_segments_from_those_frames_only(tmp_path, capsys):
    """With segment_every=3 the segmenter sees frames 0 and 3 of 6, and the map is the one fused by hand with
    their class evidence and instances and depth and colour alone from the others; the command line takes
    --segment-every, records it in summary.json and refuses 0 with one error line."""
    seq = make_scene("board", frames=6, width=160, height=120, seed=3)
    model = _SlowSegmenter(LIB.k)
    run = map_sequence(seq, segmenter=model, segment_every=3, voxel_size=0.02)
    assert len(model.seen) == 2 and len(run.used) == 6
    ref, by_hand = SemanticMap(LIB, voxel_size=0.02), _SlowSegmenter(LIB.k)
    for i, f in enumerate(seq.frames):
        ref.integrate(f.depth, f.color, None if i % 3 else by_hand.predict(f.color), seq.intrinsics, f.pose)
    same_tables(voxel_table(run.map), voxel_table(ref))
    assert by_hand.seen == model.seen
    labelled = map_sequence(seq, segmenter="labels", segment_every=3, voxel_size=0.02)
    ref = SemanticMap(LIB, voxel_size=0.02)
    for i, f in enumerate(seq.frames):
        ref.integrate(f.depth, f.color, None if i % 3 else f.labels, seq.intrinsics, f.pose,
                      instances=None if i % 3 else f.instances)
    settle_segments(ref)  # as map_sequence does once the frames are fused
    same_tables(voxel_table(labelled.map), voxel_table(ref))
    assert len(labelled.map.segments.parent) > 1
    from scenes import write_sequence

    folder = tmp_path / "seq"
    write_sequence(seq, folder)
    out = tmp_path / "out"
    assert app.main(["process", str(folder), "--out", str(out), "--segmenter", "labels", "--segment-every", "2",
                     "--no-render"]) == 0
    assert json.loads((out / "summary.json").read_text())["segment_every"] == 2
    capsys.readouterr()
    assert app.main(["process", str(folder), "--out", str(tmp_path / "bad"), "--segment-every", "0"]) == 2
    err = capsys.readouterr().err
    assert "error: the segmentation stride (--segment-every" in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()


def test_mapping_takes_the_segmenters_probabilities_at_its_inference_size_not_upsampled():
    """The bundled segmenter run at half the images' size: the map reads its fused probabilities as computed
    (each pixel's covering one) and its instance image; the map is the one fused by hand from those."""
    from segmentation import Segmenter

    seq = make_scene("board", frames=3, width=160, height=120, seed=4)
    segmenter = Segmenter.from_default(inference_size=(80, 60))
    run = map_sequence(seq, segmenter=segmenter, voxel_size=0.02)
    ref = SemanticMap(LIB, voxel_size=0.02)
    for f in seq.frames:
        parts = segmenter.predict_parts(f.color)
        assert parts.computed_probs.shape == (60, 80, LIB.k)
        ref.integrate(f.depth, f.color, parts.computed_probs, seq.intrinsics, f.pose,
                      instances=parts.instance_image())
    settle_segments(ref)  # as map_sequence does once the frames are fused
    same_tables(voxel_table(run.map), voxel_table(ref))


def test_the_bundled_segmenter_is_warmed_up_while_the_map_is_sized_and_done_before_the_first_frame():
    """A ``Segmenter`` segments a made-up image of the recording's size in a thread of its own while the map
    is sized; that ends before the first frame is segmented (here the warm-up is made slower than sizing); a
    segmenter object of the user's is only ever called by the pipeline's own worker."""
    import threading
    import time

    from segmentation import Segmenter

    calls = []

    def recorded(segment, rgb):
        start = time.perf_counter()
        if threading.current_thread().name == "warm-up":
            time.sleep(2.0)
        parts = segment(rgb)
        calls.append((threading.current_thread().name, rgb.shape, start, time.perf_counter()))
        return parts

    class Recorded(Segmenter):
        def predict_parts(self, rgb):
            return recorded(super().predict_parts, rgb)

    class Users:  # the user's own object, wrapping the bundled models
        def __init__(self):
            self.inner = Segmenter.from_default(inference_size=(80, 60))

        def predict(self, rgb):
            return self.predict_parts(rgb).probs

        def predict_parts(self, rgb):
            return recorded(self.inner.predict_parts, rgb)

    seq = make_scene("board", frames=2, width=160, height=120, seed=5)
    base = Segmenter.from_default()
    map_sequence(seq, segmenter=Recorded(base.masks.path, base.classes.path, inference_size=(80, 60)),
                 voxel_size=0.02)
    assert [c[0] for c in calls][0] == "warm-up" and len(calls) == 3
    assert calls[0][1] == (120, 160, 3) and calls[0][3] <= min(c[2] for c in calls[1:])
    assert all(c[0].startswith("prepare") for c in calls[1:])
    calls.clear()
    map_sequence(seq, segmenter=Users(), voxel_size=0.02)
    assert len(calls) == 2 and all(c[0].startswith("prepare") for c in calls)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread priorities are Linux's")
def test_reading_runs_below_fusion_and_segmenting_beside_it(monkeypatch):
    """With the labels segmenter the worker only reads frames: it runs READER_NICE steps below the caller,
    so fusion, which sets the pace, keeps the cores; a worker that segments keeps the caller's priority, and
    the frames it segments are read in a thread of their own, READER_NICE steps below."""
    import threading

    from fusion import pipeline

    seen, read = [], []
    preparing, reading = pipeline._prepare, pipeline._read

    def prepare(*args):
        if threading.current_thread() is not threading.main_thread():
            seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        return preparing(*args)

    def read_frame(*args):
        if threading.current_thread() is not threading.main_thread():
            read.append((threading.current_thread().name.split("_")[0],
                         os.getpriority(os.PRIO_PROCESS, threading.get_native_id())))
        return reading(*args)

    def may_lower(out: list) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
            out.append(True)
        except OSError:
            out.append(False)
    allowed: list = []
    probe = threading.Thread(target=may_lower, args=(allowed,))
    probe.start()
    probe.join()
    if not allowed[0]:
        pytest.skip("this system does not let a thread lower its own priority")
    monkeypatch.setattr(pipeline, "_prepare", prepare)
    monkeypatch.setattr(pipeline, "_read", read_frame)
    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    low = min(19, mine + pipeline.READER_NICE)
    seq = make_scene("board", frames=3, width=160, height=120, seed=3)
    map_sequence(seq, segmenter="labels", voxel_size=0.02)
    assert seen == [low] * 3 and read == [("prepare", low)] * 3
    seen.clear(), read.clear()
    map_sequence(seq, segmenter=_SlowSegmenter(LIB.k), voxel_size=0.02)
    assert seen == [mine] * 3 and read == [("read", low)] * 3
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine


class _BlasWatcher(_SlowSegmenter):
    """``_SlowSegmenter`` that records OpenBLAS's thread counts while it predicts."""

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        from fusion.blas import blas_threads
        self.threads = getattr(self, "threads", []) + [blas_threads()]
        return super().predict(rgb)


@pytest.mark.skipif(not __import__("fusion.blas").blas.blas_threads(), reason="no OpenBLAS loaded")
def test_openblas_runs_one_thread_while_a_map_is_made_and_exported_and_is_restored_after(tmp_path, monkeypatch):
    """OpenBLAS's idle threads spin and take the cores the stages share (``fusion.blas``): fusion, its prepare
    thread, the export and ``SemanticMap.integrate`` run with one, and the user's count comes back after."""
    import threading

    from fusion import integrate, outputs
    from fusion.blas import blas_threads, one_blas_thread

    before = blas_threads()
    with one_blas_thread():
        assert blas_threads() == [1] * len(before)
    assert blas_threads() == before
    inside, leave = threading.Event(), threading.Event()

    def other() -> None:  # a second thread's block, still open when this thread's ends
        with one_blas_thread():
            inside.set()
            leave.wait()
    t = threading.Thread(target=other, daemon=True)
    try:
        with one_blas_thread():
            t.start()
            inside.wait()
        assert blas_threads() == [1] * len(before)  # the other block is open
    finally:
        leave.set()
        t.join()
    assert blas_threads() == before
    seq = make_scene("board", frames=3, width=160, height=120, seed=3)
    for overlap in (True, False):
        model = _BlasWatcher(LIB.k)
        run = map_sequence(seq, segmenter=model, overlap=overlap, voxel_size=0.02)
        assert model.threads == [[1] * len(before)] * 3
    seen = []
    saving = outputs.save_map
    monkeypatch.setattr(outputs, "save_map", lambda *a, **kw: (seen.append(blas_threads()), saving(*a, **kw))[1])
    write_outputs(run, tmp_path, render=False)
    assert seen == [[1] * len(before)] and blas_threads() == before
    fusing = integrate.integrate_frame
    monkeypatch.setattr(integrate, "integrate_frame", lambda *a: (seen.append(blas_threads()), fusing(*a))[1])
    f = seq.frames[0]
    SemanticMap(LIB, voxel_size=0.02).integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
    assert seen[-1] == [1] * len(before) and blas_threads() == before  # a map fused frame by frame, too


def test_an_unknown_device_is_one_error_line_before_anything_is_made(tmp_path, capsys):
    """``--device foo`` (a map's device is read when the grid is sized, before the map is made) is one
    ``error:`` line naming the form it wants, exit 2, no traceback, no output folder."""
    from scenes import write_sequence

    folder = tmp_path / "seq"
    write_sequence(make_scene("cone", frames=2, width=80, height=60), folder)
    assert app.main(["process", str(folder), "--out", str(tmp_path / "out"), "--segmenter", "none",
                     "--device", "foo"]) == 2
    err = capsys.readouterr().err
    assert "error: device must look like 'CPU:0' or 'CUDA:0', got 'foo'" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
