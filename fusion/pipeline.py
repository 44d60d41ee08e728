"""The whole job from Python: a recording's frames through segmentation into a ``SemanticMap``.

``map_sequence(seq)`` reads (a folder) or takes (a ``scenes.Sequence``) a recording and, frame by frame,
checks it, segments it, tracks the camera when the recording has no poses (``fusion.tracking``), and
integrates it; a frame that cannot be used is skipped with its reason. It returns a ``MapRun``: the map,
the trajectory, the frames used and skipped, timings, and what ``summary.json`` reports. With
``checkpoint=FOLDER`` it writes checkpoints there (``fusion.checkpoint``) and ``resume=True`` continues
from the last one, giving the same map as an uninterrupted run. ``fusion.outputs.write_outputs`` writes
the files a run gives.

    run = map_sequence("recording/", segmenter="labels", voxel_size=0.02)
    run.map.probe_point([0.1, 0.0, 0.5], [0.61, 0.62, 0.60])
"""
from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from inference.errors import InputError
from inference.library import MaterialLibrary, default_library
from inference.presets import Preset
from fusion.blas import one_blas_thread
from fusion.checkpoint import load_checkpoint, save_checkpoint
from fusion.evaluation import GroundTruthViews
from fusion.grid import SemanticMap
from fusion.heap import keep_freed_memory
from fusion.planes import settle_segments
from fusion.probe import ProbeResult, apply_probe
from fusion.settings import MapSettings
from fusion.sizing import presize
from fusion.tracking import Tracker, TrackingSettings

CHECKPOINT_EVERY = 25
"""Frames between checkpoints when a checkpoint folder is given."""
SEGMENTERS = ("onnx", "labels", "none")
"""Named class-evidence sources: the bundled ONNX pipeline, the recording's ``labels/`` images, none."""
TRUTH_EVERY = 2
"""Every n-th frame with label images is kept as ground truth for scoring the mesh."""
SEGMENT_EVERY = 1
"""Every how many frames the class evidence and the segments come from (frame 0, then every n-th; depth and
colour from every frame): ``map_sequence``'s ``segment_every``, ``--segment-every``."""
READER_NICE = 10
"""How many steps of Linux's nice the worker thread runs below the caller when it only reads frames (segmenter
"labels" or "none"): fusion, the stage that sets the pace then, keeps both cores of a small machine while it
computes, and reading takes what fusion leaves (the room's 90 frames on 2 cores: labels fusion 61.7 -> 56.9 ms
a frame, reading 22 -> 30 ms beside it, the whole command the same). A worker that segments sets the pace
itself and keeps the caller's priority; its frames are then read one ahead in a thread of their own, this far
below (the room's 90 frames with the bundled models, three interleaved pairs: 8.7-9.1 -> 8.3 s, reading
16 -> 37-42 ms a frame where it waits for the cores)."""

DEPTH_WARNING = "depths of frame"
"""How the implausible-depth warning begins (it is given once, and repeated in a no-usable-frame error)."""
PLAUSIBLE_DEPTH = (0.1, 10.0)
"""Median depths (m) of a frame outside this range are implausible: the depth scale is likely wrong."""
PLAUSIBLE_VOXEL = (0.001, 0.1)
"""Voxel sizes (m) of RGB-D maps; one outside this range was likely given in other units than metres."""
BUNDLED_MODELS_WARNING = ("the bundled segmentation models were trained on synthetic scenes only and mislabel "
                          "real images; pass real exports with --fastsam FILE --segformer FILE (from Python: "
                          "segmenter=segmentation.Segmenter(fastsam, segformer))")


class FrameSegmenter(Protocol):
    """What ``map_sequence`` needs of a segmenter object (``segmentation.Segmenter`` is one)."""

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, k) class probabilities over the library, or an (H, W) uint8 label image (255 = unknown)."""


@dataclass
class MapRun:
    """The outcome of ``map_sequence``.

    ``map`` the ``SemanticMap``; ``sequence`` the recording; ``segmenter`` the class-evidence source's name;
    ``tracked`` whether the camera was tracked (the recording has no poses); ``trajectory`` the
    camera-to-world pose of every used frame (given or tracked); ``used`` and ``skipped`` (dicts with
    ``frame`` and ``reason``) the frames; ``seconds`` the time spent per stage; ``truth`` the label images
    kept for scoring; ``probes`` one report per applied probe; ``source`` what is known of the input
    (path, format, what the reader left out).
    """

    map: SemanticMap
    sequence: Any
    segmenter: str
    tracked: bool
    trajectory: dict[int, np.ndarray] = field(default_factory=dict)
    used: list[int] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(
        ("io", "segmentation", "fusion", "tracking", "settle"), 0.0))
    truth: GroundTruthViews | None = None
    probes: list[dict] = field(default_factory=list)
    source: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    """What the user should know of the input (the bundled models on real images, an implausible depth
    scale); summary.json lists them."""
    next_frame: int = 0
    """The first frame not yet processed (a checkpoint resumes there)."""
    segment_every: int = SEGMENT_EVERY
    """Frames 0, n, 2n, ... give class evidence and segments; the others depth and colour only."""

    @property
    def fps(self) -> float:
        """Frames used per second of reading, segmentation, tracking and fusion."""
        return len(self.used) / max(sum(self.seconds.values()), 1e-9)

    def frame_pose(self, frame: int) -> np.ndarray:
        """The camera pose of ``frame`` in the map's coordinates: tracked, or the recording's own."""
        why = next((f" ({s['reason']})" for s in self.skipped if s["frame"] == frame), "")
        if self.tracked:
            if frame not in self.trajectory:
                raise InputError(f"frame {frame} was skipped{why}, so tracking gave it no pose; use a frame that "
                                 "was used, or a point or ray")
            return self.trajectory[frame]
        pose = np.asarray(self.sequence.poses[frame])
        if not np.isfinite(pose).all():
            raise InputError(f"frame {frame} has no camera pose to place a pixel in the map"
                             + (f": it was skipped{why}" if why else ""))
        return pose

    def probe(self, spec: dict) -> ProbeResult:
        """Touch the map: one probe given as in ``probes.json``, e.g. ``{"point": [x, y, z], "friction":
        samples, "radius": 0.05}`` (or ``"ray"``, or ``"pixel"`` with ``"frame"``: placed with this run's
        poses); checked like a file's entry. Its report is appended to ``probes`` (summary.json's)."""
        from scenes.formats.probes import parse_probe

        j = len(self.probes)
        intr = self.sequence.intrinsics
        plain = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in dict(spec).items()}
        spec = parse_probe(plain, f"probe {j}", len(self.sequence.frames), intr.width, intr.height)
        try:
            pose = self.frame_pose(spec["frame"]) if "pixel" in spec else None
        except InputError as e:
            raise InputError(f"probe {j}: {e}") from None
        result = apply_probe(self.map, spec, pose, intr)
        self.probes.append(probe_report(self.map.library, result, j))
        return result


def probe_report(library: MaterialLibrary, r: ProbeResult, index: int = 0) -> dict:
    """What summary.json says of one probe: hit point, voxels, the segment it informs and how (``mode``),
    label and probability before and after."""
    names = library.names
    rep: dict = {"probe": index, "hit": r.hit, "samples": len(r.samples)}
    if not r.hit:
        rep["reason"] = r.reason
        return rep
    rep.update(point=[round(float(x), 4) for x in r.point], voxels=int(len(r.voxels)), segment=r.segment,
               mode=r.mode,
               before={"label": names[r.label_before], "probability": round(float(r.probs_before.max()), 4)},
               after={"label": names[r.label_after], "probability": round(float(r.probs_after.max()), 4)})
    return rep


def label_remap(materials: list[str], library: MaterialLibrary) -> np.ndarray:
    """(256,) uint8 table from a recording's label indices (its ``materials.json``) to library indices; 255
    stays unknown."""
    if not materials:
        raise InputError("--segmenter labels needs the sequence's materials.json (names of its label indices)")
    aliases = library.alias_map()
    table = np.full(256, 255, dtype=np.uint8)
    for i, name in enumerate(materials):
        if name.lower() not in aliases:
            raise InputError(f"materials.json: material {name!r} is not in the library "
                             f"({', '.join(library.names)}); pass --library with it")
        table[i] = aliases[name.lower()]
    return table


def describe_source(path: str | Path, fmt: str, seq: Any) -> dict:
    """What summary.json says of the input: its path, format, and what its reader left out or noted."""
    from scenes import read_report

    rep = read_report(seq)
    return {"path": str(path), "format": fmt,
            "reader_skipped": [{"item": s.item, "reason": s.reason} for s in rep.skipped],
            "notes": list(rep.notes)}


def frame_fault(frame: Any, depth_max: float) -> str | None:
    """Why a decoded frame cannot be used (None if it can)."""
    d = frame.depth
    if not np.isfinite(d).all():
        return "depth has NaN or inf"
    if not ((d > 0) & (d <= depth_max)).any():
        return f"no valid depth (all zero, saturated or beyond depth_max {depth_max:g} m)"
    return None


def map_sequence(seq: Any, *, segmenter: str | FrameSegmenter = "onnx", library: MaterialLibrary | None = None,
                 preset: str | Preset = "default", settings: MapSettings | None = None, device: str = "CPU:0",
                 progress: Callable[[int, int], None] | None = None, checkpoint: str | Path | None = None,
                 checkpoint_every: int = CHECKPOINT_EVERY, resume: bool = False, threads: int | None = None,
                 source: dict | None = None, tracking: TrackingSettings | None = None, overlap: bool = True,
                 segment_every: int = SEGMENT_EVERY, **overrides: Any) -> MapRun:
    """Map a recording: ``seq`` a ``scenes.Sequence`` or a folder (any layout ``scenes.read_any`` reads).

    ``segmenter``: "onnx" (the bundled models, ``threads`` onnxruntime threads each), "labels" (the
    recording's label images, and its ``instances/`` images as the mask stage), "none", or an object with
    ``predict(rgb)`` (``FrameSegmenter``; one with ``predict_parts``, like ``segmentation.Segmenter``, also
    gives the instance masks that become the map's segments).
    ``library`` (default: the shipped one), ``preset``, ``settings`` and keyword ``overrides`` of its fields
    (``voxel_size=0.02``) configure the map as ``SemanticMap`` does. ``progress(done, total)`` is called after
    every frame. ``checkpoint``: a folder for checkpoints every ``checkpoint_every`` frames (0: none);
    ``resume`` continues from the checkpoint there. ``tracking`` configures the camera tracker of a
    recording without poses (``fusion.tracking.TrackingSettings``). ``overlap`` reads and segments frame
    i + 1 in a worker thread while frame i is tracked and fused (with a segmenter model, frame i + 2 is read
    in another meanwhile); frames are still applied one by one in order, so the map is the one a
    sequential run (``overlap=False``) gives. ``segment_every`` n: only frames 0, n, 2n, ... are segmented
    (class evidence and segments), the others give depth and colour (a speed option: see the README's
    measurements). ``source`` describes the input for the summary (filled in when ``seq`` is a folder). A run
    where no frame can be used raises ``InputError``. The process's C allocator is told to keep freed memory
    for reuse (``fusion.heap``: glibc's, process-wide). Once the frames are fused, the segments are settled
    by the planes they stand on (``fusion.planes.settle_segments``).
    """
    from scenes import has_poses, read_any

    if isinstance(seq, (str, Path)):
        path = seq
        seq, fmt = read_any(path, "auto")
        source = describe_source(path, fmt, seq)
    if len(seq.frames) == 0:
        raise InputError(f"{seq.name or 'the sequence'}: the sequence has no frames")
    if isinstance(segment_every, bool) or not isinstance(segment_every, (int, np.integer)) or segment_every < 1:
        raise InputError(f"the segmentation stride (--segment-every, segment_every=) must be a whole number of "
                         f"frames, at least 1, got {segment_every!r}")
    keep_freed_memory()  # each frame's arrays reuse the last one's memory (fusion.heap)
    library = library or default_library()
    name, model = _segmenter(segmenter, library, threads)
    tracked = not has_poses(seq)
    base = MapSettings.with_overrides(settings, overrides)
    decoded: dict[int, Any] = {}
    warming = _warm_up(model, seq.intrinsics.width, seq.intrinsics.height)
    try:
        smap = SemanticMap(library, preset, base, device=device,
                           block_count=presize(seq, base, tracked, decoded, device))
    finally:
        if warming is not None:
            warming.join()
    run = MapRun(smap, seq, name, tracked, truth=GroundTruthViews(seq.intrinsics.matrix(), TRUTH_EVERY),
                 source=dict(source or {"path": seq.name or None, "format": None}),
                 segment_every=int(segment_every))
    remap = _remap(seq, library, name == "labels")
    if segmenter == "onnx" and not getattr(seq, "synthetic", False):
        run.warnings.append(BUNDLED_MODELS_WARNING)  # a resumed run gets its warnings from the checkpoint
    if not PLAUSIBLE_VOXEL[0] <= base.voxel_size <= PLAUSIBLE_VOXEL[1]:
        run.warnings.append(f"the voxel size {base.voxel_size:g} m is outside the {PLAUSIBLE_VOXEL[0]:g}-"
                            f"{PLAUSIBLE_VOXEL[1]:g} m of RGB-D maps; it is in metres (1 cm is 0.01)")
    folder = Path(checkpoint) if checkpoint is not None else None
    if resume:
        if folder is None:
            raise InputError("resume needs the checkpoint folder")
        load_checkpoint(run, folder)
    intr = seq.intrinsics
    tracker = Tracker(run.map, intr.matrix(), intr.width, intr.height, tracking or TrackingSettings()) \
        if tracked else None
    if tracker is not None and resume:
        _resume_tracker(run, tracker)
    every = checkpoint_every if folder is not None else 0
    if tracker is not None and every % tracker.refresh:
        every += tracker.refresh - every % tracker.refresh  # checkpoint where the model view is rebuilt
    n = len(seq.frames)
    start = run.next_frame
    for i in [i for i in decoded if i < start]:
        del decoded[i]
    with one_blas_thread():  # the stages share the cores (fusion.blas)
        reader = _lower_priority if model is None else None  # it only reads: fusion sets the pace
        ahead = ThreadPoolExecutor(1, thread_name_prefix="prepare", initializer=reader) if overlap else None
        reads = ThreadPoolExecutor(1, thread_name_prefix="read", initializer=_lower_priority) \
            if overlap and model is not None else None  # the next frame but one read while one is segmented
        pending: deque[Future] = deque()

        def submit(j: int) -> None:
            if j < n:
                read = reads.submit(_read, run, j, decoded) if reads is not None else None
                pending.append(ahead.submit(_prepare, run, j, model, remap, decoded, read))

        depth = 0 if ahead is None else 2 if reads is not None else 1  # frames being prepared ahead
        try:
            for j in range(start, start + depth):
                submit(j)
            for i in range(start, n):
                if pending:
                    prepared = pending.popleft().result()
                    submit(i + depth)
                else:
                    prepared = _prepare(run, i, model, remap, decoded)
                _apply(run, prepared, tracker)
                _after_frame(run, i, n, start, tracker, progress, every, folder)
        finally:
            for pool in (ahead, reads):
                if pool is not None:
                    pool.shutdown(cancel_futures=True)
    if not run.used:
        reasons = "; ".join(sorted({s["reason"] for s in run.skipped}))[:300]
        hint = "".join(f"; {w}" for w in run.warnings if w.startswith(DEPTH_WARNING))
        raise InputError(f"no frame of the sequence could be used ({reasons}){hint}")
    t0 = time.perf_counter()
    settle_segments(run.map)
    run.seconds["settle"] = time.perf_counter() - t0  # once a map, apart from the frames' fusion
    return run


def _after_frame(run: MapRun, i: int, n: int, start: int, tracker: Tracker | None,
                 progress: Callable[[int, int], None] | None, every: int, folder: Path | None) -> None:
    """Bookkeeping after frame ``i``: the tracker's model view, the resume point, progress, checkpoints."""
    if tracker is not None:
        tracker.processed(i)
    run.next_frame = i + 1
    if progress is not None:
        progress(i + 1 - start, n - start)
    if every and i > 0 and i % every == 0 and i + 1 < n:
        save_checkpoint(run, folder)


def _lower_priority() -> None:
    """Lower the calling thread's scheduling priority by ``READER_NICE`` (Linux, where priorities are per
    thread; elsewhere, or where the system refuses, nothing)."""
    if not sys.platform.startswith("linux"):
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + READER_NICE))
    except OSError:
        pass


def _warm_up(model: Any, width: int, height: int) -> threading.Thread | None:
    """For the bundled pipeline (a ``segmentation.Segmenter``), a started thread that segments a made-up image
    of the recording's size (grey, with three coloured rectangles, which the mask model finds: its masks'
    kernels load too) and drops the result: the models' first runs and the compiled kernels' loading (0.38
    s of the room's first frame) then happen while the map is sized, on a core that would wait, rather than
    on the first frame's path. The caller joins it once the map is made; it raises nothing (a model that
    fails fails on the first frame instead). The room's onnx command, seven interleaved pairs: 11.6-12.4 s (median
    12.0) -> 11.1-12.3 s (median 11.6)."""
    from segmentation import Segmenter

    if not isinstance(model, Segmenter):  # a user's object need not be safe to call from another thread
        return None
    image = np.full((height, width, 3), 120, dtype=np.uint8)
    image[height // 4:height // 2, width // 4:width // 2] = (200, 40, 40)
    image[height // 8:height // 3, width // 2:3 * width // 4] = (30, 30, 200)
    image[height // 2:] = (60, 160, 60)

    def segment() -> None:
        try:
            model.predict_parts(image).instance_image()
        except Exception:  # noqa: BLE001 - only a warm-up
            pass

    thread = threading.Thread(target=segment, name="warm-up")
    thread.start()
    return thread


def _segmenter(segmenter: Any, library: MaterialLibrary, threads: int | None) -> tuple[str, Any]:
    """(name, model or None) of a segmenter argument."""
    if isinstance(segmenter, str):
        if segmenter not in SEGMENTERS:
            raise InputError(f"unknown segmenter {segmenter!r}; choose {', '.join(SEGMENTERS)} or pass a "
                             "segmenter object")
        if segmenter != "onnx":
            return segmenter, None
        from segmentation import Segmenter

        return "onnx", Segmenter.from_default(library, threads=threads)
    if not callable(getattr(segmenter, "predict", None)):
        raise InputError(f"a segmenter object needs a predict(rgb) method, got {type(segmenter).__name__}")
    from segmentation import Segmenter

    return ("onnx" if isinstance(segmenter, Segmenter) else type(segmenter).__name__), segmenter


def _remap(seq: Any, library: MaterialLibrary, needed: bool) -> np.ndarray | None:
    """The label table: required for the labels segmenter, otherwise only for scoring (None when the
    recording's materials do not map onto the library)."""
    if needed:
        return label_remap(seq.materials, library)
    if not seq.materials:
        return None
    try:
        return label_remap(seq.materials, library)
    except InputError:
        return None


def _check_depth_scale(run: MapRun, depth: np.ndarray, i: int) -> None:
    """Warn (once) when the first frame's median depth is implausible for the depth scale it was read with."""
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if not valid.size or any(w.startswith(DEPTH_WARNING) for w in run.warnings):
        return
    median = float(np.median(valid))
    lo, hi = PLAUSIBLE_DEPTH
    if not lo <= median <= hi:
        scale = getattr(run.sequence, "depth_scale", None)
        run.warnings.append(f"{DEPTH_WARNING} {i} have a median of {median:.3g} m, implausible for "
                            f"{scale:g} units per metre; pass --depth-scale (TUM stores 5000 units per "
                            f"metre, RealSense and Kinect recorders 1000)")


def _resume_tracker(run: MapRun, tracker: Tracker) -> None:
    """Give a tracker the state it had after the checkpoint's frames: the last two used frames, re-read."""
    for i in run.used[-2:]:
        frame = run.sequence.frames[i]
        tracker.accept(run.trajectory[i], frame.depth, frame.color)


class Read(NamedTuple):
    """A frame read and checked: ``frame`` (None if it could not be read), ``reason`` it is skipped (or None),
    and the seconds it took."""

    frame: Any
    reason: str | None
    io: float


class Prepared(NamedTuple):
    """Frame ``index`` read, checked and segmented, not yet applied to the run: ``frame`` (None if it was
    skipped, ``reason`` then says why), its class evidence, instances, label image for scoring, and the
    seconds its reading and segmentation took."""

    index: int
    frame: Any
    reason: str | None
    semantics: Any
    instances: Any
    labels: Any
    io: float
    segmentation: float


def _read(run: MapRun, i: int, decoded: dict[int, Any]) -> Read:
    """Read (or take from ``decoded``, the frames sizing read, which gives it up) and check frame ``i``."""
    from scenes import FrameError

    t0 = time.perf_counter()
    try:
        frame = decoded.pop(i) if i in decoded else run.sequence.frames[i]
    except FrameError as e:
        return Read(None, str(e), time.perf_counter() - t0)
    return Read(frame, frame_fault(frame, run.map.settings.depth_max), time.perf_counter() - t0)


def _prepare(run: MapRun, i: int, model: Any, remap: np.ndarray | None, decoded: dict[int, Any],
             read: Future | None = None) -> Prepared:
    """Frame ``i`` read (by ``_read``, here or in the ``read`` future), checked and segmented (when it falls
    on ``run.segment_every``'s stride; labels for scoring either way); touches nothing of ``run`` but reads
    its settings, so it can run in a worker thread while the previous frame is fused (onnxruntime, OpenCV and
    Open3D release the GIL)."""
    r = read.result() if read is not None else _read(run, i, decoded)
    if r.reason:
        return Prepared(i, r.frame, r.reason, None, None, None, r.io, 0.0)
    frame, t1 = r.frame, time.perf_counter()
    labels = None if frame.labels is None or remap is None else remap[frame.labels]
    instances = None
    if i % run.segment_every:
        semantics = None
    elif callable(getattr(model, "predict_parts", None)):
        parts = model.predict_parts(frame.color)
        semantics, instances = parts.computed_probs, parts.instance_image()
    elif model is not None:
        semantics = model.predict(frame.color)
    elif run.segmenter == "labels":
        if frame.labels is None:
            return Prepared(i, frame, "no labels image (--segmenter labels)", None, None, None, r.io, 0.0)
        semantics, instances = labels, frame.instances
    else:
        semantics = None
    return Prepared(i, frame, None, semantics, instances, labels, r.io, time.perf_counter() - t1)


def _apply(run: MapRun, p: Prepared, tracker: Tracker | None) -> None:
    """Track (without poses) and integrate a prepared frame, in frame order; a bad frame is skipped with its
    reason."""
    smap, secs = run.map, run.seconds
    secs["io"] += p.io
    secs["segmentation"] += p.segmentation
    if p.frame is not None and not run.used:
        _check_depth_scale(run, p.frame.depth, p.index)
    if p.reason:
        run.skipped.append({"frame": p.index, "reason": p.reason})
        return
    frame, i = p.frame, p.index
    t2 = time.perf_counter()
    pose = frame.pose
    if tracker is not None:
        try:
            pose = tracker.track(frame.depth, frame.color).T_wc if run.trajectory else np.eye(4)
        except InputError as e:
            run.skipped.append({"frame": i, "reason": str(e)})
            return
    t3 = time.perf_counter()
    secs["tracking"] += t3 - t2
    smap.integrate(frame.depth, frame.color, p.semantics, run.sequence.intrinsics, pose, instances=p.instances)
    if tracker is not None:
        tracker.accept(pose, frame.depth, frame.color)
    secs["fusion"] += time.perf_counter() - t3
    run.used.append(i)
    run.trajectory[i] = np.asarray(pose, dtype=np.float64)
    run.truth.add(i, pose, frame.depth, p.labels, frame.instances)
