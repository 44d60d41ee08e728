#!/usr/bin/env python3
"""touchmap: RGB-D recordings to semantic 3D maps whose materials and friction are corrected by touch.

The thin shell: it parses commands, reads and validates input, reports progress, and writes outputs; the work
is done by scenes (frames), segmentation (class probabilities), fusion (the map) and inference (every Bayesian
step). Bad input ends with one line `error: ...` and exit status 2 (`--debug` shows the traceback).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from inference.errors import InputError

EXIT_USAGE = 2
UNKNOWN_LABEL = 255
"""Label of a vertex or pixel with no class evidence (as in label images and mesh.ply)."""


# ------------------------------------------------------------------------------------------------- progress

class Progress:
    """A one-line progress bar on stderr: count, rate and time left; quiet when stderr is not a terminal
    unless ``always`` (then it prints a line every 10%)."""

    def __init__(self, total: int, label: str, unit: str = "frames", always: bool = False) -> None:
        self.total, self.label, self.unit = max(total, 1), label, unit
        self.tty = sys.stderr.isatty()
        self.always = always
        self.start = time.perf_counter()
        self.done = 0
        self._last_decile = -1

    def update(self, n: int = 1, note: str = "") -> None:
        self.done += n
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else 0.0
        frac = min(self.done / self.total, 1.0)
        if self.tty:
            bar = "#" * int(frac * 30)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} {self.unit} "
                             f"{rate:5.1f}/s, {left:4.0f}s left {note:<24}")
            sys.stderr.flush()
        elif self.always and int(frac * 10) != self._last_decile:
            self._last_decile = int(frac * 10)
            print(f"{self.label}: {self.done}/{self.total} {self.unit} ({rate:.1f}/s, {left:.0f}s left)",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


# ------------------------------------------------------------------------------------------------ inputs

def _library(path: str | None):
    from inference.library import default_library, load_library

    return load_library(path) if path else default_library()


def _read_sequence(folder: str, fmt: str, intrinsics: str | None):
    from scenes import read_any, read_report

    seq, detected = read_any(folder, fmt, intrinsics)
    if len(seq.frames) == 0:
        raise InputError(f"{folder}: the sequence has no frames")
    return seq, detected, read_report(seq)


def _label_remap(seq, library) -> "np.ndarray":
    """Lookup table from the sequence's label indices (materials.json) to library indices; 255 stays unknown."""
    if not seq.materials:
        raise InputError("--segmenter labels needs the sequence's materials.json (names of its label indices)")
    aliases = library.alias_map()
    table = np.full(256, 255, dtype=np.uint8)
    for i, name in enumerate(seq.materials):
        if name.lower() not in aliases:
            raise InputError(f"materials.json: material {name!r} is not in the library "
                             f"({', '.join(library.names)}); pass --library with it")
        table[i] = aliases[name.lower()]
    return table


def _check_frame(frame, depth_max: float) -> str | None:
    """Why a decoded frame cannot be used (None if it can)."""
    d = frame.depth
    if not np.isfinite(d).all():
        return "depth has NaN or inf"
    if not ((d > 0) & (d <= depth_max)).any():
        return f"no valid depth (all zero, saturated or beyond --depth-max {depth_max:g} m)"
    return None


def _block_count(seq, voxel_size: float, depth_max: float, samples: int = 12) -> int:
    """Initial grid capacity from a sample of the frames (poses known) or the first frame (tracked)."""
    from fusion.grid import DEFAULT_BLOCK_COUNT
    from fusion.sizing import estimate_block_count
    from fusion.settings import MapSettings
    from scenes import FrameError, has_poses

    n = len(seq.frames)
    picks = np.linspace(0, n - 1, min(samples, n)).astype(int) if has_poses(seq) else np.array([0])
    views = []
    for i in picks:
        try:
            f = seq.frames[int(i)]
        except FrameError:
            continue
        views.append((f.depth, f.pose if has_poses(seq) else np.eye(4)))
    res = MapSettings.block_resolution
    estimate = estimate_block_count(views, seq.intrinsics.matrix(), voxel_size, res, depth_max)
    return max(estimate * (1 if has_poses(seq) else 4), DEFAULT_BLOCK_COUNT)


# ---------------------------------------------------------------------------------------------- mapping

class Mapper:
    """Feeds a sequence's frames through segmentation into a SemanticMap (tracking the camera if the
    sequence has no poses), keeping what summary.json reports; checkpoints and resumes."""

    def __init__(self, seq, smap, segmenter: str, model=None, gt_every: int = 2) -> None:
        from fusion.evaluation import GroundTruthViews
        from fusion.tracking import ModelView
        from scenes import has_poses

        self.seq, self.smap, self.mode, self.model = seq, smap, segmenter, model
        self.K = seq.intrinsics.matrix()
        self.tracked = not has_poses(seq)
        self.view = ModelView() if self.tracked else None
        self.remap = None
        if segmenter == "labels":
            self.remap = _label_remap(seq, smap.library)
        elif seq.materials:
            try:  # label images as ground truth only: without a mapping there is no accuracy to report
                self.remap = _label_remap(seq, smap.library)
            except InputError:
                pass
        self.truth = GroundTruthViews(self.K, gt_every)
        self.next_frame = 0
        self.used: list[int] = []
        self.skipped: list[dict] = []
        self.trajectory: dict[int, np.ndarray] = {}
        self.seconds = {"io": 0.0, "segmentation": 0.0, "fusion": 0.0, "tracking": 0.0}

    def step(self, i: int) -> None:
        """Read, check, segment, (track) and integrate frame ``i``; a bad frame is skipped with its reason."""
        from scenes import FrameError

        t0 = time.perf_counter()
        try:
            frame = self.seq.frames[i]
        except FrameError as e:
            self.skipped.append({"frame": i, "reason": str(e)})
            return
        reason = _check_frame(frame, self.smap.settings.depth_max)
        t1 = time.perf_counter()
        self.seconds["io"] += t1 - t0
        if reason:
            self.skipped.append({"frame": i, "reason": reason})
            return
        labels = None if frame.labels is None or self.remap is None else self.remap[frame.labels]
        if self.mode == "onnx":
            semantics = self.model.predict(frame.color)
        elif self.mode == "labels":
            if frame.labels is None:
                self.skipped.append({"frame": i, "reason": "no labels image (--segmenter labels)"})
                return
            semantics = labels
        else:
            semantics = None
        t2 = time.perf_counter()
        self.seconds["segmentation"] += t2 - t1
        pose = frame.pose
        if self.tracked:
            from fusion.tracking import track_frame

            if not self.trajectory:
                pose = np.eye(4)
            else:
                last = self.trajectory[max(self.trajectory)]
                try:
                    pose = track_frame(self.smap, self.view, frame.depth, self.K, last).T_wc
                except InputError as e:
                    self.skipped.append({"frame": i, "reason": str(e)})
                    return
        t3 = time.perf_counter()
        self.seconds["tracking"] += t3 - t2
        self.smap.integrate(frame.depth, frame.color, semantics, self.seq.intrinsics, pose)
        if self.view is not None:
            self.view.integrated(i)
        self.seconds["fusion"] += time.perf_counter() - t3
        self.used.append(i)
        if self.tracked:
            self.trajectory[i] = pose
        self.truth.add(i, pose, frame.depth, labels, frame.instances)

    def run(self, progress: Progress | None = None, checkpoint: "Path | None" = None, every: int = 0) -> None:
        n = len(self.seq.frames)
        if self.view is not None and every % self.view.refresh:
            every += self.view.refresh - every % self.view.refresh  # resume where the model view is rebuilt
        for i in range(self.next_frame, n):
            self.step(i)
            self.next_frame = i + 1
            if progress:
                progress.update(1)
            if checkpoint is not None and every and i > 0 and i % every == 0 and i + 1 < n:
                self.save_checkpoint(checkpoint)
        if not self.used:
            reasons = "; ".join(sorted({s["reason"] for s in self.skipped}))[:300]
            raise InputError(f"no frame of the sequence could be used ({reasons})")

    # -- checkpoints -------------------------------------------------------------------------------------

    def _state(self) -> dict:
        return {"next_frame": self.next_frame, "used": self.used, "skipped": self.skipped,
                "trajectory": {str(k): v.tolist() for k, v in self.trajectory.items()},
                "seconds": self.seconds, "frames": len(self.seq.frames)}

    def save_checkpoint(self, folder: Path) -> None:
        """The map and the ground-truth views under names carrying the frame count, then the loop's state
        naming them (each file atomic; the state last), then the previous checkpoint's files: a kill at any
        point leaves a state whose files are complete and consistent with it."""
        from fusion import save_map
        from scenes.formats.files import atomic_write

        folder.mkdir(exist_ok=True)
        tag = f"{self.next_frame:06d}"
        save_map(self.smap, folder / f"checkpoint-{tag}.npz")
        truth = {}
        for j, (T, d, lab, ins) in enumerate(zip(self.truth.poses, self.truth.depths, self.truth.labels,
                                                 self.truth.instances)):
            truth[f"pose_{j}"], truth[f"depth_{j}"], truth[f"labels_{j}"] = T, d, lab
            if ins is not None:
                truth[f"instances_{j}"] = ins
        atomic_write(folder / f"checkpoint-{tag}-truth.npz", lambda f: np.savez(f, **truth))
        state = dict(self._state(), truth_views=len(self.truth), tag=tag)
        atomic_write(folder / "checkpoint.json", lambda f: f.write(json.dumps(state).encode()))
        _clear_checkpoint(folder, keep=tag)

    def load_checkpoint(self, folder: Path) -> None:
        from fusion import load_map

        path = folder / "checkpoint.json"
        try:
            state = json.loads(path.read_text())
            n_views = int(state["truth_views"])
            tag = str(state["tag"])
            self.next_frame = int(state["next_frame"])
            used, skipped, traj = state["used"], state["skipped"], state["trajectory"]
            seconds = state["seconds"]
            frames = int(state["frames"])
        except FileNotFoundError:
            raise InputError(f"{path}: no checkpoint to resume from (run without --resume)") from None
        except (ValueError, KeyError, TypeError):
            raise InputError(f"{path}: not a checkpoint written by this program") from None
        if frames != len(self.seq.frames):
            raise InputError(f"{path}: the checkpoint is for a sequence of {frames} frames, this one has "
                             f"{len(self.seq.frames)}")
        self.smap = load_map(folder / f"checkpoint-{tag}.npz", str(self.smap.device))
        try:
            with np.load(folder / f"checkpoint-{tag}-truth.npz", allow_pickle=False) as z:
                for j in range(n_views):
                    self.truth.poses.append(z[f"pose_{j}"])
                    self.truth.depths.append(z[f"depth_{j}"])
                    self.truth.labels.append(z[f"labels_{j}"])
                    self.truth.instances.append(z[f"instances_{j}"] if f"instances_{j}" in z else None)
        except (OSError, ValueError, KeyError) as e:
            raise InputError(f"{folder / f'checkpoint-{tag}-truth.npz'}: unreadable checkpoint "
                             f"({e.__class__.__name__})") from None
        self.used, self.skipped, self.seconds = list(used), list(skipped), dict(seconds)
        self.trajectory = {int(k): np.array(v) for k, v in traj.items()}


def _clear_checkpoint(folder: Path, keep: str | None = None) -> None:
    """Remove checkpoint files (all, or all but those of checkpoint ``keep``)."""
    for p in folder.glob("checkpoint*"):
        if keep is None or (p.name != "checkpoint.json" and not p.name.startswith(f"checkpoint-{keep}")):
            p.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------- outputs

def _voxel_counts(smap) -> dict[str, int]:
    """Observed voxels (those with class evidence) per most likely material."""
    keys, buf = smap.active_blocks()
    counts = np.zeros(smap.k, dtype=np.int64)
    per = smap.voxels_per_block
    for s in range(0, len(buf), 1024):
        flat = (buf[s:s + 1024, None] * per + np.arange(per)).ravel()
        beta = smap.read_attribute("beta", flat)
        seen = beta.any(axis=1)
        counts += np.bincount(beta[seen].argmax(axis=1), minlength=smap.k)
    return {name: int(c) for name, c in zip(smap.library.names, counts) if c}


def _vertex_counts(mesh, library) -> dict[str, int]:
    c = np.bincount(mesh.properties["label"].astype(np.int64), minlength=256)
    out = {name: int(n) for name, n in zip(library.names, c) if n}
    if c[UNKNOWN_LABEL]:
        out["unobserved"] = int(c[UNKNOWN_LABEL])
    return out


def _legend(mesh, library, min_share: float = 0.005) -> list[tuple[str, tuple[int, int, int]]]:
    """Legend entries of the materials that label at least ``min_share`` of the vertices."""
    counts = np.bincount(mesh.properties["label"].astype(np.int64), minlength=256)[:library.k]
    present = np.flatnonzero(counts >= min_share * max(counts.sum(), 1))
    return [(library.names[i], tuple(int(x) for x in library.colors()[i])) for i in present]


def _panel(mesh, library, title: str, color: str = "class", markers=None):
    from fusion.mesh import ramp
    from fusion.render import Panel

    if color == "class":
        return Panel(mesh.vertices, mesh.triangles, mesh.colors, title, _legend(mesh, library), markers)
    if color == "friction":
        stops = (0.2, 0.4, 0.6, 0.8)
        return Panel(mesh.vertices, mesh.triangles, ramp(mesh.properties["friction_mean"], 0.0, 1.0), title,
                     [(f"mu {v:.1f}", tuple(int(c) for c in ramp(np.array([v]), 0.0, 1.0)[0])) for v in stops],
                     markers)
    return Panel(mesh.vertices, mesh.triangles, mesh.colors, title, [], markers)


def _write_trajectory(path: Path, mapper) -> None:
    from scenes.formats.files import atomic_write
    from scenes.formats.canonical import pose_line

    stamps = mapper.seq.timestamps
    lines = "".join(pose_line(f"{float(stamps[i]):.6f}", mapper.trajectory[i]) for i in sorted(mapper.trajectory))
    header = "# estimated camera-to-world trajectory (TUM format: timestamp tx ty tz qx qy qz qw)\n"
    atomic_write(path, lambda f: f.write((header + lines).encode("ascii")))


def apply_probes(smap, probes: list[dict], seq=None, tracked: dict[int, np.ndarray] | None = None) -> list[dict]:
    """Apply parsed probes (scenes.formats.probes) to the map; returns one report per probe. A pixel probe
    takes its frame's pose from ``tracked`` (frame -> pose, for a sequence mapped by tracking) or ``seq``."""
    out = []
    for j, p in enumerate(probes):
        samples = np.atleast_1d(np.asarray(p["friction"], dtype=np.float64))
        radius = p.get("radius")
        if "point" in p:
            r = smap.probe_point(np.array(p["point"]), samples, radius)
        elif "ray" in p:
            r = smap.probe_ray(np.array(p["ray"][:3]), np.array(p["ray"][3:]), samples, radius)
        else:
            if seq is None:
                raise InputError(f"probe {j}: a pixel probe needs the sequence (--seq) for the frame's pose")
            pose = _frame_pose(seq, tracked, p["frame"], j)
            r = smap.probe_pixel(pose, seq.intrinsics, *p["pixel"], samples, radius)
        out.append(_probe_report(smap.library, r, j))
    return out


def _frame_pose(seq, tracked: dict[int, np.ndarray] | None, frame: int, j: int) -> np.ndarray:
    """The camera pose of a pixel probe's frame, in the map's coordinates."""
    if tracked is not None:
        if frame not in tracked:
            raise InputError(f"probe {j}: frame {frame} was skipped, so tracking gave it no pose; probe a frame "
                             "that was used, or a point or ray")
        return tracked[frame]
    pose = seq.poses[frame]
    if not np.isfinite(pose).all():
        raise InputError(f"probe {j}: the sequence has no camera poses to place a pixel in the map; give pixel "
                         "probes to process --probes (it uses the tracked poses) or probe a point or ray")
    return pose


def _probe_report(library, r, j: int = 0) -> dict:
    names = library.names
    rep = {"probe": j, "hit": r.hit, "samples": len(r.samples)}
    if not r.hit:
        rep["reason"] = r.reason
        return rep
    rep.update(point=[round(float(x), 4) for x in r.point], voxels=int(len(r.voxels)),
               before={"label": names[r.label_before], "probability": round(float(r.probs_before.max()), 4)},
               after={"label": names[r.label_after], "probability": round(float(r.probs_after.max()), 4)})
    return rep


def write_outputs(out: Path, smap, mapper, extra: dict, probes_report: list[dict], render: bool = True) -> dict:
    """mesh.ply, mesh_friction.ply, map.npz, render.png, trajectory.txt (if tracked), then summary.json."""
    from fusion import save_map, write_ply
    from scenes.formats.files import atomic_write
    from fusion.evaluation import label_accuracy
    from fusion.mesh import recolor
    from fusion.render import render_panels

    t0 = time.perf_counter()
    mesh = smap.extract_mesh("class")
    write_ply(out / "mesh.ply", mesh)
    mesh_f = recolor(mesh, "friction", smap.library.colors())
    write_ply(out / "mesh_friction.ply", mesh_f)
    save_map(smap, out / "map.npz")
    if render and len(mesh.triangles):
        render_panels([_panel(mesh, smap.library, "material (class)"),
                       _panel(mesh_f, smap.library, "friction mean", "friction"),
                       _panel(recolor(mesh, "rgb", smap.library.colors()), smap.library, "colour", "rgb")],
                      out / "render.png")
    if mapper.tracked:
        _write_trajectory(out / "trajectory.txt", mapper)
    accuracy = None
    if len(mapper.truth):
        truth, _ = mapper.truth.vertex_truth(mesh.vertices, 3 * smap.settings.voxel_size)
        accuracy = label_accuracy(mesh.properties["label"], truth)
    n = len(mapper.seq.frames)
    secs = dict(mapper.seconds, export=time.perf_counter() - t0)
    summary = {
        "materials": smap.library.names,
        "frames": {"total": n, "used": len(mapper.used), "skipped": mapper.skipped},
        "voxels": {"allocated": smap.block_count() * smap.voxels_per_block, "by_material": _voxel_counts(smap)},
        "vertices": {"total": int(len(mesh.vertices)), "by_material": _vertex_counts(mesh, smap.library)},
        "label_accuracy": accuracy,
        "tracked": mapper.tracked,
        "probes": probes_report,
        "timings_s": {k: round(v, 3) for k, v in secs.items()},
        "fps": round(len(mapper.used) / max(sum(mapper.seconds.values()), 1e-9), 2),
        **extra,
    }
    atomic_write(out / "summary.json", lambda f: f.write((json.dumps(summary, indent=1) + "\n").encode()))
    return summary


def _replace_folder(tmp: Path, out: Path) -> None:
    """Move a completely written folder ``tmp`` to ``out``, replacing an older ``out`` only at the end."""
    import shutil

    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _out_folder(path: str) -> Path:
    """An output folder path; its parent folders are created (the folder itself only when writing)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{parent}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


# -------------------------------------------------------------------------------------------- commands

def cmd_process(a: argparse.Namespace) -> int:
    from fusion import SemanticMap
    from scenes.formats.probes import parse_probes
    from scenes.formats.files import read_json

    library = _library(a.library)
    seq, fmt, report = _read_sequence(a.seq, a.format, a.intrinsics)
    intr = seq.intrinsics
    probes = parse_probes(read_json(Path(a.probes)), a.probes, len(seq.frames), intr.width, intr.height) \
        if a.probes else []
    out = _out_folder(a.out)
    model = None
    if a.segmenter == "onnx":
        from segmentation import Segmenter

        if bool(a.fastsam) != bool(a.segformer):
            raise InputError("--fastsam and --segformer go together (both ONNX model files)")
        model = Segmenter(a.fastsam, a.segformer, library=library, threads=a.threads) if a.fastsam \
            else Segmenter.from_default(library, threads=a.threads)
    smap = SemanticMap(library, a.preset, voxel_size=a.voxel_size, depth_max=a.depth_max, device=a.device,
                       block_count=_block_count(seq, a.voxel_size, a.depth_max))
    mapper = Mapper(seq, smap, a.segmenter, model)
    print(f"{a.seq}: {fmt} sequence, {len(seq.frames)} frames {intr.width}x{intr.height}"
          + (", no poses: tracking the camera frame to model" if mapper.tracked else ""))
    for note in report.notes:
        print(f"  note: {note}")
    if a.resume:
        mapper.load_checkpoint(out)
        print(f"resuming at frame {mapper.next_frame} from {out / 'checkpoint.json'}")
    created = not out.exists()
    try:
        progress = Progress(len(seq.frames) - mapper.next_frame, "fusing", always=a.progress)
        mapper.run(progress, out, a.checkpoint_every)
        progress.close()
        probes_report = apply_probes(mapper.smap, probes, seq, mapper.trajectory if mapper.tracked else None)
        out.mkdir(exist_ok=True)
    except InputError:
        if created and out.exists():
            import shutil

            shutil.rmtree(out)
        raise
    extra = {"sequence": {"path": str(a.seq), "format": fmt,
                          "reader_skipped": [{"item": s.item, "reason": s.reason} for s in report.skipped],
                          "notes": list(report.notes)},
             "segmenter": a.segmenter, "preset": mapper.smap.preset.name, "voxel_size": a.voxel_size}
    summary = write_outputs(out, mapper.smap, mapper, extra, probes_report, render=not a.no_render)
    _clear_checkpoint(out)
    acc = summary["label_accuracy"]
    print(f"used {summary['frames']['used']}/{summary['frames']['total']} frames "
          f"({len(summary['frames']['skipped'])} skipped), {summary['vertices']['total']} vertices"
          + (f", label accuracy {acc:.1%}" if acc is not None else "") + f"; wrote {out}/")
    return 0


def _parse_cli_probe(a: argparse.Namespace, n_frames: int = 1 << 30, width: int = 1 << 30,
                     height: int = 1 << 30) -> dict:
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

    if a.pixel is not None and (a.frame is None or a.seq is None):
        raise InputError("--pixel needs --frame I and --seq SEQ (the camera pose and intrinsics of that frame)")
    smap = load_map(a.map)
    seq = None
    if a.pixel is not None:
        seq, _, _ = _read_sequence(a.seq, "auto", None)
        probe = _parse_cli_probe(a, len(seq.frames), seq.intrinsics.width, seq.intrinsics.height)
    else:
        probe = _parse_cli_probe(a)
    if smap.block_count() == 0:
        raise InputError(f"{a.map}: the map is empty; there is no surface to probe")
    rep = apply_probes(smap, [probe], seq)[0]
    if not rep["hit"]:
        raise InputError(f"no surface: {rep['reason']} (the map is unchanged)")
    save_map(smap, a.map)
    r = smap.query(rep["point"])
    print(f"hit {rep['point']} ({rep['voxels']} voxels updated with {rep['samples']} samples)")
    print(f"  before: {rep['before']['label']} {rep['before']['probability']:.1%}")
    print(f"  after:  {rep['after']['label']} {rep['after']['probability']:.1%}")
    _print_distribution("now at the contact", r.probs[0], smap.library.names)
    return 0


def cmd_query(a: argparse.Namespace) -> int:
    import math

    from fusion import load_map

    smap = load_map(a.map)
    r = smap.query([a.point])
    names = smap.library.names

    def num(x: float) -> float | None:
        return round(float(x), 6) if math.isfinite(x) else None

    observed = bool(r.observed[0])
    print(json.dumps({"point": a.point, "observed": observed, "label": names[int(r.label[0])] if observed else None,
                      "confidence": num(r.confidence[0]), "entropy": num(r.entropy[0]),
                      "friction_mean": num(r.friction_mean[0]), "friction_std": num(r.friction_std[0]),
                      "probabilities": {n: num(p) for n, p in zip(names, r.probs[0])}}, indent=1))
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
    import shutil
    import tempfile

    from scenes import make_scene, write_sequence

    seq = make_scene(a.name, noise=a.noise, frames=a.frames, width=a.width, height=a.height, seed=a.seed)
    out = _out_folder(a.out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        progress = Progress(len(seq.frames), "rendering", always=a.progress)
        frames = []
        for f in seq.frames:
            frames.append(f)
            progress.update(1)
        progress.close()
        seq.frames = frames
        write_sequence(seq, tmp)
        _replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"wrote {out}/: scene {a.name}, {len(frames)} frames {a.width}x{a.height}, "
          f"noise {'on' if a.noise else 'off'}")
    return 0


def cmd_view(a: argparse.Namespace) -> int:
    from fusion import load_map, read_ply

    path = Path(a.file)
    if path.suffix == ".npz":
        smap = load_map(path)
        mesh, library = smap.extract_mesh("class"), smap.library
    elif path.suffix == ".ply":
        from inference.library import default_library

        mesh, library = read_ply(path), default_library()
    else:
        raise InputError(f"{path}: can show a .ply mesh or a .npz map")
    if not len(mesh.triangles):
        raise InputError(f"{path}: the mesh has no triangles")
    panel = _panel(mesh, library, path.name, "class" if path.suffix == ".npz" else "rgb")
    if os.environ.get("DISPLAY") and not a.screenshot:
        from fusion.render import to_polydata
        import pyvista as pv

        p = pv.Plotter()
        p.add_mesh(to_polydata(panel.vertices, panel.triangles, panel.colors), scalars="rgb", rgb=True)
        p.show()
        return 0
    shot = Path(a.screenshot or path.with_suffix(".png"))
    from fusion.render import render_panels

    render_panels([panel], shot)
    print(f"no display: wrote {shot}" if not a.screenshot else f"wrote {shot}")
    return 0


# ------------------------------------------------------------------------------------------------ demo

DEMO_SCENES = ("cone", "board", "ice")
DEMO_CONTACT_RADIUS = 0.05
DEMO_CONTACT_SPACING = 0.04
DEMO_DRAG_SAMPLES = 60
"""One drag per contact: a contiguous held-out run of the true material (a 60-line block of the data)."""


def _objects(mesh, truth_label, truth_inst, seq) -> list[dict]:
    """Per ground-truth object: its vertices' indices, true material, and the map's label and confidence."""
    out = []
    for inst in seq.instances:
        sel = np.flatnonzero(truth_inst == inst["id"])
        if len(sel) < 20:
            continue
        labels = mesh.properties["label"][sel]
        known = labels[labels != UNKNOWN_LABEL]
        if not len(known):
            continue
        top = int(np.bincount(known).argmax())
        out.append({"id": inst["id"], "name": inst["name"], "true": inst["true_material"],
                    "looks_like": inst["looks_like"], "vertices": sel, "label": top,
                    "share": float(np.mean(labels == top)),
                    "confidence": float(mesh.properties["confidence"][sel][labels == top].mean())})
    return out


def _contact_points(points, spacing: float):
    """One contact per ``spacing`` cell over an object's surface points (the point nearest each cell's mean)."""
    cells = np.floor(points / spacing).astype(np.int64)
    _, inv = np.unique(cells, axis=0, return_inverse=True)
    inv = inv.ravel()
    mean = np.zeros((inv.max() + 1, 3))
    np.add.at(mean, inv, points)
    mean /= np.bincount(inv)[:, None]
    d = np.linalg.norm(points - mean[inv], axis=1)
    order = np.lexsort((d, inv))
    first = order[np.r_[True, inv[order][1:] != inv[order][:-1]]]
    return points[first]


def _demo_scene(name: str, segmenter, library, out: Path, rng, progress_always: bool) -> dict:
    from fusion import SemanticMap, save_map, write_ply
    from fusion.evaluation import label_accuracy
    from fusion.mesh import recolor
    from fusion.render import render_panels
    from scenes import make_scene
    from scenes.synthetic.groundtruth import friction_truth

    seq = make_scene(name, noise=True)
    smap = SemanticMap(library, "default", voxel_size=0.01, depth_max=3.5)
    mapper = Mapper(seq, smap, "onnx", segmenter)
    progress = Progress(len(seq.frames), f"{name:6s}", always=progress_always)
    mapper.run(progress)
    progress.close()
    before = smap.extract_mesh("class")
    truth_label, truth_inst = mapper.truth.vertex_truth(before.vertices, 3 * smap.settings.voxel_size)
    objs = _objects(before, truth_label, truth_inst, seq)
    write_ply(out / f"{name}_vision.ply", before)
    contacts_all, rows = [], []
    for o in objs:
        o["probes"], o["samples"] = 0, 0
        if library.names[o["label"]] == o["true"]:
            continue
        contacts = _contact_points(before.vertices[o["vertices"]].astype(np.float64), DEMO_CONTACT_SPACING)
        material = library.materials[library.index(o["true"])]
        for c in contacts:
            samples = friction_truth(material, rng, DEMO_DRAG_SAMPLES)[1]
            r = smap.probe_point(c, samples, DEMO_CONTACT_RADIUS)
            if r.hit:
                o["probes"] += 1
                o["samples"] += len(samples)
                contacts_all.append(r.point)
    after = smap.extract_mesh("class")
    truth_after, inst_after = mapper.truth.vertex_truth(after.vertices, 3 * smap.settings.voxel_size)
    objs_after = {o["id"]: o for o in _objects(after, truth_after, inst_after, seq)}
    for o in objs:
        a = objs_after.get(o["id"])
        rows.append({"scene": name, "object": o["name"], "true": o["true"],
                     "vision": library.names[o["label"]], "vision_p": o["confidence"],
                     "after": library.names[a["label"]] if a else "-", "after_p": a["confidence"] if a else 0.0,
                     "probes": o["probes"], "samples": o["samples"], "camouflaged": o["true"] != o["looks_like"]})
    write_ply(out / f"{name}_corrected.ply", after)
    save_map(smap, out / f"{name}_map.npz")
    markers = np.array(contacts_all) if contacts_all else None
    render_panels([_panel(recolor(before, "rgb", library.colors()), library, f"{name}: colour", "rgb"),
                   _panel(before, library, f"{name}: vision only"),
                   _panel(after, library, f"{name}: after {len(contacts_all)} touch probes", markers=markers)],
                  out / f"{name}.png")
    return {"rows": rows, "accuracy_before": label_accuracy(before.properties["label"], truth_label),
            "accuracy_after": label_accuracy(after.properties["label"], truth_after),
            "frames": len(mapper.used)}


def cmd_demo(a: argparse.Namespace) -> int:
    from scenes.formats.files import atomic_write
    from inference.library import default_library
    from segmentation import Segmenter

    out = _out_folder(a.out)
    out.mkdir(parents=True, exist_ok=True)
    library = default_library()
    segmenter = Segmenter.from_default(library, threads=a.threads)
    rng = np.random.default_rng(a.seed)
    t0 = time.perf_counter()
    results = {name: _demo_scene(name, segmenter, library, out, rng, a.progress) for name in a.scenes}
    print()
    head = f"{'scene':6s} {'object':18s} {'true':12s} {'vision (p)':22s} {'after probes (p)':22s} probes"
    print(head)
    print("-" * len(head))
    for name, res in results.items():
        for r in res["rows"]:
            mark = " <- camouflaged" if r["camouflaged"] else ""
            probes = f"{r['probes']} x {r['samples'] // max(r['probes'], 1)} samples" if r["probes"] else "-"
            print(f"{name:6s} {r['object'][:18]:18s} {r['true']:12s} {r['vision']:>12s} ({r['vision_p']:.2f})"
                  f"        {r['after']:>12s} ({r['after_p']:.2f})        {probes}{mark}")
    print()
    for name, res in results.items():
        print(f"{name:6s} mesh label accuracy: vision only {res['accuracy_before']:.1%}, "
              f"after probes {res['accuracy_after']:.1%}")
    camo = [r for res in results.values() for r in res["rows"] if r["camouflaged"]]
    fixed = sum(r["after"] == r["true"] for r in camo)
    print(f"\ncamouflaged objects corrected: {fixed}/{len(camo)}; {time.perf_counter() - t0:.0f} s; "
          f"meshes and pictures in {out}/")
    atomic_write(out / "demo.json", lambda f: f.write((json.dumps(results, indent=1) + "\n").encode()))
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
    from inference.presets import PRESETS

    ap = _Parser(prog="app.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                 epilog="Run `python app.py COMMAND --help` for each command's options.")
    ap.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def add(name: str, help_: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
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

    p = add("process", "map an RGB-D sequence folder: writes mesh.ply, mesh_friction.ply, map.npz, "
                       "summary.json and render.png to --out", cmd_process)
    p.add_argument("seq", help="sequence folder (canonical, TUM RGB-D, Redwood or ScanNet layout)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--format", default="auto", choices=["auto", "canonical", "tum", "redwood", "scannet"],
                   help="sequence layout (default: detect)")
    p.add_argument("--segmenter", default="onnx", choices=["onnx", "labels", "none"],
                   help="class evidence: the bundled ONNX pipeline, the sequence's labels/ images, or none "
                        "(default onnx)")
    p.add_argument("--voxel-size", type=_positive(float), default=0.01, help="voxel edge in metres (default 0.01)")
    p.add_argument("--depth-max", type=_positive(float), default=5.0, help="ignore depth beyond this (m, default 5)")
    p.add_argument("--probes", help="probes.json to apply after fusion (see README: probes)")
    p.add_argument("--intrinsics", help="camera intrinsics JSON (width, height, fx, fy, cx, cy) for TUM, Redwood "
                                        "or ScanNet folders")
    p.add_argument("--preset", default="default", choices=sorted(PRESETS),
                   help="inference settings: the calibrated default or the seed paper's (default: default)")
    p.add_argument("--library", help="material library JSON (default: the shipped one)")
    p.add_argument("--device", default="CPU:0", help="Open3D device, e.g. CPU:0 or CUDA:0 (default CPU:0)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads per model")
    p.add_argument("--fastsam", metavar="ONNX", help="a FastSAM / YOLOv8-seg ONNX export (with --segformer; "
                                                     "default: the bundled models)")
    p.add_argument("--segformer", metavar="ONNX", help="a SegFormer ONNX export whose class names map to the "
                                                       "library (see README: segmentation)")
    p.add_argument("--checkpoint-every", type=int, default=25, metavar="N",
                   help="write a checkpoint into --out every N frames (0: never; default 25)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--no-render", action="store_true", help="skip render.png")
    progress_flag(p)

    def probe_location(p: argparse.ArgumentParser) -> None:
        g = p.add_mutually_exclusive_group(required=True)
        g.add_argument("--point", nargs=3, type=_finite, metavar=("X", "Y", "Z"), help="a world point")
        g.add_argument("--ray", nargs=6, type=_finite, metavar=("OX", "OY", "OZ", "DX", "DY", "DZ"),
                       help="a world ray: origin and direction")
        g.add_argument("--pixel", nargs=2, type=_finite, metavar=("U", "V"),
                       help="a pixel of frame --frame of sequence --seq")

    p = add("probe", "touch the map: apply friction samples at a point, ray or pixel; updates MAP in place",
            cmd_probe)
    p.add_argument("map", help="map.npz written by process")
    p.add_argument("--friction", nargs="+", type=_finite, required=True, metavar="V",
                   help="measured friction coefficient(s), in the order measured")
    probe_location(p)
    p.add_argument("--frame", type=int, help="frame index for --pixel")
    p.add_argument("--seq", help="sequence folder for --pixel")
    p.add_argument("--radius", type=_finite, help="contact radius in metres (default: the map's)")

    p = add("query", "print class probabilities and friction at a point, as JSON", cmd_query)
    p.add_argument("map", help="map.npz")
    p.add_argument("--point", nargs=3, type=_finite, required=True, metavar=("X", "Y", "Z"))

    p = add("export", "write the map's mesh as PLY with per-vertex label, confidence and friction", cmd_export)
    p.add_argument("map", help="map.npz")
    p.add_argument("--out", required=True, help="output .ply")
    p.add_argument("--color", default="class", choices=["class", "friction", "entropy", "rgb"],
                   help="vertex colours (default class)")

    p = add("scene", "write a synthetic sequence (cone, board, ice, room or random:SEED) in the canonical "
                     "format", cmd_scene)
    p.add_argument("name", help="cone, board, ice, room or random:SEED")
    p.add_argument("--out", required=True, help="sequence folder to write")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="simulate RealSense D435 depth noise (default on)")
    p.add_argument("--frames", type=_positive(int), help="number of frames (default: the scene's)")
    p.add_argument("--width", type=_positive(int), default=640)
    p.add_argument("--height", type=_positive(int), default=480)
    p.add_argument("--seed", type=int, default=0)
    progress_flag(p)

    p = add("view", "show a mesh (.ply) or map (.npz); without a display, write a PNG", cmd_view)
    p.add_argument("file", help=".ply or .npz")
    p.add_argument("--screenshot", help="write this PNG instead of opening a window")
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
