"""The Microsoft 7-Scenes / 3DMatch RGB-D layout (a 7-Scenes ``seq-NN/`` folder, a 3DMatch ``seq-NN/``),
read and written. The frames sit directly in the folder:

    frame-NNNNNN.color.png   8-bit RGB (or frame-NNNNNN.color.jpg)
    frame-NNNNNN.depth.png   16-bit millimetres; 0, and 65535 where 7-Scenes has no depth, are invalid
    frame-NNNNNN.pose.txt    4x4 camera-to-world (optional: without any pose file the poses are unknown)
    camera-intrinsics.txt    3x3 camera matrix (3DMatch writes it, beside the frames or in the scene folder
                             above the seq-NN folders; 7-Scenes has none)

Frames are ordered by their number N and are at N / ``FPS`` seconds. Without camera-intrinsics.txt the camera
is ``KINECT_V1`` (the report notes it). A frame that lacks its colour or depth image (or its pose file, when
there are pose files), whose pose is not rigid, or whose colour or depth image has another size than most,
is left out and listed in the ``ReadReport``.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.common import (FolderFrames, ReadReport, check_frame_shape, check_image_size,
                                   depth_scale_given, given_intrinsics, has_poses, leave_out, load_color,
                                   load_depth, matched_size, matrix_intrinsics, open_folder, pose_faults,
                                   read_matrix, unknown_poses)
from scenes.formats.files import atomic_write_bytes, write_depth_png, write_png
from scenes.sequence import Frame, Sequence

SEVENSCENES_DEPTH_SCALE = 1000.0
"""Depth units per metre of 7-Scenes and 3DMatch depth images (millimetres)."""
NO_DEPTH = 65535
"""The depth value 7-Scenes stores where the sensor gave none."""
FPS = 30.0
"""The Kinect's frame rate, used for timestamps (the layout has none)."""
KINECT_V1 = Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
"""The Kinect v1 camera that the Microsoft Research 7-Scenes dataset page gives (640x480, focal length 585,
principal point (320, 240)); the camera of a folder without camera-intrinsics.txt."""
INTRINSICS_FILE = "camera-intrinsics.txt"
_SUFFIXES = {"color": (".png", ".jpg"), "depth": (".png",), "pose": (".txt",)}
_WHAT = {"color": "colour image", "depth": "depth image", "pose": "pose file"}
_FRAME_RE = re.compile(r"^frame-(\d+)\.(color|depth|pose)(\.[A-Za-z]+)$")


def looks_like_sevenscenes(root: Path) -> bool:
    """Whether ``root`` holds 7-Scenes / 3DMatch frame images or a camera-intrinsics.txt."""
    return (root / INTRINSICS_FILE).is_file() or any(root.glob("frame-*.depth.png")) or \
        any(root.glob("frame-*.color.*"))


def _frame_files(root: Path) -> dict[str, dict[int, Path]]:
    """{"color"|"depth"|"pose": {N: path}} for the frame-N.* files of ``root`` (other files are ignored); a
    frame file with the wrong suffix, or two files of one kind for a frame, raises ``InputError``."""
    files: dict[str, dict[int, Path]] = {kind: {} for kind in _SUFFIXES}
    for p in sorted(root.iterdir()):
        m = _FRAME_RE.match(p.name)
        if m is None:
            continue
        n, kind, suffix = int(m.group(1)), m.group(2), m.group(3).lower()
        if suffix not in _SUFFIXES[kind] or not p.is_file():
            raise InputError(f"{p}: unexpected entry; {kind} files are frame-NNNNNN.{kind}"
                             f"{'/'.join(_SUFFIXES[kind])}")
        if n in files[kind]:
            raise InputError(f"{p}: frame {n} also has {files[kind][n].name}; keep one")
        files[kind][n] = p
    if not files["color"] and not files["depth"]:
        inner = sorted(d.name for d in root.iterdir() if d.is_dir() and any(d.glob("frame-*.depth.png")))
        raise InputError(f"{root}: no frame-NNNNNN.color.png and frame-NNNNNN.depth.png images"
                         + (f"; they are in {', '.join(inner)}/: read one of those folders" if inner else ""))
    return files


def _intrinsics(root: Path, given: Intrinsics | str | Path | None,
                size: tuple[int, int]) -> tuple[Intrinsics, float | None, str]:
    """(intrinsics, depth scale or None, where they came from): ``given``, else camera-intrinsics.txt
    beside the frames or in the folder above, else ``KINECT_V1``."""
    if given is not None:
        return given_intrinsics(given)
    for path in (root / INTRINSICS_FILE, root.resolve().parent / INTRINSICS_FILE):
        if path.is_file():
            return matrix_intrinsics(read_matrix(path, 3), size, str(path)), None, str(path)
    return KINECT_V1, None, (f"the Kinect v1 camera of the Microsoft Research 7-Scenes dataset page (no "
                             f"{INTRINSICS_FILE}): fx = fy = 585, cx = 320, cy = 240")


def read_sevenscenes(folder: str | Path, intrinsics: Intrinsics | str | Path | None = None,
                     depth_scale: float | None = None) -> Sequence:
    """Check and open a 7-Scenes / 3DMatch sequence folder; frames are decoded when accessed.

    ``intrinsics``: an ``Intrinsics`` or a JSON file (see ``read_intrinsics_file``); by default
    camera-intrinsics.txt, else ``KINECT_V1`` (the report says which). ``depth_scale`` (stored units per
    metre) replaces the format's 1000. Bad frames are left out (see the module docstring); any other problem
    raises ``InputError`` naming the file.
    """
    root = open_folder(folder)
    files = _frame_files(root)
    kinds = ("color", "depth", "pose") if files["pose"] else ("color", "depth")
    numbers = sorted(set().union(*(files[k] for k in kinds)))
    items, lacking = [], {}
    for i, n in enumerate(numbers):
        items.append(next(files[k][n].name for k in kinds if n in files[k]))
        lack = [_WHAT[k] for k in kinds if n not in files[k]]
        if lack:
            lacking[i] = f"frame {n} has no {' and no '.join(lack)}"
    keep, skipped = leave_out(items, lacking, str(root))
    numbers = np.asarray(numbers)[keep]
    colors = [files["color"][n] for n in numbers]
    depths = [files["depth"][n] for n in numbers]
    notes: tuple[str, ...] = ()
    if files["pose"]:
        poses = np.stack([read_matrix(files["pose"][n]) for n in numbers])
        faults = pose_faults(poses, [str(files["pose"][n]) for n in numbers])
    else:
        poses, faults = unknown_poses(len(numbers)), {}
        notes = ("no frame-NNNNNN.pose.txt files: poses unknown",)
    size, odd = matched_size(colors, depths)
    keep, left = leave_out([p.name for p in colors], {**odd, **faults}, str(root))
    skipped += left
    numbers, poses = numbers[keep], poses[keep]
    colors, depths = [colors[i] for i in keep], [depths[i] for i in keep]
    intr, file_scale, source = _intrinsics(root, intrinsics, size)
    scale, scale_notes = depth_scale_given(depth_scale, file_scale, SEVENSCENES_DEPTH_SCALE, source)
    check_image_size(intr, size, colors[0], source)
    notes += (f"intrinsics: {source}", *scale_notes)
    stamps = numbers.astype(np.float64) / FPS

    def load(i: int) -> Frame:
        return Frame(color=load_color(colors[i], size), depth=load_depth(depths[i], scale, size, NO_DEPTH),
                     labels=None, instances=None, pose=poses[i].copy(), timestamp=float(stamps[i]))

    report = ReadReport(skipped=tuple(skipped), notes=notes)
    return Sequence(intrinsics=intr, frames=FolderFrames(poses, stamps, load, report), name=root.name,
                    depth_scale=scale)


def _matrix_text(m: np.ndarray) -> bytes:
    """A matrix as text, one row a line, each number exact (17 significant digits)."""
    return "".join(" ".join(f"{x:.17g}" for x in row) + "\n" for row in m).encode("ascii")


def write_sevenscenes(seq: Sequence, folder: str | Path) -> Path:
    """Write ``seq`` in the 7-Scenes / 3DMatch layout (``folder`` created if needed); each file is written
    atomically.

    Frame i becomes frame-{i:06d}.color.png and .depth.png (millimetres; depths beyond 65535 mm become 0,
    invalid), and .pose.txt when every pose is known; camera-intrinsics.txt records the camera. Frame files
    of an earlier, longer sequence in the folder are removed. Timestamps, labels and instances are not part
    of the format and are dropped (read back, frame i is at i / 30 s).
    """
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    intr = seq.intrinsics
    known = has_poses(seq)
    names: set[str] = set()
    for i, f in enumerate(seq.frames):
        check_frame_shape(i, f, intr)
        stem = f"frame-{i:06d}"
        write_png(root / f"{stem}.color.png", f.color.astype(np.uint8))
        write_depth_png(root / f"{stem}.depth.png", f.depth, SEVENSCENES_DEPTH_SCALE)
        names |= {f"{stem}.color.png", f"{stem}.depth.png"}
        if known:
            atomic_write_bytes(root / f"{stem}.pose.txt", _matrix_text(f.pose))
            names.add(f"{stem}.pose.txt")
    if not names:
        raise ValueError("write_sevenscenes: the sequence has no frames")
    for p in root.iterdir():
        if _FRAME_RE.match(p.name) and p.name not in names:
            p.unlink()
    atomic_write_bytes(root / INTRINSICS_FILE, _matrix_text(intr.matrix()))
    return root
