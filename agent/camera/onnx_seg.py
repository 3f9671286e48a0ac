"""Weeds in a real RGB frame by a segmentation network in ONNX, run with onnxruntime on the CPU.

The model takes one image, ``1 × 3 × H × W`` float32 (NCHW), RGB scaled to [0, 1] then
normalised per channel by ``mean_rgb`` and ``std_rgb``; a model with fixed H and W gets the frame
resized to them (bilinear), a model with free ones the frame as it is. Its output is either
``1 × C × H × W`` class scores (C ≥ 2: weed where ``weed_class`` scores highest) or
``1 × 1 × H × W`` (or ``1 × H × W``) weed probability (weed above ``threshold``); the mask is
resized back to the frame (nearest).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.camera.frame import FrameError
from agent.extras import require


class SegmentationModelError(ValueError):
    """A model file that cannot be loaded or does not fit the settings; the message says why."""


@dataclass
class OnnxSegmenter:
    model_path: Path
    input_name: str | None = None
    output_name: str | None = None
    weed_class: int = 1
    threshold: float = 0.5
    mean_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    _session: Any = field(default=None, init=False, repr=False)
    _input_hw: tuple[int | None, int | None] = field(default=(None, None), init=False, repr=False)

    def __post_init__(self) -> None:
        require("onnxruntime", "an ONNX segmentation model")
        import onnxruntime as ort

        path = Path(self.model_path)
        if not path.is_file():
            raise SegmentationModelError(f"no ONNX model file at {path}")
        try:
            options = ort.SessionOptions()
            options.intra_op_num_threads = 1  # the map's compute keeps the cores
            self._session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for a bad file
            raise SegmentationModelError(f"{path} is not an ONNX model onnxruntime can run: {exc}") from None
        inputs = {i.name: i for i in self._session.get_inputs()}
        outputs = [o.name for o in self._session.get_outputs()]
        if self.input_name is None:
            self.input_name = next(iter(inputs))
        if self.input_name not in inputs:
            raise SegmentationModelError(f"{path} has no input {self.input_name!r}; its inputs: {', '.join(inputs)}")
        if self.output_name is None:
            self.output_name = outputs[0]
        if self.output_name not in outputs:
            raise SegmentationModelError(
                f"{path} has no output {self.output_name!r}; its outputs: {', '.join(outputs)}"
            )
        shape = inputs[self.input_name].shape
        if len(shape) != 4 or shape[1] not in (3, "3"):
            raise SegmentationModelError(f"{path}: expected an input of shape 1 x 3 x H x W (NCHW), got {shape}")
        self._input_hw = tuple(int(v) if isinstance(v, int) else None for v in shape[2:4])  # type: ignore[assignment]

    def weed_mask(self, image: np.ndarray, gsd_m: float | None = None) -> np.ndarray:
        """``H × W`` bool weed mask of an RGB uint8 image (``gsd_m`` is not used: the model's own)."""
        import cv2

        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise FrameError(f"expected an H x W x 3 uint8 RGB image, got {image.shape} {image.dtype}")
        h, w = image.shape[:2]
        want_h, want_w = self._input_hw
        x = image
        if (want_h is not None and want_h != h) or (want_w is not None and want_w != w):
            x = cv2.resize(image, (want_w or w, want_h or h), interpolation=cv2.INTER_LINEAR)
        mean = np.asarray(self.mean_rgb, dtype=np.float32)
        std = np.asarray(self.std_rgb, dtype=np.float32)
        x = (x.astype(np.float32) / np.float32(255.0) - mean) / std
        tensor = np.ascontiguousarray(x.transpose(2, 0, 1)[None])
        (out,) = self._session.run([self.output_name], {self.input_name: tensor})
        out = np.asarray(out)
        if out.ndim == 4 and out.shape[0] == 1:
            scores = out[0]
        elif out.ndim == 3 and out.shape[0] == 1:
            scores = out
        else:
            raise SegmentationModelError(f"expected an output of 1 x C x H x W or 1 x H x W, got {out.shape}")
        if scores.shape[0] == 1:
            mask = scores[0] > self.threshold
        elif 0 <= self.weed_class < scores.shape[0]:
            mask = np.argmax(scores, axis=0) == self.weed_class
        else:
            raise SegmentationModelError(
                f"weed_class {self.weed_class} is not one of the model's {scores.shape[0]} classes"
            )
        if mask.shape != (h, w):
            mask = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        return mask
