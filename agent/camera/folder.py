"""``camera.kind: folder``: frames that another process (a camera's own software, a trigger
script) writes into a directory.

At each capture the folder is watched for an image file (``.jpg``, ``.jpeg``, ``.png``, ``.tif``,
``.tiff``) not used before and taken at or after the capture began: its EXIF exposure time
where the file gives one with its time zone, else its modification time. A file still growing
(its size changed since the last look) is left for the next look, so half-written files are
never read. The frame is posed by the telemetry interpolated to that time, with the file's
GPS fix (EXIF or XMP, where present) for the position and its XMP attitude (DJI's, where
present) for the attitude: a frame tilted beyond ``camera.max_tilt_deg`` is skipped. A file
that cannot be read yet (cut short) is looked at again at the next look. No such file within
``timeout_s`` is a ``FrameError``: the loop journals the gap and flies on.
"""

from __future__ import annotations

import asyncio
import os
from dataclasses import dataclass
from pathlib import Path

from agent.camera.exif import ImageTooLargeError, read_image_file
from agent.camera.frame import Frame, FrameError
from agent.camera.placing import FramePlacer

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclass(frozen=True)
class _Seen:
    size: int
    mtime_s: float


class FolderCamera:
    """``slack_s``: how long before the capture began an image may have been taken and still
    count as its frame (clocks of the camera and the companion computer apart by that much)."""

    def __init__(
        self,
        folder: Path,
        placer: FramePlacer,
        *,
        timeout_s: float = 5.0,
        poll_s: float = 0.05,
        slack_s: float = 0.2,
    ) -> None:
        self.folder = Path(folder)
        self.placer = placer
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self.slack_s = slack_s
        self._used: set[str] = set()
        self._sizes: dict[str, _Seen] = {}
        self.frames_captured = 0
        self.gaps = 0

    def _scan(self) -> list[tuple[float, str]]:
        """The image files whose size has settled: (modification time, name), oldest first."""
        try:
            entries = list(os.scandir(self.folder))
        except FileNotFoundError:
            raise FrameError(f"the camera folder {self.folder} does not exist") from None
        except NotADirectoryError:
            raise FrameError(f"the camera folder {self.folder} is not a directory") from None
        ready = []
        for e in entries:
            if e.name in self._used or not e.name.lower().endswith(IMAGE_SUFFIXES) or not e.is_file():
                continue
            st = e.stat()
            seen = _Seen(st.st_size, st.st_mtime)
            if self._sizes.get(e.name) == seen and st.st_size > 0:
                ready.append((st.st_mtime, e.name))
            self._sizes[e.name] = seen
        return sorted(ready)

    async def ready(self) -> None:
        """``FrameError`` unless the folder is there to be watched."""
        await asyncio.to_thread(self._scan)

    def close(self) -> None:
        """Nothing to let go of: the folder is only read."""

    async def capture(self) -> Frame:
        began = await self.placer.sample()
        try:
            async with asyncio.timeout(self.timeout_s):
                while True:
                    for mtime_s, name in await asyncio.to_thread(self._scan):
                        if mtime_s < began - self.slack_s:
                            self._used.add(name)  # taken before this capture: never a frame of it
                            continue
                        frame = await self._frame(self.folder / name, mtime_s, began)
                        if frame is not None:
                            self.frames_captured += 1
                            return frame
                    await asyncio.sleep(self.poll_s)
                    await self.placer.sample()
        except TimeoutError:
            self.gaps += 1
            raise FrameError(
                f"no new image in {self.folder} within {self.timeout_s:g} s of the capture: "
                "the camera is missing or stalled"
            ) from None

    async def _frame(self, path: Path, mtime_s: float, began: float) -> Frame | None:
        self._used.add(path.name)
        try:
            image = await asyncio.to_thread(read_image_file, path)
        except ImageTooLargeError as exc:  # never a frame, however long one waits: this capture's gap
            self.gaps += 1
            raise FrameError(f"{exc} (the file is left out)") from None
        except FrameError:  # cut short: still being written after a pause; looked at again next time
            self._used.discard(path.name)
            self._sizes.pop(path.name, None)
            return None
        exposed = image.exposure_wall_s if image.exposure_wall_s is not None else mtime_s
        if exposed < began - self.slack_s:
            return None
        await self.placer.sample()  # telemetry after the exposure too, to interpolate between
        return self.placer.place(
            image.image, exposed, lat_deg=image.lat_deg, lon_deg=image.lon_deg, attitude_deg=image.attitude_deg
        )
