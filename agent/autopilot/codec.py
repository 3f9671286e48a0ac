"""MAVLink bytes <-> messages without I/O: pymavlink's generated ardupilotmega dialect and parser.

One ``MAVLink(None)`` parser per incoming stream (a TCP connection, a serial port, a UDP peer),
``robust_parsing`` on, so garbage never raises: ``BAD_DATA`` is counted and dropped. Datagram
links carry whole frames, so whatever is left in a parser after a datagram is a truncated
frame: it is counted and discarded rather than glued to the next datagram. With a signing key,
outgoing frames are signed (MAVLink 2) and incoming frames must carry a good signature.
"""

from __future__ import annotations

import time
from collections.abc import Hashable
from dataclasses import dataclass
from typing import TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message

# Signing timestamps count 10 µs ticks since 2015-01-01 00:00:00 UTC.
_SIGNING_EPOCH_S = 1420070400


def signing_timestamp_now() -> int:
    """The MAVLink 2 signing timestamp for the current wall-clock time."""
    return int(max(time.time() - _SIGNING_EPOCH_S, 0.0) * 100_000)


@dataclass
class LinkCounters:
    """What crossed the link. ``bad_data`` counts BAD_DATA pieces (bad prefix, CRC, length);
    ``truncated`` counts datagrams that ended inside a frame; ``signature_rejects`` counts frames
    dropped for a missing or wrong signature; ``signed_seen`` counts signed frames received;
    ``unknown`` counts frames of message ids the dialect does not know (PX4's EVENT,
    CURRENT_EVENT_SEQUENCE, ...), which are attributed to their sender and otherwise ignored."""

    bytes_in: int = 0
    bytes_out: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bad_data: int = 0
    truncated: int = 0
    signature_rejects: int = 0
    signed_seen: int = 0
    unknown: int = 0


def unknown_header(frame: bytes | bytearray) -> mavlink2.MAVLink_header:
    """The header of a frame whose message id the dialect does not know (pymavlink leaves it
    empty, as if system 0 component 0 had sent it): read from the frame's own bytes."""
    if frame[0] == mavlink2.PROTOCOL_MARKER_V2:
        mlen, incompat, compat, seq, src_system, src_component = frame[1:7]
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        return mavlink2.MAVLink_header(msg_id, incompat, compat, mlen, seq, src_system, src_component)
    mlen, seq, src_system, src_component, msg_id = frame[1:6]
    return mavlink2.MAVLink_header(msg_id, 0, 0, mlen, seq, src_system, src_component)


class MavlinkCodec:
    """Encodes our messages and decodes each peer's byte stream."""

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        signing_timestamp: int | None = None,
        accept_unsigned: bool = False,
    ) -> None:
        if not (0 < system_id < 256 and 0 <= component_id < 256):
            raise ValueError(
                f"expected system_id in 1..255 and component_id in 0..255, got {system_id}, {component_id}"
            )
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"expected a 32-byte MAVLink 2 signing key, got {len(signing_key)} bytes")
        self.counters = LinkCounters()
        self._signing_key = signing_key
        self._accept_unsigned = accept_unsigned
        self._tx = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        if signing_key is not None:
            self._tx.signing.secret_key = signing_key
            self._tx.signing.link_id = signing_link_id
            self._tx.signing.sign_outgoing = True
            self._tx.signing.timestamp = signing_timestamp if signing_timestamp is not None else signing_timestamp_now()
        self._parsers: dict[Hashable, mavlink2.MAVLink] = {}

    @property
    def mav(self) -> mavlink2.MAVLink:
        """The sending-side MAVLink object: build messages with ``codec.mav.<name>_encode(...)``."""
        return self._tx

    @property
    def system_id(self) -> int:
        return int(self._tx.srcSystem)

    @property
    def component_id(self) -> int:
        return int(self._tx.srcComponent)

    @property
    def signing(self) -> bool:
        return self._signing_key is not None

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack one message (with our ids, sequence number and, if keyed, a signature)."""
        buf = bytes(msg.pack(self._tx))
        self._tx.seq = (self._tx.seq + 1) % 256
        self.counters.messages_out += 1
        self.counters.bytes_out += len(buf)
        return buf

    def _parser(self, peer: Hashable) -> mavlink2.MAVLink:
        parser = self._parsers.get(peer)
        if parser is None:
            parser = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            if self._signing_key is not None:
                parser.signing.secret_key = self._signing_key
                parser.signing.timestamp = self._tx.signing.timestamp
                if self._accept_unsigned:
                    parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
            self._parsers[peer] = parser
        return parser

    def forget(self, peer: Hashable) -> None:
        """Drop a peer's parser (a closed TCP connection)."""
        self._parsers.pop(peer, None)

    def feed(self, data: bytes, *, peer: Hashable = None, datagram: bool = False) -> list[MAVLinkMessage]:
        """Decode the bytes that arrived from ``peer``; return the good messages in order."""
        parser = self._parser(peer)
        self.counters.bytes_in += len(data)
        out: list[MAVLinkMessage] = []
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    self.counters.signature_rejects += 1
                else:
                    self.counters.bad_data += 1
                continue
            if isinstance(msg, mavlink2.MAVLink_unknown):
                self.counters.unknown += 1
                if self._signing_key is not None:  # its signature cannot be checked without its CRC extra
                    continue
                msg._header = unknown_header(msg.data)
            if msg.get_header().incompat_flags & mavlink2.MAVLINK_IFLAG_SIGNED:
                self.counters.signed_seen += 1
            out.append(msg)
        if datagram and parser.buf_len() > 0:
            # A datagram that ended inside a frame: the rest of that frame is not coming.
            self.counters.truncated += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
        self.counters.messages_in += len(out)
        return out
