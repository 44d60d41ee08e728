"""The canonical sequence folder: the project's own RGB-D layout, written by ``write_sequence`` and checked
and read by ``read_sequence`` (layout in scenes/README.md).

    intrinsics.json   {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"}
    poses.txt         per frame: timestamp tx ty tz qx qy qz qw (TUM order), camera-to-world
    color/NNNNNN.png  8-bit RGB                 depth/NNNNNN.png   16-bit, depth_scale units per metre
    labels/NNNNNN.png 8-bit material index, 255 = unknown (optional; needs materials.json)
    instances/NNNNNN.png 16-bit instance id, 0 = background (optional)
    materials.json    list of material names     probes.json        see scenes.formats.probes
    ground_truth.json {"scene": name, "instances": [...], "synthetic": true if rendered} (optional)

A frame known to be bad before decoding (a pose line that is not rigid, an image of another size than the
others) keeps its number, since probes.json refers to frames by index: it is a fault of the ``LazyFrames``
(loading it raises ``FrameError``, which a caller skips) and its pose is NaN.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.common import (FolderFrames, ReadReport, check_frame_shape, common_size, depth_scale_given,
                                   load_color, load_depth, open_folder, pose_faults, read_intrinsics_file,
                                   unknown_poses, write_intrinsics_file)
from scenes.formats.files import (PNG_GRAY, PNG_RGB, PNG_RGBA, FrameError, PngHeader, atomic_write_bytes,
                                  atomic_write_json, data_lines, decode_image, png_header, read_json,
                                  write_depth_png, write_png)
from scenes.formats.probes import parse_probes
from scenes.poses import matrix_to_quaternion, quaternion_to_matrix
from scenes.sequence import Frame, Sequence

DEPTH_SCALE = 1000.0
"""Stored depth units per metre that ``write_sequence`` uses unless the sequence says otherwise."""
UNKNOWN_LABEL = 255
_FRAME_RE = re.compile(r"^(\d{6})\.png$")
# Image folders: (required, allowed (bit depth, colour type) pairs, description for messages).
_IMAGES = {
    "color": (True, {(8, PNG_RGB), (8, PNG_RGBA)}, "8-bit RGB"),
    "depth": (True, {(16, PNG_GRAY)}, "16-bit grey"),
    "labels": (False, {(8, PNG_GRAY)}, "8-bit grey"),
    "instances": (False, {(16, PNG_GRAY), (8, PNG_GRAY)}, "16-bit grey"),
}


def frame_name(i: int) -> str:
    """The image file name of frame ``i`` (000000.png, 000001.png, ...)."""
    return f"{i:06d}.png"


# ----------------------------------------------------------------------------------------------- writing

def _remove_stale(folder: Path, keep: int) -> None:
    """Delete frame images numbered ``keep`` or more left by an earlier sequence; drop the folder if empty."""
    if folder.is_dir():
        for p in folder.iterdir():
            m = _FRAME_RE.match(p.name)
            if m and int(m.group(1)) >= keep:
                p.unlink()
        if keep == 0 and not any(folder.iterdir()):
            folder.rmdir()


def _layers(f: Frame) -> tuple[str, ...]:
    """The image folders a frame fills."""
    return ("color", "depth") + (("labels",) if f.labels is not None else ()) + \
        (("instances",) if f.instances is not None else ())


def _write_frame(root: Path, i: int, f: Frame, depth_scale: float) -> None:
    name = frame_name(i)
    write_png(root / "color" / name, f.color.astype(np.uint8))
    write_depth_png(root / "depth" / name, f.depth, depth_scale)
    if f.labels is not None:
        write_png(root / "labels" / name, f.labels.astype(np.uint8))
    if f.instances is not None:
        write_png(root / "instances" / name, f.instances.astype(np.uint16))


def pose_line(stamp: str, pose: np.ndarray) -> str:
    """A trajectory line ``stamp tx ty tz qx qy qz qw`` (TUM order, 9 decimals) for a camera-to-world pose."""
    values = (*pose[:3, 3], *matrix_to_quaternion(pose[:3, :3]))
    return f"{stamp} " + " ".join(f"{x:.9f}" for x in values) + "\n"


def write_sequence(seq: Sequence, folder: str | Path) -> Path:
    """Write ``seq`` as a canonical folder (created if needed); each file is written atomically.

    Depth is stored as round(depth * depth_scale) in 16 bits; depths beyond 65535 units become 0 (invalid).
    Labels and instances are written when the frames carry them (all frames or none). Frame images left by
    an earlier, longer sequence in the folder are removed, as are JSON files this sequence has no data for.
    """
    if len(seq.frames) == 0:
        raise ValueError("write_sequence: the sequence has no frames")
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    intr = seq.intrinsics
    scale = float(seq.depth_scale)
    write_intrinsics_file(root / "intrinsics.json", intr, scale)
    lines = []
    layers: tuple[str, ...] = ()
    for i, f in enumerate(seq.frames):
        if i == 0:
            layers = _layers(f)
            for sub in layers:
                (root / sub).mkdir(exist_ok=True)
        elif _layers(f) != layers:
            raise ValueError(f"frame {i}: labels/instances present in some frames but not in others")
        check_frame_shape(i, f, intr)
        _write_frame(root, i, f, scale)
        lines.append(pose_line(f"{f.timestamp:.6f}", f.pose))
    for sub in _IMAGES:
        _remove_stale(root / sub, len(lines) if sub in layers else 0)
    header = "# timestamp tx ty tz qx qy qz qw (camera-to-world; camera x right, y down, z forward)\n"
    atomic_write_bytes(root / "poses.txt", (header + "".join(lines)).encode("ascii"))
    ground_truth = {"scene": seq.name, "instances": list(seq.instances), "synthetic": seq.synthetic} \
        if seq.instances or seq.synthetic else None
    for name, data in (("materials.json", list(seq.materials)), ("probes.json", list(seq.probes)),
                       ("ground_truth.json", ground_truth)):
        if data:
            atomic_write_json(root / name, data)
        else:
            (root / name).unlink(missing_ok=True)
    return root


# ----------------------------------------------------------------------------------------------- reading

def read_poses(path: Path) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """(timestamps (N,), camera-to-world poses (N, 4, 4), {row: reason} for the bad poses) from a TUM-format
    trajectory file.

    Blank lines and lines starting with '#' are skipped; any other line must hold 8 numbers, the timestamp
    finite. A pose that is not finite or whose quaternion is not of unit norm (within ``ROTATION_TOLERANCE``,
    see ``pose_faults``) is a fault of its row, its pose NaN; if every pose is bad, ``InputError``.
    """
    rows, names = [], []
    for lineno, s in data_lines(path):
        parts = s.split()
        if len(parts) != 8:
            raise InputError(f"{path}: line {lineno}: expected 8 numbers (timestamp tx ty tz qx qy qz qw), "
                             f"got {len(parts)}")
        try:
            row = [float(x) for x in parts]
        except ValueError:
            raise InputError(f"{path}: line {lineno}: not a number in {s!r}") from None
        if not math.isfinite(row[0]):
            raise InputError(f"{path}: line {lineno}: the timestamp is NaN or infinite")
        rows.append(row)
        names.append(f"{path}: line {lineno}")
    if not rows:
        raise InputError(f"{path}: no poses")
    a = np.array(rows, dtype=np.float64)
    q = a[:, 4:]
    norm = np.linalg.norm(q, axis=1)
    usable = np.isfinite(norm) & (norm > 0)  # the others are reported by check_poses
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = quaternion_to_matrix(np.where(usable[:, None], q, [0.0, 0.0, 0.0, 1.0]))
    poses[:, :3, 3] = a[:, 1:4]
    faults = pose_faults(poses, names, quaternions=q)
    poses[list(faults)] = np.nan
    return a[:, 0], poses, faults


_UNPOSED_FPS = 30.0
"""Timestamps of a folder without poses.txt: frame i at i / 30 s."""


def _count_frames(folder: Path) -> int:
    if not folder.is_dir():
        raise InputError(f"{folder}: missing (a sequence needs color/ and depth/ images)")
    n = sum(1 for p in folder.iterdir() if _FRAME_RE.match(p.name))
    if n == 0:
        raise InputError(f"{folder}: no NNNNNN.png frame images")
    return n


def _list_frames(folder: Path, n: int, poses_path: Path) -> None:
    """Check that ``folder`` holds exactly 000000.png .. (n-1).png (hidden files ignored)."""
    names = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
    for name in names:
        if not _FRAME_RE.match(name):
            raise InputError(f"{folder / name}: unexpected file; images must be named NNNNNN.png "
                             f"(000000.png, 000001.png, ...)")
    numbers = [int(_FRAME_RE.match(nm).group(1)) for nm in names]
    if numbers != list(range(len(numbers))):
        missing = sorted(set(range(max(numbers, default=-1) + 1)) - set(numbers))
        raise InputError(f"{folder}: frame images are not numbered consecutively from 000000.png "
                         f"(missing {frame_name(missing[0]) if missing else 'none'})")
    if len(numbers) != n:
        raise InputError(f"{folder}: {len(numbers)} images but {poses_path} has {n} poses" if poses_path.exists()
                         else f"{folder}: {len(numbers)} images but color/ has {n}")


def _check_header(path: Path, sub: str) -> PngHeader:
    """The header of an image of folder ``sub``, checked to be of the kind that folder holds."""
    _, allowed, describe = _IMAGES[sub]
    h = png_header(path)
    if (h.bit_depth, h.color_type) not in allowed:
        raise InputError(f"{path}: is {h.describe()}; {sub} images must be {describe}")
    return h


def _size_faults(d: Path, sub: str, n: int, intr: Intrinsics) -> dict[int, str]:
    """{frame: reason} for the images of ``d`` (folder ``sub``, frames 0..n-1) whose size differs from most;
    the size most have must be the one intrinsics.json says."""
    paths = [d / frame_name(i) for i in range(n)]
    size, odd = common_size(paths, lambda p: _check_header(p, sub))
    if size != (intr.width, intr.height):
        raise InputError(f"{d}: most images are {size[0]}x{size[1]} but intrinsics.json says "
                         f"{intr.width}x{intr.height}")
    return odd


def _index_image(path: Path, dtypes: tuple[type, ...], size: tuple[int, int]) -> np.ndarray:
    """A decoded label or instance image, which must be single-channel of one of ``dtypes`` and ``size``;
    otherwise ``FrameError`` (the frame is skipped)."""
    img = decode_image(path)
    if img.dtype not in dtypes or img.shape != (size[1], size[0]):
        raise FrameError(f"{path}: decoded as {img.dtype} {img.shape}; expected a single-channel "
                         f"{'/'.join(np.dtype(t).name for t in dtypes)} {size[0]}x{size[1]} image")
    return img


def _read_materials(path: Path) -> list[str]:
    m = read_json(path)
    if not isinstance(m, list) or not all(isinstance(x, str) and x for x in m):
        raise InputError(f"{path}: expected a list of material names")
    if len(m) > UNKNOWN_LABEL:
        raise InputError(f"{path}: at most {UNKNOWN_LABEL} materials (label {UNKNOWN_LABEL} means unknown)")
    if len(set(m)) != len(m):
        raise InputError(f"{path}: duplicate material names")
    return m


def _read_ground_truth(path: Path) -> tuple[list[dict[str, Any]], bool]:
    """(instances, whether the frames are synthetic) from ground_truth.json."""
    g = read_json(path)
    if not isinstance(g, dict) or not isinstance(g.get("instances"), list) or \
            not all(isinstance(x, dict) for x in g["instances"]):
        raise InputError(f"{path}: expected an object with an 'instances' list of objects")
    return g["instances"], g.get("synthetic") is True


def read_sequence(folder: str | Path, depth_scale: float | None = None) -> Sequence:
    """Check and open a canonical folder; frames are decoded when accessed.

    Everything but pixel data is checked here (files present and consecutively numbered, counts matching the
    poses, PNG sizes and bit depths, poses, probes); a frame's pixels are checked when it is loaded. A
    problem of the folder raises ``InputError`` naming the file; a frame whose pose line is not rigid or one
    of whose images has another size than most (which must be the size intrinsics.json says) becomes a fault
    (see the module docstring); loading a frame whose label or instance image is bad raises ``FrameError``.
    ``depth_scale`` (stored units per metre) replaces intrinsics.json's where given.
    """
    root = open_folder(folder)
    intr, file_scale = read_intrinsics_file(root / "intrinsics.json", require_depth_scale=True)
    scale, notes = depth_scale_given(depth_scale, file_scale, DEPTH_SCALE, str(root / "intrinsics.json"))
    poses_path = root / "poses.txt"
    if poses_path.exists():
        timestamps, poses, faults = read_poses(poses_path)
        n = len(poses)
    else:  # a recording without a trajectory: the frames are counted, their poses unknown (the app tracks)
        n = _count_frames(root / "color")
        timestamps, poses, faults = np.arange(n) / _UNPOSED_FPS, unknown_poses(n), {}
    present = []
    for sub, (required, _, _) in _IMAGES.items():
        d = root / sub
        if not d.is_dir():
            if required:
                raise InputError(f"{d}: missing (a sequence needs color/ and depth/ images)")
            continue
        _list_frames(d, n, poses_path)
        faults = {**_size_faults(d, sub, n, intr), **faults}
        present.append(sub)
    if len(faults) == n:
        raise InputError(f"{faults[0]}; every frame of {root} is bad, so there is nothing to map")
    poses[list(faults)] = np.nan
    if faults:
        notes += (f"{len(faults)} bad frame(s) known before decoding, skipped when loaded: "
                  f"{', '.join(map(str, sorted(faults)))}",)
    materials = _read_materials(root / "materials.json") if (root / "materials.json").exists() else []
    if "labels" in present and not materials:
        raise InputError(f"{root / 'labels'}: label images need {root / 'materials.json'} to name the classes")
    probes_path = root / "probes.json"
    probes = parse_probes(read_json(probes_path), str(probes_path), n, intr.width, intr.height) \
        if probes_path.exists() else []
    gt_path = root / "ground_truth.json"
    instances, synthetic = _read_ground_truth(gt_path) if gt_path.exists() else ([], False)
    size = (intr.width, intr.height)

    def load(i: int) -> Frame:
        name = frame_name(i)
        color = load_color(root / "color" / name, size)
        depth = load_depth(root / "depth" / name, scale, size)
        labels = instances_img = None
        if "labels" in present:
            labels = _index_image(root / "labels" / name, (np.uint8,), size)
            bad = (labels >= len(materials)) & (labels != UNKNOWN_LABEL)
            if bad.any():
                raise FrameError(f"{root / 'labels' / name}: label {int(labels[bad][0])} is not an index into "
                                 f"materials.json ({len(materials)} materials) nor {UNKNOWN_LABEL} (unknown)")
        if "instances" in present:
            instances_img = _index_image(root / "instances" / name, (np.uint16, np.uint8), size).astype(np.uint16)
        return Frame(color=color, depth=depth, labels=labels, instances=instances_img, pose=poses[i].copy(),
                     timestamp=float(timestamps[i]))

    frames = FolderFrames(poses, timestamps, load, ReadReport(notes=notes), faults)
    return Sequence(intrinsics=intr, frames=frames, materials=materials, instances=instances, probes=probes,
                    scene=None, name=root.name, depth_scale=scale, synthetic=synthetic)


def write_sequence_folder(seq: Sequence, folder: str | Path,
                          progress: Callable[[int, int], None] | None = None) -> Path:
    """Write ``seq`` as a new canonical folder: the frames are rendered (``progress(done, total)`` after
    each) and written into a temporary folder beside ``folder``, which replaces ``folder`` only when
    complete, so an interrupted write leaves the old folder (or none) behind."""
    out = Path(folder)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        frames = []
        for f in seq.frames:
            frames.append(f)
            if progress is not None:
                progress(len(frames), len(seq.frames))
        write_sequence(replace(seq, frames=frames), tmp)
        old = out.with_name(f".{out.name}.old-{os.getpid()}") if out.exists() else None
        if old is not None:
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
