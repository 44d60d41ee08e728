"""What the exporters share: the SegFormer export signature and an ONNX export that is checked against PyTorch.

Imports only torch, onnx, onnxruntime, numpy and the light ``segmentation`` modules (no scenes, no Open3D),
so that ``export_real.py`` runs in an environment that holds just the export tools.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

OPSET = 17


class Logits(nn.Module):
    """A Hugging Face SegFormer (or any model whose output has ``.logits``) with the export signature:
    ``pixel_values`` in, ``logits`` out."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return self.model(pixel_values=pixel_values).logits


def to_onnx(module: nn.Module, example: torch.Tensor, path: Path, input_name: str, output_names: list[str],
            metadata: dict[str, str], dynamic_axes: dict[str, dict[int, str]] | None = None,
            check: torch.Tensor | None = None,
            transform: Callable[[onnx.ModelProto], object] | None = None) -> float:
    """Export ``module`` (traced on ``example``), rewrite the graph in place by ``transform`` if given (e.g.
    ``fold_head.fold_decode_head``), store ``metadata`` in the file, and return the largest difference between
    onnxruntime's and PyTorch's outputs on ``check`` (default: random input shaped like ``example``; give
    another shape to check ``dynamic_axes``)."""
    module.eval()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(module, (example,), str(path), input_names=[input_name], output_names=output_names,
                      opset_version=OPSET, dynamo=False, dynamic_axes=dynamic_axes)
    model = onnx.load(str(path))
    if transform is not None:
        transform(model)
    for key, value in metadata.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    x = torch.rand_like(example) if check is None else check
    with torch.no_grad():
        ref = module(x)
    ref = ref if isinstance(ref, tuple) else (ref,)
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {input_name: x.numpy()})
    return max(float(np.abs(g - r.numpy()).max()) for g, r in zip(got, ref))
