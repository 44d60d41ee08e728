"""Options for real models: the DMS-to-library table, label maps from ``dms`` or a file (Python and
``process --label-map``), empty masks dropped and class-aware NMS (``--class-nms``) in the YOLOv8-seg decoding."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import app
from inference.errors import InputError
from inference.library import default_library, library_from_dict
from segmentation import FastSAM, Segmenter, dms_label_map
from segmentation.dms import DMS_MATERIALS, DMS_SEMANTIC_LABELS, DMS_SHORTNAMES
from segmentation.fastsam import decode, postprocess
from segmentation.labels import LabelMap, label_map_from

from model_files import constant_fastsam, hand_built, pooling_segformer

LIB = default_library()


# ---------------------------------------------------------------------------------------------------------------
# The DMS table

def test_dms_table_covers_every_dms_label_value_with_a_reason() -> None:
    assert list(DMS_MATERIALS) == list(DMS_SHORTNAMES)  # one entry per label value, in label order
    assert {DMS_SHORTNAMES[v] for v in DMS_SEMANTIC_LABELS} <= set(DMS_MATERIALS)
    for short, (material, reason) in DMS_MATERIALS.items():
        assert material is None or material in LIB.names, short
        assert len(reason) > 10, short


@pytest.mark.parametrize("short,material", [
    ("sponge", "soft_rubber"), ("styrofoam", "soft_rubber"), ("sand", "pebbles"), ("soil", None),
    ("brick", "concrete"), ("asphalt", "concrete"), ("treewood", "wood"), ("rubber", "hard_rubber"),
    ("glass", None), ("mirror", None), ("paper", None), ("cardboard", None), ("leather", None), ("water", None),
    ("sky", None), ("none", None), ("multiplematerials", None)])
def test_dms_table_key_decisions(short: str, material: str | None) -> None:
    assert DMS_MATERIALS[short][0] == material
    target = dict(zip(DMS_SHORTNAMES, dms_label_map(LIB).targets))[short]
    assert target == (-1 if material is None else LIB.index(material))


def test_default_library_aliases_agree_with_the_dms_table() -> None:
    aliases = LIB.alias_map()
    for short, (material, _) in DMS_MATERIALS.items():
        if short in aliases:
            assert LIB.names[aliases[short]] == material, short
    lm = dms_label_map(LIB)
    assert lm.targets == tuple(-1 if m is None else LIB.index(m) for m, _ in DMS_MATERIALS.values())


def test_a_librarys_own_names_come_before_the_table_and_absent_materials_drop() -> None:
    d = LIB.to_dict()
    d["materials"] = [m for m in d["materials"] if m["name"] != "soft_rubber"]
    d["materials"].append(dict(d["materials"][0], name="beach", aliases=["sand", "Sponge"]))
    lib = library_from_dict(d)
    t = dict(zip(DMS_SHORTNAMES, dms_label_map(lib).targets))
    assert t["sand"] == t["sponge"] == lib.index("beach")
    assert t["styrofoam"] == -1  # the table's soft_rubber is not in this library
    assert t["brick"] == lib.index("concrete")


# ---------------------------------------------------------------------------------------------------------------
# Label maps from --label-map dms|FILE and label_map=

def write_json(path: Path, value: object) -> Path:
    path.write_text(json.dumps(value))
    return path


def test_label_map_file_lists_a_name_per_class(tmp_path: Path) -> None:
    lm = label_map_from(write_json(tmp_path / "m.json", ["Wood", None, "sponge", "glass", "ICE", "Soil/mud"]), LIB)
    assert lm.targets == (LIB.index("wood"), -1, LIB.index("soft_rubber"), -1, LIB.index("ice"), -1)
    assert label_map_from("DMS", LIB).targets == dms_label_map(LIB).targets
    (tmp_path / "bom.json").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "m.json").read_bytes())  # a Windows editor's
    assert label_map_from(tmp_path / "bom.json", LIB).targets == lm.targets


@pytest.mark.parametrize("content,message", [
    (["wood", "wod", "ice", "glas"], r"class 1: 'wod', 3: 'glas' are neither a material or alias of the library "
                                     r"\(carpet, .*\) nor a DMS class; .* or null for a class with no material"),
    ({"0": "wood"}, "a label map is a JSON list with one entry per model output class"),
    ([], "a label map is a JSON list"),
    (["wood", 3], "a label map is a JSON list"),
    (["sky", None], "none of the model classes"),
])
def test_label_map_file_errors_say_what_to_fix(tmp_path: Path, content: object, message: str) -> None:
    with pytest.raises(InputError, match=message):
        label_map_from(write_json(tmp_path / "m.json", content), LIB)


def test_label_map_file_that_is_missing_or_not_json(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope\.json: label map file not found \(a label map is 'dms' or a JSON"):
        label_map_from(tmp_path / "nope.json", LIB)
    (tmp_path / "bad.json").write_text("[\"wood\",")
    with pytest.raises(InputError, match=r"bad\.json: not valid JSON \(line 1"):
        label_map_from(tmp_path / "bad.json", LIB)


def dms_segformer(path: Path, winner: int) -> Path:
    """A 57-class SegFormer-layout model without class names whose class ``winner`` wins on blue pixels."""
    weights = np.zeros((57, 3), np.float32)
    weights[winner, 2] = 4.0
    return pooling_segformer(path, weights)


def test_segmenter_takes_dms_and_a_label_map_file_for_a_model_without_names(tmp_path: Path) -> None:
    pred, protos, _, _ = hand_built((64, 64))
    fs = constant_fastsam(tmp_path / "fs.onnx", pred, protos)
    sf = dms_segformer(tmp_path / "sf.onnx", DMS_SHORTNAMES.index("sponge"))
    blue = np.zeros((64, 64, 3), np.uint8)
    blue[..., 2] = 255
    for label_map in ("dms", Path("dms"), write_json(tmp_path / "m.json", list(DMS_SHORTNAMES))):
        seg = Segmenter(fs, sf, label_map=label_map, threads=1)
        assert seg.label_map.n_classes == 57
        assert (seg.predict(blue).argmax(axis=2) == LIB.index("soft_rubber")).all()
    with pytest.raises(InputError, match=r"the model has 57 classes but the label map .*m2\.json lists 2; give one"):
        Segmenter(fs, sf, label_map=write_json(tmp_path / "m2.json", ["wood", "ice"]))
    small = pooling_segformer(tmp_path / "sf3.onnx", np.eye(3))
    with pytest.raises(InputError, match="the model has 3 classes but the label map dms lists 57"):
        Segmenter(fs, small, label_map="dms")
    with pytest.raises(InputError, match=r"class 1: 'iec' is neither"):
        Segmenter(fs, small, label_map=["wood", "iec", None])


# ---------------------------------------------------------------------------------------------------------------
# YOLOv8-seg decoding: empty masks, class-aware NMS

def test_instances_with_empty_masks_are_dropped() -> None:
    pred, protos, lb, truth = hand_built((64, 128))
    pred[:4, 4] = pred[:4, 1] + np.array([0, 20, 0, 0], np.float32)  # a box off instance 1, well scored ...
    pred[4, 4] = 0.85
    pred[5 + 2, 4] = 1.0  # ... whose coefficients select prototype 2, negative everywhere: an empty mask
    pred[:4, 5] = [lb.size / 2, 2, 20, 3]  # a box in the letterbox padding only: outside the image
    pred[4, 5] = 0.95
    pred[5, 5] = 1.0
    assert len(decode(pred, conf=0.4, iou=0.5, max_det=100).scores) == 4
    inst = postprocess(pred, protos, lb, 64, 128, conf=0.4, iou=0.5, max_det=100)
    np.testing.assert_allclose(inst.scores, [0.9, 0.8], atol=1e-6)
    assert inst.masks.shape == (2, 64, 128) and inst.boxes.shape == (2, 4)
    for m, t in zip(inst.masks, truth):
        np.testing.assert_array_equal(m, t["mask"])


def two_class(pred: np.ndarray) -> np.ndarray:
    """hand_built's one-class outputs with a second class: the near duplicate of instance 0 (anchor 2) is of
    class 1; a near duplicate of instance 1 (anchor 6) stays of class 0."""
    out = np.insert(pred, 5, 0.0, axis=0)
    out[5, 2], out[4, 2] = out[4, 2], 0.0
    out[:, 6] = out[:, 1]
    out[0, 6] += 1.0
    out[4, 6] = 0.6
    return out


def test_class_nms_keeps_overlaps_of_different_classes_only() -> None:
    pred = two_class(hand_built((64, 128))[0])
    agnostic = decode(pred, conf=0.4, iou=0.5, max_det=100)
    np.testing.assert_allclose(agnostic.scores, [0.9, 0.8], atol=1e-6)
    per_class = decode(pred, conf=0.4, iou=0.5, max_det=100, class_nms=True)
    np.testing.assert_allclose(per_class.scores, [0.9, 0.8, 0.7], atol=1e-6)  # anchor 6 is still suppressed
    np.testing.assert_array_equal(per_class.coeffs[2, :2], [1, 0])  # the class-1 copy of instance 0
    one_class = hand_built((64, 128))[0]
    np.testing.assert_array_equal(decode(one_class, 0.4, 0.5, 100, class_nms=True).scores,
                                  decode(one_class, 0.4, 0.5, 100).scores)


def test_fastsam_and_segmenter_take_class_nms(tmp_path: Path) -> None:
    pred, protos, _, _ = hand_built((64, 128))
    fs = constant_fastsam(tmp_path / "fs.onnx", two_class(pred), protos)
    rgb = np.zeros((64, 128, 3), np.uint8)
    assert len(FastSAM(fs, threads=1, conf=0.4, iou=0.5)(rgb)) == 2
    assert len(FastSAM(fs, threads=1, conf=0.4, iou=0.5, class_nms=True)(rgb)) == 3
    sf = pooling_segformer(tmp_path / "sf.onnx", np.eye(3), ["wood", "ice", "metal"])
    seg = Segmenter(fs, sf, threads=1, conf=0.4, iou=0.5, class_nms=True)
    assert len(seg.predict_parts(rgb).instances) == 3


# ---------------------------------------------------------------------------------------------------------------
# The command line

def test_process_runs_a_model_without_names_with_label_map_dms_and_class_nms(cone_small: Path, tmp_path: Path
                                                                           ) -> None:
    pred, protos, _, _ = hand_built((120, 160))
    fs = constant_fastsam(tmp_path / "fs.onnx", two_class(pred), protos)
    sf = dms_segformer(tmp_path / "sf.onnx", DMS_SHORTNAMES.index("sponge"))
    common = ["process", str(cone_small), "--fastsam", str(fs), "--segformer", str(sf), "--no-render"]
    assert app.main([*common, "--out", str(tmp_path / "a"), "--label-map", "dms", "--class-nms"]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["frames"]["used"] == 12
    assert app.main([*common, "--out", str(tmp_path / "b")]) == 2  # no names and no --label-map
    assert not (tmp_path / "b").exists()


def test_process_label_map_errors(cone_small: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pred, protos, _, _ = hand_built((120, 160))
    fs = constant_fastsam(tmp_path / "fs.onnx", pred, protos)
    sf = dms_segformer(tmp_path / "sf.onnx", 0)
    short = write_json(tmp_path / "m.json", ["wood", "ice"])
    assert app.main(["process", str(cone_small), "--out", str(tmp_path / "a"), "--fastsam", str(fs),
                     "--segformer", str(sf), "--label-map", str(short)]) == 2
    assert "the model has 57 classes but the label map" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert app.main(["process", str(cone_small), "--out", str(tmp_path / "b"), "--label-map", "dms"]) == 2
    assert "--label-map and --class-nms are options of your own models" in capsys.readouterr().err


def test_readme_dms_table_is_the_code_table() -> None:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| (\d+) \| [^|]+ \| `(\w+)` \| (?:`(\w+)`|—) \| ([^|]+) \|$", readme, flags=re.M)
    assert [(int(v), s, m or None, r.strip()) for v, s, m, r in rows] == [
        (v, s, m, r) for v, (s, (m, r)) in enumerate(DMS_MATERIALS.items())]


def test_process_inference_size_option(cone_small: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """--inference-size native and WxH run the bundled models; a malformed size or one given with label images
    is one error line, and nothing is written."""
    for size in ("native", "80x60"):
        assert app.main(["process", str(cone_small), "--out", str(tmp_path / size), "--no-render",
                         "--inference-size", size]) == 0
    a, b = (json.loads((tmp_path / n / "summary.json").read_text()) for n in ("native", "80x60"))
    assert a["frames"]["used"] == b["frames"]["used"] == 12 and a["vertices"] != b["vertices"]
    for args, message in ((["--inference-size", "320"], "inference size must be WxH"),
                          (["--inference-size", "4x4"], "at least 8 pixels"),
                          (["--segmenter", "labels", "--inference-size", "80x60"], "are for --segmenter onnx")):
        assert app.main(["process", str(cone_small), "--out", str(tmp_path / "bad"), *args]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()


def test_no_mask_refine_reaches_the_mask_model_and_is_for_the_onnx_segmenter_only(cone_small: Path, tmp_path: Path,
                                                                                 capsys: pytest.CaptureFixture) -> None:
    """--no-mask-refine builds the bundled models (at their own inference size) with the masks unrefined; the
    default keeps the plain "onnx" choice, refined; with label images it is one error line."""
    from fusion.recording import RecordingOptions, segmenter_of

    lib = default_library()
    assert segmenter_of(RecordingOptions(), lib) == "onnx"
    plain = segmenter_of(RecordingOptions(mask_refine=False), lib)
    assert plain.masks.refine is False and plain.inference_size == Segmenter.from_default(lib).inference_size
    assert Segmenter.from_default(lib).masks.refine is True
    with pytest.raises(InputError, match="are for --segmenter onnx"):
        segmenter_of(RecordingOptions(segmenter="labels", mask_refine=False), lib)
    assert app.main(["process", str(cone_small), "--out", str(tmp_path / "a"), "--no-render", "--no-mask-refine"]) == 0
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["frames"]["used"] == 12
    assert app.main(["process", str(cone_small), "--out", str(tmp_path / "b"), "--segmenter", "labels",
                     "--no-mask-refine"]) == 2
    assert "are for --segmenter onnx" in capsys.readouterr().err and not (tmp_path / "b").exists()
