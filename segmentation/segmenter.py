"""The segmenter: FastSAM masks and SegFormer classes fused into material probabilities over the library."""
from __future__ import annotations

import json
from collections.abc import Sequence
from functools import cached_property
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from inference.errors import InputError
from inference.library import MaterialLibrary, default_library
from segmentation.fastsam import DEFAULT_SIZE, FastSAM, Instances
from segmentation.kernels import top_class
from segmentation.labels import LabelMap, label_map_from
from segmentation.regions import average_in_regions, class_regions, mask_regions, split_by_class
from segmentation.segformer import SegFormer

MODELS = resources.files("segmentation") / "models"
DEFAULT_CONFIG = "default.json"
"""The bundled models and their thresholds, in ``segmentation/models/``."""


class SegmentationParts:
    """What ``Segmenter.predict_parts`` computes for one image: the FastSAM instances (each cut where it holds
    two classes, ``segmentation.regions.split_by_class``: what the map's segments and touch take), the SegFormer
    probabilities alone (H×W×k, through the label map) and the fused result (H×W×k, averaged within masks).
    Computed at the segmenter's inference size and given at ``size`` (the image's width, height): each part
    is upsampled when first asked for (probabilities bilinearly with pixel centres aligned, a blend of
    distributions that still sums to 1; masks and the instance image to the nearest pixel; boxes scaled).
    Mapping asks for ``computed_probs`` (not upsampled: the map reads the pixel that holds each image pixel's
    centre) and ``instance_image`` only."""

    def __init__(self, instances: Instances, class_probs: np.ndarray, probs: np.ndarray,
                 size: tuple[int, int] | None = None) -> None:
        self._computed = instances, class_probs, probs
        h, w = probs.shape[:2]
        self.size = (w, h) if size is None else size
        self._scaled = self.size != (w, h)

    @cached_property
    def instances(self) -> Instances:
        inst = self._computed[0]
        if not self._scaled:
            return inst
        w, h = self.size
        masks = (np.stack([cv2.resize(m.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) for m in inst.masks])
                 .astype(bool) if len(inst) else np.zeros((0, h, w), dtype=bool))
        sw, sh = w / inst.masks.shape[2], h / inst.masks.shape[1]
        return Instances((inst.boxes * np.array([sw, sh, sw, sh])).astype(inst.boxes.dtype), inst.scores, masks)

    @property
    def computed_probs(self) -> np.ndarray:
        """The fused probabilities at the size they were computed at (the inference size), h×w×k."""
        return self._computed[2]

    @cached_property
    def class_probs(self) -> np.ndarray:
        return self._upsampled(self._computed[1])

    @cached_property
    def probs(self) -> np.ndarray:
        return self._upsampled(self._computed[2])

    def _upsampled(self, p: np.ndarray) -> np.ndarray:
        if not self._scaled:
            return p
        return cv2.resize(p, self.size, interpolation=cv2.INTER_LINEAR).reshape(self.size[1], self.size[0], -1)

    def instance_image(self) -> np.ndarray:
        """H×W uint16 instance id per pixel (1 + index of the smallest mask holding it; 0 = none), as the map's
        segments take it."""
        inst = self._computed[0]
        if not len(inst):
            return np.zeros(self.size[::-1], dtype=np.uint16)
        image = (mask_regions(inst.masks, inst.boxes) + 1).astype(np.uint16)
        return cv2.resize(image, self.size, interpolation=cv2.INTER_NEAREST) if self._scaled else image


def check_image(rgb: object) -> np.ndarray:
    """``rgb`` as an H×W×3 uint8 array, or an ``InputError`` saying what it is instead."""
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        what = f"{rgb.dtype} array of shape {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise InputError(f"segmentation needs an H×W×3 uint8 RGB image, got a {what}")
    if min(rgb.shape[:2]) < 8:
        raise InputError(f"segmentation needs an image of at least 8×8 pixels, got {rgb.shape[1]}×{rgb.shape[0]}")
    return rgb


def parse_size(text: str) -> tuple[int, int] | None:
    """An inference size as the command line gives it: "WxH" (e.g. "320x240") or "native" (None: each image
    at its own size)."""
    if text.strip().lower() == "native":
        return None
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"inference size must be WxH (e.g. 320x240) or native, got {text!r}") from None
    return check_size((w, h))


def check_size(size: object) -> tuple[int, int] | None:
    """An inference size as (width, height) of positive integers, or None; an ``InputError`` otherwise."""
    if size is None:
        return None
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 8 for x in size)):
        raise InputError(f"inference size must be (width, height), whole numbers of at least 8 pixels, got {size!r}")
    return int(size[0]), int(size[1])


class Segmenter:
    """Material probabilities for RGB images from a FastSAM-layout mask model and a SegFormer-layout classifier.

    ``label_map`` maps the SegFormer's classes to ``library`` materials (the default library if None): None to
    use the class names stored in the model; "dms" for a model whose outputs are the 57 DMS label values unnamed;
    a path to a JSON label map file (``segmentation.labels.LABEL_MAP_FORMAT``); a list of class names in output
    order (library names or aliases, DMS names or shortnames, None for no material); or a ``LabelMap``.
    ``threads`` is onnxruntime's intra-op thread count per model; ``device`` is "auto" (CUDA when present),
    "cpu" or "cuda". ``conf``, ``iou`` and ``max_det`` are the mask model's score threshold, NMS threshold and
    instance limit; ``mask_size`` its input size if that is dynamic; ``class_nms`` suppresses overlaps only
    within a class (for a multi-class YOLOv8-seg model; FastSAM has one class); ``mask_refine`` guided-filters
    each mask by the image before its threshold (``segmentation.refine``). ``inference_size`` (width,
    height): an image larger than it is segmented at that size (resized, area-averaged) and the results
    upsampled to the image (probabilities bilinearly, masks to the nearest pixel); None segments every image
    at its own size (see ``predict_parts``)."""

    def __init__(self, fastsam: str | Path, segformer: str | Path,
                 label_map: LabelMap | Sequence[str | None] | str | Path | None = None,
                 library: MaterialLibrary | None = None, *, threads: int | None = None, device: str = "auto",
                 conf: float = 0.4, iou: float = 0.9, max_det: int = 100, mask_size: int = DEFAULT_SIZE,
                 class_nms: bool = False, inference_size: tuple[int, int] | None = None,
                 mask_refine: bool = True) -> None:
        self.library = library or default_library()
        self.inference_size = check_size(inference_size)
        self.masks = FastSAM(fastsam, threads, device, conf, iou, max_det, mask_size, class_nms, mask_refine)
        self.classes = SegFormer(segformer, threads, device)
        self.label_map = self._label_map(label_map)

    def _label_map(self, label_map: LabelMap | Sequence[str | None] | str | Path | None) -> LabelMap:
        given = "the model's class names" if label_map is None else "the label map"
        if label_map is None:
            if self.classes.class_names is None:
                raise InputError(f"{self.classes.path}: the model stores no class names; pass a label map "
                                 f"(label_map= or --label-map: 'dms' for a model whose outputs are the 57 DMS "
                                 f"label values, or a JSON file listing a name per class)")
            label_map = LabelMap.from_names(self.classes.class_names, self.library)
        elif isinstance(label_map, (str, Path)):
            given = f"the label map {'dms' if str(label_map).lower() == 'dms' else label_map}"
            label_map = label_map_from(label_map, self.library)
        elif not isinstance(label_map, LabelMap):
            label_map = LabelMap.from_names(list(label_map), self.library, strict=True)
        if label_map.k != self.library.k:
            raise InputError(f"label map is for {label_map.k} materials, the library has {self.library.k}")
        if self.classes.n_classes not in (None, label_map.n_classes):
            raise InputError(f"{self.classes.path}: the model has {self.classes.n_classes} classes but "
                             f"{given} lists {label_map.n_classes}; give one entry per model output class, in order")
        return label_map

    @classmethod
    def from_default(cls, library: MaterialLibrary | None = None, *, threads: int | None = None,
                     device: str = "auto", inference_size: tuple[int, int] | None | str = "bundled",
                     mask_refine: bool = True) -> Segmenter:
        """The bundled models (``segmentation/models/``, see their model cards), trained on the randomised
        synthetic scenes for the default library's materials; ``inference_size`` "bundled" is the size their
        configuration gives (the models' own 320x240)."""
        cfg = json.loads((MODELS / DEFAULT_CONFIG).read_text(encoding="utf-8"))
        size = tuple(cfg["inference_size"]) if inference_size == "bundled" else inference_size
        return cls(Path(str(MODELS / cfg["fastsam"])), Path(str(MODELS / cfg["segformer"])), library=library,
                   threads=threads, device=device, inference_size=size, mask_refine=mask_refine, **cfg["thresholds"])

    @property
    def k(self) -> int:
        return self.library.k

    def predict_parts(self, rgb: np.ndarray) -> SegmentationParts:
        """Instances, SegFormer-only probabilities and fused probabilities for one H×W×3 uint8 RGB image; at
        ``inference_size`` when the image is larger, upsampled to the image. The bundled models see 320x240
        whatever the image; at 640x480 the upsampled logits, the masks and the region averaging took 130 of
        225 ms a frame at full size here, and the room lost 0.003 of mIoU at 320x240 (README)."""
        rgb = check_image(rgb)
        h, w = rgb.shape[:2]
        size = self.inference_size
        if size is not None and (w > size[0] or h > size[1]):
            return self._parts(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA), (w, h))
        return self._parts(rgb)

    def _parts(self, rgb: np.ndarray, size: tuple[int, int] | None = None) -> SegmentationParts:
        masks = self.masks(rgb)
        class_probs = self.label_map.apply(self.classes(rgb))
        top = top_class(class_probs)
        regions = class_regions(mask_regions(masks.masks, masks.boxes), top, self.k)
        probs = average_in_regions(class_probs, regions)
        return SegmentationParts(split_by_class(masks, top, self.k), class_probs, probs, size)

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """H×W×k float32 material probabilities, summing to 1 at every pixel, for an H×W×3 uint8 RGB image."""
        return self.predict_parts(rgb).probs
