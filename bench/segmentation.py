"""Segmentation: speed of each model and of the whole pipeline, model sizes, held-out mIoU, camouflage.

Per scene (each named scene and unseen random rooms): mIoU with a camouflaged object scored as its look-alike,
and the share of ground-truth objects one predicted mask matches at IoU >= 0.7 (what map segments need).
Speeds are frames per second on a rendered frame of the ``room`` scene (so the mask count is realistic), with
onnxruntime on 2 threads: the best of three rounds of the median of seven calls, the stages taking turns, so
that a burst of other work on this shared 2-core machine does not decide a row. mIoU is over the pixels of non-camouflaged surfaces of ``random:SEED``
scenes the models never saw; the camouflage rows give the share of each camouflaged object of the named
scenes that comes out as the material it imitates (what probes then correct).
"""
from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from scenes import NAMED_SCENES, make_scene
from segmentation import Segmenter
from segmentation.evaluation import (MATCH_IOU, InstanceMatching, camouflage_scores, heldout_scores,
                                     scene_scores)

SIZES = ((320, 240), (640, 480))
PIPELINE_FPS_TARGET = 10.0
MODEL_MB_TARGET = 10.0
NAMED_MIOU_TARGET = 0.85
MATCHED_TARGET = 0.8
"""Share of the named scenes' objects a mask matches (the segmentation issue's target, "on the named scenes":
their objects together; each scene's share is shown beside it, of every object and of those not
camouflaged)."""
HELDOUT_ROOMS = tuple(f"random-room:{s}" for s in range(90001, 90005))
"""Indoor rooms the models never saw (training draws its rooms from ``scenes.training_frames``)."""
YOLO_IMGSZ = 640
"""Input size the YOLOv8-s-seg row is exported at (ultralytics' default; FastSAM's own default is 1024)."""


def _seconds(stages: dict[str, Callable[[], object]], rounds: int = 3, calls: int = 7) -> dict[str, float]:
    """Seconds per call of each stage: the best over ``rounds`` of the median of ``calls`` calls."""
    best = {name: float("inf") for name in stages}
    for fn in stages.values():
        fn()
    for _ in range(rounds):
        for name, fn in stages.items():
            times = []
            for _ in range(calls):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            best[name] = min(best[name], float(np.median(times)))
    return best


def _speed_rows(seg: Segmenter) -> list[dict]:
    rows = []
    for w, h in SIZES:
        img = make_scene("room", frames=1, width=w, height=h).frames[0].color
        n = len(seg.masks(img))
        stages = {"mask model": lambda img=img: seg.masks(img),
                  "segformer": lambda img=img: seg.label_map.apply(seg.classes(img)),
                  "pipeline": lambda img=img: seg.predict(img)}
        sf_h, sf_w = seg.classes.input_hw or (h, w)
        notes = {"mask model": f"input {seg.masks.size}x{seg.masks.size}; decode, NMS, {n} masks",
                 "segformer": f"input {sf_w}x{sf_h}; upsample, softmax, label map",
                 "pipeline": f"both models and mask averaging ({n} masks)" + (
                     f", at the inference size {seg.inference_size[0]}x{seg.inference_size[1]}, upsampled"
                     if seg.inference_size and (w > seg.inference_size[0] or h > seg.inference_size[1]) else "")}
        for name, seconds in _seconds(stages).items():
            fps = 1.0 / seconds
            row = {"name": f"{name} fps {w}x{h}", "value": fps, "unit": "fps", "note": notes[name]}
            if name == "pipeline" and (w, h) == SIZES[0]:
                row.update(target=f">= {PIPELINE_FPS_TARGET:g}", ok=bool(fps >= PIPELINE_FPS_TARGET))
            rows.append(row)
    return rows


def _scene_rows(seg: Segmenter) -> list[dict]:
    """mIoU (alone and with mask averaging) and instance matching on each named scene and on unseen rooms,
    8 frames of each at 320x240, a camouflaged object scored as the material it imitates; and instance
    matching over the named scenes' objects together, the target's measure."""
    rows = []
    named_all = named_seen = InstanceMatching(0, 0, 0)
    for scene in (*NAMED_SCENES, *HELDOUT_ROOMS):
        sc = scene_scores(seg, scene)
        named = scene in NAMED_SCENES
        note = f"{sc.frames} frames 320x240, camouflage scored as its look-alike"
        rows.append({"name": f"mIoU {scene} segformer only", "value": sc.miou_segformer, "unit": "", "note": note})
        row = {"name": f"mIoU {scene} with mask averaging", "value": sc.miou_fused, "unit": "", "note": note}
        if named:
            row.update(target=f">= {NAMED_MIOU_TARGET:g}", ok=bool(sc.miou_fused >= NAMED_MIOU_TARGET))
        rows.append(row)
        m, v = sc.instances, sc.instances_seen
        row = {"name": f"objects matched by a mask at IoU >= {MATCH_IOU:g}, {scene}", "value": m.matched_share,
               "unit": "", "note": f"{m.matched}/{m.objects} objects (of >= 100 px, per frame); "
                                   f"{m.shared_share:.0%} share a mask with another object; "
                                   f"{v.matched}/{v.objects} of those not camouflaged"}
        rows.append(row)
        if named:
            named_all, named_seen = named_all + m, named_seen + v
    m, v = named_all, named_seen
    rows.append({"name": f"objects matched by a mask at IoU >= {MATCH_IOU:g}, the named scenes",
                 "value": m.matched_share, "unit": "", "target": f">= {MATCHED_TARGET:g}",
                 "ok": bool(m.matched_share >= MATCHED_TARGET),
                 "note": f"{m.matched}/{m.objects} objects of {', '.join(NAMED_SCENES)} (each scene above); "
                         f"{v.matched}/{v.objects} of those not camouflaged"})
    return rows


def _real_architecture_rows() -> list[dict]:
    """Speed of the real architectures with random weights, exported as users export them: a SegFormer
    mit-b0 (transformers' default configuration) with the 57 DMS classes, run at the image's size, and, when
    ultralytics is installed (it is not a project dependency: AGPL), a one-class YOLOv8-s-seg at
    ``YOLO_IMGSZ`` alone and with the SegFormer as the whole ``Segmenter``."""
    import importlib.util
    import tempfile

    if importlib.util.find_spec("torch") is None or importlib.util.find_spec("transformers") is None:
        return [{"name": "real architectures", "value": "skipped", "unit": "",
                 "note": "torch and transformers are not installed (the train extra)"}]
    from transformers import SegformerConfig, SegformerForSemanticSegmentation

    from segmentation.dms import DMS_NAMES
    from segmentation.fastsam import FastSAM
    from segmentation.segformer import SegFormer
    from segmentation.training.export_real import export_segformer

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        config = SegformerConfig(num_labels=len(DMS_NAMES), id2label=dict(enumerate(DMS_NAMES)),
                                 label2id={n: i for i, n in enumerate(DMS_NAMES)})
        SegformerForSemanticSegmentation(config).save_pretrained(f"{tmp}/b0")
        export_segformer(f"{tmp}/b0", Path(tmp) / "b0.onnx")
        model = SegFormer(Path(tmp) / "b0.onnx", threads=2)
        mb = (Path(tmp) / "b0.onnx").stat().st_size / 2 ** 20
        for w, h in SIZES:
            img = make_scene("room", frames=1, width=w, height=h).frames[0].color
            fps = 1.0 / _seconds({"b0": lambda img=img: model(img)}, rounds=2, calls=3)["b0"]
            rows.append({"name": f"SegFormer mit-b0 (random weights) fps {w}x{h}", "value": fps, "unit": "fps",
                         "note": f"{mb:.1f} MB, 57 DMS classes, run at the image's size, upsample and softmax"})
        if importlib.util.find_spec("ultralytics") is None:
            rows.append({"name": "YOLOv8-s-seg (random weights)", "value": "skipped", "unit": "",
                         "note": "ultralytics is not installed (AGPL, not a project dependency)"})
            return rows
        yolo = _yolov8s_seg(Path(tmp), YOLO_IMGSZ)
        mb = yolo.stat().st_size / 2 ** 20
        masks = FastSAM(yolo, threads=2)
        pipeline = Segmenter(yolo, Path(tmp) / "b0.onnx", threads=2)
        for w, h in SIZES:
            img = make_scene("room", frames=1, width=w, height=h).frames[0].color
            n = len(masks(img))
            s = _seconds({"yolo": lambda img=img: masks(img), "both": lambda img=img: pipeline.predict(img)},
                         rounds=2, calls=3)
            rows.append({"name": f"YOLOv8-s-seg (random weights) fps {w}x{h}", "value": 1.0 / s["yolo"],
                         "unit": "fps", "note": f"{mb:.1f} MB, one class (FastSAM-s's architecture), input "
                                                f"{YOLO_IMGSZ}x{YOLO_IMGSZ}, {n} masks (with random weights every "
                                                "anchor scores alike, under the threshold: this is the network's "
                                                "time; decoding a trained model's masks adds what the bundled "
                                                "model's rows show)"})
            rows.append({"name": f"YOLOv8-s-seg + SegFormer mit-b0 pipeline fps {w}x{h}", "value": 1.0 / s["both"],
                         "unit": "fps", "note": "both real architectures and mask averaging, through Segmenter"})
    return rows


def _yolov8s_seg(tmp: Path, imgsz: int) -> Path:
    """A YOLOv8-s-seg with one class and random weights (FastSAM-s's architecture), exported by ultralytics'
    own exporter as ``export_real.export_fastsam`` exports a checkpoint; nothing is downloaded."""
    from ultralytics import YOLO  # AGPL-3.0; only when the user has installed it
    from ultralytics.nn.tasks import yaml_model_load
    from ultralytics.utils import YAML

    from segmentation.training.onnx_export import OPSET

    cfg = {**yaml_model_load("yolov8s-seg.yaml"), "nc": 1}
    path = tmp / "yolov8s-seg.yaml"  # the scale ("s") is read from the file's name
    YAML.save(path, cfg)
    written = YOLO(str(path)).export(format="onnx", imgsz=imgsz, opset=OPSET, simplify=False)
    return Path(shutil.move(written, tmp / "yolov8s-seg.onnx"))  # a model built from a config exports to the cwd


def run() -> list[dict]:
    seg = Segmenter.from_default(threads=2)
    rows = _speed_rows(seg)
    for model in (seg.masks, seg.classes):
        mb = Path(model.path).stat().st_size / 2 ** 20
        rows.append({"name": f"model size {Path(model.path).name}", "value": mb, "unit": "MB",
                     "target": f"<= {MODEL_MB_TARGET:g}", "ok": bool(mb <= MODEL_MB_TARGET)})
    scores = heldout_scores(seg)
    note = f"{scores.frames} frames of unseen random scenes, camouflaged objects excluded"
    rows.append({"name": "mIoU segformer only", "value": scores.miou_segformer, "unit": "", "note": note})
    rows.append({"name": "mIoU with mask averaging", "value": scores.miou_fused, "unit": "", "target": ">= 0.8",
                 "ok": bool(scores.miou_fused >= 0.8), "note": note})
    rows.append({"name": "mask best IoU per instance", "value": float(np.mean(scores.masks.best_iou)), "unit": "",
                 "note": f"mean over {len(scores.masks.best_iou)} instances of >= 100 px; "
                         f"{np.mean(scores.masks.best_iou > 0.5):.0%} above 0.5"})
    rows.append({"name": "mask purity", "value": float(np.mean(scores.masks.purity)), "unit": "",
                 "note": f"mean over {len(scores.masks.purity)} masks: largest share on one instance"})
    gain = scores.miou_fused - scores.miou_segformer
    rows.append({"name": "mIoU gain of mask averaging", "value": gain, "unit": "", "target": ">= 0",
                 "ok": bool(gain >= 0)})
    rows += _scene_rows(seg)
    rows += _real_architecture_rows()
    for scene in NAMED_SCENES:
        for c in camouflage_scores(seg, scene):
            rows.append({"name": f"camouflage {scene}: {c.name} as {c.looks_like}", "value": float(c.as_look),
                         "unit": "", "target": "> 0.5", "ok": bool(c.as_look > 0.5),
                         "note": f"truly {c.material} ({c.as_material:.2f} of {c.pixels} px)"})
    return rows
