"""Which sequence format a folder holds, and reading any of them.

Detection goes by the files present, in this order:

    canonical    intrinsics.json and poses.txt (or intrinsics.json and no .log trajectory: no poses)
    tum          rgb.txt or depth.txt
    scannet      pose/ or intrinsic/
    redwood      depth/ or a colour folder (color/, image/, rgb/)
    sevenscenes  frame-NNNNNN.depth.png or frame-NNNNNN.color.* images, or camera-intrinsics.txt
                 (7-Scenes, 3DMatch)
    rosbag       a .bag file (ROS 1), or a folder with metadata.yaml and .db3 or .mcap files (ROS 2); tested
                 first, as the only format that may be a file

Each test asks for the files that no later format has, so that a folder missing a file still goes to the
reader that can say which file is missing.
"""
from __future__ import annotations

from pathlib import Path

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.canonical import read_sequence
from scenes.formats.common import has_poses, open_folder, read_report
from scenes.formats.redwood import COLOR_DIRS, read_redwood
from scenes.formats.rosbag import is_rosbag, read_rosbag
from scenes.formats.scannet import read_scannet
from scenes.formats.sevenscenes import looks_like_sevenscenes, read_sevenscenes
from scenes.formats.tum import read_tum
from scenes.sequence import Sequence

FORMATS = ("canonical", "tum", "redwood", "scannet", "sevenscenes", "rosbag")
_LOOKED_FOR = ("intrinsics.json + poses.txt (canonical), rgb.txt + depth.txt (TUM), color/ + depth/ + pose/ + "
               "intrinsic/ (ScanNet), color/ or image/ or rgb/ + depth/ (Redwood), frame-NNNNNN.color.png + "
               "frame-NNNNNN.depth.png (7-Scenes / 3DMatch, a seq-NN folder), a .bag file or metadata.yaml + "
               ".db3/.mcap (ROS bag)")

__all__ = ["FORMATS", "detect_format", "has_poses", "read_any", "read_report"]


def detect_format(folder: str | Path) -> str:
    """The format of the sequence ``folder`` (one of ``FORMATS``; a ROS 1 bag is a file); an unknown layout
    raises ``InputError`` naming what was looked for."""
    if is_rosbag(folder):
        return "rosbag"
    root = open_folder(folder)
    if (root / "intrinsics.json").is_file() and (root / "poses.txt").is_file():
        return "canonical"
    if (root / "rgb.txt").is_file() or (root / "depth.txt").is_file():
        return "tum"
    if (root / "pose").is_dir() or (root / "intrinsic").is_dir():
        return "scannet"
    if (root / "intrinsics.json").is_file() and not any(root.glob("*.log")):
        return "canonical"  # without poses.txt: a recording with no trajectory
    if (root / "poses.txt").is_file():
        return "canonical"  # without intrinsics.json, which its reader then asks for
    if any((root / d).is_dir() for d in ("depth", *COLOR_DIRS)):
        return "redwood"
    if looks_like_sevenscenes(root):
        return "sevenscenes"
    raise InputError(f"{root}: unknown sequence layout; looked for {_LOOKED_FOR}")


def read_any(folder: str | Path, format: str = "auto", intrinsics: Intrinsics | str | Path | None = None,
             depth_scale: float | None = None, **bag_options: str | None) -> tuple[Sequence, str]:
    """(sequence, format) for ``folder`` read as ``format`` ("auto" detects it; see ``detect_format``).

    ``intrinsics`` (an ``Intrinsics`` or a JSON file) replaces the camera of the TUM, Redwood, ScanNet and
    7-Scenes readers; a canonical folder has its own, and passing one for it raises ``InputError``.
    ``depth_scale`` (stored depth units per metre, e.g. 1000 for millimetres) replaces the format's default
    and any file's value (``Sequence.depth_scale`` reflects it, and the report notes it).
    ``bag_options`` (color_topic, depth_topic, pose_topic, world_frame, camera_frame) go to ``read_rosbag``;
    giving one for another format raises ``InputError``.
    """
    if format != "auto" and format not in FORMATS:
        raise InputError(f"unknown format {format!r}; choose auto or one of {', '.join(FORMATS)}")
    if format == "rosbag" or format == "auto" and is_rosbag(folder):
        return read_rosbag(folder, intrinsics=intrinsics, depth_scale=depth_scale, **bag_options), "rosbag"
    open_folder(folder)
    fmt = detect_format(folder) if format == "auto" else format
    given = sorted(k for k, v in bag_options.items() if v is not None)
    if given:
        raise InputError(f"{folder}: {', '.join(given)} apply to ROS bags only, and this is a {fmt} folder")
    if fmt == "canonical":
        if intrinsics is not None:
            raise InputError(f"{Path(folder) / 'intrinsics.json'}: a canonical folder has its own intrinsics; "
                             f"edit that file instead of passing intrinsics")
        return read_sequence(folder, depth_scale=depth_scale), fmt
    readers = {"tum": read_tum, "redwood": read_redwood, "scannet": read_scannet, "sevenscenes": read_sevenscenes}
    reader = readers[fmt]
    return reader(folder, intrinsics=intrinsics, depth_scale=depth_scale), fmt
