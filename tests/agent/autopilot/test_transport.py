"""Transports on real loopback sockets and a pseudo-terminal standing in for a serial port."""

from __future__ import annotations

import asyncio
import os
import socket

import pytest

from agent.autopilot.codec import mavlink2
from agent.autopilot.link import MavlinkLink

pytestmark = pytest.mark.udp  # the socket layer over real loopback sockets


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def exchange(a: MavlinkLink, b: MavlinkLink) -> tuple[int, int]:
    """a speaks first (a udpin side only learns its peer that way), then both ways."""
    got_b = asyncio.create_task(b.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s=3.0))
    for _ in range(30):
        a.send_heartbeat()
        await asyncio.sleep(0.05)
        if got_b.done():
            break
    hb = await got_b
    got_a = asyncio.create_task(a.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s=3.0))
    for _ in range(30):
        b.send_heartbeat()
        await asyncio.sleep(0.05)
        if got_a.done():
            break
    hb2 = await got_a
    return hb.get_srcComponent(), hb2.get_srcComponent()


def test_udpout_to_udpin_and_back() -> None:
    port = free_port()

    async def run() -> tuple[int, int]:
        server = await MavlinkLink.open(f"udpin:127.0.0.1:{port}", system_id=1, component_id=1, heartbeat_hz=None)
        client = await MavlinkLink.open(f"udpout:127.0.0.1:{port}", component_id=191, heartbeat_hz=None)
        try:
            return await exchange(client, server)
        finally:
            await client.close()
            await server.close()

    assert asyncio.run(run()) == (191, 1)


def test_tcp_client_to_tcpin_and_back() -> None:
    port = free_port(socket.SOCK_STREAM)

    async def run() -> tuple[int, int]:
        server = await MavlinkLink.open(f"tcpin:127.0.0.1:{port}", system_id=1, component_id=1, heartbeat_hz=None)
        client = await MavlinkLink.open(f"tcp:127.0.0.1:{port}", component_id=191, heartbeat_hz=None)
        try:
            return await exchange(client, server)
        finally:
            await client.close()
            await server.close()

    assert asyncio.run(run()) == (191, 1)


def test_tcp_client_waits_for_a_late_server() -> None:
    port = free_port(socket.SOCK_STREAM)

    async def run() -> tuple[int, int]:
        client = await MavlinkLink.open(f"tcp:127.0.0.1:{port}", component_id=191, heartbeat_hz=None)
        assert "not connected" in client.describe()
        await asyncio.sleep(0.2)
        server = await MavlinkLink.open(f"tcpin:127.0.0.1:{port}", system_id=1, component_id=1, heartbeat_hz=None)
        try:
            return await exchange(client, server)
        finally:
            await client.close()
            await server.close()

    assert asyncio.run(run()) == (191, 1)


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_serial_over_a_pty() -> None:
    """The pty's slave end is a real tty that pyserial opens and configures like a USB port."""
    master_fd, slave_fd = os.openpty()
    device = os.ttyname(slave_fd)

    async def run() -> tuple[int, int]:
        link = await MavlinkLink.open(f"serial:{device}:115200", component_id=191, heartbeat_hz=None)
        peer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        peer.robust_parsing = True
        loop = asyncio.get_running_loop()
        from_agent: asyncio.Queue[bytes] = asyncio.Queue()
        os.set_blocking(master_fd, False)
        loop.add_reader(master_fd, lambda: from_agent.put_nowait(os.read(master_fd, 4096)))
        try:
            link.send_heartbeat()
            msgs: list[object] = []
            while not msgs:
                async with asyncio.timeout(3.0):
                    msgs = [m for m in peer.parse_buffer(await from_agent.get()) or [] if m.get_type() == "HEARTBEAT"]
            got = asyncio.create_task(link.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s=3.0))
            await asyncio.sleep(0)
            os.write(master_fd, peer.heartbeat_encode(2, 3, 0, 0, 3).pack(peer))
            hb = await got
            return msgs[0].get_srcComponent(), hb.get_srcComponent()  # type: ignore[attr-defined]
        finally:
            loop.remove_reader(master_fd)
            await link.close()

    try:
        assert asyncio.run(run()) == (191, 1)
    finally:
        os.close(master_fd)
        os.close(slave_fd)


def test_open_errors_name_the_endpoint() -> None:
    from agent.autopilot.transport import TransportError

    async def run() -> None:
        await MavlinkLink.open("serial:/dev/does-not-exist:57600")

    with pytest.raises(TransportError, match="serial:/dev/does-not-exist:57600"):
        asyncio.run(run())
