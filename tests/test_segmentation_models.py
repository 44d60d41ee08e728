"""The bundled models through ``Segmenter.from_default()``: the output contract, accuracy on unseen random
scenes (with and without mask averaging), and camouflaged objects of the named scenes coming out as the
material they imitate."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from inference.library import default_library
from scenes import NAMED_SCENES, make_scene
from segmentation import Segmenter
from segmentation.evaluation import camouflage_scores, heldout_scores


@pytest.fixture(scope="module")
def seg() -> Segmenter:
    return Segmenter.from_default(threads=2)


def test_bundled_models_have_the_layouts_and_fit_the_size_limit(seg: Segmenter) -> None:
    assert seg.masks.size == 320
    assert seg.classes.class_names == default_library().names and seg.label_map.is_identity
    for model in (seg.masks, seg.classes):
        assert Path(model.path).stat().st_size <= 10 * 2 ** 20
        assert Path(model.path).with_suffix(".md").is_file()  # the model card


@pytest.mark.parametrize("hw", [(240, 320), (480, 640), (150, 200), (333, 100)])
def test_predict_gives_a_distribution_over_the_library_per_pixel(seg: Segmenter, hw: tuple[int, int]) -> None:
    rgb = make_scene("random:90001", frames=1, width=hw[1], height=hw[0]).frames[0].color
    probs = seg.predict(rgb)
    assert probs.shape == (*hw, seg.k) and probs.dtype == np.float32
    assert np.isfinite(probs).all() and (probs >= 0).all()
    np.testing.assert_allclose(probs.sum(axis=2), 1.0, atol=1e-4)


def test_parts_are_consistent(seg: Segmenter) -> None:
    rgb = make_scene("random:90002", frames=1, width=320, height=240).frames[0].color
    parts = seg.predict_parts(rgb)
    assert len(parts.instances) > 0 and parts.instances.masks.shape[1:] == (240, 320)
    np.testing.assert_allclose(parts.class_probs.sum(axis=2), 1.0, atol=1e-4)
    outside = ~parts.instances.masks.any(axis=0)
    np.testing.assert_array_equal(parts.probs[outside], parts.class_probs[outside])
    np.testing.assert_array_equal(parts.probs, seg.predict(rgb))


def test_a_large_image_is_segmented_at_the_inference_size_and_upsampled(seg: Segmenter) -> None:
    """At 640x480 the bundled models' results come from the image's 320x240 version: the same labels as the
    full-size pipeline on nearly every pixel, instances upsampled to the nearest pixel."""
    assert seg.inference_size == (320, 240)
    rgb = make_scene("random-room:90003", frames=1, width=640, height=480).frames[0].color
    parts = seg.predict_parts(rgb)
    assert parts.probs.shape == parts.class_probs.shape == (480, 640, seg.k)
    np.testing.assert_allclose(parts.probs.sum(axis=2), 1.0, atol=1e-4)
    assert parts.instances.masks.shape[1:] == (480, 640) and parts.instance_image().shape == (480, 640)
    import cv2
    small = seg.predict_parts(cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA))
    np.testing.assert_array_equal(parts.instance_image()[::2, ::2], small.instance_image())
    np.testing.assert_array_equal(parts.instances.masks[:, 1::2, 1::2], small.instances.masks)
    full = Segmenter.from_default(threads=2, inference_size=None).predict_parts(rgb)
    assert full.probs.shape == parts.probs.shape
    assert np.mean(full.probs.argmax(axis=2) == parts.probs.argmax(axis=2)) >= 0.97


def test_heldout_miou_is_high_and_mask_averaging_does_not_lower_it(seg: Segmenter) -> None:
    scores = heldout_scores(seg)
    assert scores.miou_fused >= 0.8
    assert scores.miou_fused >= scores.miou_segformer


@pytest.mark.parametrize("scene", NAMED_SCENES)
def test_camouflaged_objects_come_out_as_the_material_they_imitate(seg: Segmenter, scene: str) -> None:
    scores = camouflage_scores(seg, scene)
    assert scores, f"{scene} has a camouflaged object"
    for c in scores:
        assert c.pixels > 0 and c.as_look > 0.5, c
