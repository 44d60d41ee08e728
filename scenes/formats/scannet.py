"""ScanNet frames as its SensReader exports them, read.

    color/N.jpg                    colour, usually 1296x968      depth/N.png  16-bit millimetres, 640x480
    pose/N.txt                     4x4 camera-to-world; all -inf where ScanNet's tracking failed
    intrinsic/intrinsic_depth.txt  4x4 whose top-left 3x3 is the depth camera matrix

Frames are keyed by N (exports may skip numbers) and ordered by it; colour is resized to the depth size with
area averaging and the depth intrinsics describe the frame. Frames with an invalid (-inf) or otherwise not
rigid pose, or with a colour or depth image of another size than most, are left out and listed in the
``ReadReport``. The export has no timestamps: frame N is at N / ``FPS`` seconds.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.common import (FolderFrames, ReadReport, check_image_size, color_info, common_size,
                                   depth_info, depth_scale_given, given_intrinsics, leave_out, load_color,
                                   load_depth, matrix_intrinsics, open_folder, pose_faults, read_matrix)
from scenes.sequence import Frame, Sequence

SCANNET_DEPTH_SCALE = 1000.0
FPS = 30.0
"""ScanNet's recording rate, used for timestamps."""
_FOLDERS = {"color": (".jpg", ".jpeg", ".png"), "depth": (".png",), "pose": (".txt",)}
_NUMBERED_RE = re.compile(r"^(\d+)(\.[A-Za-z]+)$")


def _numbered(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    """{N: path} for the files N.ext of ``folder``; any other non-hidden entry raises ``InputError``."""
    if not folder.is_dir():
        raise InputError(f"{folder}: missing; a ScanNet export has color/, depth/ and pose/ folders")
    out: dict[int, Path] = {}
    for p in folder.iterdir():
        if p.name.startswith("."):
            continue
        m = _NUMBERED_RE.match(p.name)
        if m is None or m.group(2).lower() not in suffixes or not p.is_file():
            raise InputError(f"{p}: unexpected entry; {folder.name}/ must hold files named N{'/N'.join(suffixes)}")
        n = int(m.group(1))
        if n in out:
            raise InputError(f"{p}: frame {n} also has {out[n].name}")
        out[n] = p
    if not out:
        raise InputError(f"{folder}: no files")
    return out


def _check_partners(files: dict[str, dict[int, Path]]) -> list[int]:
    """The frame numbers, ascending, after checking that colour, depth and pose all have the same ones."""
    for have, lack, what in (("color", "depth", "depth image"), ("depth", "color", "colour image"),
                             ("color", "pose", "pose"), ("pose", "color", "colour image")):
        extra = sorted(files[have].keys() - files[lack].keys())
        if extra:
            raise InputError(f"{files[have][extra[0]]}: frame {extra[0]} has no {what} in {lack}/")
    return sorted(files["color"])


def _intrinsics(root: Path, given: Intrinsics | str | Path | None,
                size: tuple[int, int]) -> tuple[Intrinsics, float | None, str]:
    """(intrinsics, depth scale or None, where they came from): ``given``, else intrinsic_depth.txt."""
    if given is not None:
        return given_intrinsics(given)
    path = root / "intrinsic" / "intrinsic_depth.txt"
    if not path.is_file():
        raise InputError(f"{path}: missing; the depth camera's intrinsics are needed (or pass the intrinsics)")
    return matrix_intrinsics(read_matrix(path)[:3, :3], size, str(path)), None, str(path)


def read_scannet(folder: str | Path, intrinsics: Intrinsics | str | Path | None = None,
                 depth_scale: float | None = None) -> Sequence:
    """Check and open an exported ScanNet scene; frames are decoded when accessed.

    ``intrinsics``: an ``Intrinsics`` or a JSON file (see ``read_intrinsics_file``) for the depth camera; by
    default intrinsic/intrinsic_depth.txt. ``depth_scale`` (stored units per metre) replaces the file's and
    the format's 1000. Bad frames are left out (see the module docstring); any other problem raises
    ``InputError`` naming the file.
    """
    root = open_folder(folder)
    files = {sub: _numbered(root / sub, suffixes) for sub, suffixes in _FOLDERS.items()}
    numbers = np.asarray(_check_partners(files))
    poses = np.stack([read_matrix(files["pose"][n]) for n in numbers])
    invalid = np.isneginf(poses).all(axis=(1, 2))
    if invalid.all():
        raise InputError(f"{root / 'pose'}: every pose is invalid (-inf); there is nothing to map")
    faults = {int(i): "invalid pose (-inf) in the ScanNet export" for i in np.flatnonzero(invalid)}
    valid = np.flatnonzero(~invalid)
    bad = pose_faults(poses[valid], [str(files["pose"][n]) for n in numbers[valid]])
    faults |= {int(valid[k]): reason for k, reason in bad.items()}
    keep, skipped = leave_out([f"pose/{files['pose'][n].name}" for n in numbers], faults, str(root))
    numbers, poses = numbers[keep], poses[keep]
    colors = [files["color"][n] for n in numbers]
    depths = [files["depth"][n] for n in numbers]
    _, odd_colors = common_size(colors, color_info)  # resized to the depth size, but one size throughout
    size, odd_depths = common_size(depths, depth_info)
    keep, odd = leave_out([f"color/{p.name}" for p in colors], {**odd_depths, **odd_colors}, str(root))
    numbers, poses = numbers[keep], poses[keep]
    colors, depths = [colors[i] for i in keep], [depths[i] for i in keep]
    skipped += odd
    intr, file_scale, source = _intrinsics(root, intrinsics, size)
    scale, scale_notes = depth_scale_given(depth_scale, file_scale, SCANNET_DEPTH_SCALE, source)
    check_image_size(intr, size, depths[0], source)
    stamps = numbers.astype(np.float64) / FPS

    def load(i: int) -> Frame:
        return Frame(color=load_color(colors[i], size), depth=load_depth(depths[i], scale, size),
                     labels=None, instances=None, pose=poses[i].copy(), timestamp=float(stamps[i]))

    report = ReadReport(skipped=tuple(skipped), notes=(f"intrinsics: {source}", *scale_notes))
    return Sequence(intrinsics=intr, frames=FolderFrames(poses, stamps, load, report), name=root.name,
                    depth_scale=scale)
