"""The folded SegFormer decode head (``segmentation.training.fold_head``): the same logits as the head it
replaces, on the bundled model and on a Hugging Face SegFormer exported here, fixed and dynamic in size.
The exports need the training extra (torch, transformers): in CI a missing extra fails, elsewhere they skip."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from model_files import pooling_segformer
from segmentation.segmenter import MODELS
from segmentation.training.fold_head import NoDecodeHead, fold_decode_head


def logits(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, {session.get_inputs()[0].name: x})[0]


def ops(model: onnx.ModelProto) -> list[str]:
    return [n.op_type for n in model.graph.node]


def convolutions_of_concatenations(model: onnx.ModelProto) -> int:
    producer = {o: n.op_type for n in model.graph.node for o in n.output}
    return sum(n.op_type == "Conv" and producer.get(n.input[0]) == "Concat" for n in model.graph.node)


def training_extra() -> tuple:
    """(torch, transformers): imported in CI, where a missing extra fails; skipped elsewhere without them."""
    if os.environ.get("CI"):
        import torch
        import transformers
        return torch, transformers
    return pytest.importorskip("torch"), pytest.importorskip("transformers")


def hf_segformer(tmp_path: Path, dynamic: bool) -> onnx.ModelProto:
    """A small random SegFormer exported by ``to_onnx``: at a fixed size with random projection biases, or with
    dynamic height and width and Hugging Face's zero biases (which the exporter shares through Identity
    nodes)."""
    torch, transformers = training_extra()
    from segmentation.training.onnx_export import Logits, to_onnx

    torch.manual_seed(1)
    config = transformers.SegformerConfig(hidden_sizes=[8, 16, 24, 32], depths=[1, 1, 1, 1],
                                          num_attention_heads=[1, 1, 2, 2], sr_ratios=[8, 4, 2, 1],
                                          decoder_hidden_size=12, num_labels=5)
    model = transformers.SegformerForSemanticSegmentation(config).eval()
    with torch.no_grad():  # a batch norm that is not the identity, so that folding it in is tested too
        bn = model.decode_head.batch_norm
        bn.running_mean.uniform_(-1, 1), bn.running_var.uniform_(0.5, 2), bn.weight.uniform_(0.5, 2)
        if not dynamic:
            for mlp in model.decode_head.linear_projections:
                mlp.proj.bias.uniform_(-1, 1)
    axes = {"pixel_values": {2: "h", 3: "w"}, "logits": {2: "h4", 3: "w4"}} if dynamic else None
    to_onnx(Logits(model), torch.zeros(1, 3, 64, 96), tmp_path / "sf.onnx", "pixel_values", ["logits"], {},
            dynamic_axes=axes)
    return onnx.load(str(tmp_path / "sf.onnx"))


@pytest.mark.parametrize("dynamic", [False, True], ids=["fixed size", "dynamic size"])
def test_folding_a_segformer_head_keeps_its_logits_and_drops_the_fuse_convolution(tmp_path: Path,
                                                                                  dynamic: bool) -> None:
    original = hf_segformer(tmp_path, dynamic)
    folded = onnx.ModelProto()
    folded.CopyFrom(original)
    removed = fold_decode_head(folded)
    onnx.checker.check_model(folded)
    assert removed >= 2 and ops(folded).count("Sum") == 1
    assert convolutions_of_concatenations(original) == 1 and convolutions_of_concatenations(folded) == 0
    assert ops(folded).count("Resize") == ops(original).count("Resize") - (0 if dynamic else 1)  # stage 0's
    x = np.random.default_rng(2).normal(size=(1, 3, 64, 96) if not dynamic else (1, 3, 96, 128)).astype(np.float32)
    want = logits(original, x)
    assert np.abs(logits(folded, x) - want).max() <= 1e-5 * np.abs(want).max()


def test_the_bundled_classifier_ships_folded_and_folds_no_further() -> None:
    model = onnx.load(str(MODELS / "segformer.onnx"))
    assert "Sum" in ops(model) and convolutions_of_concatenations(model) == 0
    with pytest.raises(NoDecodeHead):
        fold_decode_head(model)


def test_a_model_without_a_segformer_head_is_refused(tmp_path: Path) -> None:
    model = onnx.load(str(pooling_segformer(tmp_path / "pool.onnx", np.eye(3, dtype=np.float32))))
    with pytest.raises(NoDecodeHead, match="no 1x1 convolution"):
        fold_decode_head(model)


def test_the_command_line_refuses_a_model_without_the_head_with_one_error_line(tmp_path: Path, capsys) -> None:
    from segmentation.training import fold_head

    with pytest.raises(SystemExit) as stop:
        fold_head.main([str(MODELS / "masks.onnx"), str(tmp_path / "out.onnx")])
    assert stop.value.code == 2 and not (tmp_path / "out.onnx").exists()
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no 1x1 convolution" in err and len(err.splitlines()) == 1
