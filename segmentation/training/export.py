"""Export trained checkpoints of the bundled models to ONNX in ``segmentation/models/``, and check them.

    python -m segmentation.training.export --masks /tmp/touchmap_seg/masks.pt \
        --segformer /tmp/touchmap_seg/segformer.pt

The mask model gets the YOLOv8-seg layout (input ``images`` [1, 3, 320, 320], outputs ``output0`` [1, 37, 2100]
and ``output1`` [1, 32, 80, 80]); the SegFormer the Hugging Face layout with a fixed 240×320 input (images of
other sizes are resized to it, as Hugging Face's image processor does) and its class names in the metadata.
Each export is run once through onnxruntime and compared with PyTorch.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from transformers import SegformerForSemanticSegmentation

from segmentation.onnx_model import CLASS_NAMES_KEY
from segmentation.segformer import INPUT_NAME, OUTPUT_NAME
from segmentation.training.mask_model import MaskNet
from segmentation.training.fold_head import fold_decode_head
from segmentation.training.onnx_export import Logits, to_onnx
from segmentation.training.train_segformer import segformer_config

MODELS = Path(__file__).resolve().parents[1] / "models"
SEGFORMER_HW = (240, 320)


def export_masks(checkpoint: Path, out: Path) -> float:
    """The mask model checkpoint as a YOLOv8-seg-layout ONNX file."""
    ckpt = torch.load(checkpoint, map_location="cpu")
    model = MaskNet()
    model.load_state_dict(ckpt["state_dict"])
    size = ckpt["size"]
    return to_onnx(model, torch.zeros(1, 3, size, size), out, "images", ["output0", "output1"],
                   {"task": "segment", "imgsz": json.dumps([size, size]), CLASS_NAMES_KEY: json.dumps(["object"])})


def export_segformer(checkpoint: Path, out: Path) -> float:
    """The SegFormer checkpoint as a SegFormer-layout ONNX file with its class names, its decode head folded
    (``fold_head``)."""
    ckpt = torch.load(checkpoint, map_location="cpu")
    model = SegformerForSemanticSegmentation(segformer_config(ckpt["class_names"]))
    model.load_state_dict(ckpt["state_dict"])
    return to_onnx(Logits(model), torch.zeros(1, 3, *SEGFORMER_HW), out, INPUT_NAME, [OUTPUT_NAME],
                   {CLASS_NAMES_KEY: json.dumps(ckpt["class_names"])}, transform=fold_decode_head)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--masks", type=Path, help="MaskNet checkpoint from train_masks.py")
    ap.add_argument("--segformer", type=Path, help="SegFormer checkpoint from train_segformer.py")
    ap.add_argument("--out-dir", type=Path, default=MODELS)
    args = ap.parse_args(argv)
    for ckpt, name, fn in ((args.masks, "masks.onnx", export_masks), (args.segformer, "segformer.onnx",
                                                                      export_segformer)):
        if ckpt is not None:
            diff = fn(ckpt, args.out_dir / name)
            size = (args.out_dir / name).stat().st_size / 2 ** 20
            print(f"wrote {args.out_dir / name} ({size:.2f} MB), max |onnxruntime - torch| = {diff:.2e}")


if __name__ == "__main__":
    main()
