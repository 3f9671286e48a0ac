"""Tiny segmentation models for the ONNX tests, built with onnx's helpers and saved to disk.

``red_over_green``: a 1 x 1 convolution scoring class 0 by G and class 1 by R, so the argmax is
class 1 (weed) exactly where R > G; free H and W. ``red_probability``: sigmoid(20·(R − G)), one
channel, fixed 64 x 64 input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def _save(graph: onnx.GraphProto, path: Path) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def red_over_green(path: Path) -> Path:
    w = np.zeros((2, 3, 1, 1), dtype=np.float32)
    w[0, 1] = 1.0  # class 0 (not weed): G
    w[1, 0] = 1.0  # class 1 (weed): R
    graph = helper.make_graph(
        [helper.make_node("Conv", ["image", "w"], ["scores"])],
        "red_over_green",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 2, "h", "w"])],
        initializer=[numpy_helper.from_array(w, "w")],
    )
    return _save(graph, path)


def red_probability(path: Path, side_px: int = 64) -> Path:
    w = np.zeros((1, 3, 1, 1), dtype=np.float32)
    w[0, 0], w[0, 1] = 20.0, -20.0
    graph = helper.make_graph(
        [helper.make_node("Conv", ["rgb", "w"], ["logit"]), helper.make_node("Sigmoid", ["logit"], ["prob"])],
        "red_probability",
        [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [1, 3, side_px, side_px])],
        [helper.make_tensor_value_info("prob", TensorProto.FLOAT, [1, 1, side_px, side_px])],
        initializer=[numpy_helper.from_array(w, "w")],
    )
    return _save(graph, path)
