"""The training code (optional extra: torch, transformers): the exports of untrained models fit the layouts the
runtime decodes, and MaskNet's target assignment and losses behave on a hand-built batch. `make test` installs
the extra (requirements-train.txt), so these run in CI, where a missing extra fails instead of skipping; a
plain pytest in an environment without it skips them."""
from __future__ import annotations

from pathlib import Path

import os

import numpy as np
import pytest

if os.environ.get("CI"):
    import torch
    import transformers
else:
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")

from inference.library import default_library  # noqa: E402
from segmentation import FastSAM, SegFormer, Segmenter  # noqa: E402
from segmentation.training import export  # noqa: E402
from segmentation.training.mask_loss import assign, instance_boxes, losses  # noqa: E402
from segmentation.training.mask_model import STRIDES, MaskNet, anchor_centres  # noqa: E402
from segmentation.training.train_masks import prepare  # noqa: E402
from segmentation.training.train_segformer import segformer_config  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("export")
    torch.manual_seed(0)
    torch.save({"state_dict": MaskNet().state_dict(), "size": 320}, d / "masks.pt")
    sf = transformers.SegformerForSemanticSegmentation(segformer_config(default_library().names))
    torch.save({"state_dict": sf.state_dict(), "class_names": default_library().names}, d / "segformer.pt")
    assert export.export_masks(d / "masks.pt", d / "masks.onnx") < 1e-3
    assert export.export_segformer(d / "segformer.pt", d / "segformer.onnx") < 1e-3
    return d / "masks.onnx", d / "segformer.onnx"


def test_exports_have_the_runtime_layouts(exported: tuple[Path, Path]) -> None:
    masks, segformer = exported
    fs = FastSAM(masks, conf=0.0, iou=0.5)
    assert fs.size == 320
    pred, protos = fs.session.run(None, {fs.input_name: np.zeros((1, 3, 320, 320), np.float32)})
    assert pred.shape == (1, 4 + 1 + 32, sum((320 // s) ** 2 for s in STRIDES)) and protos.shape == (1, 32, 80, 80)
    sf = SegFormer(segformer)
    assert sf.input_hw == export.SEGFORMER_HW and sf.class_names == default_library().names
    probs = Segmenter(masks, segformer).predict(np.zeros((120, 160, 3), np.uint8))
    assert probs.shape == (120, 160, default_library().k)


def test_prepare_letterboxes_and_compacts_instances() -> None:
    color = np.zeros((1, 240, 320, 3), np.uint8)
    inst = np.zeros((1, 240, 320), np.uint16)
    inst[0, :, :100], inst[0, :, 100:], inst[0, 0, 0] = 700, 9, 3  # id 3 is a single pixel: dropped
    imgs, m = prepare(color, inst, 320)
    assert imgs.shape == (1, 320, 320, 3) and (imgs[0, :40] == 114).all()
    assert (m[0, :40] == 0).all() and m[0, 40, 0] == 0 and set(np.unique(m[0, 40:280])) == {0, 1, 2}
    assert (m[0, 40:280, 150:] == 1).all()  # the larger instance gets id 1


def test_assignment_puts_instances_on_the_stride_of_their_size() -> None:
    inst = torch.zeros(1, 320, 320, dtype=torch.long)
    inst[0, 8:40, 8:40] = 1  # 32 px: stride 8
    inst[0, 100:300, 0:320] = 2  # 320 px wide: stride 32
    boxes = instance_boxes(inst, 2)
    assert boxes[0, 1].tolist() == [8, 8, 40, 40] and boxes[0, 2].tolist() == [0, 100, 320, 300]
    centres = torch.cat([anchor_centres(320 // s, 320 // s, s, torch.device("cpu")) for s in STRIDES])
    strides = torch.cat([torch.full(((320 // s) ** 2,), float(s)) for s in STRIDES])
    target = assign(inst, boxes, centres, strides)
    assert set(strides[target[0] == 1].tolist()) == {8.0} and (target[0] == 1).sum() == 16
    assert set(strides[target[0] == 2].tolist()) == {32.0}
    out = MaskNet().raw(torch.rand(1, 3, 320, 320))
    parts = losses(out, inst, centres)
    assert all(torch.isfinite(v) for v in parts.values())
    parts["total"].backward()
