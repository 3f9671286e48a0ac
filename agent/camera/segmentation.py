"""Segmentation of a frame into weed fraction, and the observations the GP takes from it.

For label frames (the simulator, WeedMap ground truth) weed is the red class; a real frame
carries the weed mask its segmentation gave (``agent.camera.segmenters``). The observation
model is the paper's one sample per frame — the weed fraction of the whole frame at the footprint
centre — or, with ``cells_per_side = k``, one sample per cell of a ``k × k`` split of the frame.
"""

from __future__ import annotations

import math

import numpy as np

from agent.camera.frame import Frame, FrameError


def _validate_image(image: object) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise FrameError(f"expected the frame image to be a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise FrameError(f"expected an H x W x 3 RGB image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise FrameError(f"expected a uint8 image, got dtype {image.dtype}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise FrameError(f"expected a non-empty image, got shape {image.shape}")
    return image


def validate_frame(frame: Frame) -> None:
    """Raise ``FrameError`` unless ``frame`` holds a non-empty H×W×3 uint8 image and a usable footprint."""
    if not isinstance(frame, Frame):
        raise FrameError(f"expected a Frame, got {type(frame).__name__}")
    _validate_image(frame.image)
    fp = frame.footprint
    side = float(fp.side_m)
    if not math.isfinite(side) or side <= 0.0:
        raise FrameError(f"expected a finite footprint side_m > 0, got {fp.side_m!r}")
    if not (math.isfinite(float(fp.center_x_m)) and math.isfinite(float(fp.center_y_m))):
        raise FrameError(f"expected a finite footprint centre, got {fp.center_m}")
    if fp.alt_m is not None and not (math.isfinite(float(fp.alt_m)) and fp.alt_m > 0.0):
        raise FrameError(f"expected the footprint's alt_m to be None or finite and > 0, got {fp.alt_m!r}")
    mask = frame.weed_mask
    if mask is not None and (
        not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != frame.image.shape[:2]
    ):
        got = f"{mask.shape} {mask.dtype}" if isinstance(mask, np.ndarray) else type(mask).__name__
        raise FrameError(f"expected the weed mask to be bool of the image's shape {frame.image.shape[:2]}, got {got}")


def weed_mask(image: np.ndarray) -> np.ndarray:
    """``H × W`` bool: pixels of the red class (R ≥ 128, G < 128, B < 128) of an RGB uint8 image."""
    img = _validate_image(image)
    # bit 7 of R set and of G and B clear: R >= 128, G < 128, B < 128 (two passes fewer)
    return (img[..., 0] & ~(img[..., 1] | img[..., 2])) >= 128


def frame_weed_mask(frame: Frame) -> np.ndarray:
    """``H × W`` bool: the frame's weed pixels (its segmentation, else the red label class)."""
    validate_frame(frame)
    return weed_mask(frame.image) if frame.weed_mask is None else frame.weed_mask


def observations(frame: Frame, cells_per_side: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Weed-fraction samples from one frame.

    Returns ``(xy_m, fraction)``: ``(k·k, 2)`` sample positions in field metres and ``(k·k,)``
    weed fractions in [0, 1], for ``k = cells_per_side``. ``k = 1`` is the paper's model: one
    sample, the whole frame's weed fraction at the footprint centre. ``k > 1`` splits the frame
    into ``k × k`` cells of (nearly) equal pixel counts; each sample sits at its cell's centre.
    Cells are ordered as the image is: north row first, west to east within a row.
    Raises ``FrameError`` for a bad frame and ``ValueError`` for ``k`` < 1 or beyond the frame side.
    """
    validate_frame(frame)
    k = cells_per_side
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"expected cells_per_side to be an integer, got {k!r}")
    h_px, w_px = frame.image.shape[:2]
    if k < 1 or k > min(h_px, w_px):
        raise ValueError(f"expected cells_per_side in [1, {min(h_px, w_px)}] for a {h_px} x {w_px} frame, got {k}")
    mask = frame_weed_mask(frame)
    row_edges = np.round(np.linspace(0, h_px, k + 1)).astype(np.int64)
    col_edges = np.round(np.linspace(0, w_px, k + 1)).astype(np.int64)
    if k == 1:  # the paper's model: one count over the whole frame
        counts = np.array([[np.count_nonzero(mask)]])
    else:
        counts = np.add.reduceat(np.add.reduceat(mask.astype(np.int64), row_edges[:-1], axis=0),
                                 col_edges[:-1], axis=1)  # fmt: skip
    areas = np.diff(row_edges)[:, None] * np.diff(col_edges)[None, :]
    fraction = (counts / areas).ravel()

    u = (col_edges[:-1] + col_edges[1:]) / 2.0
    v = (row_edges[:-1] + row_edges[1:]) / 2.0
    if frame.footprint.corners_m is not None:  # a georeferenced frame: the cells' centres on the ground
        from agent.camera.georef import apply_homography, image_to_ground

        gu, gv = np.meshgrid(u, v)
        h = image_to_ground(frame.footprint.corners_m, w_px, h_px)
        return apply_homography(h, np.stack([gu.ravel(), gv.ravel()], axis=1)), fraction
    x_min, _, _, y_max = frame.footprint.bounds_m
    side = float(frame.footprint.side_m)
    cx = x_min + u * (side / w_px)  # west to east
    cy = y_max - v * (side / h_px)  # image row 0 is north
    gx, gy = np.meshgrid(cx, cy)
    xy_m = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return xy_m, fraction
