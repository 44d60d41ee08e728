"""The segmenter: FastSAM masks and SegFormer classes fused into material probabilities over the library."""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from inference.errors import InputError
from inference.library import MaterialLibrary, default_library
from segmentation.fastsam import DEFAULT_SIZE, FastSAM, Instances
from segmentation.labels import LabelMap, label_map_from
from segmentation.regions import average_in_regions, class_regions, mask_regions
from segmentation.segformer import SegFormer

MODELS = resources.files("segmentation") / "models"
DEFAULT_CONFIG = "default.json"
"""The bundled models and their thresholds, in ``segmentation/models/``."""


@dataclass(frozen=True)
class SegmentationParts:
    """What ``Segmenter.predict_parts`` computes for one image: the FastSAM instances, the SegFormer
    probabilities alone (H×W×k, through the label map) and the fused result (H×W×k, averaged within masks)."""

    instances: Instances
    class_probs: np.ndarray
    probs: np.ndarray

    def instance_image(self) -> np.ndarray:
        """H×W uint16 instance id per pixel (1 + index of the smallest mask holding it; 0 = none), as the map's
        segments take it."""
        h, w = self.probs.shape[:2]
        if not len(self.instances):
            return np.zeros((h, w), dtype=np.uint16)
        return (mask_regions(self.instances.masks, self.instances.boxes) + 1).astype(np.uint16)


def check_image(rgb: object) -> np.ndarray:
    """``rgb`` as an H×W×3 uint8 array, or an ``InputError`` saying what it is instead."""
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        what = f"{rgb.dtype} array of shape {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise InputError(f"segmentation needs an H×W×3 uint8 RGB image, got a {what}")
    if min(rgb.shape[:2]) < 8:
        raise InputError(f"segmentation needs an image of at least 8×8 pixels, got {rgb.shape[1]}×{rgb.shape[0]}")
    return rgb


class Segmenter:
    """Material probabilities for RGB images from a FastSAM-layout mask model and a SegFormer-layout classifier.

    ``label_map`` maps the SegFormer's classes to ``library`` materials (the default library if None): None to
    use the class names stored in the model; "dms" for a model whose outputs are the 57 DMS label values unnamed;
    a path to a JSON label map file (``segmentation.labels.LABEL_MAP_FORMAT``); a list of class names in output
    order (library names or aliases, DMS names or shortnames, None for no material); or a ``LabelMap``.
    ``threads`` is onnxruntime's intra-op thread count per model; ``device`` is "auto" (CUDA when present),
    "cpu" or "cuda". ``conf``, ``iou`` and ``max_det`` are the mask model's score threshold, NMS threshold and
    instance limit; ``mask_size`` its input size if that is dynamic; ``class_nms`` suppresses overlaps only
    within a class (for a multi-class YOLOv8-seg model; FastSAM has one class)."""

    def __init__(self, fastsam: str | Path, segformer: str | Path,
                 label_map: LabelMap | Sequence[str | None] | str | Path | None = None,
                 library: MaterialLibrary | None = None, *, threads: int | None = None, device: str = "auto",
                 conf: float = 0.4, iou: float = 0.9, max_det: int = 100, mask_size: int = DEFAULT_SIZE,
                 class_nms: bool = False) -> None:
        self.library = library or default_library()
        self.masks = FastSAM(fastsam, threads, device, conf, iou, max_det, mask_size, class_nms)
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
                     device: str = "auto") -> Segmenter:
        """The bundled models (``segmentation/models/``, see their model cards), trained on the randomised
        synthetic scenes for the default library's materials."""
        cfg = json.loads((MODELS / DEFAULT_CONFIG).read_text(encoding="utf-8"))
        return cls(Path(str(MODELS / cfg["fastsam"])), Path(str(MODELS / cfg["segformer"])), library=library,
                   threads=threads, device=device, **cfg["thresholds"])

    @property
    def k(self) -> int:
        return self.library.k

    def predict_parts(self, rgb: np.ndarray) -> SegmentationParts:
        """Instances, SegFormer-only probabilities and fused probabilities for one H×W×3 uint8 RGB image."""
        rgb = check_image(rgb)
        instances = self.masks(rgb)
        class_probs = self.label_map.apply(self.classes(rgb))
        regions = class_regions(mask_regions(instances.masks, instances.boxes), class_probs.argmax(axis=2), self.k)
        probs = average_in_regions(class_probs, regions)
        return SegmentationParts(instances, class_probs, probs)

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """H×W×k float32 material probabilities, summing to 1 at every pixel, for an H×W×3 uint8 RGB image."""
        return self.predict_parts(rgb).probs
