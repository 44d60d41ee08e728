"""Instance masks from a model with the YOLOv8-seg ONNX layout (FastSAM exports to it).

Layout: one input [1, 3, S, S], RGB in 0..1, the image letterboxed into the square (aspect kept, centred, grey
114 padding); two outputs, [1, 4 + nc + 32, A] - for each of A anchors a box (cx, cy, w, h in input pixels), nc
class scores in 0..1 and 32 mask coefficients - and [1, 32, S/4, S/4] mask prototypes. An instance's mask is
sigmoid(coefficients . prototypes) cropped to its box, its edges moved onto the image's by the guided filter
(``refine``; ``segmentation.refine``); an instance whose mask has no pixel is dropped. NMS is
class-agnostic by default (FastSAM has one class); ``class_nms`` suppresses overlaps only between anchors of the
same best class, as a multi-class YOLOv8-seg model needs. The decoding here is written from that description
alone.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from inference.errors import InputError
from segmentation.onnx_model import dims, open_session
from segmentation.refine import ImageGuide

PAD_VALUE = 114
N_COEFFS = 32
PROTO_STRIDE = 4
DEFAULT_SIZE = 640
"""Input size used when a model's input size is dynamic (the size ultralytics exports by default)."""
EXPECTED = ("one input [1, 3, S, S] (RGB 0..1, letterboxed) and two outputs, [1, 4 + nc + 32, A] (boxes cx, cy, "
            "w, h, class scores, mask coefficients) and [1, 32, S/4, S/4] (mask prototypes)")


@dataclass(frozen=True)
class Letterbox:
    """Where an image sits in the square model input: input x = left + sx * image x, y = top + sy * image y."""

    size: int
    sx: float
    sy: float
    left: int
    top: int

    def to_image(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) xyxy boxes from input to image pixels."""
        off = np.array([self.left, self.top, self.left, self.top], dtype=np.float32)
        scale = np.array([self.sx, self.sy, self.sx, self.sy], dtype=np.float32)
        return (boxes - off) / scale


@dataclass(frozen=True)
class Detections:
    """Kept anchors after thresholding and NMS, best first: xyxy boxes in input pixels, scores, coefficients."""

    boxes: np.ndarray
    scores: np.ndarray
    coeffs: np.ndarray


@dataclass(frozen=True)
class Instances:
    """Instances in image coordinates, best first: (N, 4) xyxy boxes, (N,) scores, (N, H, W) bool masks."""

    boxes: np.ndarray
    scores: np.ndarray
    masks: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, Letterbox]:
    """Fit an H×W×3 image into a size×size canvas, aspect kept, centred, padded with grey ``PAD_VALUE``."""
    h, w = rgb.shape[:2]
    r = min(size / h, size / w)
    nw, nh = max(1, round(w * r)), max(1, round(h * r))
    left, top = (size - nw) // 2, (size - nh) // 2
    canvas = np.full((size, size, 3), PAD_VALUE, dtype=np.uint8)
    canvas[top:top + nh, left:left + nw] = (rgb if (nw, nh) == (w, h)
                                            else cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR))
    return canvas, Letterbox(size, nw / w, nh / h, left, top)


def to_input(canvas: np.ndarray) -> np.ndarray:
    """A size×size×3 uint8 canvas as the [1, 3, S, S] float32 input in 0..1."""
    return np.ascontiguousarray(canvas.transpose(2, 0, 1)[None], dtype=np.float32) * np.float32(1 / 255)


def cxcywh_to_xyxy(b: np.ndarray) -> np.ndarray:
    """(N, 4) centre-size boxes to corner boxes."""
    half = b[:, 2:4] * 0.5
    return np.concatenate([b[:, 0:2] - half, b[:, 0:2] + half], axis=1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) intersection over union of xyxy boxes ``a`` (N, 4) and ``b`` (M, 4); 0 where the union is empty."""
    ax0, ay0, ax1, ay1 = (a[:, i:i + 1] for i in range(4))
    bx0, by0, bx1, by1 = (b[None, :, i] for i in range(4))
    iw = np.minimum(ax1, bx1) - np.maximum(ax0, bx0)
    ih = np.minimum(ay1, by1) - np.maximum(ay0, by0)
    inter = np.maximum(iw, 0) * np.maximum(ih, 0)
    area_a = np.maximum(ax1 - ax0, 0) * np.maximum(ay1 - ay0, 0)
    area_b = np.maximum(bx1 - bx0, 0) * np.maximum(by1 - by0, 0)
    union = area_a + area_b - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, classes: np.ndarray | None = None
        ) -> np.ndarray:
    """Greedy non-maximum suppression: indices of the kept boxes, highest score first. A box is dropped when
    its IoU with a kept, higher-scored box exceeds ``iou_threshold`` (and, given ``classes`` (N,), only when the
    two have the same class). The pairwise IoUs are computed at once; the greedy pass then walks the kept boxes
    only."""
    order = np.argsort(-scores, kind="stable")
    over = box_iou(boxes[order], boxes[order]) > iou_threshold
    if classes is not None:
        over &= classes[order][:, None] == classes[order][None, :]
    over = np.triu(over, k=1)
    keep = np.ones(len(order), dtype=bool)
    for i in range(len(order)):
        if keep[i]:
            keep &= ~over[i]
    return order[keep]


def decode(pred: np.ndarray, conf: float, iou: float, max_det: int, max_candidates: int = 1000,
           class_nms: bool = False) -> Detections:
    """Threshold and NMS one image's (4 + nc + 32, A) prediction on each anchor's best class score; NMS is
    class-agnostic (FastSAM has one class) unless ``class_nms``, where it compares anchors of the same best
    class only. At most ``max_candidates`` top-scored anchors enter NMS."""
    nc = pred.shape[0] - 4 - N_COEFFS
    scores = pred[4:4 + nc].max(axis=0)
    cand = np.flatnonzero(scores > conf)
    if len(cand) > max_candidates:
        cand = cand[np.argpartition(-scores[cand], max_candidates)[:max_candidates]]
    boxes = cxcywh_to_xyxy(pred[:4, cand].T)
    classes = pred[4:4 + nc, cand].argmax(axis=0) if class_nms and nc > 1 else None
    keep = nms(boxes, scores[cand], iou, classes)[:max_det]
    sel = cand[keep]
    return Detections(boxes[keep].astype(np.float32), scores[sel].astype(np.float32),
                      np.ascontiguousarray(pred[4 + nc:, sel].T, dtype=np.float32))


def box_slices(boxes: np.ndarray, height: int, width: int) -> list[tuple[slice, slice]]:
    """(rows, columns) slices of the pixels whose centres lie inside each (N, 4) xyxy image-space box."""
    lim = np.array([width, height, width, height])
    px = np.clip(np.ceil(boxes - 0.5), 0, lim).astype(np.int64)
    return [(slice(y0, max(y0, y1)), slice(x0, max(x0, x1))) for x0, y0, x1, y1 in px]


def instance_masks(coeffs: np.ndarray, protos: np.ndarray, boxes_img: np.ndarray, lb: Letterbox,
                   height: int, width: int, threshold: float = 0.5,
                   guide: ImageGuide | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N, height, width) bool masks: sigmoid(coeffs @ protos) > threshold inside each image-space box
    ``boxes_img`` (N, 4) xyxy, False outside; and (N,) bool, whether each mask has a pixel. The prototype logits
    are sampled bilinearly at each image pixel's place in the letterboxed input, which removes the padding and
    resizes in one step, and only around the box; without ``guide`` the sigmoid is applied by comparing logits
    with logit(threshold), with it the probabilities are first guided-filtered by the image (``ImageGuide``,
    over the box grown by the filter's margin so that the box's pixels are exact)."""
    n = len(coeffs)
    masks = np.zeros((n, height, width), dtype=bool)
    filled = np.zeros(n, dtype=bool)
    if n == 0:
        return masks, filled
    c, mh, mw = protos.shape
    logits = (coeffs @ protos.reshape(c, -1)).reshape(n, mh, mw)
    cut = np.float32(np.log(threshold / (1 - threshold)))
    fx, fy = mw / lb.size, mh / lb.size
    grow = guide.margin if guide is not None else 0
    for i, (rows, cols) in enumerate(box_slices(boxes_img, height, width)):
        if rows.start == rows.stop or cols.start == cols.stop:
            continue
        y0, y1 = max(rows.start - grow, 0), min(rows.stop + grow, height)
        x0, x1 = max(cols.start - grow, 0), min(cols.stop + grow, width)
        warp = np.array([[lb.sx * fx, 0.0, (lb.left + (x0 + 0.5) * lb.sx) * fx - 0.5],
                         [0.0, lb.sy * fy, (lb.top + (y0 + 0.5) * lb.sy) * fy - 0.5]])
        crop = cv2.warpAffine(logits[i], warp, (x1 - x0, y1 - y0),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        if guide is None:
            inside = crop > cut
        else:
            p = np.float32(1.0) / (np.float32(1.0) + np.exp(-np.clip(crop, -30.0, 30.0)))
            q = guide.filter(p, slice(y0, y1), slice(x0, x1))
            inside = q[rows.start - y0:rows.stop - y0, cols.start - x0:cols.stop - x0] > threshold
        masks[i, rows, cols] = inside
        filled[i] = inside.any()
    return masks, filled


def postprocess(pred: np.ndarray, protos: np.ndarray, lb: Letterbox, height: int, width: int, conf: float,
                iou: float, max_det: int, class_nms: bool = False, guide: ImageGuide | None = None) -> Instances:
    """One image's raw outputs, (4 + nc + 32, A) and (32, S/4, S/4), to instances in image coordinates (masks
    refined by ``guide``, the image's, when given); those whose mask is empty (no pixel above the threshold
    inside the box, or a box outside the image) are left out."""
    det = decode(pred, conf, iou, max_det, class_nms=class_nms)
    boxes = lb.to_image(det.boxes)
    boxes = np.clip(boxes, 0, np.array([width, height, width, height], dtype=np.float32))
    masks, filled = instance_masks(det.coeffs, protos, boxes, lb, height, width, guide=guide)
    if filled.all():
        return Instances(boxes, det.scores, masks)
    return Instances(boxes[filled], det.scores[filled], masks[filled])


class FastSAM:
    """A YOLOv8-seg-layout ONNX model (FastSAM-s/x exports, or the bundled mask model) on onnxruntime.

    ``conf`` is the score threshold, ``iou`` the NMS overlap threshold, ``max_det`` the most instances kept;
    ``size`` is the input size used only when the model's input size is dynamic; ``class_nms`` makes NMS
    compare boxes of the same class only (for a multi-class YOLOv8-seg export; FastSAM has one class);
    ``refine`` guided-filters each mask by the image (``segmentation.refine``; about 1 ms a mask at 320x240)."""

    def __init__(self, path: str | Path, threads: int | None = None, device: str = "auto", conf: float = 0.4,
                 iou: float = 0.9, max_det: int = 100, size: int = DEFAULT_SIZE, class_nms: bool = False,
                 refine: bool = True) -> None:
        self.path = Path(path)
        self.session = open_session(path, "FastSAM", EXPECTED, threads, device)
        self.size, self._pred_name, self._proto_name = self._check_layout(size)
        self.input_name = self.session.get_inputs()[0].name
        self.conf, self.iou, self.max_det, self.class_nms, self.refine = conf, iou, max_det, class_nms, refine

    def _fail(self, problem: str) -> InputError:
        return InputError(f"{self.path}: not a FastSAM (YOLOv8-seg layout) model: {problem}; expected {EXPECTED}")

    def _check_layout(self, size: int) -> tuple[int, str, str]:
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if len(ins) != 1:
            raise self._fail(f"it has {len(ins)} inputs")
        shape = dims(ins[0].shape)
        if len(shape) != 4 or shape[1] not in (3, None) or (None not in shape[2:] and shape[2] != shape[3]):
            raise self._fail(f"input {ins[0].name!r} has shape {ins[0].shape}")
        s = shape[2] or shape[3] or size
        if s % (2 * PROTO_STRIDE):
            raise self._fail(f"input size {s} is not a multiple of {2 * PROTO_STRIDE}")
        ranks = sorted((len(o.shape), o.name, dims(o.shape)) for o in outs)
        if [r[0] for r in ranks] != [3, 4]:
            raise self._fail(f"its outputs have shapes {[o.shape for o in outs]}")
        (_, pred_name, pred), (_, proto_name, proto) = ranks
        if pred[1] is not None and pred[1] < 4 + 1 + N_COEFFS:
            raise self._fail(f"output {pred_name!r} has {pred[1]} channels, fewer than 4 + 1 + {N_COEFFS}")
        if proto[1] not in (N_COEFFS, None) or any(d not in (None, s // PROTO_STRIDE) for d in proto[2:]):
            raise self._fail(f"output {proto_name!r} has shape {proto}")
        return s, pred_name, proto_name

    def __call__(self, rgb: np.ndarray) -> Instances:
        """Instances in an H×W×3 uint8 RGB image."""
        canvas, lb = letterbox(rgb, self.size)
        pred, protos = self.session.run([self._pred_name, self._proto_name], {self.input_name: to_input(canvas)})
        if pred.ndim != 3 or pred.shape[1] < 4 + 1 + N_COEFFS or protos.shape[1:] != (
                N_COEFFS, self.size // PROTO_STRIDE, self.size // PROTO_STRIDE):
            raise self._fail(f"it returned shapes {pred.shape} and {protos.shape}")
        return postprocess(pred[0], protos[0], lb, rgb.shape[0], rgb.shape[1], self.conf, self.iou, self.max_det,
                           self.class_nms, ImageGuide(rgb) if self.refine else None)
