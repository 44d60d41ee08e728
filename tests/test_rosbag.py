"""ROS 1 and ROS 2 bags (scenes.formats.rosbag), written with rosbags' own writers from a synthetic scene."""
from __future__ import annotations

import json
import struct
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from inference.errors import InputError  # noqa: E402
from scenes import FrameError, Sequence, detect_format, has_poses, make_scene, read_any, write_sequence  # noqa: E402
from scenes.formats import rosbag  # noqa: E402
from scenes.formats.rosbag import read_rosbag  # noqa: E402
from scenes.poses import axis_angle_to_matrix, matrix_to_quaternion  # noqa: E402

T0 = 1_700_000_000.0
CAMERA = "camera_color_optical_frame"
MOUNT_BASE_LINK = np.eye(4)  # base_link -> camera_link: 20 cm forward, 30 cm up, tilted
MOUNT_BASE_LINK[:3, :3] = axis_angle_to_matrix(np.array([0.0, 0.3, 0.1]))
MOUNT_BASE_LINK[:3, 3] = (0.2, 0.0, 0.3)
MOUNT_OPTICAL = np.eye(4)  # camera_link -> optical frame (REP 103: z forward, x right, y down)
MOUNT_OPTICAL[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]


@pytest.fixture(scope="module")
def scene() -> Sequence:
    seq = make_scene("cone", noise=False, frames=8, width=160, height=120)
    return Sequence(intrinsics=seq.intrinsics, frames=list(seq.frames), materials=seq.materials, name="cone")


def _time(ts, t: float):
    sec = int(np.floor(t))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _header(ts, ros1: bool, t: float, frame: str):
    extra = {"seq": 0} if ros1 else {}
    return ts.types["std_msgs/msg/Header"](stamp=_time(ts, t), frame_id=frame, **extra)


def _transform(ts, ros1: bool, t: float, parent: str, child: str, T: np.ndarray):
    g = ts.types
    q = matrix_to_quaternion(T[:3, :3])
    return g["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, ros1, t, parent), child_frame_id=child,
        transform=g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](*T[:3, 3]),
                                                   rotation=g["geometry_msgs/msg/Quaternion"](*q)))


def _pose(ts, T: np.ndarray):
    g = ts.types
    q = matrix_to_quaternion(T[:3, :3])
    return g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*T[:3, 3]),
                                       orientation=g["geometry_msgs/msg/Quaternion"](*q))


def _raw_image(ts, ros1: bool, t: float, pixels: np.ndarray, encoding: str):
    h, w = pixels.shape[:2]
    data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, ros1, t, CAMERA), height=h, width=w,
                                             encoding=encoding, is_bigendian=0, step=data.size // h, data=data)


def _compressed(ts, ros1: bool, t: float, fmt: str, data: bytes):
    return ts.types["sensor_msgs/msg/CompressedImage"](header=_header(ts, ros1, t, CAMERA), format=fmt,
                                                       data=np.frombuffer(data, dtype=np.uint8))


def _color_message(ts, ros1: bool, t: float, rgb: np.ndarray, kind: str):
    if kind in ("jpeg", "png"):
        ok, buf = cv2.imencode(f".{kind}", rgb[..., ::-1])
        return _compressed(ts, ros1, t, f"bgr8; {kind} compressed bgr8", buf.tobytes())
    pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "rgba8": np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]),
              "mono8": rgb[..., 0]}.get(kind, rgb)
    return _raw_image(ts, ros1, t, pixels, kind)


def _depth_message(ts, ros1: bool, t: float, depth: np.ndarray, kind: str):
    mm = np.rint(depth * 1000).astype(np.uint16)
    if kind == "compressedDepth":
        ok, buf = cv2.imencode(".png", mm)
        return _compressed(ts, ros1, t, "16UC1; compressedDepth png", struct.pack("<iff", 0, 0, 0) + buf.tobytes())
    return _raw_image(ts, ros1, t, depth.astype(np.float32) if kind == "32FC1" else mm, kind)


def _camera_info(ts, ros1: bool, intr):
    K = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], dtype=np.float64)
    P = np.array([intr.fx, 0, intr.cx, 0, 0, intr.fy, intr.cy, 0, 0, 0, 1, 0], dtype=np.float64)
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    values = (np.zeros(5), K, np.eye(3).reshape(-1), P)
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return ts.types["sensor_msgs/msg/CameraInfo"](
        header=_header(ts, ros1, T0, CAMERA), height=intr.height, width=intr.width, distortion_model="plumb_bob",
        binning_x=0, binning_y=0, roi=roi, **dict(zip(names, values)))


def write_bag(seq: Sequence, path: Path, ros: int = 2, storage: str = "sqlite3", color: str = "rgb8",
              depth: str = "16UC1", poses: str = "tf", camera_info: bool = True,
              extra: list[tuple[str, str, list]] | None = None, chunk: int | None = None) -> Path:
    """Write ``seq`` as a bag: colour on /camera/color/image_raw (/compressed), depth on
    /camera/aligned_depth_to_color/image_raw (/compressedDepth), 3 ms after the colour; poses on /tf with the
    camera mounted on a moving base_link by /tf_static ("tf"), as /odom ("odom"), or none. ``extra``: more
    (topic, type, [(time, message)]) to write."""
    ros1 = ros == 1
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    ctopic = "/camera/color/image_raw" + ("/compressed" if color in ("jpeg", "png") else "")
    dtopic = "/camera/aligned_depth_to_color/image_raw" + ("/compressedDepth" if depth == "compressedDepth" else "")
    image = "sensor_msgs/msg/" + ("CompressedImage" if color in ("jpeg", "png") else "Image")
    dimage = "sensor_msgs/msg/" + ("CompressedImage" if depth == "compressedDepth" else "Image")
    topics: dict[str, tuple[str, list]] = {ctopic: (image, []), dtopic: (dimage, [])}
    if camera_info:
        topics["/camera/aligned_depth_to_color/camera_info"] = ("sensor_msgs/msg/CameraInfo",
                                                               [(T0, _camera_info(ts, ros1, seq.intrinsics))])
    tf_msg = ts.types["tf2_msgs/msg/TFMessage"]
    if poses == "tf":
        topics["/tf_static"] = ("tf2_msgs/msg/TFMessage", [(T0, tf_msg(transforms=[
            _transform(ts, ros1, T0, "base_link", "camera_link", MOUNT_BASE_LINK),
            _transform(ts, ros1, T0, "camera_link", CAMERA, MOUNT_OPTICAL)]))])
        topics["/tf"] = ("tf2_msgs/msg/TFMessage", [])
    elif poses == "odom":
        topics["/odom"] = ("nav_msgs/msg/Odometry", [])
    mount = MOUNT_BASE_LINK @ MOUNT_OPTICAL
    for f in seq.frames:
        t = T0 + f.timestamp
        topics[ctopic][1].append((t, _color_message(ts, ros1, t, f.color, color)))
        topics[dtopic][1].append((t + 0.003, _depth_message(ts, ros1, t + 0.003, f.depth, depth)))
        if poses == "tf":
            topics["/tf"][1].append((t, tf_msg(transforms=[
                _transform(ts, ros1, t, "world", "base_link", f.pose @ np.linalg.inv(mount))])))
        elif poses == "odom":
            g = ts.types
            twist = g["geometry_msgs/msg/TwistWithCovariance"](
                twist=g["geometry_msgs/msg/Twist"](linear=g["geometry_msgs/msg/Vector3"](0, 0, 0),
                                                   angular=g["geometry_msgs/msg/Vector3"](0, 0, 0)),
                covariance=np.zeros(36))
            topics["/odom"][1].append((t, g["nav_msgs/msg/Odometry"](
                header=_header(ts, ros1, t, "odom"), child_frame_id=CAMERA,
                pose=g["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(ts, f.pose), covariance=np.zeros(36)),
                twist=twist)))
    for topic, msgtype, messages in extra or []:
        topics[topic] = (msgtype, messages)
    if ros1:
        writer = Writer1(path)
        if chunk is not None:
            writer.chunk_threshold = chunk
    else:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=ts) for topic, (msgtype, _) in topics.items()}
        stream = sorted(((t, topic, m) for topic, (_, ms) in topics.items() for t, m in ms), key=lambda x: x[0])
        for t, topic, m in stream:
            writer.write(conns[topic], int(round(t * 1e9)), serialize(m, topics[topic][0]))
    return path


def _assert_matches(seq: Sequence, src: Sequence, lossless: bool = True, poses: bool = True,
                    metres: bool = False) -> None:
    """``seq`` read back has ``src``'s frames: colour equal (``lossless``) or close, depth equal to the
    millimetre rounding (or exact for float ``metres``), poses within 1e-6 (or unknown)."""
    assert len(seq.frames) == len(src.frames)
    assert (seq.intrinsics.width, seq.intrinsics.height) == (src.intrinsics.width, src.intrinsics.height)
    assert np.allclose([seq.intrinsics.fx, seq.intrinsics.cx], [src.intrinsics.fx, src.intrinsics.cx])
    for f, g in zip(seq.frames, src.frames):
        assert f.timestamp == pytest.approx(T0 + g.timestamp, abs=1e-6)
        diff = np.abs(f.color.astype(int) - g.color.astype(int))
        assert (diff.max() == 0) if lossless else (diff.mean() < 3)
        assert np.allclose(f.depth, g.depth if metres else np.rint(g.depth * 1000) / 1000, atol=1e-6)
        if poses:
            assert np.allclose(f.pose, g.pose, atol=1e-6)
    assert has_poses(seq) == poses


@pytest.mark.parametrize("ros, storage, color, depth", [
    (1, "", "rgb8", "16UC1"),
    (2, "sqlite3", "bgr8", "32FC1"),
    (2, "mcap", "rgba8", "16UC1"),
])
def test_raw_images_with_tf(tmp_path, scene, ros, storage, color, depth):
    path = write_bag(scene, tmp_path / ("rec.bag" if ros == 1 else "rec"), ros, storage, color, depth)
    assert detect_format(path) == "rosbag"
    seq, fmt = read_any(path)
    assert fmt == "rosbag"
    _assert_matches(seq, scene, metres=depth == "32FC1")


@pytest.mark.parametrize("ros, color", [(1, "png"), (2, "jpeg")])
def test_compressed_images(tmp_path, scene, ros, color):
    path = write_bag(scene, tmp_path / ("rec.bag" if ros == 1 else "rec"), ros, "mcap", color, "compressedDepth")
    _assert_matches(read_rosbag(path), scene, lossless=color == "png")


def test_mono8_colour_is_grey(tmp_path, scene):
    seq = read_rosbag(write_bag(scene, tmp_path / "rec.bag", 1, color="mono8"))
    f = seq.frames[2]
    assert np.array_equal(f.color, np.repeat(scene.frames[2].color[..., :1], 3, axis=2))


def test_odometry_poses(tmp_path, scene):
    seq = read_rosbag(write_bag(scene, tmp_path / "rec", 2, poses="odom"))
    _assert_matches(seq, scene)


def test_no_poses_is_tracked(tmp_path, scene):
    seq = read_rosbag(write_bag(scene, tmp_path / "rec.bag", 1, poses="none"))
    _assert_matches(seq, scene, poses=False)
    assert np.isnan(seq.poses).all()


def test_world_and_camera_frames_chosen(tmp_path, scene):
    """world_frame base_link, camera_frame camera_link: the static mount alone."""
    seq = read_rosbag(write_bag(scene, tmp_path / "rec", 2), world_frame="base_link", camera_frame="camera_link")
    assert np.allclose(seq.poses, MOUNT_BASE_LINK, atol=1e-6)


@pytest.mark.parametrize("ros, color, depth, poses", [
    (1, "rgb8", "16UC1", "tf"), (2, "bgr8", "compressedDepth", "tf"), (1, "png", "compressedDepth", "odom"),
    (2, "jpeg", "16UC1", "odom"), (2, "png", "compressedDepth", "none")])
def test_same_mesh_and_label_accuracy_as_the_canonical_folder(tmp_path, scene, ros, color, depth, poses):
    """Issue 16: ROS 1 and 2, raw and compressed colour, poses from /tf with a static mount, from odometry or
    none (tracked): the mesh of the canonical folder of the same frames (vertex counts within 1%, Chamfer under
    a voxel), and the same accuracy of the bundled models' labels against the scene."""
    o3d = pytest.importorskip("open3d")
    from fusion import map_sequence

    bag = write_bag(scene, tmp_path / ("rec.bag" if ros == 1 else "rec"), ros, "sqlite3", color, depth, poses=poses)
    folder = write_sequence(scene, tmp_path / "folder")
    if poses == "none":
        (folder / "poses.txt").unlink()  # a canonical recording without a trajectory: tracked
    clouds, accuracy = [], []
    for source in (bag, folder):
        mesh = map_sequence(source, segmenter="onnx", voxel_size=0.02).map.extract_mesh("class")
        v = np.asarray(mesh.vertices, dtype=np.float64)
        clouds.append(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(v)))
        world = v if poses != "none" else v @ scene.poses[0][:3, :3].T + scene.poses[0][:3, 3]
        truth, _, dist = make_scene("cone", noise=False, frames=1).scene.closest(world)
        near = dist < 0.02
        accuracy.append(float(np.mean(mesh.properties["label"][near] == truth[near])))
    a, b = clouds
    assert len(a.points) > 100
    assert abs(len(a.points) - len(b.points)) <= 0.01 * len(b.points)
    chamfer = np.mean(a.compute_point_cloud_distance(b)) + np.mean(b.compute_point_cloud_distance(a))
    assert chamfer < 0.02
    assert abs(accuracy[0] - accuracy[1]) <= (0.03 if color == "jpeg" else 0.01), accuracy
    assert min(accuracy) > 0.5


# ------------------------------------------------------------------------------------------ streaming

def test_reading_decodes_only_the_frame_accessed(tmp_path, scene, monkeypatch):
    path = write_bag(scene, tmp_path / "rec.bag", 1, chunk=64 * 1024)
    decoded: list[tuple[str, float]] = []
    for name in ("_color", "_depth"):
        original = getattr(rosbag, name)

        def counting(msgtype, msg, *args, _original=original, _name=name):
            decoded.append((_name, rosbag._stamp(msg)))
            return _original(msgtype, msg, *args)
        monkeypatch.setattr(rosbag, name, counting)
    seq = read_rosbag(path)
    assert decoded == []
    f = seq.frames[3]
    t = T0 + scene.frames[3].timestamp
    assert [n for n, _ in decoded] == ["_color", "_depth"]
    assert decoded[0][1] == pytest.approx(t, abs=1e-6) and decoded[1][1] == pytest.approx(t + 0.003, abs=1e-6)
    assert f.timestamp == pytest.approx(t, abs=1e-6)


@pytest.mark.parametrize("ros", [1, 2])
def test_reading_does_not_hold_all_images(tmp_path, scene, ros):
    """Memory allocated while reading every frame of an open bag stays below a third of the bag's pixels
    (a few frames' worth of buffers is ever alive: peaks measured at 8, 24 and 32 frames are alike). The bag
    is opened before tracing starts: opening costs 0.4-0.6 MB of message types and index whatever the
    images, which alone took a 32-frame bag's peak over the bound in one CI run."""
    name = "rec.bag" if ros == 1 else "rec"
    read_rosbag(write_bag(scene, tmp_path / "warm" / name if ros == 2 else tmp_path / "warm.bag", ros)).frames[0]
    seq = make_scene("cone", noise=False, frames=32, width=160, height=120)
    src = Sequence(intrinsics=seq.intrinsics, frames=list(seq.frames))
    path = write_bag(src, tmp_path / name, ros, chunk=64 * 1024)
    image_bytes = len(src.frames) * 160 * 120 * (3 + 2)
    read = read_rosbag(path)
    tracemalloc.start()
    try:
        for f in read.frames:
            assert f.color.shape == (120, 160, 3)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < image_bytes / 3, f"peak {peak} bytes for {image_bytes} bytes of images"


# ------------------------------------------------------------------------------------------ bad input

@pytest.mark.parametrize("ros, storage", [(1, ""), (2, "mcap")])
def test_truncated_bag(tmp_path, scene, ros, storage):
    path = write_bag(scene, tmp_path / ("rec.bag" if ros == 1 else "rec"), ros, storage)
    data_file = path if ros == 1 else next(path.glob("*.mcap"))
    data = data_file.read_bytes()
    data_file.write_bytes(data[:len(data) // 2])
    with pytest.raises(InputError, match=r"rec(\.bag)?: cannot (open|read) the bag \(corrupt"):
        read_rosbag(path)


def test_corrupt_ros2_bag(tmp_path, scene):
    path = write_bag(scene, tmp_path / "rec", 2)
    db = next(path.glob("*.db3"))
    db.write_bytes(b"not a database" * 100)
    with pytest.raises(InputError, match=r"rec: cannot (open|read) the bag"):
        read_any(path)


def test_no_image_topics(tmp_path, scene):
    path = write_bag(scene.__class__(intrinsics=scene.intrinsics, frames=[]), tmp_path / "rec.bag", 1)
    with pytest.raises(InputError, match="no colour image topic"):
        read_rosbag(path)


def test_depth_without_camera_info(tmp_path, scene):
    path = write_bag(scene, tmp_path / "rec", 2, camera_info=False)
    with pytest.raises(InputError, match=r"depth topic /camera/aligned_depth_to_color/image_raw has no "
                                         r"sensor_msgs/CameraInfo"):
        read_rosbag(path)
    assert len(read_rosbag(path, intrinsics=scene.intrinsics).frames) == len(scene.frames)


def test_unknown_encoding(tmp_path, scene):
    path = write_bag(scene, tmp_path / "rec.bag", 1, color="yuv422")
    with pytest.raises(InputError, match=r"/camera/color/image_raw has the unknown encoding 'yuv422'"):
        read_rosbag(path)
    with pytest.raises(InputError, match=r"unknown encoding 'yuv422'"):
        read_rosbag(path, color_topic="/camera/color/image_raw")


def test_tf_tree_without_a_path(tmp_path, scene):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    tf = ts.types["tf2_msgs/msg/TFMessage"](transforms=[_transform(ts, False, T0, "map", "lonely", np.eye(4))])
    path = write_bag(scene, tmp_path / "rec", 2, poses="odom",
                     extra=[("/tf_static", "tf2_msgs/msg/TFMessage", [(T0, tf)])])
    with pytest.raises(InputError, match=r"no path in the transform tree between the world frame 'map' and the "
                                         r"camera frame 'camera_color_optical_frame'"):
        read_rosbag(path, world_frame="map")
    with pytest.raises(InputError, match=r"no transform names the world frame 'nowhere'"):
        read_rosbag(path, world_frame="nowhere")


def test_ambiguous_topics_list_the_candidates(tmp_path, scene):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    second = [(T0 + f.timestamp, _color_message(ts, False, T0 + f.timestamp, f.color, "rgb8")) for f in scene.frames]
    path = write_bag(scene, tmp_path / "rec", 2, extra=[("/other/image_raw", "sensor_msgs/msg/Image", second)])
    with pytest.raises(InputError, match=r"several colour image topics \(/camera/color/image_raw, "
                                         r"/other/image_raw\); choose one with --color-topic"):
        read_rosbag(path)
    seq, _ = read_any(path, color_topic="/other/image_raw")
    assert len(seq.frames) == len(scene.frames)
    with pytest.raises(InputError, match="is not a colour image topic"):
        read_rosbag(path, color_topic="/nope")


def test_bag_options_for_a_folder_are_refused(tmp_path, scene):
    folder = write_sequence(scene, tmp_path / "folder")
    with pytest.raises(InputError, match="color_topic apply to ROS bags only"):
        read_any(folder, color_topic="/camera/color/image_raw")


def test_undecodable_message_is_a_frame_fault(tmp_path, scene):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    messages = []
    for i, f in enumerate(scene.frames):
        t = T0 + f.timestamp
        messages.append((t, _compressed(ts, False, t, "bgr8; png compressed bgr8", b"\x89PNG broken") if i == 4
                         else _color_message(ts, False, t, f.color, "png")))
    path = write_bag(scene, tmp_path / "rec", 2, color="png",
                     extra=[("/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage", messages)])
    seq = read_rosbag(path)
    assert len(seq.frames) == len(scene.frames)
    with pytest.raises(FrameError, match=r"/camera/color/image_raw/compressed .*cannot decode the image"):
        seq.frames[4]
    assert np.array_equal(seq.frames[3].color, scene.frames[3].color)


def test_message_that_cannot_be_deserialized_is_a_frame_fault(tmp_path, scene):
    """A depth message cut short: its frame raises FrameError when loaded, the others load."""
    path = write_bag(scene, tmp_path / "rec", 2)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = T0 + scene.frames[2].timestamp + 0.003
    raw = ts.serialize_cdr(_depth_message(ts, False, t, scene.frames[2].depth, "16UC1"), "sensor_msgs/msg/Image")
    cut = tmp_path / "cut"
    with AnyReader([path]) as reader, Writer2(cut, version=9) as writer:
        conns = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=ts) for c in reader.connections}
        for conn, logtime, data in reader.messages():
            if conn.topic.endswith("depth_to_color/image_raw") and logtime == int(round(t * 1e9)):
                data = bytes(raw)[:40]
            writer.write(conns[conn.topic], logtime, data)
    seq = read_rosbag(cut)
    assert len(seq.frames) == len(scene.frames)
    with pytest.raises(FrameError, match=r"cut: /camera/aligned_depth_to_color/image_raw: cannot deserialize"):
        seq.frames[2]
    assert np.array_equal(seq.frames[1].color, scene.frames[1].color)


def test_app_process_reads_a_bag_with_the_topic_chosen_on_the_command_line(tmp_path, scene, capsys):
    import app

    ts = get_typestore(Stores.ROS2_HUMBLE)
    second = [(T0 + f.timestamp, _color_message(ts, False, T0 + f.timestamp, f.color, "rgb8")) for f in scene.frames]
    path = write_bag(scene, tmp_path / "rec", 2, extra=[("/other/image_raw", "sensor_msgs/msg/Image", second)])
    assert app.main(["process", str(path), "--out", str(tmp_path / "no"), "--segmenter", "none"]) == 2
    assert "error: " in capsys.readouterr().err and not (tmp_path / "no").exists()
    out = tmp_path / "out"
    assert app.main(["process", str(path), "--out", str(out), "--segmenter", "none", "--no-render",
                     "--color-topic", "/other/image_raw", "--voxel-size", "0.02"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sequence"]["format"] == "rosbag" and summary["frames"]["used"] == len(scene.frames)
