"""The compiled semantic update (``fusion.kernels``) against the numpy reference
(``fusion.integrate.semantic_update_numpy``) on random frames: the same voxels, beta to float32 rounding,
the same segments."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import SemanticMap, integrate
from fusion.inputs import UNKNOWN_LABEL
from inference.library import default_library
from helpers import voxel_table

LIB = default_library()
W, H = 96, 72
K = np.array([[80.0, 0, 47.5], [0, 80.0, 35.5], [0, 0, 1]])


def random_frames(seed: int, n: int = 6):
    """Frames of a random bumpy surface 0.4-1.2 m away, seen from poses jittered around one view; labels
    with 10% unknown, unnormalised probability maps with some all-zero pixels, instances 0..5."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yy, xx = np.mgrid[0:H, 0:W]
        depth = (0.8 + 0.2 * np.sin(xx / rng.uniform(5, 15)) * np.cos(yy / rng.uniform(5, 15))
                 + rng.normal(0, 0.005, (H, W))).astype(np.float32)
        depth[rng.random((H, W)) < 0.05] = 0
        labels = rng.integers(0, LIB.k, (H, W)).astype(np.uint8)
        labels[rng.random((H, W)) < 0.1] = UNKNOWN_LABEL
        probs = rng.random((H, W, LIB.k)).astype(np.float32) ** 4
        probs[rng.random((H, W)) < 0.05] = 0
        instances = rng.integers(0, 6, (H, W)).astype(np.int32)
        T = np.eye(4)
        a = rng.normal(0, 0.05, 3)
        T[:3, :3] = np.array([[1, -a[2], a[1]], [a[2], 1, -a[0]], [-a[1], a[0], 1]])
        T[:3, :3], _ = np.linalg.qr(T[:3, :3])
        T[:3, :3] *= np.sign(np.diag(T[:3, :3]))
        T[:3, 3] = rng.normal(0, 0.02, 3)
        yield depth, rng.integers(0, 255, (H, W, 3)).astype(np.uint8), labels, probs, instances, T


def build(monkeypatch, compiled: bool, kind: str, seed: int, **settings) -> SemanticMap:
    monkeypatch.setattr(integrate, "COMPILED", compiled)
    m = SemanticMap(LIB, voxel_size=0.01, **settings)
    for depth, color, labels, probs, instances, T in random_frames(seed):
        m.integrate(depth, color, labels if kind == "labels" else probs, K, T, instances=instances)
    return m


@pytest.mark.parametrize("kind, seed, settings", [("labels", 1, {}), ("probs", 2, {}),
                                                  ("labels", 3, {"semantic_band": 0.02, "pixel_stride": 1}),
                                                  ("probs", 4, {"semantic_band": 0.01, "pixel_stride": 2})])
def test_compiled_update_equals_the_numpy_reference_on_random_frames(monkeypatch, kind, seed, settings):
    ref = voxel_table(build(monkeypatch, False, kind, seed, **settings))
    fast = voxel_table(build(monkeypatch, True, kind, seed, **settings))
    np.testing.assert_array_equal(ref["voxels"], fast["voxels"])
    seen = ref["beta"][:, 0] > 0
    assert seen.sum() > 2000
    np.testing.assert_array_equal(seen, fast["beta"][:, 0] > 0)
    np.testing.assert_allclose(fast["beta"], ref["beta"], rtol=2e-6, atol=1e-30)
    np.testing.assert_array_equal(fast["segment"], ref["segment"])
    np.testing.assert_array_equal(fast["tsdf"], ref["tsdf"])
