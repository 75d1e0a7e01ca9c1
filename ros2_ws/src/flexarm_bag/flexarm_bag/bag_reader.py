"""Reading a rosbag2 as the recorder writes it (ROS-free): the project's one bag reader.

- :func:`iter_bag`: every message (raw CDR, receive time) in timestamp order, of a
  clean bag (rosbags' reader) or of one cut short by a crash (no ``metadata.yaml``
  and, for mcap, no summary/footer): its data files are scanned up to the last
  complete chunk / commit.
- :func:`bag_info`: the metadata (per-topic type, message count and offered QoS,
  start time); :func:`bag_topics`, :func:`bag_qos`, :func:`bag_start_ns`
  and :func:`bag_compression` are the parts callers ask for.
- :func:`deserialize`: a message's CDR with rosbags' type store (types a bag brings
  in its schemas are registered on reading); :func:`decode_fast`: stamp and numbers
  of the 1 kHz types without it (a 30-minute bag has millions of them, rosbags'
  generic deserializer costs ~36 us each), :func:`header_stamp_ns` the stamp alone.

Writing (and rewriting a crash-cut bag clean) is :mod:`flexarm_bag.bag_writer`.
"""

from __future__ import annotations

import sqlite3
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Sequence

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

_TYPESTORE = None


def typestore():
    """The ROS 2 Jazzy type store (cached), plus types registered from bags."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class BagError(RuntimeError):
    """A bag that cannot be written or read (with the reason)."""


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    timestamp: int  # ns, receive time on the recorder's clock
    data: bytes  # CDR


@dataclass(frozen=True)
class TopicInfo:
    msgtype: str
    count: int  # messages
    offered_qos: tuple = ()  # rosbags Qos the publishers offered (clean bags only)


@dataclass(frozen=True)
class BagInfo:
    path: Path
    complete: bool  # metadata.yaml written (closed cleanly, or recovered)
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    start_ns: Optional[int] = None  # receive time of the first message, None if empty

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


# ------------------------------------------------------------------ mcap / sqlite3 scanning


def _u16(b, o):
    return struct.unpack_from("<H", b, o)[0], o + 2


def _u32(b, o):
    return struct.unpack_from("<I", b, o)[0], o + 4


def _u64(b, o):
    return struct.unpack_from("<Q", b, o)[0], o + 8


def _str(b, o):
    n, o = _u32(b, o)
    if o + n > len(b):
        raise ValueError("string past record end")
    return bytes(b[o : o + n]).decode(), o + n


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _register_schema(msgtype: str, encoding: str, text: str) -> None:
    """Make a type from a bag's schema known to the type store if it is not."""
    ts = typestore()
    if msgtype in ts.fielddefs or encoding != "ros2msg":
        return
    # MCAP ros2msg: main definition, then "====\nMSG: pkg/msg/Name\n..." blocks.
    parts = text.split("\n" + "=" * 80 + "\n")
    types = dict(get_types_from_msg(parts[0], msgtype))
    for p in parts[1:]:
        head, _, body = p.partition("\n")
        name = head.removeprefix("MSG: ").strip()
        if "/msg/" not in name and name.count("/") == 1:
            name = name.replace("/", "/msg/")
        types.update(get_types_from_msg(body, name))
    ts.register(types)


def _records(buf, o, end):
    """(opcode, record body) of the mcap records in ``buf[o:end]``, up to the first cut-off one."""
    while o + 9 <= end:
        op = buf[o]
        n = struct.unpack_from("<Q", buf, o + 1)[0]
        if o + 9 + n > end:
            return  # cut short: everything before is intact
        yield op, memoryview(buf)[o + 9 : o + 9 + n]
        o += 9 + n


def _scan_mcap(path: Path) -> Iterator[BagMessage]:
    """Messages of an mcap file in file order, tolerant of a cut-off end: stops at
    the first incomplete top-level record (what a crash leaves)."""
    data = path.read_bytes()
    if not data.startswith(_MCAP_MAGIC):
        raise BagError(f"{path}: not an mcap file")
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, tuple[str, str]] = {}

    def handle(op, rec):
        if op == 0x03:
            sid, o = _u16(rec, 0)
            name, o = _str(rec, o)
            enc, o = _str(rec, o)
            n, o = _u32(rec, o)
            schemas[sid] = (name, enc, bytes(rec[o : o + n]).decode())
        elif op == 0x04:
            cid, o = _u16(rec, 0)
            sid, o = _u16(rec, o)
            topic, o = _str(rec, o)
            name, enc, text = schemas.get(sid, ("", "", ""))
            if name:
                _register_schema(name, enc, text)
            channels[cid] = (topic, name)
        elif op == 0x05:
            cid, o = _u16(rec, 0)
            _, o = _u32(rec, o)
            log_time, o = _u64(rec, o)
            topic, name = channels.get(cid, (None, None))
            if topic is None:
                raise BagError(f"{path}: message on unknown channel {cid}")
            return BagMessage(topic, name, log_time, bytes(rec[o + 8 :]))
        return None

    # A chunk's messages are released only once the message-index records that
    # follow it (written right after it, before the flush) confirm every
    # (channel, log time): rosbags writes no chunk CRC, and a tail that was cut
    # or zero-filled must not pass as data.
    pending: list[BagMessage] = []
    pending_keys: list[tuple[int, int]] = []
    indexed: list[tuple[int, int]] = []

    def release():
        nonlocal pending, pending_keys, indexed
        ok = sorted(pending_keys) == sorted(indexed)
        out = pending if ok else None
        pending, pending_keys, indexed = [], [], []
        return out

    for op, rec in _records(data, len(_MCAP_MAGIC), len(data)):
        if op == 0x07:
            cid, p = _u16(rec, 0)
            n, p = _u32(rec, p)
            if p + n > len(rec) or n % 16:
                return
            for k in range(n // 16):
                indexed.append((cid, struct.unpack_from("<Q", rec, p + 16 * k)[0]))
            continue
        if pending or indexed:
            ok = release()
            if ok is None:
                return  # index and chunk disagree: the valid data ends here
            yield from ok
        if op == 0x06:
            _, p = _u64(rec, 0)
            _, p = _u64(rec, p)
            usize, p = _u64(rec, p)
            crc, p = _u32(rec, p)
            comp, p = _str(rec, p)
            csize, p = _u64(rec, p)
            payload = bytes(rec[p : p + csize])
            if comp:  # chunks compressed elsewhere (lz4/zstd): rosbags checks size and crc
                from rosbags.rosbag2.storage_mcap import decompress

                try:
                    payload = decompress(payload, comp, usize, crc)
                except Exception as exc:
                    raise BagError(f"{path}: chunk not decodable: {exc}") from exc
            for iop, irec in _records(payload, 0, len(payload)):
                m = handle(iop, irec)
                if m is not None:
                    pending.append(m)
                    pending_keys.append((struct.unpack_from("<H", irec, 0)[0], m.timestamp))
        elif op in (0x0F, 0x02):  # data end / footer: the summary follows
            return
        else:
            m = handle(op, rec)
            if m is not None:
                yield m
    # End of file: a last chunk counts only if its index made it to disk.
    if pending or indexed:
        ok = release()
        if ok is not None:
            yield from ok


def _scan_sqlite(path: Path) -> Iterator[BagMessage]:
    """Messages of a rosbag2 sqlite3 file (committed rows only), by timestamp."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        topics = {r[0]: (r[1], r[2]) for r in con.execute("SELECT id, name, type FROM topics")}
        for tid, ts, data in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id"):
            name, msgtype = topics[tid]
            yield BagMessage(name, msgtype, int(ts), bytes(data))
    finally:
        con.close()


def data_files(path) -> list[Path]:
    """The .mcap / .db3 files of a bag directory (BagError if there is none)."""
    path = Path(path)
    files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
    if not files:
        raise BagError(f"{path}: no .mcap or .db3 file in the bag directory")
    return files


# ------------------------------------------------------------------ the bag


def bag_is_complete(path) -> bool:
    return (Path(path) / "metadata.yaml").is_file()


def iter_bag(path, topics: Optional[Sequence[str]] = None) -> Iterator[BagMessage]:
    """All messages of a bag (or of ``topics``) in timestamp order (raw CDR), clean or crash-cut.

    A clean bag is read with rosbags' reader; one without metadata.yaml by
    scanning its data files directly (see module doc).
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: not a bag directory")
    want = None if topics is None else set(topics)
    if bag_is_complete(path):
        from rosbags.rosbag2 import Reader

        try:
            with Reader(path) as reader:
                conns = [c for c in reader.connections if want is None or c.topic in want]
                for c in reader.connections:
                    if c.msgtype not in typestore().fielddefs and c.msgdef.data:
                        _register_schema(c.msgtype, "ros2msg", c.msgdef.data)
                for c, ts, data in reader.messages(connections=conns):
                    yield BagMessage(c.topic, c.msgtype, ts, bytes(data))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{path}: cannot read bag: {exc}") from exc
        return
    msgs = []
    for f in data_files(path):
        scan = _scan_mcap(f) if f.suffix == ".mcap" else _scan_sqlite(f)
        try:
            msgs.extend(m for m in scan if want is None or m.topic in want)
        except (ValueError, struct.error, sqlite3.DatabaseError) as exc:
            raise BagError(f"{f}: unreadable ({exc})") from exc
    msgs.sort(key=lambda m: m.timestamp)  # stable: keeps file order on equal stamps
    yield from msgs


def bag_info(path) -> BagInfo:
    """The metadata of a clean bag; of a crash-cut one, what a scan of its messages gives
    (no offered QoS: that lives in metadata.yaml)."""
    path = Path(path)
    if bag_is_complete(path):
        from rosbags.rosbag2 import Reader

        try:
            with Reader(path) as reader:
                topics: dict[str, TopicInfo] = {}
                for c in reader.connections:
                    qos = tuple(getattr(c.ext, "offered_qos_profiles", None) or ())
                    prev = topics.get(c.topic)
                    count = c.msgcount + (prev.count if prev else 0)
                    topics[c.topic] = TopicInfo(c.msgtype, count, (prev.offered_qos if prev else ()) + qos)
                start = None if reader.message_count == 0 else int(reader.start_time)
                return BagInfo(path, True, topics, start)
        except Exception as exc:
            raise BagError(f"{path}: cannot read bag: {exc}") from exc
    counts: dict[str, list] = {}
    start = None
    for m in iter_bag(path):
        c = counts.setdefault(m.topic, [m.msgtype, 0])
        c[1] += 1
        start = m.timestamp if start is None else start
    return BagInfo(path, False, {t: TopicInfo(ty, n) for t, (ty, n) in counts.items()}, start)


def bag_topics(path) -> dict[str, str]:
    """topic -> type of a bag (clean or crash-cut)."""
    return {t: i.msgtype for t, i in bag_info(path).topics.items()}


def bag_qos(path) -> dict[str, list]:
    """topic -> the offered QoS profiles (rosbags ``Qos``) recorded in a clean bag's metadata
    ({} for a crash-cut bag or topics recorded without them)."""
    if not bag_is_complete(path):
        return {}
    return {t: list(i.offered_qos) for t, i in bag_info(path).topics.items()}


def bag_start_ns(path) -> int:
    """Start time of a bag [ns] (metadata, or the first message of a crash-cut bag)."""
    start = bag_info(path).start_ns
    if start is None:
        raise BagError(f"{path}: bag is empty")
    return start


def bag_compression(path) -> dict[str, int]:
    """Chunk compression -> count of chunks, of the mcap files of a bag ({'': n} uncompressed)."""
    out: dict[str, int] = {}
    for f in sorted(Path(path).glob("*.mcap")):
        data = f.read_bytes()
        for op, rec in _records(data, len(_MCAP_MAGIC), len(data)):
            if op == 0x06:
                comp, _ = _str(rec, 28)
                out[comp] = out.get(comp, 0) + 1
            elif op in (0x0F, 0x02):
                break
    return out


# ------------------------------------------------------------------ decoding


def deserialize(msg: BagMessage):
    """Decode a message's CDR with rosbags (no rclpy needed)."""
    return typestore().deserialize_cdr(msg.data, msg.msgtype)


class _Cdr:
    """Sequential CDR reader (little or big endian, after the 4-byte encapsulation header)."""

    __slots__ = ("b", "o", "e")

    def __init__(self, raw: bytes):
        self.b, self.o, self.e = raw, 4, "<" if raw[1] & 1 else ">"

    def _align(self, n: int) -> None:
        r = (self.o - 4) % n  # alignment is relative to the payload, after the 4-byte header
        if r:
            self.o += n - r

    def u32(self) -> int:
        self._align(4)
        (v,) = struct.unpack_from(self.e + "I", self.b, self.o)
        self.o += 4
        return v

    def stamp_ns(self) -> int:
        sec, nsec = struct.unpack_from(self.e + "iI", self.b, self.o)
        self.o += 8
        return sec * 1_000_000_000 + nsec

    def string(self) -> None:
        n = self.u32()  # not `self.o += self.u32()`: that adds to the offset read before the call
        self.o += n

    def doubles(self, n: int | None = None) -> tuple:
        n = self.u32() if n is None else n
        if n:
            self._align(8)
        v = struct.unpack_from(f"{self.e}{n}d", self.b, self.o)
        self.o += 8 * n
        return v


def header_stamp_ns(cdr: bytes) -> int:
    """The leading builtin_interfaces/Time of a message [ns]: std_msgs/Header.stamp of a stamped
    message, or rosgraph_msgs/Clock.clock."""
    return _Cdr(cdr).stamp_ns()


def _joint_state(cdr: bytes) -> tuple[int, tuple]:
    c = _Cdr(cdr)
    st = c.stamp_ns()
    c.string()  # frame_id
    for _ in range(c.u32()):  # name[]
        c.string()
    return st, c.doubles() + c.doubles() + c.doubles()


def _point_stamped(cdr: bytes) -> tuple[int, tuple]:
    c = _Cdr(cdr)
    st = c.stamp_ns()
    c.string()
    return st, c.doubles(3)


def _float64(cdr: bytes) -> tuple[None, tuple]:
    return None, _Cdr(cdr).doubles(1)


#: msgtype -> cdr -> (header stamp [ns] or None, its numbers): JointState position + velocity +
#: effort, PointStamped x y z, Float64 data
FAST_DECODERS = {
    "sensor_msgs/msg/JointState": _joint_state,
    "geometry_msgs/msg/PointStamped": _point_stamped,
    "std_msgs/msg/Float64": _float64,
}


def decode_fast(msgtype: str, cdr: bytes) -> tuple[Optional[int], tuple]:
    """(header stamp [ns] or None, the numbers) of a message of one of :data:`FAST_DECODERS`'
    types, without rosbags (KeyError for another type)."""
    return FAST_DECODERS[msgtype](cdr)
