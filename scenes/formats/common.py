"""What the sequence readers (canonical, TUM, Redwood, ScanNet, 7-Scenes) share: the report of frames left
out, unknown poses, the checks of folders, index paths, image headers, intrinsics, depth scales and poses
they all make before any pixel is decoded, plus frame loading.

A problem of the whole recording raises ``InputError`` with one line that starts with the offending file.
A problem confined to one frame (its pose is not rigid, its image has another size than most) makes that
frame a fault: the dataset readers leave it out and list it as ``Skipped`` in their ``ReadReport``, the
canonical reader keeps the frame numbering and marks it in ``LazyFrames.faults``; only when no frame is left
is it an ``InputError``. Decoding a frame's pixels raises ``FrameError`` so that a caller can skip that frame
and go on.
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence as SequenceABC
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.files import (FrameError, PngHeader, atomic_write_json, decode_image, png_header,
                                  read_json, read_text)
from scenes.poses import rotation_error
from scenes.sequence import Frame, LazyFrames, Sequence

ROTATION_TOLERANCE = 1e-3
"""Largest ``rotation_error`` (and deviation of the bottom row from 0 0 0 1, or of a quaternion's norm from 1)
a pose may have."""
COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png",)
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}


# ------------------------------------------------------------------------------------ what a reader reports

@dataclass(frozen=True)
class Skipped:
    """A frame a reader left out: the file (relative to the sequence folder) and why."""

    item: str
    reason: str


@dataclass(frozen=True)
class ReadReport:
    """What a reader decided on its own: frames left out, and notes such as where the intrinsics came from."""

    skipped: tuple[Skipped, ...] = ()
    notes: tuple[str, ...] = ()


class FolderFrames(LazyFrames):
    """``LazyFrames`` read from a sequence folder, carrying the reader's ``ReadReport``."""

    def __init__(self, poses: np.ndarray, timestamps: np.ndarray, load: Callable[[int], Frame],
                 report: ReadReport, faults: dict[int, str] | None = None):
        super().__init__(poses, timestamps, load, faults)
        self.report = report


def read_report(seq: Sequence) -> ReadReport:
    """The report of the reader that produced ``seq`` (empty for other sequences)."""
    return seq.frames.report if isinstance(seq.frames, FolderFrames) else ReadReport()


def unknown_poses(n: int) -> np.ndarray:
    """(n, 4, 4) NaN poses: how a reader says that the recording has no trajectory."""
    return np.full((n, 4, 4), np.nan)


def has_poses(seq: Sequence) -> bool:
    """Whether every frame of ``seq`` has a known pose (a reader without a trajectory gives NaN poses),
    frames known to be bad (``LazyFrames.faults``, skipped when loaded) aside; False if no other is left."""
    poses = seq.poses
    usable = np.ones(len(poses), dtype=bool)
    if isinstance(seq.frames, LazyFrames):
        usable[list(seq.frames.faults)] = False
    return bool(usable.any()) and bool(np.isfinite(poses[usable]).all())


def leave_out(items: SequenceABC[str], faults: dict[int, str], where: str) -> tuple[np.ndarray, list[Skipped]]:
    """(indices of the frames kept, ascending; a ``Skipped`` for each of ``faults`` {index: reason}) for the
    frames named by ``items`` (not empty). If no frame is left, ``InputError`` names ``where`` and the first
    fault."""
    keep = np.setdiff1d(np.arange(len(items)), np.fromiter(faults, dtype=np.int64, count=len(faults)))
    skipped = [Skipped(items[i], faults[i]) for i in sorted(faults)]
    if not keep.size:
        raise InputError(f"{where}: no usable frame is left ({len(skipped)} left out, the first "
                         f"{skipped[0].item}: {skipped[0].reason})")
    return keep, skipped


# ------------------------------------------------------------------------------------------ folders, text

def open_folder(folder: str | Path) -> Path:
    """``folder`` as a Path, checked to be a directory with at least one non-hidden entry."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"{root}: not a sequence folder ("
                         f"{'a file, not a directory' if root.exists() else 'no such directory'})")
    if not any(not p.name.startswith(".") for p in root.iterdir()):
        raise InputError(f"{root}: empty folder")
    return root


def inside(root: Path, relative: str, where: str) -> Path:
    """The file that an index entry ``relative`` names, which must lie inside ``root`` once resolved.

    ``where`` (file and line) starts the message of the ``InputError`` raised for an absolute path or one
    that leads outside the folder (through ``..`` or a link).
    """
    if Path(relative).is_absolute():
        raise InputError(f"{where}: absolute path {relative!r}; paths must be relative to the sequence folder")
    path = root / relative
    if not path.resolve().is_relative_to(root.resolve()):
        raise InputError(f"{where}: {relative!r} leads outside the sequence folder {root}")
    return path


def _natural_key(name: str) -> list[str | int]:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", name)]


def list_images(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """The non-hidden files of ``folder`` in natural order (2.png before 10.png); any file without one of
    ``suffixes`` (case-insensitive) raises ``InputError``."""
    files = sorted((p for p in folder.iterdir() if not p.name.startswith(".")), key=lambda p: _natural_key(p.name))
    for p in files:
        if not p.is_file() or p.suffix.lower() not in suffixes:
            raise InputError(f"{p}: unexpected entry; {folder.name}/ must hold only {'/'.join(suffixes)} images")
    return files


def read_matrix(path: Path, size: int = 4) -> np.ndarray:
    """A ``size`` x ``size`` float64 matrix written as whitespace-separated numbers (inf and nan are parsed,
    not checked)."""
    tokens = read_text(path).split()
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: not a number in the matrix") from None
    if values.size != size * size:
        raise InputError(f"{path}: expected a {size}x{size} matrix ({size * size} numbers), got {values.size}")
    return values.reshape(size, size)


# ---------------------------------------------------------------------------------------------- headers

@dataclass(frozen=True)
class ImageInfo:
    """What an image file's header says: size in pixels, bits per sample, samples per pixel, container."""

    width: int
    height: int
    bits: int
    channels: int
    kind: str

    def describe(self) -> str:
        return f"a {self.width}x{self.height} {self.bits}-bit {self.channels}-channel {self.kind}"


def _jpeg_info(path: Path) -> ImageInfo:
    """Size and layout from a JPEG's frame header (SOFn), skipping the segments before it."""
    try:
        with open(path, "rb") as f:
            if f.read(2) != b"\xff\xd8":
                raise InputError(f"{path}: not a JPEG file")
            while True:
                head = f.read(2)
                if len(head) < 2 or head[0] != 0xFF:
                    raise InputError(f"{path}: not a readable JPEG (no frame header)")
                code = head[1]
                while code == 0xFF:  # fill bytes before a marker
                    b = f.read(1)
                    if not b:
                        raise InputError(f"{path}: not a readable JPEG (no frame header)")
                    code = b[0]
                if code in _JPEG_STANDALONE:
                    continue
                seg = f.read(2)
                if len(seg) < 2:
                    raise InputError(f"{path}: not a readable JPEG (truncated header)")
                length = int.from_bytes(seg, "big")
                if code in _JPEG_SOF:
                    sof = f.read(6)
                    if len(sof) < 6:
                        raise InputError(f"{path}: not a readable JPEG (truncated header)")
                    return ImageInfo(int.from_bytes(sof[3:5], "big"), int.from_bytes(sof[1:3], "big"), sof[0],
                                     sof[5], "JPEG")
                f.seek(length - 2, 1)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.__class__.__name__})") from None


def image_info(path: Path) -> ImageInfo:
    """The header of a PNG or JPEG file (chosen by its suffix), read without decoding the image."""
    if path.suffix.lower() == ".png":
        h = png_header(path)
        return ImageInfo(h.width, h.height, h.bit_depth, _PNG_CHANNELS.get(h.color_type, 0), "PNG")
    return _jpeg_info(path)


def color_info(path: Path) -> ImageInfo:
    """Header of a colour image, which must be an 8-bit RGB or RGBA PNG or an 8-bit 3-channel JPEG."""
    info = image_info(path)
    ok = info.bits == 8 and (info.channels in (3, 4) if info.kind == "PNG" else info.channels == 3)
    if not ok:
        raise InputError(f"{path}: is {info.describe()}; colour images must be 8-bit RGB (PNG or JPEG)")
    return info


def depth_info(path: Path) -> ImageInfo:
    """Header of a depth image, which must be a 16-bit single-channel PNG."""
    if path.suffix.lower() != ".png":
        raise InputError(f"{path}: depth images must be 16-bit grey PNG files")
    info = image_info(path)
    if info.bits != 16 or info.channels != 1:
        raise InputError(f"{path}: is {info.describe()}; depth images must be 16-bit grey")
    return info


def common_size(paths: SequenceABC[Path],
                info: Callable[[Path], ImageInfo | PngHeader]) -> tuple[tuple[int, int], dict[int, str]]:
    """((width, height) that most of ``paths`` (not empty) have, the earliest such size on a tie;
    {index: reason} for the images whose frames are to be left out). Each header is checked by ``info``: an
    image it rejects (not an image, a truncated or empty file, not of the kind its folder holds) leaves its
    frame out, as one of another size does, unless most of them are rejected: the first rejection is then the
    whole input's ``InputError`` (a folder of the wrong kind of image, not a bad frame)."""
    sizes = np.full((len(paths), 2), -1, dtype=np.int64)
    rejected: dict[int, InputError] = {}
    for i, path in enumerate(paths):
        try:
            h = info(path)
        except InputError as e:
            rejected[i] = e
            continue
        sizes[i] = h.width, h.height
    if 2 * len(rejected) > len(paths):
        raise next(iter(rejected.values()))
    good = np.setdiff1d(np.arange(len(paths)), np.fromiter(rejected, dtype=np.int64, count=len(rejected)))
    values, first, counts = np.unique(sizes[good], axis=0, return_index=True, return_counts=True)
    w, h = values[np.lexsort((first, -counts))[0]]
    odd = good[(sizes[good] != (w, h)).any(axis=1)]
    faults = {int(i): f"{paths[i]}: is {sizes[i, 0]}x{sizes[i, 1]} but most images of the sequence are {w}x{h}; "
                      "this frame is left out" for i in odd}
    faults.update({i: f"{e}; this frame is left out" for i, e in rejected.items()})
    return (int(w), int(h)), dict(sorted(faults.items()))


def matched_size(colors: SequenceABC[Path], depths: SequenceABC[Path]) -> tuple[tuple[int, int], dict[int, str]]:
    """((width, height) of registered colour and depth images, {index: reason} for the frames whose colour
    or depth image has another size), see ``common_size``. Colour and depth of most frames must agree."""
    size, odd = common_size(colors, color_info)
    depth_size, odd_depth = common_size(depths, depth_info)
    if depth_size != size:
        raise InputError(f"{depths[0]}: most depth images are {depth_size[0]}x{depth_size[1]} but most colour "
                         f"images (such as {colors[0]}) are {size[0]}x{size[1]}; colour and depth must be "
                         f"registered at the same size")
    return size, {**odd_depth, **odd}


# ---------------------------------------------------------------------------------------------- decoding

def load_color(path: Path, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a colour image, resized to ``size`` (width, height) with area averaging
    where it differs."""
    img = decode_image(path)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
        raise FrameError(f"{path}: decoded as {img.dtype} {img.shape}; expected 8-bit RGB")
    rgb = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    if (rgb.shape[1], rgb.shape[0]) != size:
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return rgb


def load_depth(path: Path, depth_scale: float, size: tuple[int, int], invalid: int | None = None) -> np.ndarray:
    """(H, W) float32 metres (0 invalid) from a 16-bit depth PNG of ``size`` storing ``depth_scale`` units
    per metre; stored 0, and ``invalid`` where the format marks missing depth with another value, give 0."""
    img = decode_image(path)
    if img.dtype != np.uint16 or img.shape != (size[1], size[0]):
        raise FrameError(f"{path}: decoded as {img.dtype} {img.shape}; expected 16-bit {size[0]}x{size[1]}")
    if invalid is not None:
        img = np.where(img == invalid, np.uint16(0), img)
    return img.astype(np.float32) / np.float32(depth_scale)


# -------------------------------------------------------------------------------------------- intrinsics

def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_principal_point(intr: Intrinsics, where: str) -> Intrinsics:
    """``intr`` if its principal point lies inside the image (pixel centres at integers), else raise."""
    if not (-0.5 <= intr.cx <= intr.width - 0.5 and -0.5 <= intr.cy <= intr.height - 0.5):
        raise InputError(f"{where}: principal point (cx, cy) = ({intr.cx:g}, {intr.cy:g}) lies outside the "
                         f"{intr.width}x{intr.height} image")
    return intr


def make_intrinsics(where: str, width: object, height: object, fx: object, fy: object, cx: object,
                    cy: object) -> Intrinsics:
    """``Intrinsics`` from values read from ``where``, each checked with a message naming that file; the
    principal point must lie inside the image."""
    for key, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise InputError(f"{where}: {key!r} must be a positive integer, got {v!r}")
    for key, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
        if not _is_number(v):
            raise InputError(f"{where}: {key!r} must be a finite number, got {v!r}")
    for key, v in (("fx", fx), ("fy", fy)):
        if v <= 0:
            raise InputError(f"{where}: focal lengths must be > 0 ({key!r} must be > 0, got {v:g})")
    intr = Intrinsics(width, height, float(fx), float(fy), float(cx), float(cy))
    return check_principal_point(intr, where)


def matrix_intrinsics(K: np.ndarray, size: tuple[int, int], where: str) -> Intrinsics:
    """``Intrinsics`` for images of ``size`` (width, height) from the 3x3 camera matrix ``K`` read from
    ``where``: finite, with the last row 0 0 1 (see ``make_intrinsics`` for the other checks)."""
    if not np.isfinite(K).all():
        raise InputError(f"{where}: NaN or infinite value in the camera matrix")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise InputError(f"{where}: not a camera matrix (its last row is not 0 0 1)")
    return make_intrinsics(where, size[0], size[1], float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                           float(K[1, 2]))


def depth_scale_given(given: float | None, found: float | None, default: float,
                      source: str) -> tuple[float, tuple[str, ...]]:
    """(stored depth units per metre, report notes): ``given`` (a finite number > 0) where it is not None,
    else ``found``, read from ``source``, where it is not None, else the format's ``default``. The note says
    when ``given`` replaced another value."""
    scale, origin = (default, "the format's default") if found is None else (found, source)
    if given is None:
        return scale, ()
    if not _is_number(given) or given <= 0:
        raise InputError(f"depth scale: must be a finite number > 0 (stored depth units per metre, e.g. 1000 "
                         f"for millimetres), got {given!r}")
    if float(given) == scale:
        return scale, ()
    return float(given), (f"depth scale: {float(given):g} units per metre as given, instead of {scale:g} "
                          f"({origin})",)


def read_intrinsics_file(path: Path, require_depth_scale: bool = False) -> tuple[Intrinsics, float | None]:
    """(intrinsics, depth scale or None) from a JSON file in either of two forms:

    - {"width", "height", "fx", "fy", "cx", "cy"[, "depth_scale"]} (the canonical form);
    - Open3D's ``PinholeCameraIntrinsic``: {"width", "height", "intrinsic_matrix": 9 numbers, column-major}.

    "depth_scale" is optional unless ``require_depth_scale`` (a canonical folder's intrinsics.json), in which
    case the scale returned is never None.
    """
    d = read_json(path)
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected an object with width, height, fx, fy, cx, cy"
                         f"{', depth_scale' if require_depth_scale else ''} "
                         f"(or Open3D's width, height, intrinsic_matrix)")
    if "intrinsic_matrix" in d:
        m = d["intrinsic_matrix"]
        if not isinstance(m, list) or len(m) != 9 or not all(_is_number(x) for x in m):
            raise InputError(f"{path}: 'intrinsic_matrix' must be a list of 9 finite numbers (column-major 3x3)")
        K = np.array(m, dtype=np.float64).reshape(3, 3).T
        if not np.allclose(K[2], [0.0, 0.0, 1.0]):
            raise InputError(f"{path}: 'intrinsic_matrix' is not a camera matrix (its last row is not 0 0 1)")
        values = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    else:
        values = {}
        for key in ("fx", "fy", "cx", "cy"):
            if key not in d:
                raise InputError(f"{path}: missing field {key!r} (expected width, height, fx, fy, cx, cy)")
            values[key] = d[key]
    for key in ("width", "height") + (("depth_scale",) if require_depth_scale else ()):
        if key not in d:
            raise InputError(f"{path}: missing field {key!r}")
    scale = d.get("depth_scale")
    if scale is not None and (not _is_number(scale) or scale <= 0):
        raise InputError(f"{path}: 'depth_scale' must be a number > 0, got {scale!r}")
    intr = make_intrinsics(str(path), d["width"], d["height"], **values)
    return intr, None if scale is None else float(scale)


def write_intrinsics_file(path: Path, intr: Intrinsics, depth_scale: float) -> None:
    """Atomically write ``intr`` and ``depth_scale`` in the canonical form that ``read_intrinsics_file`` reads."""
    atomic_write_json(path, {"width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy,
                             "cx": intr.cx, "cy": intr.cy, "depth_scale": depth_scale})


def given_intrinsics(given: Intrinsics | str | Path) -> tuple[Intrinsics, float | None, str]:
    """(intrinsics, depth scale or None, where they came from) for a reader's ``intrinsics=`` argument."""
    if isinstance(given, Intrinsics):
        return check_principal_point(given, "intrinsics"), None, "the intrinsics given"
    intr, scale = read_intrinsics_file(Path(given))
    return intr, scale, str(given)


def check_image_size(intr: Intrinsics, size: tuple[int, int], image: Path, source: str) -> None:
    """Raise unless the images' ``size`` (width, height) is the one ``intr`` (from ``source``) describes."""
    if size != (intr.width, intr.height):
        raise InputError(f"{image}: is {size[0]}x{size[1]} but the intrinsics from {source} are for "
                         f"{intr.width}x{intr.height}")


def check_frame_shape(i: int, frame: Frame, intr: Intrinsics) -> None:
    """For writers: raise ``ValueError`` unless frame ``i``'s colour and depth have the size ``intr`` says."""
    if frame.color.shape != (intr.height, intr.width, 3) or frame.depth.shape != (intr.height, intr.width):
        raise ValueError(f"frame {i}: image size does not match the intrinsics {intr.width}x{intr.height}")


# ------------------------------------------------------------------------------------------------- poses

def pose_faults(poses: np.ndarray, names: SequenceABC[str],
                quaternions: np.ndarray | None = None) -> dict[int, str]:
    """{i: reason} for each of the (N, 4, 4) camera-to-world ``poses`` that is not rigid, the reason starting
    with ``names[i]``: a NaN or infinite entry, a bottom row other than 0 0 0 1, or a 3x3 block that is not
    a rotation (orthonormal with determinant +1, within ``ROTATION_TOLERANCE``). Such a frame is left out;
    when every one of N > 0 poses is bad, ``InputError`` says so (there is nothing to map).

    ``quaternions`` (N, 4), where the rotations were read as quaternions qx qy qz qw: each must also be finite
    and of unit norm (within ``ROTATION_TOLERANCE``), the rotation made from it being orthonormal anyway.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    finite = np.isfinite(poses).all(axis=(1, 2))
    norm = np.ones(len(poses))
    if quaternions is not None:
        q = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
        finite &= np.isfinite(q).all(axis=1)
        norm = np.linalg.norm(np.where(finite[:, None], q, [0.0, 0.0, 0.0, 1.0]), axis=1)
    unit = np.abs(norm - 1.0) <= ROTATION_TOLERANCE
    safe = np.where(finite[:, None, None], poses, np.eye(4))
    bottom = np.abs(safe[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > ROTATION_TOLERANCE
    error = rotation_error(safe[:, :3, :3])
    faults: dict[int, str] = {}
    for i in np.flatnonzero(~finite | ~unit | bottom | (error > ROTATION_TOLERANCE)):
        if not finite[i]:
            problem = "NaN or infinite value in the pose"
        elif not unit[i]:
            problem = (f"the quaternion has norm {norm[i]:.6g}, so the rotation is not orthonormal (expected a "
                       f"unit quaternion qx qy qz qw)")
        elif bottom[i]:
            problem = "the pose's bottom row is not 0 0 0 1"
        else:
            problem = (f"the rotation is not orthonormal with determinant +1 (error {error[i]:.3g} > "
                       f"{ROTATION_TOLERANCE:g})")
        faults[int(i)] = f"{names[i]}: {problem}"
    if faults and len(faults) == len(poses):
        raise InputError(f"{faults[0]}; every one of the {len(poses)} poses is bad, so there is nothing to map")
    return faults
