"""The Redwood / Open3D reconstruction layout, read.

    color/ (or image/, rgb/)  colour images, PNG or JPEG        depth/  16-bit PNG, 1000 units per metre
    NAME.log                  Redwood trajectory (optional): per frame a line of three integers, then the
                              4x4 camera-to-world matrix in four rows
    NAME.json                 the camera: Open3D's PinholeCameraIntrinsic (width, height, intrinsic_matrix
                              column-major) or {"width", "height", "fx", "fy", "cx", "cy"[, "depth_scale"]}

Colour and depth images are paired in natural sort order and the trajectory's k-th pose belongs to the k-th
pair (as Open3D reads it). The layout has no timestamps: frame k is at k / ``FPS`` seconds. Without a .log
file the poses are unknown (NaN, see ``has_poses``). A frame whose pose is not rigid, or whose colour or
depth image has another size than most, is left out and listed in the ``ReadReport``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.common import (COLOR_SUFFIXES, DEPTH_SUFFIXES, FolderFrames, ReadReport, check_image_size,
                                   depth_scale_given, given_intrinsics, leave_out, list_images, load_color,
                                   load_depth, matched_size, open_folder, pose_faults, read_intrinsics_file,
                                   unknown_poses)
from scenes.formats.files import read_json, read_text
from scenes.sequence import Frame, Sequence

COLOR_DIRS = ("color", "image", "rgb")
"""Names the colour folder goes by, in Open3D's examples and the Redwood downloads."""
REDWOOD_DEPTH_SCALE = 1000.0
FPS = 30.0
"""Frame rate assumed for timestamps (the Redwood recordings are 30 Hz)."""


def read_log(path: Path) -> tuple[np.ndarray, dict[int, str]]:
    """((N, 4, 4) camera-to-world poses from a Redwood .log trajectory, {index: reason} for those that are
    not rigid (see ``pose_faults``))."""
    lines = [(n, line.split()) for n, line in enumerate(read_text(path).splitlines(), start=1) if line.strip()]
    if not lines:
        raise InputError(f"{path}: no poses")
    if len(lines) % 5:
        raise InputError(f"{path}: {len(lines)} non-empty lines; a .log trajectory has 5 per pose (a line of "
                         f"3 integers, then the 4 rows of the matrix)")
    rows = []
    for k, (n, parts) in enumerate(lines):
        header = k % 5 == 0
        if len(parts) != (3 if header else 4):
            raise InputError(f"{path}: line {n}: expected {3 if header else 4} numbers, got {len(parts)}")
        try:
            values = [int(x) for x in parts] if header else [float(x) for x in parts]
        except ValueError:
            raise InputError(f"{path}: line {n}: not {'an integer' if header else 'a number'} in "
                             f"{' '.join(parts)!r}") from None
        if not header:
            rows.append(values)
    poses = np.array(rows, dtype=np.float64).reshape(-1, 4, 4)
    return poses, pose_faults(poses, [f"{path}: pose {i} (line {lines[5 * i][0]})" for i in range(len(poses))])


def _camera_file(root: Path) -> Path | None:
    """The one JSON file in ``root`` that describes a camera (has intrinsic_matrix or fx), or None."""
    found = [p for p in sorted(root.glob("*.json")) if not p.name.startswith(".")
             and isinstance(d := read_json(p), dict) and ("intrinsic_matrix" in d or "fx" in d)]
    if len(found) > 1:
        raise InputError(f"{root}: several camera intrinsic files ({', '.join(p.name for p in found)}); keep one")
    return found[0] if found else None


def _intrinsics(root: Path, given: Intrinsics | str | Path | None) -> tuple[Intrinsics, float | None, str]:
    """(intrinsics, depth scale or None, where they came from): ``given``, else the folder's camera .json."""
    if given is not None:
        return given_intrinsics(given)
    path = _camera_file(root)
    if path is None:
        raise InputError(f"{root}: intrinsics missing: no camera .json (Open3D PinholeCameraIntrinsic with "
                         f"width, height, intrinsic_matrix); add one or pass the intrinsics")
    intr, scale = read_intrinsics_file(path)
    return intr, scale, str(path)


def _folders(root: Path) -> tuple[Path, Path]:
    """(colour folder, depth folder), each required once."""
    colors = [root / d for d in COLOR_DIRS if (root / d).is_dir()]
    depth = root / "depth"
    if len(colors) > 1:
        raise InputError(f"{root}: several colour folders ({', '.join(d.name + '/' for d in colors)}); keep one")
    if not colors:
        raise InputError(f"{root}: no colour folder (looked for {', '.join(d + '/' for d in COLOR_DIRS)})"
                         + (" for the images in depth/" if depth.is_dir() else ""))
    if not depth.is_dir():
        raise InputError(f"{depth}: missing; the colour images in {colors[0].name}/ need depth images")
    return colors[0], depth


def read_redwood(folder: str | Path, intrinsics: Intrinsics | str | Path | None = None,
                 depth_scale: float | None = None) -> Sequence:
    """Check and open a Redwood / Open3D folder; frames are decoded when accessed.

    ``intrinsics``: an ``Intrinsics`` or a JSON file (see ``read_intrinsics_file``); by default the camera
    .json in the folder. ``depth_scale`` (stored units per metre) replaces the camera file's and the format's
    1000. Bad frames are left out (see the module docstring); any other problem raises ``InputError`` naming
    the file.
    """
    root = open_folder(folder)
    color_dir, depth_dir = _folders(root)
    colors = list_images(color_dir, COLOR_SUFFIXES)
    depths = list_images(depth_dir, DEPTH_SUFFIXES)
    for d, files in ((color_dir, colors), (depth_dir, depths)):
        if not files:
            raise InputError(f"{d}: no images")
    if len(colors) != len(depths):
        raise InputError(f"{depth_dir}: {len(depths)} depth images but {color_dir} has {len(colors)} colour "
                         f"images (they are paired in sorted order)")
    n = len(colors)
    size, faults = matched_size(colors, depths)
    intr, file_scale, source = _intrinsics(root, intrinsics)
    scale, scale_notes = depth_scale_given(depth_scale, file_scale, REDWOOD_DEPTH_SCALE, source)
    check_image_size(intr, size, colors[0], source)
    notes = (f"intrinsics: {source}", *scale_notes)
    logs = [p for p in sorted(root.glob("*.log")) if not p.name.startswith(".")]
    if len(logs) > 1:
        raise InputError(f"{root}: several .log trajectories ({', '.join(p.name for p in logs)}); keep one")
    if logs:
        poses, bad_poses = read_log(logs[0])
        if len(poses) != n:
            raise InputError(f"{logs[0]}: {len(poses)} poses but {color_dir} has {n} frames")
        faults = {**faults, **bad_poses}
    else:
        poses = unknown_poses(n)
        notes += ("no .log trajectory: poses unknown",)
    keep, skipped = leave_out([p.relative_to(root).as_posix() for p in colors], faults, str(color_dir))
    colors, depths, poses = [colors[i] for i in keep], [depths[i] for i in keep], poses[keep]
    stamps = keep / FPS

    def load(i: int) -> Frame:
        return Frame(color=load_color(colors[i], size), depth=load_depth(depths[i], scale, size),
                     labels=None, instances=None, pose=poses[i].copy(), timestamp=float(stamps[i]))

    report = ReadReport(skipped=tuple(skipped), notes=notes)
    return Sequence(intrinsics=intr, frames=FolderFrames(poses, stamps, load, report), name=root.name,
                    depth_scale=scale)
