"""Which segmentation turns a frame into weed pixels (``camera.segmentation``), and the camera
wrapper that applies it at capture.

``labels`` (the simulator's frames, WeedMap ground truth): weed is the red class, read when the
frame is folded into the map. ``exg`` and ``onnx`` (real RGB): the frame is segmented as it is
captured, off the event loop, and carries its weed mask (``Frame.weed_mask``).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from agent.camera.frame import Camera, Frame, FrameError
from agent.camera.segmentation import weed_mask as label_weed_mask
from agent.config import CameraConfig


class Segmenter(Protocol):
    def weed_mask(self, image: np.ndarray, gsd_m: float) -> np.ndarray:
        """``H × W`` bool: the weed pixels of an ``H × W × 3`` uint8 RGB image of ground sample
        distance ``gsd_m`` (metres per pixel)."""
        ...


@dataclass(frozen=True)
class LabelSegmenter:
    """WeedMap's colour classes: weed is red."""

    def weed_mask(self, image: np.ndarray, gsd_m: float) -> np.ndarray:
        return label_weed_mask(image)


def make_segmenter(camera: CameraConfig) -> Segmenter:
    """The segmenter ``camera.segmentation`` names (``SegmentationModelError`` for an ONNX model
    that cannot be loaded)."""
    if camera.segmentation == "exg":
        from agent.camera.exg import ExgSegmenter

        return ExgSegmenter(camera.exg.row_spacing_m, camera.exg.min_row_cover)
    if camera.segmentation == "onnx":
        from agent.camera.onnx_seg import OnnxSegmenter

        o = camera.onnx
        assert o is not None
        return OnnxSegmenter(
            o.model,
            input_name=o.input_name,
            output_name=o.output_name,
            weed_class=o.weed_class,
            threshold=o.threshold,
            mean_rgb=o.mean_rgb,
            std_rgb=o.std_rgb,
        )
    return LabelSegmenter()


def frame_gsd_m(frame: Frame) -> float:
    """The frame's ground sample distance: its footprint's side over its pixels across."""
    return float(frame.footprint.side_m) / float(max(frame.image.shape[:2]))


def segment(frame: Frame, segmenter: Segmenter) -> Frame:
    """``frame`` with its weed mask."""
    mask = np.asarray(segmenter.weed_mask(frame.image, frame_gsd_m(frame)), dtype=bool)
    if mask.shape != frame.image.shape[:2]:
        raise FrameError(f"the segmentation gave a mask of shape {mask.shape} for a frame of {frame.image.shape[:2]}")
    return replace(frame, weed_mask=mask)


class SegmentedCamera:
    """``camera``'s frames, each segmented by ``segmenter`` in a worker thread as it is captured."""

    def __init__(self, camera: Camera, segmenter: Segmenter) -> None:
        self.camera = camera
        self.segmenter = segmenter

    async def capture(self) -> Frame:
        frame = await self.camera.capture()
        return await asyncio.to_thread(segment, frame, self.segmenter)

    async def ready(self) -> None:
        await self.camera.ready()

    def close(self) -> None:
        self.camera.close()
