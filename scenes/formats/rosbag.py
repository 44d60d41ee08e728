"""ROS 1 bags (a ``.bag`` file) and ROS 2 bags (a folder with metadata.yaml and ``.db3`` or ``.mcap`` files),
read through the ``rosbags`` library, without a ROS installation.

    colour   sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or sensor_msgs/CompressedImage (jpeg, png)
    depth    sensor_msgs/Image (16UC1 or mono16 millimetres, 32FC1 metres) or the compressedDepth transport
             (a sensor_msgs/CompressedImage "16UC1; compressedDepth png" or "32FC1; compressedDepth png")
    camera   sensor_msgs/CameraInfo beside the depth topic (else beside the colour topic, else the only one)
    poses    /tf with /tf_static (the transform chain from the world frame to the camera frame), else a
             nav_msgs/Odometry or geometry_msgs/PoseStamped topic; none: unknown poses (the camera is tracked)

Topics are chosen by type (and, for raw images, by the encoding of their first message) when one candidate
fits; otherwise ``InputError`` lists the candidates and the option that chooses. Colour and depth messages are
paired by header stamp, nearest first within ``MAX_DT`` (``tum.associate``); the pose of a frame is the chain
at the colour stamp, each moving transform interpolated between its samples within ``POSE_MAX_DT``
(``tum.interpolate_poses``). Images without a partner or a pose are left out and listed in the
``ReadReport``.

Reading streams: one pass over the bag keeps each image message's stamp and position (connection, log time)
and the transforms; pixels are read and decoded only when a frame is accessed. A message that cannot be
deserialized or decoded makes its frame a fault (``FrameError``); a bag that cannot be opened, no image
topic, depth without a camera_info, an unknown encoding and a TF tree without a path to the camera raise
``InputError``.
"""
from __future__ import annotations

import struct
import weakref
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.common import (FolderFrames, ReadReport, Skipped, depth_scale_given, given_intrinsics,
                                   leave_out, matrix_intrinsics, pose_faults, unknown_poses)
from scenes.formats.files import FrameError, decode_bytes
from scenes.formats.tum import MAX_DT, associate, interpolate_poses
from scenes.poses import quaternion_to_matrix
from scenes.sequence import Frame, Sequence

ROSBAG_DEPTH_SCALE = 1000.0
"""Depth units per metre of 16UC1 depth images (millimetres, REP 118)."""
POSE_MAX_DT = 0.1
"""Largest time (s) between a colour stamp and the transform or pose samples it is interpolated from."""
COLOR_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
"""Raw colour encodings and their channels."""
DEPTH_ENCODINGS = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}
"""Raw depth encodings and their sample type."""
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")
_COMPRESSED_DEPTH_HEADER = 12  # compressed_depth_image_transport's ConfigHeader: int32 format, float32[2]


def is_rosbag(path: str | Path) -> bool:
    """Whether ``path`` is a ROS 1 bag (a file ending in .bag) or a ROS 2 bag folder (metadata.yaml and
    .db3 or .mcap files)."""
    p = Path(path)
    if p.is_file():
        return p.suffix == ".bag"
    return p.is_dir() and (p / "metadata.yaml").is_file() and \
        any(any(p.glob(f"*{s}")) for s in (".db3", ".mcap"))


def _rosbags() -> Any:
    """The ``rosbags`` modules the reader needs, imported on first use."""
    try:
        from rosbags import highlevel, typesys
    except ImportError:
        raise InputError("reading ROS bags needs the rosbags library: pip install rosbags") from None
    return highlevel, typesys


# ---------------------------------------------------------------------------------------- the open bag

@dataclass
class _Topic:
    """An image topic: its connections, the first message's kind and size, and per message (in log-time
    order) the header stamp (s), log time (ns), position among that log time's messages and fault (or '')."""

    name: str
    connections: list[Any]
    kind: str
    encoding: str
    size: tuple[int, int] | None
    frame_id: str
    stamps: list[float] = field(default_factory=list)
    at: list[tuple[int, int]] = field(default_factory=list)
    faults: list[str] = field(default_factory=list)


class _Bag:
    """An open ``rosbags`` AnyReader, closed when this object is collected."""

    def __init__(self, path: Path):
        highlevel, typesys = _rosbags()
        self.path = path
        try:
            self.reader = highlevel.AnyReader(
                [path], default_typestore=typesys.get_typestore(typesys.Stores.ROS2_HUMBLE))
            self.reader.open()
        except Exception as e:  # rosbags raises its own errors, sqlite3's and OSError for unreadable bags
            raise InputError(f"{path}: cannot open the bag (corrupt, truncated or not a bag: {_why(e)})") from None
        weakref.finalize(self, self.reader.close)
        self.topics = {name: info for name, info in self.reader.topics.items() if info.msgcount}

    def deserialize(self, raw: bytes, msgtype: str, where: str) -> Any:
        """The message in ``raw``; failure raises ``FrameError`` starting with ``where``."""
        try:
            return self.reader.deserialize(raw, msgtype)
        except Exception as e:  # a damaged message: rosbags' serde raises several kinds of errors
            raise FrameError(f"{where}: cannot deserialize the {msgtype} message ({_why(e)})") from None

    def messages(self, connections: list[Any], start: int | None = None, stop: int | None = None) -> Any:
        """(connection, log time, raw) of ``connections`` in log-time order; a damaged bag raises
        ``InputError``."""
        try:
            yield from self.reader.messages(connections=connections, start=start, stop=stop)
        except Exception as e:  # the readers raise their ReaderError, struct, lz4/bz2 and sqlite3 errors
            raise InputError(f"{self.path}: cannot read the bag (corrupt or truncated: {_why(e)})") from None

    def first(self, name: str) -> Any:
        """The first message of topic ``name``, deserialized."""
        info = self.topics[name]
        for conn, _, raw in self.messages(info.connections):
            try:
                return self.deserialize(raw, conn.msgtype, f"{self.path}: {name}")
            except FrameError as e:
                raise InputError(str(e)) from None
        raise InputError(f"{self.path}: {name}: no messages")

    def message(self, topic: _Topic, k: int) -> Any:
        """Message ``k`` of ``topic``, read and deserialized (``FrameError`` if it cannot be)."""
        where = f"{self.path}: {topic.name} message {k} (stamp {topic.stamps[k]:.6f})"
        if topic.faults[k]:
            raise FrameError(f"{where}: {topic.faults[k]}")
        t, nth = topic.at[k]
        try:
            found = [m for m in self.messages(topic.connections, t, t + 1)]
        except InputError as e:
            raise FrameError(str(e)) from None
        if nth >= len(found):
            raise FrameError(f"{where}: the message is no longer in the bag")
        conn, _, raw = found[nth]
        return self.deserialize(raw, conn.msgtype, where)


def _why(e: Exception) -> str:
    """An exception's message, or its class name where it has none."""
    return str(e) or e.__class__.__name__


def _stamp(msg: Any) -> float:
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def _frame_name(name: str) -> str:
    return name.lstrip("/")


# ------------------------------------------------------------------------------------------- images

def _image_kind(msgtype: str, msg: Any) -> tuple[str, str]:
    """("color" | "depth" | "unknown", encoding or format) of an image message."""
    if msgtype == IMAGE:
        enc = msg.encoding
        return ("color" if enc in COLOR_ENCODINGS else "depth" if enc in DEPTH_ENCODINGS else "unknown"), enc
    fmt = msg.format
    low = fmt.lower()
    if "compresseddepth" in low:
        return ("depth" if "png" in low or low.endswith("compresseddepth") else "unknown"), fmt
    return ("color" if any(k in low for k in ("jpeg", "jpg", "png")) else "unknown"), fmt


def _size(msgtype: str, msg: Any) -> tuple[int, int] | None:
    return (int(msg.width), int(msg.height)) if msgtype == IMAGE else None


def _raw_pixels(msg: Any, channels: int, dtype: str, where: str) -> np.ndarray:
    """(H, W[, C]) samples of a raw sensor_msgs/Image, honouring its row step and byte order."""
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row = msg.width * channels * dt.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or data.size < msg.step * msg.height:
        raise FrameError(f"{where}: {data.size} bytes with step {msg.step} cannot hold a {msg.width}x"
                         f"{msg.height} {msg.encoding} image")
    rows = data[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    pixels = np.ascontiguousarray(rows).view(dt).reshape(msg.height, msg.width, channels)
    return pixels[..., 0] if channels == 1 else pixels


def _color(msgtype: str, msg: Any, where: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a colour image message."""
    if msgtype == IMAGE:
        enc = msg.encoding
        if enc not in COLOR_ENCODINGS:
            raise FrameError(f"{where}: unknown colour encoding {enc!r}")
        px = _raw_pixels(msg, COLOR_ENCODINGS[enc], "u1", where)
        if enc == "mono8":
            return np.repeat(px[..., None], 3, axis=2)
        return np.ascontiguousarray(px[..., 2::-1] if enc.startswith("bgr") else px[..., :3])
    img = decode_bytes(bytes(msg.data), where)
    if img.dtype != np.uint8:
        raise FrameError(f"{where}: decoded as {img.dtype}; expected 8-bit colour")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def _depth(msgtype: str, msg: Any, scale: float, where: str) -> np.ndarray:
    """(H, W) float32 metres (0 invalid) from a depth image message; 16-bit depth stores ``scale`` units per
    metre."""
    if msgtype == IMAGE:
        if msg.encoding not in DEPTH_ENCODINGS:
            raise FrameError(f"{where}: unknown depth encoding {msg.encoding!r}")
        px = _raw_pixels(msg, 1, DEPTH_ENCODINGS[msg.encoding], where)
        metres = px.astype(np.float32) if px.dtype.kind == "f" else px.astype(np.float32) / np.float32(scale)
    else:
        data = bytes(msg.data)
        fmt = msg.format.split(";")[0].strip()
        if len(data) <= _COMPRESSED_DEPTH_HEADER or fmt not in ("16UC1", "32FC1"):
            raise FrameError(f"{where}: not a compressedDepth png image (format {msg.format!r})")
        quant_a, quant_b = struct.unpack("<ff", data[4:_COMPRESSED_DEPTH_HEADER])
        img = decode_bytes(data[_COMPRESSED_DEPTH_HEADER:], where)
        if img.dtype != np.uint16 or img.ndim != 2:
            raise FrameError(f"{where}: decoded as {img.dtype} {img.shape}; expected a 16-bit grey PNG")
        if fmt == "16UC1":
            metres = img.astype(np.float32) / np.float32(scale)
        else:  # inverse depth quantised as quant_a / (depth) + quant_b, 0 = invalid
            with np.errstate(divide="ignore", invalid="ignore"):
                metres = np.where(img > 0, quant_a / (img.astype(np.float32) - quant_b), 0).astype(np.float32)
    return np.where(np.isfinite(metres) & (metres > 0), metres, np.float32(0)).astype(np.float32)


# -------------------------------------------------------------------------------------- topic choice

def _choose(kind: str, given: str | None, candidates: list[str], option: str, bag: Path,
            unknown: dict[str, str]) -> str:
    """The ``kind`` topic: ``given`` (which must be a candidate), else the only candidate."""
    if given is not None:
        if given in candidates:
            return given
        if given in unknown:
            raise InputError(f"{bag}: {given}: unknown encoding {unknown[given]!r}; colour images must be "
                             f"{', '.join(COLOR_ENCODINGS)} or jpeg/png, depth 16UC1, 32FC1 or compressedDepth")
        raise InputError(f"{bag}: {given} is not a {kind} image topic of the bag (candidates: "
                         f"{', '.join(candidates) or 'none'})")
    if len(candidates) == 1:
        return candidates[0]
    if candidates:
        raise InputError(f"{bag}: several {kind} image topics ({', '.join(candidates)}); choose one with {option}")
    if unknown:
        raise InputError(f"{bag}: no {kind} image topic; "
                         + ", ".join(f"{t} has the unknown encoding {e!r}" for t, e in unknown.items()))
    raise InputError(f"{bag}: no {kind} image topic (sensor_msgs/Image or CompressedImage)")


def _namespace(topic: str) -> str:
    """The camera namespace of an image topic: /cam/color/image_raw/compressed -> /cam/color."""
    parts = topic.rstrip("/").split("/")
    if parts[-1] in ("compressed", "compressedDepth", "theora"):
        parts = parts[:-1]
    return "/".join(parts[:-1])


def _camera_info(bag: _Bag, depth: str, color: str) -> str:
    """The camera_info topic for the chosen images: beside the depth topic, else beside the colour topic,
    else the bag's only one."""
    infos = sorted(n for n, i in bag.topics.items() if i.msgtype == CAMERA_INFO)
    for image in (depth, color):
        beside = f"{_namespace(image)}/camera_info"
        if beside in infos:
            return beside
    if len(infos) == 1:
        return infos[0]
    raise InputError(f"{bag.path}: depth topic {depth} has no sensor_msgs/CameraInfo"
                     + (f" beside it (several elsewhere: {', '.join(infos)}); pass the intrinsics" if infos else
                        " (no camera_info topic in the bag); pass the intrinsics"))


# -------------------------------------------------------------------------------------------- poses

def _rigid(translation: Any, rotation: Any) -> np.ndarray:
    """4x4 from a geometry_msgs translation / position and quaternion."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64))
    T[:3, 3] = (translation.x, translation.y, translation.z)
    return T


@dataclass
class _Tree:
    """Transforms parent -> child: static ones, and moving ones as time-sorted samples."""

    parent: dict[str, str] = field(default_factory=dict)
    static: dict[str, np.ndarray] = field(default_factory=dict)
    samples: dict[str, list[tuple[float, np.ndarray]]] = field(default_factory=lambda: defaultdict(list))

    def add(self, parent: str, child: str, T: np.ndarray, stamp: float | None, where: str) -> None:
        """Add ``T`` (child in parent) at ``stamp`` (None: static)."""
        parent, child = _frame_name(parent), _frame_name(child)
        if self.parent.setdefault(child, parent) != parent:
            raise InputError(f"{where}: frame {child!r} has two parents, {self.parent[child]!r} and {parent!r}")
        if stamp is None:
            self.static[child] = T
        else:
            self.samples[child].append((stamp, T))

    def _to_root(self, frame: str, t: np.ndarray) -> tuple[str, np.ndarray, np.ndarray]:
        """(root, (N, 4, 4) ``frame`` in root at times ``t``, (N,) whether every moving link was found)."""
        T = np.tile(np.eye(4), (len(t), 1, 1))
        found = np.ones(len(t), dtype=bool)
        seen = {frame}
        while frame in self.parent:
            if frame in self.static:
                link = np.broadcast_to(self.static[frame], T.shape)
            else:
                ordered = sorted(self.samples[frame], key=lambda s: s[0])
                stamps = np.array([s[0] for s in ordered])
                keep = np.r_[True, np.diff(stamps) > 0]
                link, ok = interpolate_poses(stamps[keep], np.stack([s[1] for s in ordered])[keep], t,
                                             POSE_MAX_DT)
                found &= ok
            T = link @ T
            frame = self.parent[frame]
            if frame in seen:
                raise InputError(f"the transform tree has a loop through frame {frame!r}")
            seen.add(frame)
        return frame, T, found

    def chain(self, world: str | None, camera: str, t: np.ndarray, where: str) -> tuple[str, np.ndarray, np.ndarray]:
        """(world frame, (N, 4, 4) ``camera`` in ``world`` at times ``t``, (N,) found); ``world`` None is the
        root of the camera's tree."""
        frames = set(self.parent) | set(self.parent.values())
        for name, f in (("camera", camera), ("world", world)):
            if f is not None and f not in frames:
                raise InputError(f"{where}: no transform names the {name} frame {f!r} (frames: "
                                 f"{', '.join(sorted(frames)) or 'none'})")
        root, T_cam, found = self._to_root(camera, t)
        if world is None:
            return root, T_cam, found
        world_root, T_world, found_world = self._to_root(world, t)
        if world_root != root:
            raise InputError(f"{where}: no path in the transform tree between the world frame {world!r} and the "
                             f"camera frame {camera!r} (their trees have the roots {world_root!r} and {root!r})")
        return world, np.linalg.inv(T_world) @ T_cam, found & found_world


def _pose_source(bag: _Bag, given: str | None) -> str | None:
    """The pose topic: ``given``, else /tf when the bag has it, else the only Odometry / PoseStamped topic,
    else None (no poses)."""
    tf = sorted(n for n, i in bag.topics.items() if i.msgtype in TF_TYPES and n != "/tf_static")
    other = sorted(n for n, i in bag.topics.items() if i.msgtype in POSE_TYPES)
    if given is not None:
        if given not in tf + other:
            raise InputError(f"{bag.path}: {given} is not a pose topic of the bag (candidates: "
                             f"{', '.join(tf + other) or 'none'})")
        return given
    if "/tf" in tf:
        return "/tf"
    if len(tf + other) > 1:
        raise InputError(f"{bag.path}: several pose topics ({', '.join(tf + other)}); choose one with --pose-topic")
    return (tf + other)[0] if tf + other else None


def _add_pose_message(tree: _Tree, msgtype: str, msg: Any, camera: str, static: bool, where: str) -> None:
    """Add the transforms (or the pose) of one message to ``tree``."""
    if msgtype in TF_TYPES:
        for tr in msg.transforms:
            T = _rigid(tr.transform.translation, tr.transform.rotation)
            tree.add(tr.header.frame_id, tr.child_frame_id, T, None if static else _stamp(tr), where)
    elif msgtype == POSE_TYPES[0]:  # Odometry: child_frame_id in header.frame_id
        tree.add(msg.header.frame_id, msg.child_frame_id or camera, _rigid(msg.pose.pose.position,
                 msg.pose.pose.orientation), _stamp(msg), where)
    else:  # PoseStamped: the camera in header.frame_id
        tree.add(msg.header.frame_id, camera, _rigid(msg.pose.position, msg.pose.orientation), _stamp(msg), where)


# ------------------------------------------------------------------------------------------- reading

def _index(bag: _Bag, images: dict[str, _Topic], pose_topics: dict[str, bool], tree: _Tree, camera: str) -> None:
    """One pass over the bag: each image message's stamp and position, and every transform into ``tree``
    (``pose_topics`` {topic: static})."""
    conns = [c for t in images.values() for c in t.connections] + \
        [c for n in pose_topics for c in bag.topics[n].connections]
    seen: dict[tuple[str, int], int] = defaultdict(int)
    for conn, logtime, raw in bag.messages(conns):
        where = f"{bag.path}: {conn.topic}"
        if conn.topic in pose_topics:
            msg = bag.deserialize(raw, conn.msgtype, where)
            _add_pose_message(tree, conn.msgtype, msg, camera, pose_topics[conn.topic], where)
            continue
        topic = images[conn.topic]
        stamp, fault = logtime * 1e-9, ""
        try:
            msg = bag.deserialize(raw, conn.msgtype, where)
            if msg.header.stamp.sec or msg.header.stamp.nanosec:  # else the driver left it unset: log time
                stamp = _stamp(msg)
        except FrameError as e:
            fault = str(e)
        topic.stamps.append(stamp)
        topic.at.append((logtime, seen[(conn.topic, logtime)]))
        topic.faults.append(fault)
        seen[(conn.topic, logtime)] += 1


def read_rosbag(path: str | Path, intrinsics: Intrinsics | str | Path | None = None,
                depth_scale: float | None = None, color_topic: str | None = None, depth_topic: str | None = None,
                pose_topic: str | None = None, world_frame: str | None = None,
                camera_frame: str | None = None) -> Sequence:
    """Check and open a ROS 1 or ROS 2 bag (see the module docstring); frames are decoded when accessed.

    ``intrinsics`` (an ``Intrinsics`` or a JSON file) replaces the camera_info; ``depth_scale`` (16-bit
    depth units per metre) replaces 1000. ``color_topic``, ``depth_topic`` choose the image topics and
    ``pose_topic`` the poses (/tf, or an Odometry or PoseStamped topic) where the bag has several;
    ``camera_frame`` (default: the colour images' frame_id) and ``world_frame`` (default: the root of the
    camera's transform tree) are the ends of the transform chain. Problems raise ``InputError`` naming the
    bag and the topic.
    """
    root = Path(path)
    if not is_rosbag(root):
        raise InputError(f"{root}: not a ROS bag (a .bag file, or a folder with metadata.yaml and .db3 or .mcap "
                         f"files)")
    bag = _Bag(root)
    images: dict[str, _Topic] = {}
    unknown: dict[str, str] = {}
    for name, info in sorted(bag.topics.items()):
        if info.msgtype in (IMAGE, COMPRESSED):
            msg = bag.first(name)
            kind, enc = _image_kind(info.msgtype, msg)
            if kind == "unknown":
                unknown[name] = enc
            else:
                images[name] = _Topic(name, info.connections, kind, enc, _size(info.msgtype, msg),
                                      _frame_name(msg.header.frame_id))
    by_kind = {k: [n for n, t in images.items() if t.kind == k] for k in ("color", "depth")}
    color = images[_choose("colour", color_topic, by_kind["color"], "--color-topic", root, unknown)]
    depth = images[_choose("depth", depth_topic, by_kind["depth"], "--depth-topic", root, unknown)]
    if color.size and depth.size and color.size != depth.size:
        raise InputError(f"{root}: {color.name} is {color.size[0]}x{color.size[1]} but {depth.name} is "
                         f"{depth.size[0]}x{depth.size[1]}; colour and depth must be registered at the same size")
    notes = [f"colour: {color.name} ({color.encoding}); depth: {depth.name} ({depth.encoding})"]
    if intrinsics is not None:
        intr, file_scale, source = given_intrinsics(intrinsics)
    else:
        info_topic = _camera_info(bag, depth.name, color.name)
        info = bag.first(info_topic)
        source = f"{root}: {info_topic}"
        K = info.k if hasattr(info, "k") else info.K  # ROS 2 and ROS 1 spellings
        intr = matrix_intrinsics(np.asarray(K, dtype=np.float64).reshape(3, 3),
                                 (int(info.width), int(info.height)), source)
        file_scale = None
    size = color.size or depth.size
    if size is not None and size != (intr.width, intr.height):
        raise InputError(f"{root}: the images are {size[0]}x{size[1]} but the intrinsics from {source} are for "
                         f"{intr.width}x{intr.height}")
    scale, scale_notes = depth_scale_given(depth_scale, file_scale, ROSBAG_DEPTH_SCALE, "the bag")
    notes += [f"intrinsics: {source}", *scale_notes]

    camera = camera_frame or color.frame_id
    source_topic = _pose_source(bag, pose_topic)
    pose_topics = {source_topic: False} if source_topic else {}
    if source_topic and "/tf_static" in bag.topics:
        pose_topics["/tf_static"] = True
    tree = _Tree()
    _index(bag, {color.name: color, depth.name: depth}, pose_topics, tree, camera)

    t_color, t_depth = np.asarray(color.stamps), np.asarray(depth.stamps)
    i_c, i_d = associate(t_color, t_depth, MAX_DT)
    if not i_c.size:
        raise InputError(f"{root}: no {color.name} message has a {depth.name} message within {MAX_DT:g} s")
    skipped = [Skipped(f"{color.name} {t_color[i]:.6f}", f"no depth image within {MAX_DT:g} s")
               for i in np.setdiff1d(np.arange(len(t_color)), i_c)]
    skipped += [Skipped(f"{depth.name} {t_depth[i]:.6f}", f"no colour image within {MAX_DT:g} s")
                for i in np.setdiff1d(np.arange(len(t_depth)), i_d)]
    stamps = t_color[i_c]
    items = [f"{color.name} {t:.6f}" for t in stamps]
    if source_topic is None:
        poses, missing = unknown_poses(len(stamps)), {}
        notes.append("no /tf, odometry or pose topic: poses unknown")
    else:
        world, poses, found = tree.chain(world_frame, camera, stamps, f"{root}: {source_topic}")
        missing = {int(i): f"no {source_topic} transform within {POSE_MAX_DT:g} s" for i in np.flatnonzero(~found)}
        if len(missing) == len(stamps):
            raise InputError(f"{root}: {source_topic}: no pose within {POSE_MAX_DT:g} s of any {color.name} stamp")
        poses[~found] = np.eye(4)  # placeholders for pose_faults; those frames are left out
        missing = {**pose_faults(poses, items), **missing}
        notes.append(f"poses: {source_topic}, frame {camera!r} in {world!r}")
    keep, left = leave_out(items, missing, f"{root}: {color.name}")
    skipped += left
    i_c, i_d, stamps, poses = i_c[keep], i_d[keep], stamps[keep], poses[keep]
    faults = {j: color.faults[i_c[j]] or depth.faults[i_d[j]] for j in range(len(keep))
              if color.faults[i_c[j]] or depth.faults[i_d[j]]}

    def load(j: int) -> Frame:
        rgb_type, depth_type = color.connections[0].msgtype, depth.connections[0].msgtype
        rgb = _color(rgb_type, bag.message(color, int(i_c[j])), f"{root}: {color.name} {stamps[j]:.6f}")
        d = _depth(depth_type, bag.message(depth, int(i_d[j])), scale, f"{root}: {depth.name} {stamps[j]:.6f}")
        for what, img in (("colour", rgb), ("depth", d)):
            if img.shape[:2] != (intr.height, intr.width):
                raise FrameError(f"{root}: {stamps[j]:.6f}: the {what} image is {img.shape[1]}x{img.shape[0]}, not "
                                 f"{intr.width}x{intr.height}")
        return Frame(color=rgb, depth=d, labels=None, instances=None, pose=poses[j].copy(),
                     timestamp=float(stamps[j]))

    report = ReadReport(skipped=tuple(skipped), notes=tuple(notes))
    return Sequence(intrinsics=intr, frames=FolderFrames(poses, stamps, load, report, faults),
                    name=root.stem if root.is_file() else root.name, depth_scale=scale)
