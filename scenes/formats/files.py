"""File helpers shared by the sequence formats and the map's outputs: atomic writes (temporary file, fsync,
rename), PNG headers, text and JSON reading, and image decoding, whose failures raise ``FrameError`` (a frame
that can be skipped)."""
from __future__ import annotations

import glob
import json
import os
import struct
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np

from inference.errors import InputError

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_GRAY, PNG_RGB, PNG_RGBA = 0, 2, 6


class FrameError(InputError):
    """A frame's image cannot be decoded. Raised when the frame is loaded, so the caller can skip it."""


def _temporary_name(target: Path) -> str:
    """Prefix of the temporary files written for ``target``: ``.NAME.PID.`` (then mkstemp's part, ``.tmp``)."""
    return f".{target.name}.{os.getpid()}."


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: Path, pattern: str = "*") -> list[Path]:
    """Remove the temporary files that ``atomic_write`` left in ``folder`` for targets matching ``pattern``
    when its process was killed (SIGKILL cannot be caught), those whose writer is no longer running.
    Returns the paths removed."""
    removed = []
    for t in folder.glob(f".{pattern}.*.tmp"):
        parts = t.name.rsplit(".", 3)
        if len(parts) == 4 and parts[1].isdigit() and int(parts[1]) != os.getpid() and not _alive(int(parts[1])):
            t.unlink(missing_ok=True)
            removed.append(t)
    return removed


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """Call ``write(f)`` on a temporary file in the target's folder, flush and fsync it, then rename it
    over ``path`` (``os.replace``) and fsync the folder. On any failure the temporary file is removed and
    the old file, if any, is left as it was; a temporary file of the same target left by a killed writer is
    removed. The file gets the permissions of an ordinary new file (0666 less the umask; a bare temporary
    file would be 0600). Returns the path written."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{p}: folder {folder} does not exist")
    remove_stale_temporaries(folder, glob.escape(p.name))
    try:
        fd, tmp = tempfile.mkstemp(prefix=_temporary_name(p), suffix=".tmp", dir=folder)
    except OSError as e:
        raise InputError(f"{p}: cannot write in {folder} ({e.strerror})") from None
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError):
            raise InputError(f"{p}: cannot write ({e.strerror or e})") from None
        raise
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return p
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)
    return p


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see ``atomic_write``)."""
    atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: Path, obj: Any) -> None:
    """Atomically write ``obj`` as indented UTF-8 JSON."""
    atomic_write_bytes(path, (json.dumps(obj, indent=1) + "\n").encode("utf-8"))


def write_depth_png(path: Path, depth: np.ndarray, depth_scale: float) -> None:
    """Atomically write (H, W) metres as a 16-bit PNG of round(depth * depth_scale); NaN, infinite, negative
    and beyond-65535-unit depths become 0 (invalid)."""
    units = np.rint(np.nan_to_num(depth, nan=0.0, posinf=0.0) * depth_scale)
    write_png(path, np.where(units <= 65535, np.maximum(units, 0), 0).astype(np.uint16))


def write_png(path: Path, image: np.ndarray) -> None:
    """Atomically write an (H, W) uint8/uint16 or (H, W, 3) uint8 RGB image as PNG."""
    img = image[..., ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, buf.tobytes())


@dataclass(frozen=True)
class PngHeader:
    """The fields of a PNG's IHDR chunk that the readers check."""

    width: int
    height: int
    bit_depth: int
    color_type: int

    def describe(self) -> str:
        """E.g. '640x480 8-bit RGB', for error messages."""
        kind = {PNG_GRAY: "grey", PNG_RGB: "RGB", PNG_RGBA: "RGBA", 3: "palette", 4: "grey+alpha"}
        return f"{self.width}x{self.height} {self.bit_depth}-bit {kind.get(self.color_type, '?')}"


def png_header(path: Path) -> PngHeader:
    """Size, bit depth and colour type from a PNG's IHDR chunk, without decoding the image."""
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.__class__.__name__})") from None
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise InputError(f"{path}: not a PNG file")
    width, height, bit_depth, color_type = struct.unpack(">IIBB", head[16:26])
    return PngHeader(width, height, bit_depth, color_type)


def decode_image(path: Path) -> np.ndarray:
    """Decode a PNG or JPEG as stored (BGR order for colour); any failure raises ``FrameError``.

    A JPEG must end with its end-of-image marker (after trailing padding): decoders fill a truncated JPEG
    with grey instead of failing.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise FrameError(f"{path}: cannot read ({e.__class__.__name__})") from None
    return decode_bytes(data, str(path))


def decode_bytes(data: bytes, where: str) -> np.ndarray:
    """Decode a PNG or JPEG held in ``data`` as stored (BGR order for colour), as ``decode_image`` does; a
    failure raises ``FrameError`` starting with ``where``."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FrameError(f"{where}: cannot decode the image (corrupt, truncated or not an image)")
    if data[:2] == b"\xff\xd8" and not data.rstrip(b"\x00\r\n ").endswith(b"\xff\xd9"):
        raise FrameError(f"{where}: truncated JPEG (no end-of-image marker)")
    return img


USER_TEXT = "utf-8-sig"
"""How the text files users give (indexes, poses, JSON) are decoded: UTF-8, after a byte-order mark if one
leads the file (as Windows editors write)."""


def read_text(path: Path) -> str:
    """A UTF-8 text file's contents (a leading byte-order mark dropped); a missing or unreadable file raises
    ``InputError`` naming it."""
    try:
        return Path(path).read_text(encoding=USER_TEXT)
    except FileNotFoundError:
        raise InputError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read ({e.__class__.__name__})") from None


def data_lines(path: Path) -> list[tuple[int, str]]:
    """(line number from 1, stripped line) for each line of a text file that is not blank or a '#' comment."""
    lines = ((n, line.strip()) for n, line in enumerate(read_text(path).splitlines(), start=1))
    return [(n, s) for n, s in lines if s and not s.startswith("#")]


def read_json(path: Path) -> Any:
    """Parse a JSON file; a missing or malformed file raises ``InputError`` naming it."""
    text = read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
