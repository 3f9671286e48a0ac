"""Build an ``Autopilot`` from a connection string, for the CLI's ``--connect`` and the YAML's
``autopilot:`` section.

    open_autopilot("udpin:0.0.0.0:14550", placement=AtHome((10, 10)))                 # pymavlink
    open_autopilot("udpin:0.0.0.0:14540", placement=geo, backend="mavsdk")             # MAVSDK
    open_autopilot("serial:/dev/ttyACM0:921600", placement=geo, signing_key_file=path) # signed

The returned object is not connected yet: ``await ap.connect()`` opens the link.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from agent.autopilot.base import Autopilot, AutopilotError
from agent.autopilot.endpoint import parse_endpoint
from agent.autopilot.mavlink import MavlinkAutopilot, MavlinkOptions
from agent.extras import require
from agent.geo import AtHome, Geofence, GeoFrame

Backend = Literal["pymavlink", "mavsdk"]


def read_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key file: 32 raw bytes, or 64 hex digits, or a passphrase whose
    SHA-256 is the key (as MAVProxy's ``signing setup`` makes it)."""
    import hashlib

    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise AutopilotError(f"signing key file {p}: {exc.strerror}") from exc
    if len(data) == 32:
        return data
    text = data.decode("utf-8", "replace").strip()
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    if not text:
        raise AutopilotError(f"signing key file {p} is empty: expected 32 bytes, 64 hex digits or a passphrase")
    return hashlib.sha256(text.encode()).digest()


def open_autopilot(
    url: str,
    *,
    placement: GeoFrame | AtHome,
    backend: Backend = "pymavlink",
    fence: Geofence | None = None,
    signing_key_file: str | Path | None = None,
    options: MavlinkOptions | None = None,
    on_status: Callable[[str], None] | None = None,
) -> Autopilot:
    """An unconnected backend for ``url``; ``EndpointError`` if the string does not parse."""
    parse_endpoint(url)  # fail early, with the accepted forms in the message
    opts = options if options is not None else MavlinkOptions()
    if signing_key_file is not None:
        opts = dataclasses.replace(opts, signing_key=read_signing_key(signing_key_file))
    if backend == "pymavlink":
        return MavlinkAutopilot(url, placement=placement, fence=fence, options=opts, on_status=on_status)
    if backend == "mavsdk":
        require("mavsdk", "autopilot.backend: mavsdk")
        from agent.autopilot.mavsdk import MavsdkAutopilot  # the native library loads only when asked for

        return MavsdkAutopilot(url, placement=placement, fence=fence, options=opts, on_status=on_status)
    raise AutopilotError(f"unknown autopilot backend {backend!r}: expected 'pymavlink' or 'mavsdk'")
