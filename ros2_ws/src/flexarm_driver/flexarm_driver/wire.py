"""Every wire format of the rig, defined once (drivers and the simulated plant import it).

The table in ``docs/wire_format.md`` documents exactly what this module implements.

CAN (classic CAN, 11-bit ids, CANopen-style PDOs, little-endian like CANopen):

* encoder TPDO   id 0x181, DLC 8: int32 position [counts], int16 velocity
  [velocity_lsb rad/s], status byte, CRC-8;
* load cell TPDO id 0x182, DLC 6: int32 rod force [force_lsb N], status, CRC-8;
* valve RPDO     id 0x210, DLC 4: int16 spool command [1/32767 of full scale = 10 V],
  status (bit 4 = enable), CRC-8;
* torque RPDO    id 0x211, DLC 6: int32 hub torque [torque_lsb N m], status (bit 4 =
  enable), CRC-8 (ideal-torque drive of the simulator, the paper's setting).

The status byte is ``counter | flags << 4``: a 4-bit rolling counter (a frozen
producer repeats it, so the consumer can tell a frozen value from a steady one) and
four flag bits; bits not defined for a frame must be zero.  The CRC-8 is
CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF; the AUTOSAR E2E profile 1 CRC)
over all preceding bytes of the frame, with the CAN id mixed in first (two bytes,
little-endian) so a frame delivered under the wrong id fails its CRC too.

Tracker line (the same ASCII line over TCP and over a serial line), NMEA-like:

    $TRK,<seq>,<t>,<x>,<y>,<z>,<status>*<CS>\\r\\n

seq: uint32 decimal; t: sample time [s] (decimal, up to 9 fraction digits);
x, y, z: tip position in the tracker's own frame [m] (decimal, up to 9 fraction digits;
tracker_bridge converts it to ``base_link`` with flexarm_driver.extrinsics), empty
when status is ``BI``; status: ``OK`` (valid) or ``BI`` (beam interrupted, no data);
CS: XOR of every byte between ``$`` and ``*``, two upper-case hex digits.  At most
``TRACKER_MAX_LINE`` bytes including the terminator.

Every decoder raises :class:`WireFormatError` on any malformed input and never
returns a value it did not fully validate.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

__all__ = [
    "WireFormatError",
    "WireConfig",
    "crc8_sae_j1850",
    "EncoderSample",
    "LoadCellSample",
    "ValveCommand",
    "TorqueCommand",
    "TrackerSample",
    "encode_encoder",
    "decode_encoder",
    "encode_load_cell",
    "decode_load_cell",
    "encode_valve",
    "decode_valve",
    "encode_torque",
    "decode_torque",
    "encode_tracker_line",
    "decode_tracker_line",
    "TrackerLineSplitter",
    "FLAG_VALID",
    "FLAG_SATURATED",
    "FLAG_ENABLE",
    "TRACKER_MAX_LINE",
]


class WireFormatError(ValueError):
    """A frame or line that does not follow the wire format (never decoded to a value)."""


# Status-byte flags (bits 4..7 of the status byte).
FLAG_VALID = 0x1  # sensor frames: the measurement is valid
FLAG_SATURATED = 0x2  # sensor frames: a field was clipped to its range (value not trusted)
FLAG_ENABLE = 0x1  # command frames: output enabled (0 = device goes to its safe state)

_SENSOR_FLAGS = FLAG_VALID | FLAG_SATURATED
_COMMAND_FLAGS = FLAG_ENABLE

TRACKER_MAX_LINE = 128


@dataclass(frozen=True)
class WireConfig:
    """Ids and scaling of the CAN frames (ROS parameters ``wire.<name>`` override them)."""

    encoder_id: int = 0x181
    load_cell_id: int = 0x182
    valve_id: int = 0x210
    torque_id: int = 0x211
    #: encoder resolution [counts per revolution] (18-bit single-turn absolute encoder)
    encoder_counts_per_rev: int = 1 << 18
    #: encoder count that corresponds to theta = 0 (mounting offset)
    encoder_zero_offset: int = 0
    #: velocity LSB [rad/s]; int16 gives +-3.2767 rad/s at 1e-4
    velocity_lsb: float = 1e-4
    #: load-cell force LSB [N] (int32)
    force_lsb: float = 0.1
    #: torque command LSB [N m] (int32)
    torque_lsb: float = 1e-3

    def __post_init__(self) -> None:
        ids = [self.encoder_id, self.load_cell_id, self.valve_id, self.torque_id]
        for i in ids:
            if not (isinstance(i, int) and 0 <= i <= 0x7FF):
                raise WireFormatError(f"CAN ids must be 11-bit integers, got {i!r}")
        if len(set(ids)) != len(ids):
            raise WireFormatError(f"CAN ids must be distinct, got {[hex(i) for i in ids]}")
        if not (isinstance(self.encoder_counts_per_rev, int) and 2 <= self.encoder_counts_per_rev <= 1 << 30):
            raise WireFormatError("encoder_counts_per_rev must be an integer in [2, 2^30]")
        if not isinstance(self.encoder_zero_offset, int) or abs(self.encoder_zero_offset) > 1 << 30:
            raise WireFormatError("encoder_zero_offset must be an integer within +-2^30")
        for name in ("velocity_lsb", "force_lsb", "torque_lsb"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise WireFormatError(f"{name} must be finite and > 0, got {v!r}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "WireConfig":
        if not d:
            return cls()
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise WireFormatError(f"unknown wire keys: {sorted(unknown)}")
        kw = {}
        for f in fields(cls):
            if f.name in d:
                v = d[f.name]
                kw[f.name] = int(v) if f.type in ("int", int) else float(v)
        return cls(**kw)

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.encoder_counts_per_rev


# --- CRC-8/SAE-J1850 ------------------------------------------------------------------


def _make_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return table


_CRC_TABLE = _make_table()


def crc8_sae_j1850(data: bytes, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF (check 0x4B)."""
    c = init
    for b in data:
        c = _CRC_TABLE[c ^ b]
    return c ^ 0xFF


def _frame_crc(can_id: int, body: bytes) -> int:
    return crc8_sae_j1850(struct.pack("<H", can_id) + body)


def _status(counter: int, flags: int, allowed: int) -> int:
    if not (isinstance(counter, int) and 0 <= counter <= 15):
        raise WireFormatError(f"counter must be in [0, 15], got {counter!r}")
    if flags & ~allowed:
        raise WireFormatError(f"flags 0x{flags:x} outside allowed 0x{allowed:x}")
    return counter | (flags << 4)


def _check_frame(can_id: int, expected_id: int, data: bytes, dlc: int, allowed: int) -> tuple[bytes, int, int]:
    """Validate id, length, CRC and reserved flags; return (body, counter, flags)."""
    if can_id != expected_id:
        raise WireFormatError(f"frame id 0x{can_id:x}, expected 0x{expected_id:x}")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireFormatError(f"frame data must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) != dlc:
        raise WireFormatError(f"frame 0x{can_id:x}: DLC {len(data)}, expected {dlc}")
    body, crc = data[:-1], data[-1]
    if _frame_crc(can_id, body) != crc:
        raise WireFormatError(f"frame 0x{can_id:x}: CRC mismatch")
    status = body[-1]
    flags = status >> 4
    if flags & ~allowed:
        raise WireFormatError(f"frame 0x{can_id:x}: reserved status bits set (0x{status:02x})")
    return body, status & 0x0F, flags


def _sat(v: float, lo: int, hi: int) -> tuple[int, bool]:
    """Round to an integer, clip to [lo, hi]; report whether it was clipped."""
    if not math.isfinite(v):
        raise WireFormatError(f"cannot encode non-finite value {v!r}")
    r = int(round(v))
    if r < lo:
        return lo, True
    if r > hi:
        return hi, True
    return r, False


# --- sensor frames -----------------------------------------------------------------------


@dataclass(frozen=True)
class EncoderSample:
    """Decoded encoder frame: theta [rad], theta_dot [rad/s], raw counts, status."""

    theta: float
    theta_dot: float
    counts: int
    counter: int
    valid: bool
    saturated: bool


@dataclass(frozen=True)
class LoadCellSample:
    """Decoded load-cell frame: rod force [N] (push positive), status."""

    force: float
    raw: int
    counter: int
    valid: bool
    saturated: bool


def encode_encoder(
    theta: float, theta_dot: float, counter: int, cfg: WireConfig = WireConfig(), valid: bool = True
) -> bytes:
    """Encoder frame for theta [rad] (quantised to counts) and theta_dot [rad/s]."""
    counts, sat_p = _sat(theta / cfg.rad_per_count + cfg.encoder_zero_offset, -(1 << 31), (1 << 31) - 1)
    vel, sat_v = _sat(theta_dot / cfg.velocity_lsb, -32768, 32767)
    flags = (FLAG_VALID if valid else 0) | (FLAG_SATURATED if (sat_p or sat_v) else 0)
    body = struct.pack("<ihB", counts, vel, _status(counter, flags, _SENSOR_FLAGS))
    return body + bytes([_frame_crc(cfg.encoder_id, body)])


def decode_encoder(can_id: int, data: bytes, cfg: WireConfig = WireConfig()) -> EncoderSample:
    body, counter, flags = _check_frame(can_id, cfg.encoder_id, data, 8, _SENSOR_FLAGS)
    counts, vel, _ = struct.unpack("<ihB", body)
    return EncoderSample(
        theta=(counts - cfg.encoder_zero_offset) * cfg.rad_per_count,
        theta_dot=vel * cfg.velocity_lsb,
        counts=counts,
        counter=counter,
        valid=bool(flags & FLAG_VALID),
        saturated=bool(flags & FLAG_SATURATED),
    )


def encode_load_cell(force: float, counter: int, cfg: WireConfig = WireConfig(), valid: bool = True) -> bytes:
    """Load-cell frame for a rod force [N]."""
    raw, sat = _sat(force / cfg.force_lsb, -(1 << 31), (1 << 31) - 1)
    flags = (FLAG_VALID if valid else 0) | (FLAG_SATURATED if sat else 0)
    body = struct.pack("<iB", raw, _status(counter, flags, _SENSOR_FLAGS))
    return body + bytes([_frame_crc(cfg.load_cell_id, body)])


def decode_load_cell(can_id: int, data: bytes, cfg: WireConfig = WireConfig()) -> LoadCellSample:
    body, counter, flags = _check_frame(can_id, cfg.load_cell_id, data, 6, _SENSOR_FLAGS)
    raw, _ = struct.unpack("<iB", body)
    return LoadCellSample(
        force=raw * cfg.force_lsb,
        raw=raw,
        counter=counter,
        valid=bool(flags & FLAG_VALID),
        saturated=bool(flags & FLAG_SATURATED),
    )


# --- command frames ---------------------------------------------------------------------


@dataclass(frozen=True)
class ValveCommand:
    """Decoded valve frame: spool command in [-1, 1] (+-10 V); enable False = safe state."""

    spool: float
    raw: int
    counter: int
    enable: bool


@dataclass(frozen=True)
class TorqueCommand:
    """Decoded torque frame: hub torque [N m]; enable False = drive off."""

    torque: float
    raw: int
    counter: int
    enable: bool


def encode_valve(spool: float, counter: int, enable: bool = True, cfg: WireConfig = WireConfig()) -> bytes:
    """Valve frame.  |spool| > 1 is refused (the caller clips and says so), NaN too."""
    if not math.isfinite(spool) or abs(spool) > 1.0:
        raise WireFormatError(f"spool command must be finite and in [-1, 1], got {spool!r}")
    raw = int(round(spool * 32767))
    body = struct.pack("<hB", raw, _status(counter, FLAG_ENABLE if enable else 0, _COMMAND_FLAGS))
    return body + bytes([_frame_crc(cfg.valve_id, body)])


def decode_valve(can_id: int, data: bytes, cfg: WireConfig = WireConfig()) -> ValveCommand:
    body, counter, flags = _check_frame(can_id, cfg.valve_id, data, 4, _COMMAND_FLAGS)
    raw, _ = struct.unpack("<hB", body)
    if raw == -32768:
        raise WireFormatError("valve frame: raw -32768 is outside the +-32767 full scale")
    enable = bool(flags & FLAG_ENABLE)
    if not enable and raw != 0:
        # A disabled frame must carry the safe value; anything else is a corrupted producer.
        raise WireFormatError("valve frame: disabled but spool command not zero")
    return ValveCommand(spool=raw / 32767.0, raw=raw, counter=counter, enable=enable)


def encode_torque(torque: float, counter: int, enable: bool = True, cfg: WireConfig = WireConfig()) -> bytes:
    """Torque frame for a hub torque [N m] (refuses values outside the int32 range)."""
    raw, sat = _sat(torque / cfg.torque_lsb if math.isfinite(torque) else torque, -(1 << 31) + 1, (1 << 31) - 1)
    if sat:
        raise WireFormatError(f"torque {torque!r} N m outside the frame's range")
    body = struct.pack("<iB", raw, _status(counter, FLAG_ENABLE if enable else 0, _COMMAND_FLAGS))
    return body + bytes([_frame_crc(cfg.torque_id, body)])


def decode_torque(can_id: int, data: bytes, cfg: WireConfig = WireConfig()) -> TorqueCommand:
    body, counter, flags = _check_frame(can_id, cfg.torque_id, data, 6, _COMMAND_FLAGS)
    raw, _ = struct.unpack("<iB", body)
    if raw == -(1 << 31):
        raise WireFormatError("torque frame: raw INT32_MIN is reserved")
    enable = bool(flags & FLAG_ENABLE)
    if not enable and raw != 0:
        raise WireFormatError("torque frame: disabled but torque not zero")
    return TorqueCommand(torque=raw * cfg.torque_lsb, raw=raw, counter=counter, enable=enable)


# --- tracker line -------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerSample:
    """Decoded tracker line.  ``beam_ok`` False means no position (x, y, z are None)."""

    seq: int
    stamp: float
    beam_ok: bool
    x: float | None = None
    y: float | None = None
    z: float | None = None


#: |coordinate| bound [m]: the AT960-LR measures out to 80 m; anything beyond is corrupt.
TRACKER_MAX_RANGE = 80.0

_NUM = r"-?(?:0|[1-9][0-9]{0,5})(?:\.[0-9]{1,9})?"
_TRACKER_RE = re.compile(
    r"\$TRK,(0|[1-9][0-9]{0,9}),((?:0|[1-9][0-9]{0,11})(?:\.[0-9]{1,9})?),"
    rf"({_NUM})?,({_NUM})?,({_NUM})?,(OK|BI)\*([0-9A-F]{{2}})\r\n"
)


def _nmea_checksum(payload: bytes) -> int:
    c = 0
    for b in payload:
        c ^= b
    return c


def encode_tracker_line(seq: int, stamp: float, position: tuple[float, float, float] | None) -> bytes:
    """One tracker line; ``position=None`` encodes a beam interrupt."""
    if not (isinstance(seq, int) and 0 <= seq <= 0xFFFFFFFF):
        raise WireFormatError(f"seq must be a uint32, got {seq!r}")
    if not (math.isfinite(stamp) and 0.0 <= stamp < 1e12):
        raise WireFormatError(f"stamp must be finite and in [0, 1e12) s, got {stamp!r}")
    if position is None:
        fields_ = ",,,BI"
    else:
        if len(position) != 3:
            raise WireFormatError("position must be (x, y, z)")
        for v in position:
            if not (math.isfinite(v) and abs(v) <= TRACKER_MAX_RANGE):
                raise WireFormatError(f"position component {v!r} not finite or beyond {TRACKER_MAX_RANGE} m")
        fields_ = ",".join(_fmt(v) for v in position) + ",OK"
    payload = f"TRK,{seq},{stamp:.9f},{fields_}".encode("ascii")
    return b"$" + payload + b"*%02X\r\n" % _nmea_checksum(payload)


def _fmt(v: float) -> str:
    s = f"{v:.9f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]  # "-0.000000000" is not in the grammar's canonical form
    return s


def decode_tracker_line(line: bytes) -> TrackerSample:
    """Decode one complete line (terminator included)."""
    if not isinstance(line, (bytes, bytearray)):
        raise WireFormatError("tracker line must be bytes")
    if len(line) > TRACKER_MAX_LINE:
        raise WireFormatError(f"tracker line longer than {TRACKER_MAX_LINE} bytes")
    try:
        text = bytes(line).decode("ascii")
    except UnicodeDecodeError as exc:
        raise WireFormatError("tracker line is not ASCII") from exc
    m = _TRACKER_RE.fullmatch(text)
    if m is None:
        raise WireFormatError(f"tracker line does not match the grammar: {text[:40]!r}")
    star = text.index("*")
    if _nmea_checksum(line[1:star]) != int(m.group(7), 16):
        raise WireFormatError("tracker line checksum mismatch")
    seq = int(m.group(1))
    if seq > 0xFFFFFFFF:
        raise WireFormatError("tracker seq beyond uint32")
    stamp = float(m.group(2))
    status = m.group(6)
    coords = m.group(3, 4, 5)
    if status == "BI":
        if any(c is not None for c in coords):
            raise WireFormatError("beam-interrupt line must not carry a position")
        return TrackerSample(seq=seq, stamp=stamp, beam_ok=False)
    if any(c is None for c in coords):
        raise WireFormatError("valid tracker line lacks a coordinate")
    x, y, z = (float(c) for c in coords)
    for v in (x, y, z):
        if abs(v) > TRACKER_MAX_RANGE:
            raise WireFormatError(f"tracker coordinate {v} beyond {TRACKER_MAX_RANGE} m")
    return TrackerSample(seq=seq, stamp=stamp, beam_ok=True, x=x, y=y, z=z)


@dataclass
class TrackerLineSplitter:
    """Split a byte stream into tracker lines; oversize garbage is dropped and counted.

    ``feed`` returns complete candidate lines (each ending in ``\\r\\n``); feed them to
    :func:`decode_tracker_line`.  ``overflows`` counts discarded runs of bytes that
    did not form a line within ``TRACKER_MAX_LINE`` bytes.
    """

    buffer: bytearray = field(default_factory=bytearray)
    overflows: int = 0

    def feed(self, chunk: bytes) -> list[bytes]:
        self.buffer += chunk
        out = []
        while True:
            i = self.buffer.find(b"\n")
            if i < 0:
                if len(self.buffer) > TRACKER_MAX_LINE:
                    # Keep only a possible line start so one long garbage run costs one error.
                    j = self.buffer.rfind(b"$")
                    self.buffer = self.buffer[j:] if j > 0 and len(self.buffer) - j <= TRACKER_MAX_LINE else bytearray()
                    self.overflows += 1
                break
            line = bytes(self.buffer[: i + 1])
            del self.buffer[: i + 1]
            if len(line) > TRACKER_MAX_LINE:
                self.overflows += 1
                continue
            out.append(line)
        return out
