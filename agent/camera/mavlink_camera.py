"""``camera.kind: mavlink``: a camera on the vehicle's MAVLink network (camera protocol v2).

At each capture the agent sends ``MAV_CMD_IMAGE_START_CAPTURE`` (one image, its sequence number
in param 4) to the camera component, waits for its ``COMMAND_ACK``, then for the
``CAMERA_IMAGE_CAPTURED`` that follows: the exposure time (``time_utc``), the camera's GPS fix
and the image's ``file_url``. The image is read from the path the URL names (``file://`` or a
bare path; under ``image_root`` where the camera's storage is mounted elsewhere on the companion
computer) or fetched over ``http://``/``https://``. The frame is posed by the telemetry at the
exposure time and the camera's fix. A refusal, a failed capture, or no answer within
``timeout_s`` is a ``FrameError``: the loop journals the gap and flies on.

The camera is reached on its own MAVLink connection (``camera.mavlink.connect``: a second
endpoint of the vehicle's router, or the camera's own port).
"""

from __future__ import annotations

import asyncio
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

from agent.autopilot.link import MavlinkLink
from agent.camera.exif import ImageFile, read_image_file
from agent.camera.frame import Frame, FrameError
from agent.camera.placing import FramePlacer

MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
_RESULTS = {1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress"}


def image_path(file_url: str, image_root: Path | None) -> Path | None:
    """The local path of a ``file://`` URL or a bare path (its name under ``image_root`` when
    given); None for a URL to fetch."""
    parsed = urllib.parse.urlparse(file_url)
    if parsed.scheme in ("http", "https"):
        return None
    if parsed.scheme not in ("", "file"):
        raise FrameError(f"the camera's image URL {file_url!r} is neither a path, file:// nor http(s)://")
    path = Path(urllib.parse.unquote(parsed.path if parsed.scheme == "file" else file_url))
    return image_root / path.name if image_root is not None else path


def _fetch(url: str, timeout_s: float, dest: Path) -> Path:
    with urllib.request.urlopen(url, timeout=timeout_s) as response:  # noqa: S310 (http(s) only, checked above)
        dest.write_bytes(response.read())
    return dest


class MavlinkCamera:
    def __init__(
        self,
        connect: str,
        placer: FramePlacer,
        *,
        target_system: int = 1,
        target_component: int = 100,
        image_root: Path | None = None,
        timeout_s: float = 5.0,
        system_id: int = 1,
        component_id: int = 191,
        download_dir: Path | None = None,
    ) -> None:
        self.connect = connect
        self.placer = placer
        self.target_system = target_system
        self.target_component = target_component
        self.image_root = image_root
        self.timeout_s = timeout_s
        self.system_id = system_id
        self.component_id = component_id
        self.download_dir = download_dir
        self._link: MavlinkLink | None = None
        self._sequence = 0
        self.frames_captured = 0

    async def _open(self) -> MavlinkLink:
        if self._link is None:
            try:
                self._link = await MavlinkLink.open(
                    self.connect, system_id=self.system_id, component_id=self.component_id
                )
            except (OSError, ValueError) as exc:
                raise FrameError(f"camera.mavlink.connect {self.connect!r} cannot be opened: {exc}") from None
        return self._link

    async def aclose(self) -> None:
        if self._link is not None:
            await self._link.close()
            self._link = None

    def close(self) -> None:
        """Nothing to let go of outside the event loop: the flight's link is closed by ``aclose``."""

    async def ready(self) -> None:
        """Wait for the camera's HEARTBEAT (``FrameError`` without one within ``timeout_s``),
        then let go of the link: the flight opens its own."""
        link = await self._open()
        try:
            await link.wait_for(
                lambda m: m.get_type() == "HEARTBEAT" and self._from_camera(m), timeout_s=self.timeout_s
            )
        except TimeoutError:
            raise FrameError(
                f"no HEARTBEAT from the MAVLink camera {self.target_system}/{self.target_component} on "
                f"{self.connect} within {self.timeout_s:g} s: is it powered and on that link?"
            ) from None
        finally:
            await self.aclose()

    def _from_camera(self, msg: Any) -> bool:
        return bool(msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == self.target_component)

    async def capture(self) -> Frame:
        link = await self._open()
        await self.placer.sample()
        self._sequence += 1
        seq = self._sequence
        captured: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

        def on_captured(msg: Any) -> None:
            if msg.get_type() == "CAMERA_IMAGE_CAPTURED" and self._from_camera(msg) and not captured.done():
                captured.set_result(msg)

        remove = link.add_listener(on_captured)  # listening before asking: the answer may come at once
        try:
            async with asyncio.timeout(self.timeout_s):
                link.send(
                    link.mav.command_long_encode(
                        self.target_system, self.target_component, MAV_CMD_IMAGE_START_CAPTURE, 0,
                        0, 0, 1, seq, 0, 0, 0,
                    )
                )  # fmt: skip
                ack = await link.wait_for(
                    lambda m: (
                        m.get_type() == "COMMAND_ACK"
                        and m.command == MAV_CMD_IMAGE_START_CAPTURE
                        and self._from_camera(m)
                    ),
                    timeout_s=self.timeout_s,
                )
                if ack.result not in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS):
                    why = _RESULTS.get(int(ack.result), f"result {ack.result}")
                    raise FrameError(f"the MAVLink camera refused the capture ({why})")
                msg = await captured
                if int(msg.capture_result) != 1:
                    raise FrameError(f"the MAVLink camera reports capture {msg.image_index} failed")
                url = msg.file_url if isinstance(msg.file_url, str) else bytes(msg.file_url).decode("utf-8", "replace")
                url = url.rstrip("\x00")
                image = await self._read(url)
        except TimeoutError:
            raise FrameError(
                f"the MAVLink camera {self.target_system}/{self.target_component} on {self.connect} gave no image "
                f"within {self.timeout_s:g} s of the capture: the camera is missing or stalled"
            ) from None
        finally:
            remove()
        await self.placer.sample()
        exposed = float(msg.time_utc) / 1e6 if int(msg.time_utc) > 0 else time.time()
        lat = lon = None
        if int(msg.lat) != 0 or int(msg.lon) != 0:
            lat, lon = int(msg.lat) / 1e7, int(msg.lon) / 1e7
        frame = self.placer.place(image.image, exposed, lat_deg=lat, lon_deg=lon)
        self.frames_captured += 1
        return frame

    async def _read(self, url: str) -> ImageFile:
        path = image_path(url, self.image_root)
        if path is None:
            if self.download_dir is None:
                self.download_dir = Path(tempfile.mkdtemp(prefix="weedmap-frames-"))
            dest_dir = self.download_dir
            name = Path(urllib.parse.urlparse(url).path).name or f"mavlink-{self._sequence:05d}.jpg"
            try:
                path = await asyncio.to_thread(_fetch, url, self.timeout_s, dest_dir / name)
            except OSError as exc:
                raise FrameError(f"cannot fetch the camera's image {url}: {exc}") from None
        if not path.is_file():
            raise FrameError(
                f"the camera's image {url} is not at {path} (is its storage mounted? camera.mavlink.image_root)"
            )
        return await asyncio.to_thread(read_image_file, path)
