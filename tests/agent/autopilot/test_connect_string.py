"""Building backends from connection strings and key files."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from agent.autopilot.base import AutopilotError
from agent.autopilot.connect_string import open_autopilot, read_signing_key
from agent.autopilot.endpoint import EndpointError
from agent.autopilot.mavlink import MavlinkAutopilot
from agent.autopilot.mavsdk import MavsdkAutopilot
from agent.geo import AtHome


def test_backends_by_name(tmp_path: Path) -> None:
    ap = open_autopilot("udpin:0.0.0.0:14550", placement=AtHome())
    assert isinstance(ap, MavlinkAutopilot) and ap.options.component_id == 191
    assert isinstance(open_autopilot("udpin:0.0.0.0:14540", placement=AtHome(), backend="mavsdk"), MavsdkAutopilot)
    with pytest.raises(AutopilotError, match="unknown autopilot backend 'dronekit'"):
        open_autopilot("udpin:0.0.0.0:14550", placement=AtHome(), backend="dronekit")  # type: ignore[arg-type]
    with pytest.raises(EndpointError, match="expected"):
        open_autopilot("14550", placement=AtHome())


def test_signing_key_files(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    assert read_signing_key(raw) == bytes(range(32))
    hexed = tmp_path / "hex.key"
    hexed.write_text(bytes(range(32)).hex() + "\n")
    assert read_signing_key(hexed) == bytes(range(32))
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert read_signing_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    ap = open_autopilot("udpin:0.0.0.0:14550", placement=AtHome(), signing_key_file=raw)
    assert isinstance(ap, MavlinkAutopilot) and ap.options.signing_key == bytes(range(32))
    with pytest.raises(AutopilotError, match="signing"):
        open_autopilot("udpin:0.0.0.0:14550", placement=AtHome(), backend="mavsdk", signing_key_file=raw)
    with pytest.raises(AutopilotError, match="No such file"):
        read_signing_key(tmp_path / "missing.key")
