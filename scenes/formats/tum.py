"""TUM RGB-D sequences (the layout of the TUM benchmark's ``rgbd_dataset_*`` folders), read and written.

    rgb.txt, depth.txt   per line ``timestamp path`` ('#' comments), paths relative to the folder
    groundtruth.txt      per line ``timestamp tx ty tz qx qy qz qw``, camera-to-world (optional)
    rgb/*.png            8-bit RGB            depth/*.png  16-bit, 5000 units per metre, 0 = no depth
    intrinsics.json      optional, {"width", "height", "fx", "fy", "cx", "cy"[, "depth_scale"]}

Colour and depth images are paired by nearest timestamp, closest pairs first (``associate``); each pair's
pose is the ground truth at the colour image's time (``interpolate_poses``). Images without a partner or a
pose, listed images that are absent, index lines out of time order (a few, see ``read_index``), ground-truth
lines that are not rigid poses (frames left without a pose by them) and frames whose colour or depth image has
another size than most are left out and listed in the ``ReadReport``. Without groundtruth.txt the poses are
unknown (NaN, see ``has_poses``).
"""
from __future__ import annotations

import math
import re
from bisect import bisect_left
from pathlib import Path

import numpy as np

from inference.errors import InputError
from scenes.camera import Intrinsics
from scenes.formats.canonical import pose_line, read_poses
from scenes.formats.common import (FolderFrames, ReadReport, Skipped, check_frame_shape, check_image_size,
                                   depth_scale_given, given_intrinsics, has_poses, inside, leave_out, load_color,
                                   load_depth, matched_size, open_folder, read_intrinsics_file, unknown_poses,
                                   write_intrinsics_file)
from scenes.formats.files import atomic_write_bytes, data_lines, write_depth_png, write_png
from scenes.poses import matrix_to_quaternion, quaternion_to_matrix
from scenes.sequence import Frame, Sequence

TUM_DEPTH_SCALE = 5000.0
"""Depth units per metre of TUM depth images."""
MAX_DT = 0.02
"""Default largest time difference (s) between a colour image and its depth image or pose."""
OUT_OF_ORDER_SHARE = 0.01
"""Largest share of an index file's lines (one line at least) that may be out of time order and be left out;
more make the file an ``InputError``."""
MAX_STEP = 10.0
"""Largest median time (s) between consecutive index lines: more means the times are not in seconds."""
TUM_CAMERAS: dict[str, Intrinsics] = {
    "freiburg1": Intrinsics(640, 480, 517.3, 516.5, 318.6, 255.3),
    "freiburg2": Intrinsics(640, 480, 520.9, 521.0, 325.1, 249.7),
    "freiburg3": Intrinsics(640, 480, 535.4, 539.2, 320.1, 247.6),
    "ros": Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5),
}
"""The colour cameras of the TUM benchmark (its published calibration) and ROS's default Kinect."""
_CAMERA_RE = re.compile(r"freiburg([123])|(?:^|[_-])fr([123])(?=[_-]|$)")
_IMAGE_RE = re.compile(r"^-?\d+\.\d{6}\.png$")


# ------------------------------------------------------------------------------------- timestamp matching

def _nearest(sorted_t: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index into the ascending ``sorted_t`` of the value nearest each ``query`` (the earlier one on ties)."""
    k = np.searchsorted(sorted_t, query)
    lo = np.clip(k - 1, 0, len(sorted_t) - 1)
    hi = np.clip(k, 0, len(sorted_t) - 1)
    return np.where(np.abs(query - sorted_t[lo]) <= np.abs(sorted_t[hi] - query), lo, hi)


def associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Pair two ascending timestamp arrays one to one, at most ``max_dt`` apart, closest pairs first.

    This is the greedy matching of the TUM benchmark's tools, computed in rounds: each round pairs the
    still unpaired stamps that are each other's nearest (such a pair is the closest either can get, so the
    greedy order would take it too). Returns the paired indices (ia, ib), ordered by ``ia``.
    """
    free_a, free_b = np.arange(len(t_a)), np.arange(len(t_b))
    pairs_a, pairs_b = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    while free_a.size and free_b.size:
        ta, tb = t_a[free_a], t_b[free_b]
        jb = _nearest(tb, ta)
        mutual = (_nearest(ta, tb[jb]) == np.arange(len(ta))) & (np.abs(tb[jb] - ta) <= max_dt)
        if not mutual.any():
            break
        pairs_a.append(free_a[mutual])
        pairs_b.append(free_b[jb[mutual]])
        free_a, free_b = free_a[~mutual], np.delete(free_b, jb[mutual])
    ia, ib = np.concatenate(pairs_a), np.concatenate(pairs_b)
    order = np.argsort(ia)
    return ia[order], ib[order]


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions a fraction ``s`` (N,) of the shortest arc from ``q0`` to ``q1``."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    theta = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    w1 = np.where(small, s, np.sin(s * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def interpolate_poses(t_ref: np.ndarray, poses_ref: np.ndarray, t: np.ndarray,
                      max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses at times ``t`` from a trajectory sampled at the ascending ``t_ref``, and which were found.

    Where reference samples within ``max_dt`` lie on both sides of a time, the pose is interpolated between
    them (translation linearly, rotation by slerp); where only one does, it is that sample's pose; where none
    does, the pose is NaN and the returned mask (N,) is False.
    """
    lo = np.clip(np.searchsorted(t_ref, t, side="right") - 1, 0, len(t_ref) - 1)
    hi = np.clip(lo + 1, 0, len(t_ref) - 1)
    near_lo = np.abs(t - t_ref[lo]) <= max_dt
    near_hi = np.abs(t_ref[hi] - t) <= max_dt
    span = t_ref[hi] - t_ref[lo]
    between = np.clip((t - t_ref[lo]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    s = np.where(near_lo & near_hi, between, np.where(near_lo, 0.0, 1.0))
    q = matrix_to_quaternion(poses_ref[:, :3, :3])
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, :3] = quaternion_to_matrix(_slerp(q[lo], q[hi], s))
    poses[:, :3, 3] = (1.0 - s)[:, None] * poses_ref[lo, :3, 3] + s[:, None] * poses_ref[hi, :3, 3]
    found = near_lo | near_hi
    poses[~found] = np.nan
    return poses, found


# ------------------------------------------------------------------------------------------------ reading

def _increasing(t: np.ndarray) -> np.ndarray:
    """Mask of a longest strictly increasing subsequence of ``t``: the fewest values whose removal leaves the
    rest strictly increasing are False; where several choices tie, the earlier lines are kept.

    Computed as a longest increasing run of the reversed, negated values by patience sorting, in which a later
    value replaces an equal tail, so that reversing back keeps the earliest lines.
    """
    r = (-t[::-1]).tolist()
    tails: list[float] = []  # tails[k]: the smallest last value of an increasing run of k + 1 values
    ends: list[int] = []     # the index of that last value
    previous = np.full(len(r), -1)
    for i, x in enumerate(r):
        k = bisect_left(tails, x)
        if k == len(tails):
            tails.append(x)
            ends.append(i)
        else:
            tails[k], ends[k] = x, i
        previous[i] = ends[k - 1] if k else -1
    keep = np.zeros(len(r), dtype=bool)
    i = ends[-1] if ends else -1
    while i >= 0:
        keep[i] = True
        i = previous[i]
    return keep[::-1]


def _order_error(path: Path, t: np.ndarray, lines: list[int], n_out: int) -> InputError:
    """The error for an index file whose timestamps do not increase, with the likely cause."""
    k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
    if (t >= 0).all() and t.max() < 1.0 and np.ptp(t) > 0:
        cause = ("these look like per-frame intervals, not times (every value is below 1 s): write each frame's "
                 "capture time in seconds, e.g. the running sum of the intervals")
    else:
        cause = "each line must give its frame's capture time in seconds: sort the lines by time, drop repeats"
    return InputError(f"{path}: line {lines[k]}: timestamp {t[k]:.6f} does not come after the {t[k - 1]:.6f} of "
                      f"line {lines[k - 1]}; {n_out} of {len(t)} lines would have to be left out for the times to "
                      f"increase; {cause}")


def read_index(path: Path, root: Path) -> tuple[np.ndarray, list[Path], list[Skipped]]:
    """(timestamps, files, lines left out) of a TUM index file (rgb.txt, depth.txt), in file order.

    Each non-comment line is ``timestamp path`` with the path relative to ``root`` and inside it. The
    timestamps must be finite capture times in seconds, strictly increasing down the file. The lines out of
    order are the fewest whose removal leaves the rest increasing (of two equal lines, the later). If they are
    at most ``OUT_OF_ORDER_SHARE`` of the lines, or a single line, the fault is confined to those frames and
    they are left out. More raise ``InputError`` naming the first line that goes backwards or repeats, with
    the likely cause: per-frame intervals written instead of times when every value is below 1 s. A median
    step between lines over ``MAX_STEP`` s raises too (the times are not in seconds). Listed files that are
    absent are left out; if none is present, ``InputError``.
    """
    stamps: list[float] = []
    files: list[Path] = []
    lines: list[int] = []
    for lineno, s in data_lines(path):
        where = f"{path}: line {lineno}"
        parts = s.split()
        if len(parts) != 2:
            raise InputError(f"{where}: expected 'timestamp path', got {len(parts)} fields")
        try:
            t = float(parts[0])
        except ValueError:
            raise InputError(f"{where}: {parts[0]!r} is not a timestamp") from None
        if not math.isfinite(t):
            raise InputError(f"{where}: the timestamp is NaN or infinite")
        stamps.append(t)
        files.append(inside(root, parts[1], where))
        lines.append(lineno)
    if not files:
        raise InputError(f"{path}: no entries")
    t = np.asarray(stamps)
    in_order = _increasing(t)
    n_out = len(t) - int(in_order.sum())
    if n_out > max(1, int(OUT_OF_ORDER_SHARE * len(t))):
        raise _order_error(path, t, lines, n_out)
    kept = np.flatnonzero(in_order)
    if kept.size > 1 and (step := float(np.median(np.diff(t[kept])))) > MAX_STEP:
        unit = "milliseconds" if step < 1e4 else "microseconds" if step < 1e7 else "nanoseconds"
        raise InputError(f"{path}: the median time between lines is {step:g} s; timestamps must be in seconds "
                         f"(these look like {unit})")
    faults = {int(i): f"{path.name} line {lines[i]}: timestamp {t[i]:.6f} is out of time order or repeated"
              for i in np.flatnonzero(~in_order)}
    present = np.array([f.is_file() for f in files])
    faults |= {int(i): f"missing (listed in {path.name} line {lines[i]})" for i in np.flatnonzero(~present)}
    if not present.any():
        raise InputError(f"{path}: none of the {len(files)} files it lists exists (the first: {files[0]})")
    keep, skipped = leave_out(_relative(files, root), faults, str(path))
    return t[keep], [files[i] for i in keep], skipped


def tum_camera(name: str) -> str | None:
    """The TUM camera (a key of ``TUM_CAMERAS``) that a folder name such as rgbd_dataset_freiburg1_xyz
    or fr2_desk names, or None."""
    m = _CAMERA_RE.search(name.lower())
    return None if m is None else f"freiburg{m.group(1) or m.group(2)}"


def _intrinsics(root: Path, given: Intrinsics | str | Path | None) -> tuple[Intrinsics, float | None, str]:
    """(intrinsics, depth scale or None, where they came from): ``given``, else the folder's intrinsics.json,
    else the camera its name says, else ROS's default."""
    if given is not None:
        intr, scale, source = given_intrinsics(given)
    elif (root / "intrinsics.json").exists():
        intr, scale = read_intrinsics_file(root / "intrinsics.json")
        source = str(root / "intrinsics.json")
    else:
        camera = tum_camera(root.resolve().name)
        scale = None
        if camera is None:
            intr, source = TUM_CAMERAS["ros"], "ROS's default Kinect camera (the folder name names no freiburg camera)"
        else:
            intr, source = TUM_CAMERAS[camera], f"the TUM {camera} camera (from the folder name)"
    return intr, scale, source


def _ground_truth(path: Path, stamps: np.ndarray,
                  max_dt: float) -> tuple[np.ndarray, dict[int, str], tuple[str, ...]]:
    """(poses, {frame: why it has no pose}, notes) at the frame times ``stamps`` from groundtruth.txt.

    Lines that are not rigid poses are left out of the trajectory (a note says so); a frame left without a
    pose within ``max_dt`` gets the reason of such a line, if one is that near. Raises if no frame has a pose.
    """
    t_all, poses_all, faults = read_poses(path)
    good = np.ones(len(t_all), dtype=bool)
    good[list(faults)] = False
    t_gt, poses_gt = t_all[good], poses_all[good]
    order = np.argsort(t_gt, kind="stable")
    t_gt, poses_gt = t_gt[order], poses_gt[order]
    dup = np.flatnonzero(np.diff(t_gt) == 0)
    if dup.size:
        raise InputError(f"{path}: two poses share the timestamp {t_gt[dup[0]]:.6f}")
    poses, found = interpolate_poses(t_gt, poses_gt, stamps, max_dt)
    if not found.any():
        raise InputError(f"{path}: no pose within {max_dt:g} s of any frame (poses span "
                         f"{t_gt[0]:.6f}..{t_gt[-1]:.6f}, frames {stamps[0]:.6f}..{stamps[-1]:.6f})")
    lost = np.flatnonzero(~found)
    why = {int(i): f"no ground-truth pose within {max_dt:g} s" for i in lost}
    notes: tuple[str, ...] = ()
    if faults:
        bad = np.array(sorted(faults, key=lambda k: t_all[k]))
        near = bad[_nearest(t_all[bad], stamps[lost])]
        why |= {int(i): faults[int(k)] for i, k in zip(lost, near) if abs(t_all[k] - stamps[i]) <= max_dt}
        notes = (f"{path.name}: {len(faults)} line(s) that are not rigid poses left out of the trajectory, the "
                 f"first {faults[min(faults)]}",)
    return poses, why, notes


def _relative(paths: list[Path], root: Path) -> list[str]:
    return [p.relative_to(root).as_posix() for p in paths]


def read_tum(folder: str | Path, intrinsics: Intrinsics | str | Path | None = None,
             max_dt: float = MAX_DT, depth_scale: float | None = None) -> Sequence:
    """Check and open a TUM RGB-D folder; frames are decoded when accessed.

    ``intrinsics``: an ``Intrinsics`` or a JSON file (see ``read_intrinsics_file``); by default the folder's
    intrinsics.json, else the freiburg camera its name says, else ROS's default (the report says which).
    ``depth_scale`` (stored units per metre) replaces the intrinsics file's and the format's 5000 (a RealSense
    recording in TUM layout stores millimetres: 1000). Colour images without a depth image within ``max_dt``
    seconds (and the reverse), frames without a ground-truth pose within ``max_dt`` when there is a
    groundtruth.txt, and the frame faults of the module docstring are left out and listed in the
    ``ReadReport``; if none is left, or anything is malformed, ``InputError`` names the file.
    """
    root = open_folder(folder)
    rgb_txt, depth_txt, gt_txt = root / "rgb.txt", root / "depth.txt", root / "groundtruth.txt"
    for path, partner in ((rgb_txt, depth_txt), (depth_txt, rgb_txt)):
        if not path.is_file():
            raise InputError(f"{path}: missing; a TUM sequence needs {path.name} next to {partner.name}")
    t_rgb, rgb_files, skipped = read_index(rgb_txt, root)
    t_depth, depth_files, skipped_depth = read_index(depth_txt, root)
    skipped += skipped_depth
    i_rgb, i_depth = associate(t_rgb, t_depth, max_dt)
    if not i_rgb.size:
        raise InputError(f"{rgb_txt}: no colour image has a depth image in {depth_txt.name} within {max_dt:g} s")
    skipped += [Skipped(p, f"no depth image within {max_dt:g} s")
                for p in _relative([rgb_files[i] for i in np.setdiff1d(np.arange(len(t_rgb)), i_rgb)], root)]
    skipped += [Skipped(p, f"no colour image within {max_dt:g} s")
                for p in _relative([depth_files[i] for i in np.setdiff1d(np.arange(len(t_depth)), i_depth)], root)]
    colors = [rgb_files[i] for i in i_rgb]
    depths = [depth_files[i] for i in i_depth]
    stamps = t_rgb[i_rgb]
    notes: tuple[str, ...] = ()
    if gt_txt.exists():
        poses, faults, notes = _ground_truth(gt_txt, stamps, max_dt)
    else:
        poses, faults = unknown_poses(len(stamps)), {}
        notes = (f"{gt_txt.name} absent: poses unknown",)
    size, odd = matched_size(colors, depths)
    keep, left = leave_out(_relative(colors, root), {**odd, **faults}, str(rgb_txt))
    skipped += left
    colors, depths = [colors[i] for i in keep], [depths[i] for i in keep]
    stamps, poses = stamps[keep], poses[keep]
    intr, file_scale, source = _intrinsics(root, intrinsics)
    scale, scale_notes = depth_scale_given(depth_scale, file_scale, TUM_DEPTH_SCALE, source)
    check_image_size(intr, size, colors[0], source)
    notes += (f"intrinsics: {source}", *scale_notes)

    def load(i: int) -> Frame:
        return Frame(color=load_color(colors[i], size), depth=load_depth(depths[i], scale, size),
                     labels=None, instances=None, pose=poses[i].copy(), timestamp=float(stamps[i]))

    report = ReadReport(skipped=tuple(skipped), notes=notes)
    return Sequence(intrinsics=intr, frames=FolderFrames(poses, stamps, load, report), name=root.name,
                    depth_scale=scale)


# ------------------------------------------------------------------------------------------------ writing

def _remove_stale(folder: Path, keep: set[str]) -> None:
    """Delete timestamp-named images in ``folder`` that this write did not produce."""
    for p in folder.iterdir():
        if _IMAGE_RE.match(p.name) and p.name not in keep:
            p.unlink()


def write_tum(seq: Sequence, folder: str | Path) -> Path:
    """Write ``seq`` as a TUM RGB-D folder (created if needed); each file is written atomically.

    Images are named by timestamp (6 decimals, which must differ between frames); depth is stored as
    round(depth * 5000) in 16 bits, and depths beyond 65535 units (13.1 m) become 0. groundtruth.txt is
    written when every pose is known; intrinsics.json records the camera, since it is not a freiburg one.
    Labels and instances are not part of the format and are dropped.
    """
    root = Path(folder)
    intr = seq.intrinsics
    for sub in ("rgb", "depth"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    known = has_poses(seq)
    rgb_lines, depth_lines, gt_lines, names = [], [], [], set()
    for i, f in enumerate(seq.frames):
        check_frame_shape(i, f, intr)
        stamp = f"{f.timestamp:.6f}"
        name = f"{stamp}.png"
        if name in names:
            raise ValueError(f"frame {i}: timestamp {stamp} repeats an earlier frame's")
        names.add(name)
        write_png(root / "rgb" / name, f.color.astype(np.uint8))
        write_depth_png(root / "depth" / name, f.depth, TUM_DEPTH_SCALE)
        rgb_lines.append(f"{stamp} rgb/{name}\n")
        depth_lines.append(f"{stamp} depth/{name}\n")
        if known:
            gt_lines.append(pose_line(stamp, f.pose))
    if not names:
        raise ValueError("write_tum: the sequence has no frames")
    for sub in ("rgb", "depth"):
        _remove_stale(root / sub, names)
    write_intrinsics_file(root / "intrinsics.json", intr, TUM_DEPTH_SCALE)
    for index, kind, lines in (("rgb.txt", "color", rgb_lines), ("depth.txt", "depth", depth_lines)):
        header = f"# {kind} images\n# timestamp filename\n"
        atomic_write_bytes(root / index, (header + "".join(lines)).encode("ascii"))
    if known:
        header = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
        atomic_write_bytes(root / "groundtruth.txt", (header + "".join(gt_lines)).encode("ascii"))
    else:
        (root / "groundtruth.txt").unlink(missing_ok=True)
    return root
