"""Independent references for the wire tests (docs/wire_format.md), written from the spec, not wire.py."""

import struct


def bitwise_crc8(data: bytes) -> int:
    """CRC-8/SAE-J1850, bit by bit (no table): poly 0x1D, init 0xFF, xorout 0xFF."""
    c = 0xFF
    for b in data:
        c ^= b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c ^ 0xFF


def frame(can_id: int, body: bytes) -> bytes:
    """A frame's payload: the body and its CRC over the little-endian id and the body."""
    return body + bytes([bitwise_crc8(struct.pack("<H", can_id) + body)])
