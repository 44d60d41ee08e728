"""A SegFormer's ONNX graph with its decode head folded: the same function, computed in a cheaper order.

The Hugging Face SegFormer head projects each encoder stage i to D channels (``x_i W_i + b_i``), upsamples
the four projections bilinearly to the first stage's size, concatenates them (4D channels) and mixes them by
a 1x1 convolution ``F`` (D out; its batch norm folded in by the exporter) before the ReLU and the classifier.
Each step is linear and bilinear upsampling keeps constants (its weights sum to 1), so with ``F_i`` the
columns of ``F`` that read stage i,

    F [up(x_0 W_0 + b_0), ..., up(x_3 W_3 + b_3)] + c = sum_i up(x_i (W_i F_i^T) + b_i F_i^T) + c:

each projection takes ``W_i F_i^T`` and ``b_i F_i^T`` (the last also ``c``), and the concatenation and the
convolution become one ``Sum``. The convolution, the most costly step of the bundled model (4D x D
multiply-adds at every pixel of the first stage's size), is gone; an upsampling whose input already has the
output's size (the first stage's, where shapes are static) is an identity, and is dropped. Written from the
head's definition in ``transformers`` (``SegformerDecodeHead``); the graph is matched by its structure, not
by node names, and the bundled model's logits move by at most 1e-5 (``python -m
segmentation.training.fold_head IN OUT`` prints it).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import onnx
from google.protobuf.message import DecodeError
from onnx import numpy_helper


class NoDecodeHead(ValueError):
    """The graph holds no SegFormer decode head that can be folded (what was missing is the message)."""


def fold_decode_head(model: onnx.ModelProto) -> int:
    """Fold ``model``'s SegFormer decode head in place (module docstring); returns the number of nodes
    removed. Raises ``NoDecodeHead`` if the graph has no concatenation of upsampled projections feeding a
    1x1 convolution."""
    g = model.graph
    before = len(g.node)
    producer = {out: node for node in g.node for out in node.output}
    weights = {init.name: init for init in g.initializer}
    concat, fuse = _head(g, producer, weights)
    mix = _constant(fuse.input[1], producer, weights)[:, :, 0, 0]
    bias = _constant(fuse.input[2], producer, weights) if len(fuse.input) > 2 else np.zeros(len(mix))
    width = mix.shape[1] // len(concat.input)
    if mix.shape[1] != width * len(concat.input) or mix.shape[0] != width:
        raise NoDecodeHead(f"the 1x1 convolution maps {mix.shape[1]} channels to {mix.shape[0]}, not "
                           f"{len(concat.input)} x D to D")
    for i, upsampled in enumerate(concat.input):
        matmul, add = _projection(upsampled, producer, weights)
        f_i = mix[:, i * width:(i + 1) * width]
        w = _constant(matmul.input[1], producer, weights) @ f_i.T
        b_at, b_i = next((k, c) for k, c in enumerate(_constant(n, producer, weights) for n in add.input)
                         if c is not None)
        b = f_i @ b_i + (bias if i == len(concat.input) - 1 else 0.0)
        for node, k, value in ((matmul, 1, w), (add, b_at, b)):  # new initializers: the old may be shared
            name = f"{node.name or node.output[0]}/folded"
            g.initializer.append(numpy_helper.from_array(value.astype(np.float32), name))
            node.input[k] = name
    total = onnx.helper.make_node("Sum", list(concat.input), list(fuse.output), name=f"{fuse.name}/folded")
    nodes = list(g.node)
    nodes[nodes.index(concat)] = total
    nodes.remove(fuse)
    _replace_nodes(g, nodes)
    _drop_identity_resizes(model)
    _prune(model)
    return before - len(g.node)


def _head(g: onnx.GraphProto, producer: dict, weights: dict) -> tuple[onnx.NodeProto, onnx.NodeProto]:
    """The (Concat, Conv) pair of the head: a 1x1, ungrouped convolution with constant weights reading a
    channel concatenation of upsampled tensors."""
    for node in g.node:
        if (node.op_type != "Conv" or _constant(node.input[1], producer, weights) is None
                or node.input[0] not in producer):
            continue
        concat = producer[node.input[0]]
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        if (concat.op_type == "Concat" and onnx.helper.get_attribute_value(concat.attribute[0]) == 1
                and list(attrs.get("kernel_shape", [1, 1])) == [1, 1] and attrs.get("group", 1) == 1
                and len(concat.input) > 1 and all(producer.get(i) is not None and producer[i].op_type == "Resize"
                                                  for i in concat.input)):
            return concat, node
    raise NoDecodeHead("no 1x1 convolution reads a concatenation of upsampled tensors")


def _projection(upsampled: str, producer: dict, weights: dict) -> tuple[onnx.NodeProto, onnx.NodeProto]:
    """The (MatMul, Add) of the stage projection that ``upsampled`` (a Resize output) upsamples:
    Resize <- Reshape <- Transpose <- Add(MatMul(x, weight), bias), weight and bias constant."""
    node = producer[upsampled]
    for op in ("Reshape", "Transpose", "Add"):
        node = producer.get(node.input[0])
        if node is None or node.op_type != op:
            raise NoDecodeHead(f"the upsampled {upsampled!r} is not a stage's projection (no {op} before it)")
    add = node
    matmul = next((producer[i] for i in add.input if i in producer and producer[i].op_type == "MatMul"), None)
    if (matmul is None or _constant(matmul.input[1], producer, weights) is None
            or not any(_constant(i, producer, weights) is not None for i in add.input)):
        raise NoDecodeHead(f"the upsampled {upsampled!r} is not an affine projection by constant weights")
    return matmul, add


def _constant(name: str, producer: dict, weights: dict) -> np.ndarray | None:
    """The value of ``name`` (float64) if it is constant: an initializer, a Constant node's output, or an
    Identity of one (the exporter shares equal initializers that way); None otherwise."""
    while name not in weights and name in producer and producer[name].op_type == "Identity":
        name = producer[name].input[0]
    if name in weights:
        return numpy_helper.to_array(weights[name]).astype(np.float64)
    node = producer.get(name)
    if node is not None and node.op_type == "Constant" and node.attribute[0].name == "value":
        return numpy_helper.to_array(node.attribute[0].t).astype(np.float64)
    return None


def _drop_identity_resizes(model: onnx.ModelProto) -> None:
    """Bypass each Resize whose input and output have the same static shape."""
    g = model.graph
    inferred = onnx.shape_inference.infer_shapes(model, data_prop=True).graph.value_info
    shape = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim] for v in inferred}
    for node in [n for n in g.node if n.op_type == "Resize"]:
        s = shape.get(node.input[0])
        if s and all(s) and s == shape.get(node.output[0]):
            for other in g.node:
                for k, name in enumerate(other.input):
                    if name == node.output[0]:
                        other.input[k] = node.input[0]
            g.node.remove(node)


def _prune(model: onnx.ModelProto) -> None:
    """Remove the nodes and initializers that no graph output depends on."""
    g = model.graph
    needed = {o.name for o in g.output}
    alive = []
    for node in reversed(list(g.node)):
        if any(o in needed for o in node.output):
            alive.append(node)
            needed.update(node.input)
    _replace_nodes(g, alive[::-1])
    kept = [init for init in g.initializer if init.name in needed]
    del g.initializer[:]
    g.initializer.extend(kept)


def _replace_nodes(g: onnx.GraphProto, nodes: list[onnx.NodeProto]) -> None:
    del g.node[:]
    g.node.extend(nodes)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path, help="a SegFormer-layout ONNX file")
    ap.add_argument("out", type=Path, help="where to write the folded model")
    args = ap.parse_args(argv)
    try:
        model = onnx.load(str(args.source))
        removed = fold_decode_head(model)
    except (OSError, DecodeError, NoDecodeHead) as e:
        print(f"error: {args.source}: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    onnx.checker.check_model(model)
    onnx.save(model, str(args.out))
    print(f"wrote {args.out}: {removed} nodes fewer, max |folded - original| logit = "
          f"{max_difference(args.source, args.out):.2e} on a random input")


def max_difference(a: Path, b: Path, seed: int = 0) -> float:
    """The largest difference between two SegFormer-layout models' logits on one random input (dynamic sizes
    at 240x320)."""
    import onnxruntime as ort

    runs = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (a, b)]
    shape = [d if isinstance(d, int) and d > 0 else s for d, s in zip(runs[0].get_inputs()[0].shape, (1, 3, 240, 320))]
    x = np.random.default_rng(seed).normal(size=shape).astype(np.float32)
    name = runs[0].get_inputs()[0].name
    ya, yb = (r.run(None, {name: x})[0] for r in runs)
    return float(np.abs(ya - yb).max())


if __name__ == "__main__":
    main()
