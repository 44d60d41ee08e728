"""Export real checkpoints to the layouts ``segmentation.Segmenter`` runs, for users who have them.

This module needs only the export tools and the segmentation runtime, not the rest of the project (no
Open3D, no scenes, no fusion): it imports torch, onnx, transformers, onnxruntime, numpy, OpenCV and the light
``segmentation`` modules. In a fresh environment, from the repository root (no ``pip install -e .``, which would
pull Open3D)::

    python -m venv /tmp/export-env
    /tmp/export-env/bin/pip install torch==2.13.0 onnx==1.23.2 transformers==5.27.1 onnxruntime==1.32.0 \
        numpy==2.4.6 opencv-python-headless==5.1.0.95
    /tmp/export-env/bin/python -m segmentation.training.export_real segformer ./segformer-dms \
        --out segformer-dms.onnx

A Hugging Face SegFormer fine-tuned on DMS (a directory or hub id that ``from_pretrained`` loads, offline if
you have it locally) is exported with dynamic height and width and its decode head folded (``fold_head``: the
same logits without the head's 1x1 convolution over the concatenated stages), checked against PyTorch on an
input of another size, and gets its ``id2label`` names (DMS names become DMS shortnames) in the model metadata,
so that the label map comes from the names (``segmentation/dms.py`` holds the DMS-to-library table). A checkpoint whose
``id2label`` holds only placeholders (``LABEL_0``, ...) is exported without names: run it with
``--label-map dms`` (its outputs are the 57 DMS label values) or ``--label-map FILE``.

FastSAM-s/x (``FastSAM-s.pt``, ``FastSAM-x.pt``) through ultralytics' own exporter, which writes the YOLOv8-seg
layout (``output0`` [1, 37, A], ``output1`` [1, 32, S/4, S/4]); ultralytics and the FastSAM weights are
AGPL-3.0, and so is the exported file: install ultralytics only in the environment that exports::

    /tmp/export-env/bin/pip install ultralytics onnxslim
    /tmp/export-env/bin/python -m segmentation.training.export_real fastsam FastSAM-s.pt --imgsz 1024 \
        --out fastsam-s.onnx

Then ``Segmenter(fastsam="fastsam-s.onnx", segformer="segformer-dms.onnx")``, or
``python app.py process SEQ --out DIR --fastsam fastsam-s.onnx --segformer segformer-dms.onnx``.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

import torch
from transformers import SegformerForSemanticSegmentation

from segmentation.dms import dms_shortname
from segmentation.fastsam import FastSAM
from segmentation.onnx_model import CLASS_NAMES_KEY
from segmentation.segformer import INPUT_NAME, OUTPUT_NAME, SegFormer
from segmentation.training.fold_head import fold_decode_head
from segmentation.training.onnx_export import OPSET, Logits, to_onnx

TRACE_HW = (512, 512)
"""Input size the SegFormer is traced at; the export is checked at ``CHECK_HW`` to prove its size is dynamic."""
CHECK_HW = (256, 384)
_PLACEHOLDER = re.compile(r"LABEL_\d+")


def export_fastsam(checkpoint: str, imgsz: int, out: Path) -> None:
    """A FastSAM checkpoint to ONNX at a fixed ``imgsz`` square input, by ultralytics' exporter."""
    from ultralytics import FastSAM as UltralyticsFastSAM  # AGPL-3.0; only needed here

    written = UltralyticsFastSAM(checkpoint).export(format="onnx", imgsz=imgsz, opset=OPSET, simplify=True)
    shutil.move(str(written), out)
    FastSAM(out)  # the layout this package decodes, or an InputError saying what differs


def segformer_class_names(id2label: dict[int, str], n: int) -> list[str] | None:
    """The model's class names in output order, DMS names as DMS shortnames; None if they are placeholders."""
    names = [str(id2label[i]) for i in range(n)]
    if all(_PLACEHOLDER.fullmatch(name) for name in names):
        return None
    return [dms_shortname(name) for name in names]


def export_segformer(checkpoint: str, out: Path) -> tuple[list[str] | None, float]:
    """A SegformerForSemanticSegmentation checkpoint to ONNX (``pixel_values`` -> ``logits``, dynamic height and
    width; the decode head folded, ``fold_head``): its class names (or None) and the largest |onnxruntime -
    PyTorch| logit difference at ``CHECK_HW``."""
    model = Logits(SegformerForSemanticSegmentation.from_pretrained(checkpoint)).eval()
    config = model.model.config
    names = segformer_class_names(config.id2label, config.num_labels)
    diff = to_onnx(model, torch.zeros(1, 3, *TRACE_HW), out, INPUT_NAME, [OUTPUT_NAME],
                   {} if names is None else {CLASS_NAMES_KEY: json.dumps(names)},
                   dynamic_axes={INPUT_NAME: {2: "height", 3: "width"}, OUTPUT_NAME: {2: "h4", 3: "w4"}},
                   check=torch.rand(1, 3, *CHECK_HW), transform=fold_decode_head)
    SegFormer(out)  # the layout this package runs, or an InputError saying what differs
    return names, diff


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", choices=["fastsam", "segformer"])
    ap.add_argument("checkpoint", help="FastSAM .pt file, or SegFormer directory / hub id")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--imgsz", type=int, default=1024, help="FastSAM input size (FastSAM's default is 1024)")
    args = ap.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.kind == "fastsam":
        export_fastsam(args.checkpoint, args.imgsz, args.out)
        print(f"wrote {args.out}")
        return
    names, diff = export_segformer(args.checkpoint, args.out)
    what = (f"{len(names)} class names from id2label" if names is not None else
            "no class names (id2label has only placeholders: run it with --label-map dms or --label-map FILE)")
    print(f"wrote {args.out} ({what}), max |onnxruntime - torch| = {diff:.2e} at {CHECK_HW[0]}×{CHECK_HW[1]}")


if __name__ == "__main__":
    main()
