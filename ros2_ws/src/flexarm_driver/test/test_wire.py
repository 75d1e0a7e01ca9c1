"""Wire formats: round trips, reference values, and hostile input (hypothesis)."""

import math
import struct

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from wire_reference import bitwise_crc8

from flexarm_driver import wire
from flexarm_driver.wire import (
    TRACKER_MAX_LINE,
    TrackerLineSplitter,
    WireConfig,
    WireFormatError,
    crc8_sae_j1850,
    decode_encoder,
    decode_load_cell,
    decode_torque,
    decode_tracker_line,
    decode_valve,
    encode_encoder,
    encode_load_cell,
    encode_torque,
    encode_tracker_line,
    encode_valve,
)

CFG = WireConfig()
counters = st.integers(0, 15)


def test_crc_check_value():
    # Catalogue check value of CRC-8/SAE-J1850 for "123456789".
    assert crc8_sae_j1850(b"123456789") == 0x4B


@given(st.binary(max_size=16))
def test_crc_matches_bitwise(data):
    assert crc8_sae_j1850(data) == bitwise_crc8(data)


def test_encoder_layout_by_hand():
    # theta = 1000 counts, velocity -5 LSB, counter 3, valid: body = <i h B>
    th = 1000 * 2 * math.pi / (1 << 18)
    f = encode_encoder(th, -5e-4, 3, CFG)
    assert f[:7] == struct.pack("<ihB", 1000, -5, 0x13)
    assert f[7] == bitwise_crc8(b"\x81\x01" + f[:7])
    s = decode_encoder(0x181, f, CFG)
    assert s.counts == 1000 and s.counter == 3 and s.valid and not s.saturated
    assert s.theta == pytest.approx(th) and s.theta_dot == pytest.approx(-5e-4)


@given(st.floats(-10, 10), st.floats(-3.2, 3.2), counters, st.booleans())
def test_encoder_round_trip(theta, theta_dot, counter, valid):
    s = decode_encoder(CFG.encoder_id, encode_encoder(theta, theta_dot, counter, CFG, valid), CFG)
    assert abs(s.theta - theta) <= 0.5 * CFG.rad_per_count + 1e-12
    assert abs(s.theta_dot - theta_dot) <= 0.5 * CFG.velocity_lsb + 1e-12
    assert s.counter == counter and s.valid == valid and not s.saturated


def test_encoder_saturation_flagged():
    s = decode_encoder(CFG.encoder_id, encode_encoder(0.1, 50.0, 0, CFG), CFG)
    assert s.saturated  # velocity beyond int16: flagged, never silently wrapped


@given(st.floats(-2e5, 2e5), counters)
def test_load_cell_round_trip(force, counter):
    s = decode_load_cell(CFG.load_cell_id, encode_load_cell(force, counter, CFG), CFG)
    assert abs(s.force - force) <= 0.5 * CFG.force_lsb + 1e-9 and s.valid and s.counter == counter


@given(st.floats(-1, 1), counters)
def test_valve_round_trip(u, counter):
    c = decode_valve(CFG.valve_id, encode_valve(u, counter, True, CFG), CFG)
    assert abs(c.spool - u) <= 0.5 / 32767 + 1e-12 and c.enable and c.counter == counter


def test_valve_refuses_bad_commands():
    for bad in (float("nan"), float("inf"), 1.0001, -2.0):
        with pytest.raises(WireFormatError):
            encode_valve(bad, 0, True, CFG)
    safe = decode_valve(CFG.valve_id, encode_valve(0.0, 1, False, CFG), CFG)
    assert not safe.enable and safe.spool == 0.0


@given(st.floats(-1e5, 1e5), counters)
def test_torque_round_trip(tau, counter):
    c = decode_torque(CFG.torque_id, encode_torque(tau, counter, True, CFG), CFG)
    assert abs(c.torque - tau) <= 0.5 * CFG.torque_lsb + 1e-9


DECODERS = [
    (decode_encoder, CFG.encoder_id, 8),
    (decode_load_cell, CFG.load_cell_id, 6),
    (decode_valve, CFG.valve_id, 4),
    (decode_torque, CFG.torque_id, 6),
]


@settings(max_examples=400)
@given(st.sampled_from(DECODERS), st.binary(max_size=12), st.integers(0, 0x7FF))
def test_random_frames_never_crash(dec, data, can_id):
    fn, good_id, dlc = dec
    try:
        out = fn(can_id, data, CFG)
    except WireFormatError:
        return
    # Anything accepted is well-formed: right id, length and CRC.
    assert can_id == good_id and len(data) == dlc
    assert data[-1] == bitwise_crc8(struct.pack("<H", can_id) + data[:-1])
    assert out.counter == data[-2] & 0x0F


def _valid_frames():
    return st.one_of(
        st.builds(
            lambda t, c: (decode_encoder, CFG.encoder_id, encode_encoder(t, 0.01, c, CFG)), st.floats(-3, 3), counters
        ),
        st.builds(
            lambda f, c: (decode_load_cell, CFG.load_cell_id, encode_load_cell(f, c, CFG)),
            st.floats(-1e4, 1e4),
            counters,
        ),
        st.builds(lambda u, c: (decode_valve, CFG.valve_id, encode_valve(u, c, True, CFG)), st.floats(-1, 1), counters),
        st.builds(
            lambda t, c: (decode_torque, CFG.torque_id, encode_torque(t, c, True, CFG)), st.floats(-1e4, 1e4), counters
        ),
    )


@settings(max_examples=300)
@given(_valid_frames(), st.data())
def test_corrupted_truncated_oversized_frames_rejected(frame, data):
    fn, can_id, good = frame
    kind = data.draw(st.sampled_from(["flip", "truncate", "extend", "wrong_id"]))
    if kind == "flip":
        i = data.draw(st.integers(0, len(good) - 1))
        bit = data.draw(st.integers(0, 7))
        bad = bytearray(good)
        bad[i] ^= 1 << bit
        bad = bytes(bad)
        with pytest.raises(WireFormatError):  # a CRC-8 catches every single-bit error
            fn(can_id, bad, CFG)
    elif kind == "truncate":
        n = data.draw(st.integers(0, len(good) - 1))
        with pytest.raises(WireFormatError):
            fn(can_id, good[:n], CFG)
    elif kind == "extend":
        extra = data.draw(st.binary(min_size=1, max_size=4))
        with pytest.raises(WireFormatError):
            fn(can_id, good + extra, CFG)
    else:
        other = data.draw(st.integers(0, 0x7FF))
        assume(other != can_id)
        with pytest.raises(WireFormatError):
            fn(other, good, CFG)


def test_non_bytes_rejected():
    with pytest.raises(WireFormatError):
        decode_encoder(CFG.encoder_id, "12345678", CFG)


def test_wire_config_validation():
    assert WireConfig.from_dict({"encoder_id": 0x191}).encoder_id == 0x191
    with pytest.raises(WireFormatError):
        WireConfig(encoder_id=0x800)
    with pytest.raises(WireFormatError):
        WireConfig(valve_id=0x181)  # duplicate of the encoder id
    with pytest.raises(WireFormatError):
        WireConfig(force_lsb=0.0)
    with pytest.raises(WireFormatError):
        WireConfig.from_dict({"encoder_idd": 1})


# --- tracker line ------------------------------------------------------------------------

coord = st.floats(-80, 80, allow_nan=False)


@given(st.integers(0, 0xFFFFFFFF), st.floats(0, 1e6), coord, coord, coord)
def test_tracker_round_trip(seq, stamp, x, y, z):
    line = encode_tracker_line(seq, stamp, (x, y, z))
    assert len(line) <= TRACKER_MAX_LINE
    s = decode_tracker_line(line)
    assert s.beam_ok and s.seq == seq
    assert s.stamp == pytest.approx(stamp, abs=1e-9 * max(1.0, stamp))
    for a, b in ((s.x, x), (s.y, y), (s.z, z)):
        assert abs(a - b) <= 5e-10 + 1e-15 * abs(b)


def test_tracker_by_hand_and_beam_interrupt():
    payload = b"TRK,7,1.500000000,4.500000000,-0.117000000,0.000000000,OK"
    cs = 0
    for b in payload:
        cs ^= b
    line = b"$" + payload + b"*%02X\r\n" % cs
    assert encode_tracker_line(7, 1.5, (4.5, -0.117, 0.0)) == line
    s = decode_tracker_line(line)
    assert (s.x, s.y, s.z) == (4.5, -0.117, 0.0)
    bi = decode_tracker_line(encode_tracker_line(8, 1.501, None))
    assert not bi.beam_ok and bi.x is None and bi.y is None


def test_tracker_refuses_hostile_lines():
    good = encode_tracker_line(1, 2.0, (1.0, 2.0, 3.0))
    bad_lines = [
        good[:-2] + b"\n",  # missing CR
        good.replace(b"*", b"#"),  # no checksum marker
        good.replace(b"OK", b"BI"),  # BI with data (checksum fixed below)
        b"$TRK,1,2.0,nan,1,1,OK*00\r\n",
        b"$TRK,1,2.0,1e3,1,1,OK*00\r\n",
        b"$TRK,1,2.0,99.0,1.0,1.0,OK*00\r\n",
        b"\xff" * 20 + b"\r\n",
        b"$" + b"9" * 200 + b"\r\n",
    ]
    # Give the hostile lines correct checksums so only the content is wrong.
    fixed = []
    for ln in bad_lines:
        if b"*" in ln and ln.startswith(b"$"):
            star = ln.index(b"*")
            cs = 0
            for b in ln[1:star]:
                cs ^= b
            ln = ln[: star + 1] + b"%02X" % cs + ln[star + 3 :]
        fixed.append(ln)
    for ln in fixed:
        with pytest.raises(WireFormatError):
            decode_tracker_line(ln)
    with pytest.raises(WireFormatError):
        decode_tracker_line(good[:-5] + b"00\r\n" if not good.endswith(b"*00\r\n") else good[:-4] + b"01\r\n")
    with pytest.raises(WireFormatError):
        encode_tracker_line(1, 1.0, (float("nan"), 0.0, 0.0))
    with pytest.raises(WireFormatError):
        encode_tracker_line(-1, 1.0, None)


@settings(max_examples=400)
@given(st.binary(max_size=200))
def test_tracker_random_bytes_never_crash(data):
    try:
        s = decode_tracker_line(data)
    except WireFormatError:
        return
    # Accepted only if it is its own canonical re-encoding's content (valid grammar + checksum).
    assert data.startswith(b"$TRK,") and data.endswith(b"\r\n")
    if s.beam_ok:
        assert all(math.isfinite(v) and abs(v) <= 80 for v in (s.x, s.y, s.z))


@settings(max_examples=200)
@given(
    st.lists(
        st.one_of(
            st.builds(lambda q, x: encode_tracker_line(q, 1.0, (x, 0.5, 0.0)), st.integers(0, 1000), coord),
            st.binary(max_size=300),
        ),
        max_size=8,
    ),
    st.integers(1, 64),
)
def test_splitter_on_hostile_stream(chunks, split):
    """Good lines survive arbitrary chunking and interleaved garbage; nothing crashes."""
    stream = b"".join(chunks)
    sp = TrackerLineSplitter()
    lines = []
    for i in range(0, len(stream), split):
        lines += sp.feed(stream[i : i + split])
    for ln in lines:
        assert len(ln) <= TRACKER_MAX_LINE and ln.endswith(b"\n")
        try:
            decode_tracker_line(ln)
        except WireFormatError:
            pass
    assert len(sp.buffer) <= TRACKER_MAX_LINE + split


def test_splitter_keeps_good_lines():
    a = encode_tracker_line(1, 1.0, (1.0, 2.0, 3.0))
    b = encode_tracker_line(2, 1.001, None)
    sp = TrackerLineSplitter()
    out = []
    for byte in b"junk" + a + b"x" * 500 + b:
        out += sp.feed(bytes([byte]))
    decoded = []
    for ln in out:
        try:
            decoded.append(decode_tracker_line(ln))
        except WireFormatError:
            pass
    assert [d.seq for d in decoded] == [2] or [d.seq for d in decoded] == [1, 2]
    assert sp.overflows >= 1
    assert wire.FLAG_VALID == 1
