"""Frames to material probabilities: FastSAM-layout masks and SegFormer-layout classes, fused per region.

``Segmenter.from_default()`` runs the bundled models; ``Segmenter(fastsam=PATH, segformer=PATH, label_map=...)``
runs any models with those ONNX layouts (``segmentation/training/export_real.py`` exports real checkpoints;
``label_map`` is "dms", a JSON file or a list of names for a model that stores no class names, and
``segmentation/dms.py`` holds the DMS-to-library table); ``inference_size`` (width, height) segments larger
images at that size and upsamples the results (``parse_size`` reads "WxH" or "native").
"""
from segmentation.fastsam import FastSAM, Instances
from segmentation.labels import LabelMap, dms_label_map, label_map_from
from segmentation.segformer import SegFormer
from segmentation.segmenter import SegmentationParts, Segmenter, parse_size

__all__ = ["FastSAM", "Instances", "LabelMap", "SegFormer", "SegmentationParts", "Segmenter", "dms_label_map",
           "label_map_from", "parse_size"]
