"""Per-pixel class probabilities from a model with the Hugging Face SegFormer ONNX layout.

Layout: input ``pixel_values`` [1, 3, H, W], RGB in 0..1 normalised with the ImageNet mean and std; output
``logits`` [1, K, H/4, W/4]. Probabilities: the logits upsampled bilinearly to the image, softmax over K.
A model with a fixed input size gets the image resized to it (as Hugging Face's image processor does); one with
dynamic height and width gets the image at its own size.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from inference.errors import InputError
from segmentation import kernels
from segmentation.onnx_model import class_names, dims, open_session

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
INPUT_NAME = "pixel_values"
OUTPUT_NAME = "logits"
OUTPUT_STRIDE = 4
EXPECTED = (f"input {INPUT_NAME!r} [1, 3, H, W] (ImageNet-normalised RGB) and output {OUTPUT_NAME!r} "
            f"[1, K, H/4, W/4] (class logits)")


def pixel_values(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """An H×W×3 uint8 RGB image as the normalised [1, 3, height, width] float32 input."""
    img = rgb if rgb.shape[:2] == (height, width) else cv2.resize(rgb, (width, height),
                                                                 interpolation=cv2.INTER_LINEAR)
    return kernels.normalised_planes(np.ascontiguousarray(img), np.float32(1 / 255), IMAGENET_MEAN, IMAGENET_STD)


def softmax_planes(planes: np.ndarray) -> np.ndarray:
    """Numerically stable softmax over the classes of (K, h, w) float32 class planes, in place (``planes`` is
    overwritten and returned). The exponentials are OpenCV's (``cv2.exp``: 0.25 against numpy's 1.96 ms for a
    room frame's 15 planes at 320x240; the two differ by at most 2 units in the last place)."""
    planes -= planes.max(axis=0)
    flat = planes.reshape(-1, planes.shape[-1])
    cv2.exp(flat, flat)
    planes /= planes.sum(axis=0)
    return planes


def probabilities(logits: np.ndarray, height: int, width: int) -> np.ndarray:
    """(K, h, w) logits to height×width×K float32 probabilities: each class's logits upsampled bilinearly with
    half-pixel centres (PyTorch's ``interpolate(mode="bilinear", align_corners=False)``), then softmax over
    the classes. The work is done on class planes, where the reductions over classes are fast, each plane
    upsampled into its place, and the planes interleaved at the end by ``cv2.merge`` (0.5 against 1.4 ms for
    numpy's transposed copy)."""
    k = len(logits)
    planes = np.empty((k, height, width), dtype=np.float32)
    for c, plane in zip(logits, planes):
        cv2.resize(np.ascontiguousarray(c, dtype=np.float32), (width, height), dst=plane,
                   interpolation=cv2.INTER_LINEAR)
    return cv2.merge(list(softmax_planes(planes))).reshape(height, width, k)


class SegFormer:
    """A SegFormer-layout ONNX model on onnxruntime. ``class_names`` holds the names stored in the model's
    metadata by this package's exporters, or None."""

    def __init__(self, path: str | Path, threads: int | None = None, device: str = "auto") -> None:
        self.path = Path(path)
        self.session = open_session(path, "SegFormer", EXPECTED, threads, device)
        self.input_hw, self.n_classes = self._check_layout()
        self.class_names = class_names(self.session)
        if self.class_names is not None and self.n_classes not in (None, len(self.class_names)):
            raise self._fail(f"its metadata names {len(self.class_names)} classes but it has {self.n_classes}")

    def _fail(self, problem: str) -> InputError:
        return InputError(f"{self.path}: not a SegFormer-layout model: {problem}; expected {EXPECTED}")

    def _check_layout(self) -> tuple[tuple[int, int] | None, int | None]:
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in ins] != [INPUT_NAME]:
            raise self._fail(f"its inputs are {[i.name for i in ins]}")
        shape = dims(ins[0].shape)
        if len(shape) != 4 or shape[1] not in (3, None):
            raise self._fail(f"input {INPUT_NAME!r} has shape {ins[0].shape}")
        out = [o for o in outs if o.name == OUTPUT_NAME]
        if not out or len(out[0].shape) != 4:
            raise self._fail(f"its outputs are {[(o.name, o.shape) for o in outs]}")
        hw = (shape[2], shape[3]) if None not in shape[2:] else None
        return hw, dims(out[0].shape)[1]

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """H×W×K float32 class probabilities for an H×W×3 uint8 RGB image."""
        h, w = self.input_hw or rgb.shape[:2]
        (logits,) = self.session.run([OUTPUT_NAME], {INPUT_NAME: pixel_values(rgb, h, w)})
        if logits.ndim != 4 or any(abs(n - s / OUTPUT_STRIDE) > 1 for n, s in zip(logits.shape[2:], (h, w))):
            raise self._fail(f"for a {h}×{w} input it returned logits of shape {logits.shape}")
        return probabilities(logits[0], rgb.shape[0], rgb.shape[1])
