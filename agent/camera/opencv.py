"""``camera.kind: opencv``: a V4L2/USB/CSI camera, a network stream or a GStreamer pipeline
through OpenCV's ``VideoCapture``.

A reader thread takes every frame the device delivers and keeps only the latest (with the wall
time it arrived), so a capture never gets a frame that sat seconds in a driver's or a stream's
buffer: it waits for the first frame to arrive after it began, and the ones before are dropped
(``frames_dropped``). A video file is played at its own frame rate, as a camera would deliver
it. A device that cannot be opened, ends, or delivers nothing within ``timeout_s`` is a
``FrameError``: the loop journals the gap and flies on. A GStreamer pipeline needs an OpenCV
built with GStreamer (the system's, e.g. Debian's python3-opencv); the PyPI wheel has none.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from agent.camera.frame import Frame, FrameError
from agent.camera.placing import FramePlacer


class VideoSource(Protocol):
    """What the reader needs of ``cv2.VideoCapture``."""

    def isOpened(self) -> bool: ...  # noqa: N802 (OpenCV's names)

    def read(self) -> tuple[bool, np.ndarray | None]: ...

    def get(self, prop_id: int) -> float: ...

    def release(self) -> None: ...


def open_video(device: int | str) -> VideoSource:
    """``cv2.VideoCapture`` of a device index, a device path, a file, a URL, or a GStreamer
    pipeline (a string with ``!`` in it)."""
    import cv2

    if isinstance(device, str) and "!" in device:
        return cv2.VideoCapture(device, cv2.CAP_GSTREAMER)
    if isinstance(device, str) and device.isdigit():
        return cv2.VideoCapture(int(device))
    return cv2.VideoCapture(device)


def _is_file(device: int | str) -> bool:
    return isinstance(device, str) and "!" not in device and "://" not in device and Path(device).is_file()


class OpenCVCamera:
    """``open_source`` opens the device (``open_video`` by default) in the reader thread."""

    def __init__(
        self,
        device: int | str,
        placer: FramePlacer,
        *,
        timeout_s: float = 5.0,
        open_source: Callable[[int | str], VideoSource] = open_video,
    ) -> None:
        self.device = device
        self.placer = placer
        self.timeout_s = timeout_s
        self._open = open_source
        self._lock = threading.Lock()
        self._latest: tuple[int, float, np.ndarray] | None = None  # (sequence, arrival wall s, BGR image)
        self._arrived = threading.Condition(self._lock)
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_read = 0
        self.frames_dropped = 0
        self._taken_seq = 0

    def start(self) -> None:
        """Start the reader (the first capture does, if not yet)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._read_loop, name="opencv-camera", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop the reader; a device blocked in a read lets go of it when the read returns."""
        self._stop.set()

    def _read_loop(self) -> None:
        try:
            source = self._open(self.device)
        except Exception as exc:  # OpenCV raises cv2.error and others for a bad device string
            self._fail(f"camera.device {self.device!r} cannot be opened: {exc}")
            return
        if not source.isOpened():
            self._fail(f"camera.device {self.device!r} cannot be opened (no such camera, stream or pipeline)")
            return
        import cv2

        period_s = 0.0
        if _is_file(self.device):
            fps = float(source.get(cv2.CAP_PROP_FPS) or 0.0)
            period_s = 1.0 / fps if fps > 0 else 1.0 / 25.0
        next_s = time.monotonic()
        try:
            while not self._stop.is_set():
                ok, image = source.read()
                if not ok or image is None:
                    self._fail(f"camera.device {self.device!r} delivered no more frames")
                    return
                if period_s:
                    next_s += period_s
                    self._stop.wait(max(0.0, next_s - time.monotonic()))
                with self._arrived:
                    self.frames_read += 1
                    if self._latest is not None and self._latest[0] > self._taken_seq:
                        self.frames_dropped += 1  # never taken: a newer one replaces it
                    self._latest = (self.frames_read, self.placer.clock(), image)
                    self._arrived.notify_all()
        finally:
            source.release()

    def _fail(self, why: str) -> None:
        with self._arrived:
            self._error = why
            self._arrived.notify_all()

    def _wait_newer(self, began: float, deadline: float) -> tuple[int, float, np.ndarray]:
        """Blocks (in a worker thread) for a frame that arrived at or after ``began``."""
        with self._arrived:
            while True:
                latest = self._latest
                if latest is not None and latest[1] >= began:
                    self._taken_seq = latest[0]
                    return latest
                if self._error is not None:
                    raise FrameError(self._error)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                self._arrived.wait(min(left, 0.1))

    def _wait_first(self, deadline: float) -> None:
        with self._arrived:
            while self._latest is None:
                if self._error is not None:
                    raise FrameError(self._error)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise FrameError(f"camera.device {self.device!r} gave no frame within {self.timeout_s:g} s")
                self._arrived.wait(min(left, 0.1))

    async def ready(self) -> None:
        """Open the device and wait for its first frame; ``FrameError`` if it is not there."""
        self.start()
        await asyncio.to_thread(self._wait_first, time.monotonic() + self.timeout_s)

    async def capture(self) -> Frame:
        self.start()
        began = await self.placer.sample()
        try:
            async with asyncio.timeout(self.timeout_s):
                seq, arrived, bgr = await asyncio.to_thread(self._wait_newer, began, time.monotonic() + self.timeout_s)
        except TimeoutError:
            raise FrameError(
                f"camera.device {self.device!r} gave no frame within {self.timeout_s:g} s: the camera stalled"
            ) from None
        await self.placer.sample()
        rgb = np.ascontiguousarray(bgr[..., ::-1]) if bgr.ndim == 3 else np.repeat(bgr[..., None], 3, axis=2)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise FrameError(f"camera.device {self.device!r} gave a frame of shape {bgr.shape}, not colour")
        return self.placer.place(rgb.astype(np.uint8, copy=False), arrived)
