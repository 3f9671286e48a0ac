"""Byte transports for MAVLink inside asyncio: UDP (in/out), TCP (client/server), serial.

No threads and no blocking reads: UDP is a ``DatagramProtocol``, TCP uses asyncio streams, and a
serial port is a non-blocking file descriptor watched with ``loop.add_reader``. Each transport
hands every chunk it receives to ``on_bytes(data, peer)``, where ``peer`` names the stream the
bytes came from (a UDP address, a TCP connection, the port), so that each stream gets its own
parser. ``send`` never blocks; it goes to every live peer (UDP peers heard in the last
``peer_timeout_s``, every connected TCP client, the serial port).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING, Protocol

from agent.autopilot.endpoint import Endpoint
from agent.tasks import Background

if TYPE_CHECKING:
    import serial

OnBytes = Callable[[bytes, Hashable], object]  # what it returns is not used
MAX_WRITE_BUFFER_BYTES = 1 << 20  # drop rather than queue without bound behind a slow peer


class TransportError(OSError):
    """A transport that could not be opened; the message names the endpoint."""


class Transport(Protocol):
    datagram: bool

    def send(self, data: bytes) -> None: ...

    def peer_count(self) -> int: ...

    def describe(self) -> str: ...

    async def close(self) -> None: ...


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._owner.send_errors += 1
        self._owner.last_error = repr(exc)


class UdpTransport:
    """``udpin`` binds and answers the peers it has heard; ``udpout`` sends to one address."""

    datagram = True

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes, *, peer_timeout_s: float = 10.0) -> None:
        self._endpoint = endpoint
        self._on_bytes = on_bytes
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[tuple[str, int], float] = {}
        self._udp: asyncio.DatagramTransport | None = None
        self.send_errors = 0
        self.unsent = 0
        self.last_error = ""

    async def open(self) -> UdpTransport:
        loop = asyncio.get_running_loop()
        ep = self._endpoint
        try:
            if ep.kind == "udpin":
                self._udp, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), local_addr=(ep.host, ep.port)
                )
            else:
                self._udp, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), remote_addr=(ep.host, ep.port)
                )
        except OSError as exc:
            raise TransportError(f"cannot open {ep.url()}: {exc}") from exc
        return self

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._udp is not None
        return self._udp.get_extra_info("sockname")[:2]

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._peers[addr] = time.monotonic()
        self._on_bytes(data, addr)

    def send(self, data: bytes) -> None:
        if self._udp is None or self._udp.is_closing():
            self.unsent += 1
            return
        if self._endpoint.kind == "udpout":
            self._udp.sendto(data)
            return
        now = time.monotonic()
        live = [a for a, t in self._peers.items() if now - t <= self._peer_timeout_s]
        if not live:
            self.unsent += 1
        for addr in live:
            self._udp.sendto(data, addr)

    def peer_count(self) -> int:
        if self._endpoint.kind == "udpout":
            return 1
        now = time.monotonic()
        return sum(now - t <= self._peer_timeout_s for t in self._peers.values())

    def describe(self) -> str:
        extra = f", last socket error {self.last_error}" if self.last_error else ""
        return f"{self._endpoint.url()} ({self.peer_count()} peer(s){extra})"

    async def close(self) -> None:
        if self._udp is not None:
            self._udp.close()


class TcpClientTransport:
    """``tcp``: connects, and reconnects every ``retry_s`` after the server goes away."""

    datagram = False

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes, *, retry_s: float = 1.0) -> None:
        self._endpoint = endpoint
        self._on_bytes = on_bytes
        self._retry_s = retry_s
        self._writer: asyncio.StreamWriter | None = None
        self._background = Background()
        self._generation = 0
        self.last_error = ""
        self.unsent = 0

    async def open(self) -> TcpClientTransport:
        await self._background.start(self._run(), name=f"mavlink {self._endpoint.url()}")
        await asyncio.sleep(0)
        return self

    async def _run(self) -> None:
        ep = self._endpoint
        while True:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError as exc:
                self.last_error = repr(exc)
                await asyncio.sleep(self._retry_s)
                continue
            self._generation += 1
            self._writer, peer = writer, ("tcp", self._generation)
            try:
                while data := await reader.read(65536):
                    self._on_bytes(data, peer)
            except OSError as exc:
                self.last_error = repr(exc)
            finally:
                self._writer = None
                writer.close()
            await asyncio.sleep(self._retry_s)

    def send(self, data: bytes) -> None:
        w = self._writer
        if w is None or w.is_closing() or w.transport.get_write_buffer_size() > MAX_WRITE_BUFFER_BYTES:
            self.unsent += 1
            return
        w.write(data)

    def peer_count(self) -> int:
        return int(self._writer is not None)

    def describe(self) -> str:
        state = "connected" if self._writer is not None else f"not connected ({self.last_error or 'connecting'})"
        return f"{self._endpoint.url()} ({state})"

    async def close(self) -> None:
        await self._background.close()
        if self._writer is not None:
            self._writer.close()


class TcpServerTransport:
    """``tcpin``: accepts any number of clients and sends to all of them."""

    datagram = False

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes) -> None:
        self._endpoint = endpoint
        self._on_bytes = on_bytes
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self.unsent = 0

    async def open(self) -> TcpServerTransport:
        ep = self._endpoint
        try:
            self._server = await asyncio.start_server(self._client, ep.host, ep.port)
        except OSError as exc:
            raise TransportError(f"cannot listen on {ep.url()}: {exc}") from exc
        return self

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        self._clients.add(writer)
        try:
            while data := await reader.read(65536):
                self._on_bytes(data, writer)
        except OSError:
            pass
        finally:
            self._clients.discard(writer)
            if task is not None:
                self._tasks.discard(task)
            writer.close()

    def send(self, data: bytes) -> None:
        if not self._clients:
            self.unsent += 1
        for w in list(self._clients):
            if not w.is_closing() and w.transport.get_write_buffer_size() <= MAX_WRITE_BUFFER_BYTES:
                w.write(data)

    def peer_count(self) -> int:
        return len(self._clients)

    def describe(self) -> str:
        return f"{self._endpoint.url()} ({len(self._clients)} client(s))"

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for w in list(self._clients):
            w.close()
        for t in list(self._tasks):
            t.cancel()
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)


class SerialTransport:
    """``serial``: pyserial opens and configures the port; the loop watches its descriptor."""

    datagram = False

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes) -> None:
        self._endpoint = endpoint
        self._on_bytes = on_bytes
        self._port: serial.Serial | None = None
        self._fd = -1
        self._out = bytearray()
        self._writing = False
        self.unsent = 0

    async def open(self) -> SerialTransport:
        import serial  # pyserial, installed with pymavlink

        try:
            port = serial.Serial(self._endpoint.device, self._endpoint.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"cannot open {self._endpoint.url()}: {exc}") from exc
        self._port, self._fd = port, port.fileno()
        os.set_blocking(self._fd, False)
        asyncio.get_running_loop().add_reader(self._fd, self._readable)
        return self

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            asyncio.get_running_loop().remove_reader(self._fd)
            return
        if data:
            self._on_bytes(data, "serial")

    def send(self, data: bytes) -> None:
        if self._fd < 0 or len(self._out) > MAX_WRITE_BUFFER_BYTES:
            self.unsent += 1
            return
        self._out += data
        self._flush()

    def _flush(self) -> None:
        try:
            n = os.write(self._fd, self._out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self._out.clear()
            self.unsent += 1
            return
        del self._out[:n]
        loop = asyncio.get_running_loop()
        if self._out and not self._writing:
            loop.add_writer(self._fd, self._flush)
            self._writing = True
        elif not self._out and self._writing:
            loop.remove_writer(self._fd)
            self._writing = False

    def peer_count(self) -> int:
        return int(self._fd >= 0)

    def describe(self) -> str:
        return self._endpoint.url()

    async def close(self) -> None:
        if self._fd >= 0:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self._fd)
            if self._writing:
                loop.remove_writer(self._fd)
            self._fd = -1
            if self._port is not None:
                self._port.close()


async def open_transport(endpoint: Endpoint, on_bytes: OnBytes) -> Transport:
    """Open the transport an endpoint names; raise ``TransportError`` if it cannot be opened."""
    if endpoint.kind in ("udpin", "udpout"):
        return await UdpTransport(endpoint, on_bytes).open()
    if endpoint.kind == "tcp":
        return await TcpClientTransport(endpoint, on_bytes).open()
    if endpoint.kind == "tcpin":
        return await TcpServerTransport(endpoint, on_bytes).open()
    return await SerialTransport(endpoint, on_bytes).open()


class MemoryTransport:
    """An in-process transport: ``send`` hands the bytes to ``deliver`` (another link's ``receive``,
    a test's list) on the next loop turn, as a socket would. ``drop`` discards traffic instead."""

    def __init__(self, deliver: Callable[[bytes], object] | None = None, *, datagram: bool = True) -> None:
        self.datagram = datagram
        self.deliver = deliver
        self.sent: list[bytes] = []
        self.drop = False

    def send(self, data: bytes) -> None:
        self.sent.append(data)
        if self.deliver is not None and not self.drop:
            asyncio.get_running_loop().call_soon(self.deliver, data)

    def peer_count(self) -> int:
        return int(self.deliver is not None)

    def describe(self) -> str:
        return "memory"

    async def close(self) -> None:
        self.deliver = None
