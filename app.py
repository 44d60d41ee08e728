#!/usr/bin/env python3
"""touchmap: RGB-D recordings to semantic 3D maps whose materials and friction are corrected by touch.

The thin shell: it parses commands, checks the command line, reports progress and prints; the work is done
by the packages (scenes: frames; segmentation: class probabilities; fusion: the map, the pipeline and its
outputs; inference: every Bayesian step), which Python code can call directly (README: Python API). Bad
input ends with one line `error: ...` and exit status 2 (`--debug` shows the traceback).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from fusion.recording import output_folder as _out_folder
from fusion.settings import MapSettings
from inference.errors import InputError

EXIT_USAGE = 2
DEFAULTS = MapSettings()


class Progress:
    """A one-line progress bar on stderr: count, rate and time left; quiet when stderr is not a terminal
    unless ``always`` (then it prints a line every 10%). Called as ``progress(done, total)``."""

    def __init__(self, label: str, unit: str = "frames", always: bool = False) -> None:
        self.label, self.unit = label, unit
        self.tty = sys.stderr.isatty()
        self.always = always
        self.start = time.perf_counter()
        self._last_decile = -1

    def __call__(self, done: int, total: int) -> None:
        total = max(total, 1)
        elapsed = time.perf_counter() - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else 0.0
        frac = min(done / total, 1.0)
        if self.tty:
            bar = "#" * int(frac * 30)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {done}/{total} {self.unit} {rate:5.1f}/s, "
                             f"{left:4.0f}s left")
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif self.always and int(frac * 10) != self._last_decile:
            self._last_decile = int(frac * 10)
            print(f"{self.label}: {done}/{total} {self.unit} ({rate:.1f}/s, {left:.0f}s left)",
                  file=sys.stderr, flush=True)


def _options(a: argparse.Namespace):
    """The mapping options of a process or batch command line."""
    from dataclasses import fields

    from fusion.recording import RecordingOptions

    flags = {"render": not a.no_render, "mask_refine": not getattr(a, "no_mask_refine", False)}
    return RecordingOptions(**flags, **{f.name: getattr(a, f.name) for f in fields(RecordingOptions)
                                        if f.name not in flags and hasattr(a, f.name)})


# -------------------------------------------------------------------------------------------- commands

def cmd_process(a: argparse.Namespace) -> int:
    from fusion.recording import map_recording

    map_recording(a.seq, a.out, _options(a), resume=a.resume, progress=Progress("fusing", always=a.progress))
    return 0


def cmd_batch(a: argparse.Namespace) -> int:
    from fusion.batch import run_batch
    from fusion.collection import find_recordings

    res = run_batch(find_recordings(a.seqs), a.out, _options(a), address=None if a.ray == "off" else a.ray,
                    workers=a.workers, cpus=a.cpus_per_map, memory_gb=a.memory_per_map, redo=a.redo)
    return 1 if res["counts"]["failed"] else 0


def _cli_probe(a: argparse.Namespace, n_frames: int = 1 << 30, width: int = 1 << 30,
               height: int = 1 << 30) -> dict:
    """The probe the command line describes, checked as a probes.json entry."""
    from scenes.formats.probes import parse_probe

    entry: dict = {"friction": a.friction if len(a.friction) > 1 else a.friction[0]}
    if a.point is not None:
        entry["point"] = a.point
    elif a.ray is not None:
        entry["ray"] = a.ray
    else:
        entry.update(pixel=a.pixel, frame=a.frame)
    if a.radius is not None:
        entry["radius"] = a.radius
    return parse_probe(entry, "probe", n_frames, width, height)


def _print_distribution(title: str, probs, names, top: int = 3) -> None:
    order = np.argsort(probs)[::-1][:top]
    print(f"  {title}: " + ", ".join(f"{names[i]} {probs[i]:.1%}" for i in order))


def cmd_probe(a: argparse.Namespace) -> int:
    from fusion import load_map, save_map
    from fusion.pipeline import probe_report
    from fusion.probe import apply_probe
    from fusion.recording import read_recording

    if a.pixel is not None and (a.frame is None or a.seq is None):
        raise InputError("--pixel needs --frame I and --seq SEQ (the camera pose and intrinsics of that frame)")
    smap = load_map(a.map)
    pose = intrinsics = None
    if a.pixel is not None:
        seq, _, _ = read_recording(a.seq)
        probe = _cli_probe(a, len(seq.frames), seq.intrinsics.width, seq.intrinsics.height)
        pose, intrinsics = seq.poses[a.frame], seq.intrinsics
        if not np.isfinite(pose).all():
            raise InputError(f"{a.seq}: the sequence has no camera poses to place a pixel in the map; give pixel "
                             "probes to process --probes (it uses the tracked poses) or probe a point or ray")
    else:
        probe = _cli_probe(a)
    if smap.block_count() == 0:
        raise InputError(f"{a.map}: the map is empty; there is no surface to probe")
    rep = probe_report(smap.library, apply_probe(smap, probe, pose, intrinsics))
    if not rep["hit"]:
        raise InputError(f"no surface: {rep['reason']} (the map is unchanged)")
    save_map(smap, a.map)
    r = smap.query(rep["point"])
    print(f"hit {rep['point']} ({rep['voxels']} voxels updated with {rep['samples']} samples)")
    print(f"  informs: segment {rep['segment']}, all its voxels" if rep["mode"] == "segment" else
          f"  informs: the contact only ({rep['mode'][7:]})")
    print(f"  before: {rep['before']['label']} {rep['before']['probability']:.1%}")
    print(f"  after:  {rep['after']['label']} {rep['after']['probability']:.1%}")
    _print_distribution("now at the contact", r.probs[0], smap.library.names)
    return 0


def cmd_query(a: argparse.Namespace) -> int:
    from fusion import load_map
    from fusion.query import point_report

    smap = load_map(a.map)
    print(json.dumps(point_report(smap, a.point), indent=1))
    if a.plot:
        from fusion.query_plot import write_query_plot

        print(f"wrote {write_query_plot(smap, a.point, a.plot)}", file=sys.stderr)
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from fusion import load_map, write_ply

    if not a.out.endswith(".ply"):
        raise InputError(f"{a.out}: the output must be a .ply file")
    _out_folder(str(Path(a.out).parent) or ".")
    smap = load_map(a.map)
    mesh = smap.extract_mesh(a.color)
    write_ply(a.out, mesh)
    print(f"wrote {a.out}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles, coloured by {a.color}")
    return 0


def cmd_scene(a: argparse.Namespace) -> int:
    from scenes import make_scene, write_sequence_folder

    seq = make_scene(a.name, noise=a.noise, frames=a.frames, width=a.width, height=a.height, seed=a.seed)
    out = write_sequence_folder(seq, _out_folder(a.out), Progress("rendering", always=a.progress))
    print(f"wrote {out}/: scene {a.name}, {len(seq.frames)} frames {a.width}x{a.height}, "
          f"noise {'on' if a.noise else 'off'}")
    return 0


def cmd_view(a: argparse.Namespace) -> int:
    from fusion.render import mesh_panel, render_panels, show_window
    from fusion.store import load_shown

    if a.html:
        from fusion.web import write_page

        s = write_page(a.file, a.html)
        print(f"wrote {s['path']}: {s['vertices']} vertices" + (f" (decimated from {s['decimated_from']})" if
              s["decimated_from"] else "") + f", {s['bytes'] / 1e6:.1f} MB; open it in a browser")
        return 0
    path = Path(a.file)
    smap, mesh, library, cameras = load_shown(path)
    panel = mesh_panel(mesh, library, path.name, "class" if smap is not None else "rgb")
    if os.environ.get("DISPLAY") and not a.screenshot:
        show_window(panel)
        return 0
    shot = Path(a.screenshot or path.with_suffix(".png"))
    render_panels([panel], shot, cameras=cameras)
    print(f"no display: wrote {shot}" if not a.screenshot else f"wrote {shot}")
    return 0


def cmd_demo(a: argparse.Namespace) -> int:
    from fusion.demo import demo_table, run_demo

    out = _out_folder(a.out)
    res = run_demo(out, tuple(a.scenes), a.seed, a.threads,
                   progress=lambda name: Progress(f"{name:6s}", always=a.progress))
    print()
    print("\n".join(demo_table(res["scenes"])) + f"\n{res['seconds']:.0f} s; meshes and pictures in {out}/")
    return 0


# ---------------------------------------------------------------------------------------------- parser

def _positive(kind: type):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not v > 0 or v != v or v == float("inf"):
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        return v
    return parse


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors end as one `error: ...` line with exit status 2."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        raise InputError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    from fusion.batch import CPUS_PER_MAP, MEMORY_PER_MAP_GB
    from fusion.demo import DEMO_SCENES
    from fusion.recording import BAG_OPTIONS
    from fusion.pipeline import CHECKPOINT_EVERY, SEGMENT_EVERY, SEGMENTERS
    from inference.presets import PRESETS
    from scenes.formats.detect import FORMATS

    ap = _Parser(prog="app.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                 epilog="Run `python app.py COMMAND --help` for each command's options.")
    ap.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def add(name: str, help_: str, func, *parents: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_, parents=list(parents))
        p.set_defaults(func=func)
        return p

    def progress_flag(p: argparse.ArgumentParser) -> None:
        p.add_argument("--progress", action="store_true",
                       help="print progress lines even when stderr is not a terminal")

    p = add("demo", "render the built-in scenes (cone, board, ice), map them with the bundled models, probe "
                    "the objects vision gets wrong, print a before/after table and write meshes and pictures",
            cmd_demo)
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--scenes", nargs="+", default=list(DEMO_SCENES), choices=DEMO_SCENES,
                   help="which built-in scenes (default: all three)")
    p.add_argument("--seed", type=int, default=0, help="seed of the probe samples drawn (default 0)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads per model (default: all cores)")
    progress_flag(p)

    maps = argparse.ArgumentParser(add_help=False)  # how a recording is read and mapped: process and batch
    maps.add_argument("--format", default="auto", choices=["auto", *FORMATS], help="sequence layout (default: detect)")
    for key, what in BAG_OPTIONS.items():
        maps.add_argument(f"--{key.replace('_', '-')}", help=f"ROS bags: the {what} (default: detected)")
    maps.add_argument("--depth-scale", type=_positive(float), help="depth units per metre, replacing the layout's "
                      "(TUM 5000; a RealSense recording in TUM layout stores millimetres: 1000)")
    maps.add_argument("--segmenter", default="onnx", choices=SEGMENTERS,
                      help="class evidence: the bundled ONNX pipeline, the sequence's labels/ images, or none "
                           "(default onnx)")
    maps.add_argument("--voxel-size", type=_positive(float), default=DEFAULTS.voxel_size,
                      help=f"voxel edge in metres (default {DEFAULTS.voxel_size:g})")
    maps.add_argument("--depth-max", type=_positive(float), default=DEFAULTS.depth_max,
                      help=f"ignore depth beyond this, in metres (default {DEFAULTS.depth_max:g})")
    maps.add_argument("--intrinsics", help="camera intrinsics JSON (width, height, fx, fy, cx, cy) for TUM, "
                                           "Redwood or ScanNet folders")
    maps.add_argument("--preset", default="default", choices=sorted(PRESETS),
                      help="inference settings: the calibrated default or the seed paper's (default: default)")
    maps.add_argument("--library", help="material library JSON (default: the shipped one)")
    maps.add_argument("--device", default="CPU:0", help="Open3D device, e.g. CPU:0 or CUDA:0 (default CPU:0)")
    maps.add_argument("--threads", type=int, default=None, help="onnxruntime threads per model")
    maps.add_argument("--fastsam", metavar="ONNX", help="FastSAM / YOLOv8-seg ONNX (with --segformer; default: "
                                                        "bundled)")
    maps.add_argument("--segformer", metavar="ONNX", help="SegFormer ONNX export (classes: its names or --label-map)")
    maps.add_argument("--label-map", metavar="dms|FILE", help="--segformer's classes (default: its stored names): "
                      "dms (the 57 DMS labels) or a JSON list of a name per class (README: segmentation)")
    maps.add_argument("--class-nms", action="store_true", help="NMS within each class of a multi-class --fastsam model")
    maps.add_argument("--no-mask-refine", action="store_true",
                      help="threshold the masks as the model gives them, without moving their edges onto the "
                           "image's (the guided filter: about 1-2 ms a mask at 320x240, 4 times that at 640x480)")
    maps.add_argument("--inference-size", metavar="WxH|native",
                      help="segment images at this size, results upsampled to the image (default: 320x240 for the "
                           "bundled models, which see that size whatever the image; native for --fastsam models)")
    maps.add_argument("--segment-every", type=int, default=SEGMENT_EVERY, metavar="N",
                      help="segment frames 0, N, 2N, ... only: class evidence and segments from those, depth and "
                           "colour from every frame (a speed option for recordings whose consecutive frames see "
                           f"nearly the same; default {SEGMENT_EVERY}, every frame)")
    maps.add_argument("--checkpoint-every", type=int, default=CHECKPOINT_EVERY, metavar="N",
                      help=f"write a checkpoint into the map's folder every N frames (0: never; default "
                           f"{CHECKPOINT_EVERY})")
    maps.add_argument("--no-render", action="store_true", help="skip render.png")

    p = add("process", "map an RGB-D sequence folder: writes mesh.ply, mesh_friction.ply, map.npz, "
                       "summary.json and render.png to --out", cmd_process, maps)
    p.add_argument("seq", help="sequence folder (canonical, TUM RGB-D, Redwood, ScanNet or 7-Scenes layout) or a "
                               "ROS bag (a ROS 1 .bag file, a ROS 2 bag folder)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--probes", help="probes.json to apply after fusion (see README: probes)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    progress_flag(p)

    p = add("batch", "map many recordings, one map each, as process would, into --out/<name>/, on a Ray cluster "
                     "(or one after another without Ray); --out/batch.json reports each (README: batch)",
            cmd_batch, maps)
    p.add_argument("seqs", nargs="+", metavar="SEQ", help="recording folders or bags, folders of them, or text "
                                                          "files listing them (one path a line)")
    p.add_argument("--out", required=True, help="output folder: one folder per recording, batch.json, logs/")
    p.add_argument("--ray", default="auto", metavar="auto|off|ADDRESS",
                   help="auto: join the local Ray instance or start one (default; one after another when Ray is "
                        "not installed); ADDRESS (host:port): join that cluster; off: one after another here")
    p.add_argument("--workers", type=_positive(int), help="at most this many maps at once (default: what the "
                                                          "cluster's CPUs and memory hold)")
    p.add_argument("--cpus-per-map", type=_positive(float), default=CPUS_PER_MAP,
                   help=f"CPUs each map asks of its node (default {CPUS_PER_MAP:g})")
    p.add_argument("--memory-per-map", type=_positive(float), default=MEMORY_PER_MAP_GB, metavar="GIB",
                   help=f"memory each map asks of its node, so a node never runs more maps than it holds "
                        f"(default {MEMORY_PER_MAP_GB:g} GiB)")
    p.add_argument("--redo", action="store_true", help="map again the recordings an earlier run finished")

    def probe_location(p: argparse.ArgumentParser) -> None:
        g = p.add_mutually_exclusive_group(required=True)
        g.add_argument("--point", nargs=3, type=_finite, metavar=("X", "Y", "Z"), help="a world point")
        g.add_argument("--ray", nargs=6, type=_finite, metavar=("OX", "OY", "OZ", "DX", "DY", "DZ"),
                       help="a world ray: origin and direction")
        g.add_argument("--pixel", nargs=2, type=_finite, metavar=("U", "V"),
                       help="a pixel of frame --frame of sequence --seq")

    p = add("probe", "touch the map: one drag (friction samples in the order measured) at a point, ray or pixel; "
                     "it informs the whole segment it lands on where the segment's drags agree; updates MAP",
            cmd_probe)
    p.add_argument("map", help="map.npz written by process")
    p.add_argument("--friction", nargs="+", type=_finite, required=True, metavar="V",
                   help="measured friction coefficient(s), in the order measured")
    probe_location(p)
    p.add_argument("--frame", type=int, help="frame index for --pixel")
    p.add_argument("--seq", help="sequence folder for --pixel")
    p.add_argument("--radius", type=_finite,
                   help=f"contact radius in metres (default: the map's, {DEFAULTS.contact_radius:g} unless set)")

    p = add("query", "print class probabilities and friction at a point, as JSON", cmd_query)
    p.add_argument("map", help="map.npz")
    p.add_argument("--point", nargs=3, type=_finite, required=True, metavar=("X", "Y", "Z"))
    p.add_argument("--plot", metavar="PNG", help="also draw the class probabilities and friction density there")

    p = add("export", "write the map's mesh as PLY with per-vertex label, confidence and friction", cmd_export)
    p.add_argument("map", help="map.npz")
    p.add_argument("--out", required=True, help="output .ply")
    p.add_argument("--color", default="class", choices=["class", "friction", "entropy", "rgb"],
                   help="vertex colours (default class)")

    p = add("scene", "write a synthetic sequence (a named scene or a random one) in the canonical format", cmd_scene)
    p.add_argument("name", help="cone, board, ice, room, random:SEED (ground) or random-room:SEED (indoor)")
    p.add_argument("--out", required=True, help="sequence folder to write")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="simulate RealSense D435 depth noise (default on)")
    p.add_argument("--frames", type=_positive(int), help="number of frames (default: the scene's)")
    p.add_argument("--width", type=_positive(int), default=640, help="image width in pixels (default 640)")
    p.add_argument("--height", type=_positive(int), default=480, help="image height in pixels (default 480)")
    p.add_argument("--seed", type=int, default=0)
    progress_flag(p)

    p = add("view", "show a mesh (.ply) or map (.npz): a window, a PNG without a display, or a web page", cmd_view)
    p.add_argument("file", help=".ply or .npz")
    p.add_argument("--screenshot", help="write this PNG instead of opening a window")
    p.add_argument("--html", metavar="FILE", help="write a self-contained web page (works offline) instead")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    try:
        args = ap.parse_args(argv)
        if not getattr(args, "command", None):
            ap.print_help()
            return EXIT_USAGE
        return args.func(args)
    except InputError as e:
        if debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        if debug:
            raise
        where = f"{e.filename}: " if e.filename else ""
        print(f"error: {where}{e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("error: interrupted (outputs are complete files or absent; --resume continues a process run)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
