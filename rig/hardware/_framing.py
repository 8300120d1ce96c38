"""Frames of the actuator protocol, split from I/O (pyserial's Packetizer idea).

wire: COBS(type | seq | payload | crc_lo | crc_hi) 0x00, CRC-16/CCITT-FALSE over type, seq, payload
(docs/protocol.md). :func:`encode_frame` builds one; :class:`FrameDecoder` is fed bytes and yields frames.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass

from cobs import cobs

from rig.hardware._protocol_codes import MAX_FRAME

DELIMITER = b"\x00"
# COBS adds at most one byte per 254, plus one: the longest valid encoded frame.
_MAX_ENCODED = MAX_FRAME + MAX_FRAME // 254 + 1


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), as avr-libc's _crc_xmodem_update from 0xFFFF."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True)
class Frame:
    """One decoded, CRC-valid frame."""

    type: int
    seq: int
    payload: bytes


def encode_frame(type_: int, seq: int, payload: bytes = b"") -> bytes:
    """The wire bytes of one frame, delimiter included."""
    if not 0 <= type_ <= 0xFF or not 0 <= seq <= 0xFF:
        raise ValueError(f"frame type {type_!r} and seq {seq!r} must be bytes (0..255)")
    body = bytes((type_, seq)) + bytes(payload)
    if len(body) + 2 > MAX_FRAME:
        raise ValueError(f"frame of {len(body) + 2} bytes is longer than the protocol's {MAX_FRAME}")
    crc = crc16(body)
    return cobs.encode(body + bytes((crc & 0xFF, crc >> 8))) + DELIMITER


class FrameDecoder:
    """Feed it bytes; it returns the CRC-valid frames and counts what it dropped.

    After garbage it resynchronises at the next 0x00, so at most the frame in progress is lost.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.frames_ok = 0
        self.crc_errors = 0
        self.cobs_errors = 0
        self.overlong = 0
        self.runts = 0  # frames too short to hold type, seq and crc

    @property
    def errors(self) -> int:
        return self.crc_errors + self.cobs_errors + self.overlong + self.runts

    def feed(self, data: bytes) -> list[Frame]:
        frames: list[Frame] = []
        for chunk in _split_keep(data):
            if chunk == DELIMITER:
                frame = self._finish()
                if frame is not None:
                    frames.append(frame)
            elif not self._overflow:
                self._buf += chunk
                if len(self._buf) > _MAX_ENCODED:
                    self._overflow = True
                    self._buf.clear()
        return frames

    def _finish(self) -> Frame | None:
        raw, overflow = bytes(self._buf), self._overflow
        self._buf.clear()
        self._overflow = False
        if overflow:
            self.overlong += 1
            return None
        if not raw:
            return None  # idle delimiters are allowed
        try:
            body = cobs.decode(raw)
        except cobs.DecodeError:
            self.cobs_errors += 1
            return None
        if len(body) > MAX_FRAME:
            self.overlong += 1
            return None
        if len(body) < 4:
            self.runts += 1
            return None
        if crc16(body[:-2]) != body[-2] | (body[-1] << 8):
            self.crc_errors += 1
            return None
        self.frames_ok += 1
        return Frame(body[0], body[1], body[2:-2])


def _split_keep(data: bytes) -> list[bytes]:
    """Split on 0x00 keeping each delimiter as its own item (fast path for the common whole-frame reads)."""
    parts = bytes(data).split(DELIMITER)
    out: list[bytes] = []
    for i, part in enumerate(parts):
        if part:
            out.append(part)
        if i < len(parts) - 1:
            out.append(DELIMITER)
    return out
