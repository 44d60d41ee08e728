"""Segmentation units on hand-built data: YOLOv8-seg decoding (letterbox included), NMS, SegFormer
post-processing, label maps, mask averaging, scores, and the errors for missing or wrong-layout model files.
The bundled models are tested in test_segmentation_models.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from onnx import TensorProto, helper

from inference.errors import InputError
from inference.library import default_library
from segmentation import FastSAM, LabelMap, SegFormer, Segmenter, dms_label_map
from segmentation.evaluation import apparent_labels, class_iou, confusion, instance_matching, mask_quality, mean_iou
from segmentation.fastsam import (PAD_VALUE, Letterbox, box_iou, cxcywh_to_xyxy, decode, instance_masks, letterbox, nms,
                                  postprocess)
from segmentation.refine import ImageGuide
from segmentation.regions import MIN_CLASS_SHARE, average_in_regions, class_regions, mask_regions
from segmentation.segformer import IMAGENET_MEAN, IMAGENET_STD, pixel_values, probabilities

from model_files import S, constant_fastsam, hand_built, pooling_segformer, rect, save_model

# ---------------------------------------------------------------------------------------------------------------
# Hand-built YOLOv8-seg outputs with known instances.

@pytest.mark.parametrize("image_hw", [(64, 128), (128, 64), (64, 64), (32, 64)])
def test_decoding_recovers_known_boxes_and_masks_through_the_letterbox(image_hw: tuple[int, int]) -> None:
    pred, protos, lb, truth = hand_built(image_hw)
    inst = postprocess(pred, protos, lb, *image_hw, conf=0.4, iou=0.5, max_det=100)
    assert len(inst) == 2
    np.testing.assert_allclose(inst.scores, [0.9, 0.8], atol=1e-6)
    np.testing.assert_allclose(inst.boxes, [t["box"] for t in truth], atol=1e-3)
    assert inst.masks.shape == (2, *image_hw) and inst.masks.dtype == bool
    for m, t in zip(inst.masks, truth):
        np.testing.assert_array_equal(m, t["mask"])


def test_fastsam_model_runs_the_same_decoding_on_an_onnx_file(tmp_path: Path) -> None:
    pred, protos, _, truth = hand_built((64, 128))
    model = FastSAM(constant_fastsam(tmp_path / "fastsam.onnx", pred, protos), threads=1, conf=0.4, iou=0.5)
    assert model.size == S
    inst = model(np.zeros((64, 128, 3), np.uint8))
    np.testing.assert_allclose(inst.boxes, [t["box"] for t in truth], atol=1e-3)
    for m, t in zip(inst.masks, truth):
        np.testing.assert_array_equal(m, t["mask"])


def test_decode_thresholds_keeps_the_best_of_duplicates_and_caps_the_count() -> None:
    pred, _, _, _ = hand_built((64, 128))
    det = decode(pred, conf=0.4, iou=0.5, max_det=100)
    np.testing.assert_allclose(det.scores, [0.9, 0.8], atol=1e-6)
    np.testing.assert_array_equal(det.coeffs[:, :2], [[1, 0], [0, 1]])
    assert len(decode(pred, conf=0.4, iou=0.99, max_det=100).scores) == 3  # the duplicate survives a loose NMS
    assert len(decode(pred, conf=0.4, iou=0.5, max_det=1).scores) == 1
    assert len(decode(pred, conf=0.95, iou=0.5, max_det=100).scores) == 0


def test_letterbox_centres_the_image_on_grey() -> None:
    img = np.full((30, 60, 3), 7, np.uint8)
    canvas, lb = letterbox(img, 64)
    assert canvas.shape == (64, 64, 3)
    assert (lb.left, lb.top, lb.sx, lb.sy) == (0, 16, 64 / 60, 32 / 30)
    assert (canvas[16:48] == 7).all() and (canvas[:16] == PAD_VALUE).all() and (canvas[48:] == PAD_VALUE).all()
    box = np.array([[0, 16, 64, 48]], np.float32)
    np.testing.assert_allclose(lb.to_image(box), [[0, 0, 60, 30]], atol=1e-4)


# ---------------------------------------------------------------------------------------------------------------
# NMS

def reference_nms(boxes: np.ndarray, scores: np.ndarray, thr: float) -> list[int]:
    order, keep = list(np.argsort(-scores, kind="stable")), []
    while order:
        i = order.pop(0)
        keep.append(int(i))
        order = [j for j in order if box_iou(boxes[i:i + 1], boxes[j:j + 1])[0, 0] <= thr]
    return keep


def test_box_iou_by_hand() -> None:
    a = np.array([[0, 0, 2, 2], [0, 0, 1, 1]], np.float32)
    b = np.array([[1, 1, 3, 3], [0, 0, 2, 2], [5, 5, 5, 5]], np.float32)
    np.testing.assert_allclose(box_iou(a, b), [[1 / 7, 1, 0], [0, 0.25, 0]], atol=1e-6)


def test_nms_matches_a_plain_greedy_reference() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        c = rng.uniform(0, 100, (60, 2))
        boxes = cxcywh_to_xyxy(np.concatenate([c, rng.uniform(5, 40, (60, 2))], axis=1))
        scores = rng.uniform(size=60)
        thr = rng.uniform(0.2, 0.8)
        assert list(nms(boxes, scores, thr)) == reference_nms(boxes, scores, thr)
    assert list(nms(np.zeros((0, 4)), np.zeros(0), 0.5)) == []


# ---------------------------------------------------------------------------------------------------------------
# SegFormer post-processing and label maps

def test_pixel_values_are_imagenet_normalised() -> None:
    rgb = np.zeros((8, 12, 3), np.uint8)
    rgb[..., 0] = 255
    x = pixel_values(rgb, 8, 12)
    assert x.shape == (1, 3, 8, 12) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :, 0, 0], (np.array([1.0, 0, 0]) - IMAGENET_MEAN) / IMAGENET_STD, atol=1e-5)
    assert pixel_values(rgb, 4, 6).shape == (1, 3, 4, 6)


def test_probabilities_upsample_then_softmax() -> None:
    logits = np.zeros((3, 2, 4), np.float32)
    logits[0, :, :2] = 5.0  # class 0 on the left half, class 2 on the right
    logits[2, :, 2:] = 5.0
    p = probabilities(logits, 8, 16)
    assert p.shape == (8, 16, 3) and p.dtype == np.float32
    np.testing.assert_allclose(p.sum(axis=2), 1, atol=1e-5)
    assert (p[:, :7].argmax(axis=2) == 0).all() and (p[:, 9:].argmax(axis=2) == 2).all()
    e = np.exp([5.0, 0.0, 0.0])
    np.testing.assert_allclose(p[0, 0], e / e.sum(), atol=1e-5)


def test_probabilities_are_the_softmax_of_the_upsampled_logits_to_float_rounding() -> None:
    """OpenCV's exponentials and interleaving against a float64 softmax of the same upsampled planes, with
    logits large enough that an unshifted exponential would overflow float32."""
    import cv2

    logits = (np.random.default_rng(3).normal(size=(15, 6, 8)) * 40).astype(np.float32)
    planes = np.stack([cv2.resize(c, (32, 24), interpolation=cv2.INTER_LINEAR) for c in logits]).astype(np.float64)
    e = np.exp(planes - planes.max(axis=0))
    want = (e / e.sum(axis=0)).transpose(1, 2, 0)
    got = probabilities(logits, 24, 32)
    assert got.shape == (24, 32, 15) and got.flags.c_contiguous
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


def test_segformer_model_output_is_image_sized_probabilities(tmp_path: Path) -> None:
    weights = np.array([[4, 0, 0], [0, 4, 0], [0, 0, 4]], np.float32)
    model = SegFormer(pooling_segformer(tmp_path / "sf.onnx", weights, ["wood", "metal", "ice"]), threads=1)
    assert model.class_names == ["wood", "metal", "ice"] and model.n_classes == 3 and model.input_hw is None
    rgb = np.zeros((20, 36, 3), np.uint8)
    rgb[:, 18:, 2] = 255
    p = model(rgb)
    assert p.shape == (20, 36, 3)
    np.testing.assert_allclose(p.sum(axis=2), 1, atol=1e-5)
    assert (p[:, 24:].argmax(axis=2) == 2).all()


def test_label_map_is_many_to_one_and_renormalises_over_kept_classes() -> None:
    lib = default_library()
    lm = LabelMap.from_names(["Wood", "treewood", "Sky", "tile", "Wood, tree"], lib)
    assert lm.targets == (lib.index("wood"), lib.index("wood"), -1, lib.index("flooring"), lib.index("wood"))
    probs = np.array([[0.1, 0.2, 0.4, 0.3, 0.0], [0, 0, 1.0, 0, 0]], np.float32)
    out = lm.apply(probs)
    assert out.shape == (2, lib.k) and out.dtype == np.float32
    np.testing.assert_allclose(out.sum(axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(out[0, lib.index("wood")], 0.5, atol=1e-6)
    np.testing.assert_allclose(out[0, lib.index("flooring")], 0.5, atol=1e-6)
    np.testing.assert_allclose(out[1], 1 / lib.k, atol=1e-6)  # all mass on a dropped class: uniform


def test_dms_label_map_uses_the_library_aliases() -> None:
    lib = default_library()
    lm = dms_label_map(lib)
    assert lm.n_classes == 57
    t = dict(zip(lm.class_names, lm.targets))
    assert t["asphalt"] == t["brick"] == lib.index("concrete")
    assert t["fabric"] == lib.index("carpet") and t["foliage"] == lib.index("grass")
    assert t["sky"] == t["none"] == -1


def test_label_map_with_no_library_class_is_an_error() -> None:
    with pytest.raises(InputError, match="none of the model classes"):
        LabelMap.from_names(["sky", "skin"], default_library())


# ---------------------------------------------------------------------------------------------------------------
# Mask averaging

def test_regions_go_to_the_smallest_mask_and_are_averaged() -> None:
    big, small = rect(6, 8, 0, 0, 6, 6), rect(6, 8, 1, 1, 3, 3)
    masks = np.stack([big, small])
    regions = mask_regions(masks, np.array([[0, 0, 6, 6], [1, 1, 3, 3]], np.float32))
    assert (regions[1:3, 1:3] == 1).all() and regions[0, 0] == 0 and (regions[:, 6:] == -1).all()
    rng = np.random.default_rng(1)
    probs = rng.dirichlet(np.ones(4), size=(6, 8)).astype(np.float32)
    out = average_in_regions(probs, regions)
    np.testing.assert_allclose(out[1, 1], probs[1:3, 1:3].reshape(-1, 4).mean(axis=0), atol=1e-6)
    ring = big & ~small
    np.testing.assert_allclose(out[0, 0], probs[ring].mean(axis=0), atol=1e-6)
    np.testing.assert_array_equal(out[:, 6:], probs[:, 6:])
    np.testing.assert_allclose(out.sum(axis=2), 1, atol=1e-5)
    assert (mask_regions(np.zeros((0, 6, 8), bool), np.zeros((0, 4))) == -1).all()


def test_a_mask_holding_two_materials_is_split_and_scattered_errors_join_its_main_class() -> None:
    """A floor mask that takes in a mat: the mat's class keeps its own region; a few stray pixels of a third
    class (under ``MIN_CLASS_SHARE`` of the mask) are averaged into the floor."""
    regions = np.full((10, 10), -1, dtype=np.int32)
    regions[:, :8] = 0  # one mask, 80 px
    top = np.zeros((10, 10), dtype=np.int64)
    top[6:, :4] = 1  # the mat: 16 px = 20% of the mask
    top[0, 0] = top[0, 5] = 2  # two stray pixels (2.5%)
    assert 2 / 80 < MIN_CLASS_SHARE < 16 / 80
    split = class_regions(regions, top, k=3)
    assert (split[:, 8:] == -1).all()
    assert len(np.unique(split[top == 1])) == 1 and split[7, 1] != split[1, 1]
    assert split[0, 0] == split[0, 5] == split[1, 1]
    probs = np.eye(3, dtype=np.float32)[top]
    out = average_in_regions(probs, split).argmax(axis=2)
    assert (out[top == 1] == 1).all() and (out[:, :8][top[:, :8] != 1] == 0).all()


def test_a_mask_over_two_classes_gives_way_to_one_mask_a_class_with_its_own_box() -> None:
    """The same floor mask with a mat, as instances: the mask is replaced by the floor's part (with the stray
    pixels) and the mat's, in its place, each with its own box and the mask's score; a one-class mask stays."""
    from segmentation.fastsam import Instances
    from segmentation.regions import split_by_class

    top = np.zeros((10, 10), dtype=np.int64)
    top[6:, :4] = 1  # the mat: 16 px of the floor mask's 80
    top[0, 0] = top[0, 5] = 2  # stray pixels
    floor = np.zeros((10, 10), dtype=bool)
    floor[:, :8] = True
    other = np.zeros((10, 10), dtype=bool)
    other[2:4, 8:] = True
    inst = Instances(np.array([[0, 0, 8, 10], [8, 2, 10, 4]], np.float32), np.array([0.9, 0.8], np.float32),
                     np.stack([floor, other]))
    out = split_by_class(inst, top, k=3)
    assert len(out) == 3
    np.testing.assert_array_equal(out.masks[0], floor & (top != 1))
    np.testing.assert_array_equal(out.masks[1], floor & (top == 1))
    np.testing.assert_array_equal(out.masks[2], other)
    np.testing.assert_array_equal(out.boxes, [[0, 0, 8, 10], [0, 6, 4, 10], [8, 2, 10, 4]])
    np.testing.assert_allclose(out.scores, [0.9, 0.9, 0.8])
    assert split_by_class(Instances(inst.boxes[1:], inst.scores[1:], inst.masks[1:]), top, k=3).masks.shape[0] == 1


def test_the_segmenters_instances_are_cut_by_class_and_its_probabilities_are_not() -> None:
    """Through the Segmenter, on a frame of the board scene whose masks take in more than one class: its
    instances are the masks cut by class, while the mask averaging is that of the masks as they came."""
    from scenes import make_scene
    from segmentation.regions import split_by_class

    seg = Segmenter.from_default()
    rgb = make_scene("board", frames=1, width=160, height=120).frames[0].color
    parts = seg.predict_parts(rgb)
    raw = seg.masks(rgb)
    top = parts.class_probs.argmax(axis=2)
    cut = split_by_class(raw, top, seg.k)
    assert len(parts.instances) == len(cut) > len(raw)
    for a, b in zip(parts.instances.masks, cut.masks):
        np.testing.assert_array_equal(a, b)
    regions = class_regions(mask_regions(raw.masks, raw.boxes), top, seg.k)
    np.testing.assert_allclose(parts.probs, average_in_regions(parts.class_probs, regions))


# ---------------------------------------------------------------------------------------------------------------
# Errors

def test_missing_model_file_names_the_file_and_the_layout(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope\.onnx: FastSAM model file not found .*\[1, 32, S/4, S/4\]"):
        FastSAM(tmp_path / "nope.onnx")
    with pytest.raises(InputError, match=r"gone\.onnx: SegFormer model file not found .*pixel_values"):
        SegFormer(tmp_path / "gone.onnx")


def test_a_file_that_is_not_onnx_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(InputError, match=r"bad\.onnx: cannot be loaded as an ONNX FastSAM model"):
        FastSAM(bad)


def test_wrong_layout_models_are_rejected_with_what_was_expected(tmp_path: Path) -> None:
    ident = save_model(tmp_path / "ident.onnx", [helper.make_node("Identity", ["x"], ["y"])],
                       [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 64, 64])],
                       [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 64, 64])])
    with pytest.raises(InputError, match=r"ident\.onnx: not a FastSAM .*outputs have shapes.*expected one input"):
        FastSAM(ident)
    with pytest.raises(InputError, match=r"ident\.onnx: not a SegFormer-layout model: its inputs are \['x'\]"):
        SegFormer(ident)
    sf = pooling_segformer(tmp_path / "sf.onnx", np.eye(3))
    with pytest.raises(InputError, match=r"sf\.onnx: not a FastSAM"):
        FastSAM(sf)
    pred, protos, _, _ = hand_built((64, 64))
    with pytest.raises(InputError, match=r"fs\.onnx: not a SegFormer-layout model"):
        SegFormer(constant_fastsam(tmp_path / "fs.onnx", pred, protos))
    with pytest.raises(InputError, match=r"fewer than 4 \+ 1 \+ 32"):
        FastSAM(constant_fastsam(tmp_path / "few.onnx", pred[:30], protos))


def test_segmenter_without_class_names_needs_a_label_map(tmp_path: Path) -> None:
    pred, protos, _, _ = hand_built((64, 64))
    fs = constant_fastsam(tmp_path / "fs.onnx", pred, protos)
    sf = pooling_segformer(tmp_path / "sf.onnx", np.eye(3))
    with pytest.raises(InputError, match="stores no class names; pass a label map"):
        Segmenter(fs, sf)
    with pytest.raises(InputError, match="the model has 3 classes but the label map lists 2"):
        Segmenter(fs, sf, label_map=["wood", "ice"])
    seg = Segmenter(fs, sf, label_map=["wood", "ice", "metal"], threads=1, conf=0.4, iou=0.5)
    with pytest.raises(InputError, match="H×W×3 uint8"):
        seg.predict(np.zeros((64, 64), np.uint8))
    out = seg.predict(np.zeros((64, 64, 3), np.uint8))
    assert out.shape == (64, 64, seg.k)


# ---------------------------------------------------------------------------------------------------------------
# Scores

def test_confusion_and_mean_iou_by_hand() -> None:
    truth = np.array([[0, 0, 1, 255]], np.uint8)
    pred = np.array([[0, 1, 1, 2]])
    conf = confusion(pred, truth, 3)
    np.testing.assert_array_equal(conf, [[1, 1, 0], [0, 1, 0], [0, 0, 0]])
    np.testing.assert_allclose(class_iou(conf)[:2], [0.5, 0.5])
    assert np.isnan(class_iou(conf)[2]) and mean_iou(conf) == 0.5
    spurious = conf.copy()
    spurious[0, 2] = 1  # a class predicted but absent has no IoU of its own to average
    assert mean_iou(spurious) == pytest.approx((1 / 3 + 0.5) / 2)
    assert confusion(pred, truth, 3, valid=np.array([[False, True, True, True]])).sum() == 2


def test_mask_quality_by_hand() -> None:
    inst = np.zeros((10, 10), np.uint16)
    inst[:, :5], inst[:, 5:] = 1, 2
    masks = np.stack([inst == 1, np.ones((10, 10), bool)])
    q = mask_quality(masks, inst, min_pixels=1)
    np.testing.assert_allclose(q.best_iou, [1.0, 0.5])
    np.testing.assert_allclose(q.purity, [1.0, 0.5])


def test_instance_matching_counts_objects_matched_at_iou_07_and_objects_sharing_a_mask() -> None:
    inst = np.zeros((10, 20), np.uint16)
    inst[:, :5], inst[:, 5:10], inst[:, 10:], inst[0, 0] = 1, 2, 3, 4  # object 4: one pixel, too small
    exact = inst == 1
    loose = (inst == 2) | (inst == 3) & (np.arange(20) < 13)  # IoU 50/80 with object 2: below 0.7
    merged = (inst == 2) | (inst == 3)  # holds all of 2 and all of 3
    m = instance_matching(np.stack([exact, loose]), inst, min_pixels=2)
    assert (m.objects, m.matched, m.shared) == (3, 1, 0)
    m = instance_matching(np.stack([exact, merged]), inst, min_pixels=2)
    assert (m.objects, m.matched, m.shared) == (3, 1, 2) and m.matched_share == pytest.approx(1 / 3)
    m += instance_matching(np.stack([exact, inst == 2, inst == 3]), inst, min_pixels=2)
    assert (m.objects, m.matched, m.shared) == (6, 4, 2)
    assert instance_matching(np.zeros((0, 10, 20), bool), inst, min_pixels=2).matched == 0


def test_camouflaged_objects_are_scored_as_the_material_they_imitate() -> None:
    from scenes import make_scene

    seq = make_scene("cone", frames=1, width=64, height=48)
    frame = seq.frames[0]
    cone = next(i for i, o in zip(seq.scene.instance_ids, seq.scene.objects) if o.name == "traffic cone")
    lib = seq.scene.library
    apparent = apparent_labels(seq, frame.labels, frame.instances)
    on_cone = frame.instances == cone
    assert on_cone.any() and (apparent[on_cone] == lib.index("concrete")).all()
    assert (frame.labels[on_cone] == lib.index("hard_rubber")).all()
    np.testing.assert_array_equal(apparent[~on_cone], frame.labels[~on_cone])


# ---------------------------------------------------------------------------------------------------------------
# Masks refined by the image (the guided filter).

def _guided_by_windows(rgb: np.ndarray, p: np.ndarray, r: int, eps: float) -> np.ndarray:
    """The guided filter written out window by window (He et al., TPAMI 2013, eq. 14-16; colour guide), the
    image and input reflected at the border: a linear fit of p on the colour in each window, then each pixel's
    output the mean of the fits of the windows that hold it."""
    image = rgb.astype(np.float64) / 255
    h, w = p.shape
    pad = lambda x: np.pad(x, [(2 * r, 2 * r), (2 * r, 2 * r)] + [(0, 0)] * (x.ndim - 2), mode="symmetric")
    image_p, p_p = pad(image), pad(p.astype(np.float64))
    a = np.zeros((h + 2 * r, w + 2 * r, 3))
    b = np.zeros((h + 2 * r, w + 2 * r))
    for y in range(h + 2 * r):  # windows centred on the image and its r-pixel reflected rim
        for x in range(w + 2 * r):
            win_i = image_p[y:y + 2 * r + 1, x:x + 2 * r + 1].reshape(-1, 3)
            win_p = p_p[y:y + 2 * r + 1, x:x + 2 * r + 1].reshape(-1)
            mu, mp = win_i.mean(axis=0), win_p.mean()
            sigma = (win_i - mu).T @ (win_i - mu) / len(win_i)
            a[y, x] = np.linalg.solve(sigma + eps * np.eye(3), (win_i * win_p[:, None]).mean(axis=0) - mu * mp)
            b[y, x] = mp - a[y, x] @ mu
    q = np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            ys, xs = slice(y, y + 2 * r + 1), slice(x, x + 2 * r + 1)
            q[y, x] = a[ys, xs].reshape(-1, 3).mean(axis=0) @ image[y, x] + b[ys, xs].mean()
    return q


def test_the_guided_filter_is_a_linear_fit_of_the_mask_on_the_colour_in_every_window() -> None:
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (11, 14, 3)).astype(np.uint8)
    rgb[:, 7:] //= 3  # an edge, and noise
    p = rng.random((11, 14)).astype(np.float32)
    for r, eps in ((1, 1e-3), (2, 1e-2)):
        q = ImageGuide(rgb, radius=r, eps=eps).filter(p, slice(0, 11), slice(0, 14))
        np.testing.assert_allclose(q, _guided_by_windows(rgb, p, r, eps), atol=2e-4)


def test_filtering_a_region_agrees_with_the_whole_image_a_margin_inside_it() -> None:
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (60, 80, 3)).astype(np.uint8)
    p = rng.random((60, 80)).astype(np.float32)
    guide = ImageGuide(rgb)
    whole = guide.filter(p, slice(0, 60), slice(0, 80))
    m = guide.margin
    part = guide.filter(p[10:50, 20:70], slice(10, 50), slice(20, 70))
    np.testing.assert_allclose(part[m:-m, m:-m], whole[10 + m:50 - m, 20 + m:70 - m], atol=1e-5)
    corner = guide.filter(p[:30, :40], slice(0, 30), slice(0, 40))  # the image's own border reflects alike
    np.testing.assert_allclose(corner[:-m, :-m], whole[:30 - m, :40 - m], atol=1e-5)


def test_a_refined_mask_edge_moves_onto_the_edge_in_the_image() -> None:
    """A low-resolution mask's edge is a ramp crossing one half 2 pixels before the object's edge in the image;
    refined, the mask steps at the object's edge and ends there; unrefined, where the ramp crosses one half."""
    rgb = np.full((40, 60, 3), 40, np.uint8)
    rgb[:, 30:] = (200, 180, 60)  # the object: columns 30 and on
    columns = np.arange(60, dtype=np.float32)
    p = (1 / (1 + np.exp(-np.tile((columns - 28.0) / 2.0, (40, 1))))).astype(np.float32)
    q = ImageGuide(rgb).filter(p, slice(0, 40), slice(0, 60))
    assert np.flatnonzero(p[20] > 0.5)[0] == 29
    assert (np.flatnonzero(q[20] > 0.5) == np.arange(30, 60)).all()
    assert q[20, 30] - q[20, 29] > 0.3 > p[20, 30] - p[20, 29]


def test_instance_masks_are_refined_inside_their_boxes_and_not_without_a_guide() -> None:
    """Prototypes at a quarter of the image's size whose logit crosses zero 1.5 pixels before the object's
    edge: the refined mask ends on the edge, inside its box only; without the guide the mask is the
    thresholded logit, as before."""
    lb = Letterbox(size=64, sx=1.0, sy=1.0, left=0, top=0)
    x = (np.arange(16, dtype=np.float32) + 0.5) * 4 - 0.5  # the image column at each prototype's centre
    protos = np.tile((x - 28.5) / 4.0, (16, 1))[None].astype(np.float32)
    rgb = np.full((64, 64, 3), 30, np.uint8)
    rgb[:, 30:] = 220
    box = np.array([[4.0, 8.0, 56.0, 48.0]], np.float32)
    plain, _ = instance_masks(np.ones((1, 1), np.float32), protos, box, lb, 64, 64)
    refined, filled = instance_masks(np.ones((1, 1), np.float32), protos, box, lb, 64, 64, guide=ImageGuide(rgb))
    assert filled.all()
    assert (np.flatnonzero(plain[0, 20]) == np.arange(29, 56)).all()
    assert (np.flatnonzero(refined[0, 20]) == np.arange(30, 56)).all()
    assert refined[0, 8:48].all(axis=0).sum() == 26 and not refined[0, :8].any() and not refined[0, 48:].any()
    # a box that ends near the edge: its pixels are the big box's (the filter reads beyond the box)
    small, _ = instance_masks(np.ones((1, 1), np.float32), protos, np.array([[22.0, 12.0, 31.0, 40.0]], np.float32),
                              lb, 64, 64, guide=ImageGuide(rgb))
    np.testing.assert_array_equal(small[0, 12:40, 22:31], refined[0, 12:40, 22:31])


def test_scene_matching_also_counts_the_objects_not_camouflaged() -> None:
    """A mask model that merges the ice scene's patch (which looks like the floor it lies on) into the floor
    and cuts every other object exactly: the patch is the one object unmatched, and the count of the objects
    not camouflaged leaves it out."""
    from types import SimpleNamespace

    from scenes import make_scene
    from segmentation.evaluation import camouflaged_ids, scene_scores

    seq = make_scene("ice", frames=2, width=160, height=120)
    patch = camouflaged_ids(seq)
    floor = next(o["id"] for o in seq.instances if o["name"] == "floor")
    frames = iter(seq.frames)

    class MergingPatchIntoFloor:
        k = default_library().k

        def predict_parts(self, rgb: np.ndarray) -> SimpleNamespace:
            inst = next(frames).instances
            merged = np.where(np.isin(inst, patch), floor, inst)
            masks = np.stack([merged == i for i in np.unique(merged) if i > 0])
            probs = np.full(rgb.shape[:2] + (self.k,), 1.0 / self.k, dtype=np.float32)
            return SimpleNamespace(instances=SimpleNamespace(masks=masks), class_probs=probs, probs=probs)

    sc = scene_scores(MergingPatchIntoFloor(), "ice", frames=2, width=160, height=120)
    assert len(patch) == 1 and sc.instances.objects - sc.instances_seen.objects == 2  # the patch in both frames
    assert sc.instances.matched == sc.instances_seen.matched == sc.instances_seen.objects
