"""One recording mapped into an output folder: what ``app.py process`` does, callable from a batch or Python.

``map_recording(seq, out, options)`` reads the recording (any layout ``scenes.read_any`` reads), maps it
(``fusion.pipeline.map_sequence``, checkpointing into ``out``), applies the probes of ``options.probes``,
writes the outputs (``fusion.outputs.write_outputs``) and removes the checkpoint. Bad input raises
``InputError`` and leaves no half-written folder behind (a folder the run created is removed; a folder that
held a checkpoint is kept so that ``resume`` can continue). ``RecordingOptions`` holds the options
``process`` takes; its map defaults are ``MapSettings``'.

    summary = map_recording("recording/", "out/map", RecordingOptions(segmenter="labels", voxel_size=0.02))
"""
from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from inference.errors import InputError
from fusion.pipeline import CHECKPOINT_EVERY, SEGMENT_EVERY

BAG_OPTIONS = {"color_topic": "colour image topic", "depth_topic": "depth image topic", "world_frame": "TF world "
               "frame", "pose_topic": "pose topic (/tf, Odometry or PoseStamped)", "camera_frame": "camera's TF frame"}
"""The ROS bag reader's options (``scenes.read_any``'s ``bag_options``) and what each names."""


@dataclass(frozen=True)
class RecordingOptions:
    """How to read and map a recording; the fields are ``process``'s options (``app.py process --help``).

    ``format`` the layout ("auto" detects it); ``intrinsics`` a camera JSON for layouts without one;
    ``depth_scale`` stored depth units per metre, replacing the layout's; the ``BAG_OPTIONS`` fields choose
    ROS bag topics and frames; ``segmenter`` "onnx", "labels" or "none", with ``fastsam`` and ``segformer``
    ONNX files of the user's own models, ``label_map`` ("dms" or a JSON file) for a SegFormer without class
    names and ``class_nms`` for a multi-class YOLOv8-seg; ``mask_refine`` False thresholds the masks without
    the guided filter (``segmentation.refine``); ``inference_size`` "WxH" or "native", the size images
    are segmented at (None: the bundled models' 320x240, your own models' native size); ``segment_every``
    n segments frames 0, n, 2n, ... only (class evidence and segments; depth and colour from every frame);
    ``voxel_size`` and ``depth_max`` in metres (None: ``MapSettings``' defaults); ``preset``; ``library`` a
    material library JSON (None: the shipped one); ``device`` Open3D's; ``threads`` onnxruntime threads per
    model; ``checkpoint_every`` frames between checkpoints (0: never); ``render`` whether to write render.png;
    ``probes`` a probes.json to apply after fusion.
    """

    format: str = "auto"
    intrinsics: str | None = None
    depth_scale: float | None = None
    color_topic: str | None = None
    depth_topic: str | None = None
    pose_topic: str | None = None
    world_frame: str | None = None
    camera_frame: str | None = None
    segmenter: str = "onnx"
    fastsam: str | None = None
    segformer: str | None = None
    label_map: str | None = None
    class_nms: bool = False
    mask_refine: bool = True
    inference_size: str | None = None
    segment_every: int = SEGMENT_EVERY
    voxel_size: float | None = None
    depth_max: float | None = None
    preset: str = "default"
    library: str | None = None
    device: str = "CPU:0"
    threads: int | None = None
    checkpoint_every: int = CHECKPOINT_EVERY
    render: bool = True
    probes: str | None = None

    def map_overrides(self) -> dict[str, float]:
        """The ``MapSettings`` fields these options set (those left at None keep the defaults)."""
        return {k: v for k, v in (("voxel_size", self.voxel_size), ("depth_max", self.depth_max)) if v is not None}


def output_folder(path: str | Path) -> Path:
    """An output folder path; its parent folders are created (the folder itself only when writing)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{parent}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def read_recording(path: str | Path, options: RecordingOptions | None = None):
    """(sequence, format, read report) of the recording at ``path``; one without frames raises ``InputError``."""
    from scenes import read_any, read_report

    o = options or RecordingOptions()
    seq, detected = read_any(path, o.format, o.intrinsics, o.depth_scale, **{k: getattr(o, k) for k in BAG_OPTIONS})
    if len(seq.frames) == 0:
        raise InputError(f"{path}: the sequence has no frames")
    return seq, detected, read_report(seq)


def segmenter_of(options: RecordingOptions, library) -> Any:
    """The segmenter choice as ``map_sequence`` takes it: a name, or a ``Segmenter`` of the user's models."""
    if bool(options.fastsam) != bool(options.segformer):
        raise InputError("--fastsam and --segformer go together (both ONNX model files)")
    if (options.label_map or options.class_nms) and not options.fastsam:
        raise InputError("--label-map and --class-nms are options of your own models (--fastsam, --segformer)")
    if (options.fastsam or options.inference_size or not options.mask_refine) and options.segmenter != "onnx":
        raise InputError("--fastsam, --segformer, --inference-size and --no-mask-refine are for --segmenter onnx")
    if not (options.fastsam or options.inference_size or not options.mask_refine):
        return options.segmenter
    from segmentation import Segmenter, parse_size

    if not options.fastsam:
        return Segmenter.from_default(library, threads=options.threads, mask_refine=options.mask_refine,
                                      inference_size=parse_size(options.inference_size)
                                      if options.inference_size else "bundled")
    return Segmenter(options.fastsam, options.segformer, options.label_map, library, threads=options.threads,
                     class_nms=options.class_nms, inference_size=parse_size(options.inference_size or "native"),
                     mask_refine=options.mask_refine)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def map_recording(seq: str | Path, out: str | Path, options: RecordingOptions | None = None, *,
                  resume: bool = False, progress: Callable[[int, int], None] | None = None,
                  log: Callable[[str], None] = print, warn: Callable[[str], None] = _stderr) -> dict:
    """Map the recording at ``seq`` into the folder ``out`` as ``app.py process`` does; returns the summary
    written (``summary.json``'s content).

    ``resume`` continues from the checkpoint in ``out``; ``progress(done, total)`` is called after every
    frame; ``log`` gets the report lines (format, frames, notes, the result) and ``warn`` the warnings
    (``warning: ...``). Bad input raises ``InputError`` before anything is written, or removes the folder
    the run created.
    """
    from fusion.checkpoint import clear_checkpoint, resume_frame
    from fusion.outputs import write_outputs
    from fusion.pipeline import describe_source, map_sequence
    from inference.library import default_library, load_library
    from scenes import has_poses
    from scenes.formats.files import read_json
    from scenes.formats.probes import parse_probes

    o = options or RecordingOptions()
    library = load_library(o.library) if o.library else default_library()
    sequence, fmt, report = read_recording(seq, o)
    intr = sequence.intrinsics
    probes = parse_probes(read_json(Path(o.probes)), o.probes, len(sequence.frames), intr.width, intr.height) \
        if o.probes else []
    out = output_folder(out)
    segmenter = segmenter_of(o, library)
    log(f"{seq}: {fmt} sequence, {len(sequence.frames)} frames {intr.width}x{intr.height}"
        + ("" if has_poses(sequence) else ", no poses: tracking the camera frame to model"))
    for note in report.notes:
        log(f"  note: {note}")
    if resume:
        log(f"resuming at frame {resume_frame(out)} from {out / 'checkpoint.json'}")
    created = not out.exists()
    try:
        run = map_sequence(sequence, segmenter=segmenter, library=library, preset=o.preset, device=o.device,
                           threads=o.threads, progress=progress, checkpoint=out, checkpoint_every=o.checkpoint_every,
                           resume=resume, segment_every=o.segment_every, source=describe_source(seq, fmt, sequence),
                           **o.map_overrides())
        for spec in probes:
            try:
                run.probe(spec)
            except InputError as e:
                if "pixel" not in spec:  # only a pixel probe hangs on a frame (checked above, it fails for no other)
                    raise
                # placed by a frame that was skipped: left out as its frame was
                run.probes.append({"probe": len(run.probes), "hit": False, "samples": int(np.size(spec["friction"])),
                                   "reason": str(e)})
                run.warnings.append(f"{e}; the probe is left out")
        out.mkdir(exist_ok=True)
        for w in run.warnings:
            warn(f"warning: {w}")
    except InputError:
        if created and out.exists():
            shutil.rmtree(out)
        raise
    log(f"writing the meshes, map.npz{', render.png' if o.render else ''} and summary.json into {out}/")
    summary = write_outputs(run, out, render=o.render)
    clear_checkpoint(out)
    acc = summary["label_accuracy"]
    log(f"used {summary['frames']['used']}/{summary['frames']['total']} frames "
        f"({len(summary['frames']['skipped'])} skipped), {summary['vertices']['total']} vertices"
        + (f", label accuracy {acc:.1%}" if acc is not None else "") + f"; wrote {out}/")
    return summary


__all__ = ["BAG_OPTIONS", "RecordingOptions", "map_recording", "output_folder", "read_recording",
           "segmenter_of"]
