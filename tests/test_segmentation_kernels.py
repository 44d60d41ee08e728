"""The segmenter's compiled steps (``segmentation.kernels``) against whole-image array versions of the same
rules, written here as the reference: random region maps, classes, shares and distributions."""
from __future__ import annotations

import numpy as np
import pytest

from segmentation import kernels
from segmentation.regions import average_in_regions, class_regions


def class_regions_reference(regions: np.ndarray, top: np.ndarray, k: int, share: float) -> np.ndarray:
    """``class_regions`` by array operations: per-region class counts, the classes kept, (region, class) keys
    numbered in order."""
    r, t = regions.ravel(), top.ravel().astype(np.int64)
    n = int(r.max(initial=-1)) + 1
    if n == 0:
        return np.full(regions.shape, -1, np.int32)
    inside = r >= 0
    counts = np.bincount(r[inside] * k + t[inside], minlength=n * k).reshape(n, k)
    dominant = counts.argmax(axis=1)
    kept = counts >= share * counts.sum(axis=1, keepdims=True)
    kept[np.arange(n), dominant] = True
    r0 = np.maximum(r, 0)
    key = r0 * k + np.where(kept[r0, t], t, dominant[r0])
    present = np.zeros(n * k, dtype=bool)
    present[key[inside]] = True
    index = (np.cumsum(present) - 1).astype(np.int32)
    return np.where(inside, index[key], -1).reshape(regions.shape).astype(np.int32)


def region_means_reference(probs: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """``average_in_regions`` by array operations: each region's summed distribution, normalised."""
    h, w, k = probs.shape
    flat, r = probs.reshape(-1, k).astype(np.float64), regions.ravel()
    n = int(r.max(initial=-1)) + 1
    sums = np.zeros((max(n, 1), k))
    np.add.at(sums, r[r >= 0], flat[r >= 0])
    means = sums / np.maximum(sums.sum(axis=1, keepdims=True), 1e-300)
    out = np.where((r >= 0)[:, None], means[np.maximum(r, 0)], flat)
    return out.reshape(h, w, k).astype(np.float32)


def random_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    h, w, k = (int(x) for x in rng.integers(1, 40, 3))
    regions = rng.integers(-1, int(rng.integers(0, 9)), size=(h, w)).astype(np.int32)
    # Classes in runs, so that regions hold a dominant class, minor ones and strays.
    top = np.minimum(rng.geometric(rng.uniform(0.2, 0.9), size=(h, w)) - 1, k - 1).astype(np.int64)
    probs = rng.dirichlet(np.full(k, 0.3), size=(h, w)).astype(np.float32)
    return regions, top, probs, k


@pytest.mark.parametrize("seed", range(4))
def test_compiled_class_regions_equal_the_array_version(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(100):
        regions, top, _, k = random_case(rng)
        share = float(rng.choice([0.0, 0.05, 0.1, 0.3, 0.6, 1.0]))
        np.testing.assert_array_equal(class_regions(regions, top, k, share),
                                      class_regions_reference(regions, top, k, share))


@pytest.mark.parametrize("seed", range(4))
def test_compiled_region_means_equal_the_array_version(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    for _ in range(100):
        regions, _, probs, _ = random_case(rng)
        out = average_in_regions(probs, regions)
        assert out.dtype == np.float32
        np.testing.assert_allclose(out, region_means_reference(probs, regions), rtol=0, atol=2e-7)
        np.testing.assert_array_equal(out[regions < 0], probs[regions < 0])


def test_top_class_is_the_first_most_probable_class() -> None:
    rng = np.random.default_rng(7)
    probs = rng.dirichlet(np.ones(12), size=(30, 40)).astype(np.float32)
    probs[0, 0] = probs[0, 1] = 0.25  # ties: the first one, as argmax
    probs[0, 1, :4] = [0.1, 0.3, 0.3, 0.3]
    np.testing.assert_array_equal(kernels.top_class(probs), probs.argmax(axis=2))
    assert kernels.top_class(probs)[0, 1] == 1


def guided_filter_reference(guide, p: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
    """``ImageGuide.filter`` by whole-region array operations (eight box filters and the products between
    them, in float32), from the guide's planes."""
    from segmentation.refine import box_mean

    r = guide.radius
    image, mean, (xx, xy, xz, yy, yz, zz) = ([c[rows, cols] for c in guide.planes[s]]
                                             for s in (slice(0, 3), slice(3, 6), slice(6, 12)))
    mp = box_mean(p, r)
    c0, c1, c2 = (box_mean(image[c] * p, r) - mean[c] * mp for c in range(3))
    a = (xx * c0 + xy * c1 + xz * c2, xy * c0 + yy * c1 + yz * c2, xz * c0 + yz * c1 + zz * c2)
    b = mp - a[0] * mean[0] - a[1] * mean[1] - a[2] * mean[2]
    return (box_mean(a[0], r) * image[0] + box_mean(a[1], r) * image[1] + box_mean(a[2], r) * image[2]
            + box_mean(b, r))


@pytest.mark.parametrize("seed", range(3))
def test_compiled_guided_filter_is_the_array_version_bit_for_bit(seed: int) -> None:
    """Regions of a random image with an edge (the whole image, ones at its border, ones inside), mask
    probabilities near 0 and 1 with noise: the compiled steps between the box filters give the array
    version's float32 results exactly."""
    from segmentation.refine import ImageGuide

    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (90, 120, 3)).astype(np.uint8)
    rgb[:, 60:] //= 3
    guide = ImageGuide(rgb)
    for rows, cols in ((slice(0, 90), slice(0, 120)), (slice(0, 40), slice(70, 120)), (slice(13, 77), slice(9, 50))):
        shape = (rows.stop - rows.start, cols.stop - cols.start)
        p = ((rng.random(shape) > 0.5) * 0.9 + rng.random(shape) * 0.1).astype(np.float32)
        got, want = guide.filter(p, rows, cols), guided_filter_reference(guide, p, rows, cols)
        assert got.dtype == want.dtype == np.float32
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed", range(4))
def test_a_masks_cut_in_place_is_class_regions_of_its_box(seed: int) -> None:
    """``kernels.mask_parts`` (what ``split_by_class`` cuts each mask with) gives ``class_regions`` of the
    mask's box taken as one region, and the number of parts; an empty box gives none."""
    rng = np.random.default_rng(seed)
    h, w, k = 40, 50, 6
    top = rng.choice(k, size=(h, w), p=[0.6, 0.2, 0.1, 0.05, 0.04, 0.01])
    mask = rng.random((h, w)) < 0.7
    for y0, y1, x0, x1 in ((0, h, 0, w), (5, 31, 12, 44), (7, 7, 3, 9)):
        for share in (0.03, 0.1, 0.3):
            parts, n = kernels.mask_parts(mask, top, y0, y1, x0, x1, k, share)
            want = class_regions_reference(np.where(mask[y0:y1, x0:x1], 0, -1), top[y0:y1, x0:x1], k, share)
            np.testing.assert_array_equal(parts, want)
            assert n == int(want.max(initial=-1)) + 1
    exact = np.zeros((1, 10), np.int64)
    exact[0, 3] = 1  # a class holding exactly the share keeps its part
    parts, n = kernels.mask_parts(np.ones((1, 10), bool), exact, 0, 1, 0, 10, 2, 0.1)
    assert n == 2 and parts[0, 3] == 1 and (np.delete(parts[0], 3) == 0).all()


def test_the_classifiers_input_is_the_array_steps_normalisation_bit_for_bit() -> None:
    """``segformer.pixel_values`` (compiled: ``kernels.normalised_planes``) equals the array steps, (x / 255 -
    mean) / std in float32 then channels first, for every value of a random image."""
    from segmentation.segformer import IMAGENET_MEAN, IMAGENET_STD, pixel_values

    rgb = np.random.default_rng(5).integers(0, 256, (31, 47, 3)).astype(np.uint8)
    want = ((rgb.astype(np.float32) * np.float32(1 / 255) - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]
    got = pixel_values(rgb, 31, 47)
    assert got.dtype == np.float32 and got.shape == (1, 3, 31, 47)
    np.testing.assert_array_equal(got, want)
