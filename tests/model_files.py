"""For tests: small ONNX model files with the runtime's layouts and chosen outputs (built with onnx.helper), and
hand-built YOLOv8-seg outputs with known instances."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from segmentation.fastsam import Letterbox, letterbox

S = 64  # model input size of the hand-built outputs; prototypes are S/4 = 16 square


def save_model(path: Path, nodes: list, inputs: list, outputs: list) -> Path:
    graph = helper.make_graph(nodes, "test", inputs, outputs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=9)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def constant_fastsam(path: Path, pred: np.ndarray, protos: np.ndarray) -> Path:
    """A YOLOv8-seg-layout ONNX model that ignores its input and returns the given outputs."""
    nodes = [helper.make_node("Constant", [], [name], value=numpy_helper.from_array(arr[None], name))
             for name, arr in (("output0", pred), ("output1", protos))]
    return save_model(path, nodes, [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, S, S])],
                      [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, *pred.shape]),
                       helper.make_tensor_value_info("output1", TensorProto.FLOAT, [1, *protos.shape])])


def pooling_segformer(path: Path, weights: np.ndarray, names: list[str] | None = None) -> Path:
    """A SegFormer-layout ONNX model: 4×4 average pooling, then a 1×1 convolution with ``weights`` (K, 3)."""
    w = numpy_helper.from_array(weights.astype(np.float32)[:, :, None, None], "w")
    nodes = [helper.make_node("AveragePool", ["pixel_values"], ["pooled"], kernel_shape=[4, 4], strides=[4, 4]),
             helper.make_node("Conv", ["pooled", "w"], ["logits"])]
    graph = helper.make_graph(
        nodes, "segformer", [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, len(weights), "h4", "w4"])], [w])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=9)
    if names is not None:
        model.metadata_props.append(onnx.StringStringEntryProto(key="class_names", value=json.dumps(names)))
    onnx.save(model, str(path))
    return path


def rect(h: int, w: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((h, w), dtype=bool)
    m[y0:y1, x0:x1] = True
    return m


def hand_built(image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, Letterbox, list[dict]]:
    """Outputs (4 + 1 + 32, A) and (32, 16, 16) for an image of ``image_hw`` letterboxed into S×S, with two
    instances (their boxes and masks in image pixels), a lower-scored duplicate of the first, an anchor below the
    score threshold and empty anchors. Each instance's prototype is +8 on a rectangle of prototype pixels that
    is larger than its box, -8 elsewhere, so its mask is exactly its box."""
    h, w = image_hw
    _, lb = letterbox(np.zeros((h, w, 3), np.uint8), S)
    assert lb.sx == lb.sy
    r = lb.sx
    # boxes in image pixels, on prototype-pixel boundaries (one prototype pixel is 4 / r image pixels)
    p = 4 / r
    assert min(h, w) * r / 4 >= 8  # the image spans at least 8×8 prototype pixels
    truth = [{"box": (1 * p, 1 * p, 4 * p, 5 * p), "score": 0.9, "proto": (0, 0, 6, 7)},
             {"box": (5 * p, 2 * p, 7 * p, 7 * p), "score": 0.8, "proto": (4, 1, 8, 8)}]
    a = 12
    pred = np.zeros((4 + 1 + 32, a), np.float32)
    protos = np.full((32, S // 4, S // 4), -8.0, np.float32)
    anchors = [(0, 0), (1, 1), (2, 0)]  # (anchor, instance): 2 duplicates instance 0 with a lower score
    for i, t in enumerate(truth):
        x0, y0, x1, y1 = t["proto"]
        ox, oy = lb.left / 4, lb.top / 4
        protos[i, int(y0 + oy):int(y1 + oy), int(x0 + ox):int(x1 + ox)] = 8.0
    for anchor, inst in anchors:
        x0, y0, x1, y1 = truth[inst]["box"]
        bx = np.array([x0 * r + lb.left, y0 * r + lb.top, x1 * r + lb.left, y1 * r + lb.top])
        if anchor == 2:
            bx = bx + np.array([1.0, 0.0, 1.0, 0.0])  # nearly the same box
        pred[:4, anchor] = [(bx[0] + bx[2]) / 2, (bx[1] + bx[3]) / 2, bx[2] - bx[0], bx[3] - bx[1]]
        pred[4, anchor] = truth[inst]["score"] if anchor < 2 else 0.7
        pred[5 + inst, anchor] = 1.0
    pred[:4, 3] = [S / 2, S / 2, 10, 10]
    pred[4, 3] = 0.2  # below the threshold
    for t in truth:
        x0, y0, x1, y1 = (round(v) for v in t["box"])
        t["mask"] = rect(h, w, x0, y0, x1, y1)
    return pred, protos, lb, truth
