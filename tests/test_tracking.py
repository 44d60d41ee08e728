"""Camera tracking: the model view is exact where Open3D's grid ray cast is not; hybrid odometry at reduced
resolution tracks a close-range recording with poor depth; frame to frame takes over where the model cannot
help; a lost frame says why."""
from dataclasses import replace

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest

from fusion import SemanticMap, map_sequence
from fusion.tracking import ModelView, Tracker, TrackingSettings, reduce_frame
from inference.errors import InputError
from inference.library import default_library
from scenes import make_scene
from scenes.sequence import LazyFrames
from scenes.synthetic.conditions import close_range

W, H = 160, 120
K = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])


def _unposed(seq, n=None):
    """``seq`` (its first ``n`` frames) as a recording without a trajectory."""
    n = len(seq.frames) if n is None else n
    return replace(seq, frames=LazyFrames(np.full((n, 4, 4), np.nan), seq.timestamps[:n], lambda i: seq.frames[i]))


def _ate(run, seq) -> float:
    """RMS camera position error of the tracked trajectory (which starts at the identity) in the ground
    truth's frame."""
    idx = sorted(run.trajectory)
    est = seq.poses[0] @ np.stack([run.trajectory[i] for i in idx])
    return float(np.sqrt(np.mean(np.sum((est[:, :3, 3] - seq.poses[idx, :3, 3]) ** 2, axis=1))))


@pytest.mark.parametrize("distance", [1.0, 1.005, 1.013])
def test_model_view_of_a_plane_is_exact_where_the_grid_ray_cast_is_not(distance):
    smap = SemanticMap(default_library(), voxel_size=0.02, block_count=64)
    depth = np.full((H, W), distance, np.float32)
    smap.integrate(depth, np.zeros((H, W, 3), np.uint8), None, K, np.eye(4))
    view, _ = ModelView().render(smap, K, np.eye(4), depth, W, H)
    assert abs(np.median(view[view > 0]) - distance) < 0.05 * 0.02
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cast = smap.grid.ray_cast(smap.last_block_coords, o3c.Tensor(K), o3c.Tensor(np.eye(4)), W, H, ["depth"],
                                  1.0, 0.1, 3.0, 0.5, smap.settings.trunc_voxel_multiplier, 8)
    grid_depth = cast["depth"].numpy()[..., 0]
    assert abs(np.median(view[view > 0]) - distance) <= abs(np.median(grid_depth[grid_depth > 0]) - distance)


def test_model_view_colour_is_the_map_colour():
    smap = SemanticMap(default_library(), voxel_size=0.02, block_count=64)
    depth = np.full((H, W), 1.0, np.float32)
    color = np.zeros((H, W, 3), np.uint8)
    color[:, :W // 2] = (200, 40, 10)
    smap.integrate(depth, color, None, K, np.eye(4))
    _, seen = ModelView().render(smap, K, np.eye(4), depth, W, H)
    assert np.abs(seen[H // 2, 10].astype(int) - (200, 40, 10)).max() <= 3
    assert seen[H // 2, W - 10].max() <= 3


def test_reduced_frame_samples_depth_colour_and_camera_at_the_same_pixels():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 2.0, (H, W)).astype(np.float32)
    color = np.repeat(np.arange(W, dtype=np.uint8)[None, :, None], H, axis=0).repeat(3, axis=2)
    for factor in (2, 3):
        d, c, Kr = reduce_frame(depth, color, K, factor)
        o = factor // 2
        u, v = 7, 5
        assert d[v, u] == depth[factor * v + o, factor * u + o]
        # the reduced camera's ray through (u, v) is the full camera's ray through the sampled pixel
        ray_r = np.linalg.inv(Kr) @ [u, v, 1.0]
        ray = np.linalg.inv(K) @ [factor * u + o, factor * v + o, 1.0]
        assert np.allclose(ray_r, ray)
        # a horizontal colour ramp keeps its value at the sampled column (no half-pixel shift)
        assert abs(float(c[v, u, 0]) - (factor * u + o)) <= 0.5


def test_a_map_of_one_frame_has_a_surface():
    seq = close_range(1, width=320, height=240)
    f = seq.frames[0]
    smap = SemanticMap(default_library(), voxel_size=0.01)
    smap.integrate(f.depth, f.color, None, seq.intrinsics, f.pose)
    assert len(smap.extract_mesh("class").vertices) > 1000


def test_close_range_with_60_percent_depth_dropout_tracks_within_a_centimetre():
    """Issue 13 item 2: hand-held at 0.3-1.5 m, 60% of depth missing in blobs, 7 mm a frame, 640x480."""
    seq = close_range(25)
    missing = np.mean([np.mean(seq.frames[i].depth <= 0) for i in (0, 12, 24)])
    step = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1).mean()
    assert 0.55 <= missing <= 0.65 and 0.005 <= step <= 0.009
    run = map_sequence(_unposed(seq), segmenter="none")
    assert len(run.used) >= 0.95 * len(seq.frames)
    assert _ate(run, seq) <= 0.01


def test_frame_to_frame_takes_over_where_the_model_view_is_empty():
    seq = make_scene("room", noise=False, frames=180, width=320, height=240)
    smap = SemanticMap(default_library(), voxel_size=0.02, depth_max=6.0, block_count=4096)
    tracker = Tracker(smap, seq.intrinsics.matrix(), 320, 240)
    f0, f1 = seq.frames[0], seq.frames[1]
    tracker.accept(np.eye(4), f0.depth, f0.color)  # accepted but never fused: the map is empty
    with pytest.raises(InputError, match="nothing has been integrated"):
        tracker.view.render(smap, tracker.K, np.eye(4), f0.depth, 320, 240)
    smap.integrate(np.where(np.arange(320) < 20, f0.depth, 0).astype(np.float32), f0.color, None,
                   seq.intrinsics, np.eye(4))  # a sliver of the first frame: the model matches too little
    r = tracker.track(f1.depth, f1.color)
    truth = np.linalg.inv(seq.poses[0]) @ seq.poses[1]
    assert r.mode == "frame"
    assert np.linalg.norm(r.T_wc[:3, 3] - truth[:3, 3]) < 0.005


def test_a_lost_frame_names_both_attempts():
    seq = make_scene("room", noise=False, frames=180, width=320, height=240)
    smap = SemanticMap(default_library(), voxel_size=0.02, depth_max=6.0, block_count=4096)
    tracker = Tracker(smap, seq.intrinsics.matrix(), 320, 240)
    f0 = seq.frames[0]
    smap.integrate(f0.depth, f0.color, None, seq.intrinsics, np.eye(4))
    tracker.accept(np.eye(4), f0.depth, f0.color)
    far = seq.frames[60]  # turned 120 degrees, 2 m away
    with pytest.raises(InputError, match="tracking lost: against the map, .*; against the previous frame, "):
        tracker.track(far.depth, far.color)


def test_tracking_settings_before_is_the_depth_only_full_resolution_tracker():
    before = TrackingSettings.before()
    assert before.method == "point_to_plane" and not before.frame_to_frame
    assert Tracker(SemanticMap(default_library(), block_count=16), K, 640, 480, before).factor == 1
    assert Tracker(SemanticMap(default_library(), block_count=16), K, 640, 480).factor == 2


def test_colour_joins_depth_where_depth_is_poor():
    with pytest.raises(InputError, match="tracking method"):
        TrackingSettings(method="icp")
    s = TrackingSettings()
    poor = np.zeros((H, W), np.float32)
    poor[:, : W // 3] = 1.0
    assert s.method_for(poor) == "hybrid" and s.method_for(np.ones((H, W), np.float32)) == "point_to_plane"
    assert TrackingSettings(method="hybrid").method_for(np.ones((H, W), np.float32)) == "hybrid"


def test_tracking_an_empty_map_is_an_input_error():
    smap = SemanticMap(default_library(), voxel_size=0.02, block_count=16)
    with pytest.raises(InputError):
        ModelView().render(smap, K, np.eye(4), np.ones((H, W), np.float32), W, H)
