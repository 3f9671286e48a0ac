"""MAVLink connection strings as users know them, parsed into an ``Endpoint``.

Accepted forms (``:`` or ``://`` after the scheme, as mavutil/MAVProxy and MAVSDK write them):

    udpin:0.0.0.0:14550      listen for datagrams; reply to whoever spoke last (``udp:`` is the same)
    udpout:127.0.0.1:14550   send datagrams to that address; read the replies
    tcp:127.0.0.1:5760       connect to a TCP server (ArduPilot SITL's first serial port)
    tcpin:0.0.0.0:5760       accept TCP clients (the simulator's side)
    serial:/dev/ttyACM0:921600   a serial port at a baud rate (57600 when left out)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

EndpointKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

_ALIASES: dict[str, EndpointKind] = {
    "udp": "udpin",
    "udpin": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpout": "tcp",
    "tcpin": "tcpin",
    "serial": "serial",
}
DEFAULT_BAUD = 57600


class EndpointError(ValueError):
    """A connection string that does not parse; the message shows the accepted forms."""


@dataclass(frozen=True)
class Endpoint:
    kind: EndpointKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def datagram(self) -> bool:
        return self.kind in ("udpin", "udpout")

    def url(self) -> str:
        """The canonical ``scheme:...`` string."""
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"

    def mavsdk_url(self) -> str:
        """The same endpoint as MAVSDK 2+ spells it (``udpin://host:port``, ``serial:///dev/x:baud``)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}[self.kind]
        return f"{scheme}://{self.host}:{self.port}"


_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE[:BAUD]"


def parse_endpoint(url: str) -> Endpoint:
    """Parse a connection string; raise ``EndpointError`` saying what was expected."""
    m = re.fullmatch(r"\s*([A-Za-z]+):(?://)?(.*?)\s*", url)
    if m is None or m.group(1).lower() not in _ALIASES:
        raise EndpointError(f"connection string {url!r}: expected {_FORMS}")
    kind = _ALIASES[m.group(1).lower()]
    rest = m.group(2)
    if kind == "serial":
        dm = re.fullmatch(r"(.+?)(?:[:,](\d+))?", rest)
        if dm is None or not dm.group(1):
            raise EndpointError(
                f"connection string {url!r}: expected serial:DEVICE[:BAUD], e.g. serial:/dev/ttyACM0:921600"
            )
        baud = int(dm.group(2)) if dm.group(2) else DEFAULT_BAUD
        if baud <= 0:
            raise EndpointError(f"connection string {url!r}: baud rate must be > 0, got {baud}")
        return Endpoint(kind, device=dm.group(1), baud=baud)
    hm = re.fullmatch(r"\[?([^\[\]]*?)\]?:(\d+)", rest)
    if hm is None:
        raise EndpointError(f"connection string {url!r}: expected {kind}:HOST:PORT, e.g. {kind}:127.0.0.1:14550")
    host, port = hm.group(1) or ("0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1"), int(hm.group(2))
    if not 0 < port < 65536:
        raise EndpointError(f"connection string {url!r}: port must be in 1..65535, got {port}")
    return Endpoint(kind, host=host, port=port)
