"""rosbag2 recording core (ROS-free): a writer thread over ``rosbags``, crash
recovery, and one reader for clean and crash-cut bags.

- :class:`BagRecorder` takes serialized CDR messages from any thread
  (``put`` never blocks: a full queue counts a drop per topic) and writes them
  from one thread with the ``rosbags`` writer, mcap (default) or sqlite3.
  mcap chunks are zstd-compressed (``compression="zstd"``, rosbag2's
  ``--compression-mode storage`` equivalent: the MCAP chunk records carry
  ``zstd``, every MCAP reader and ``ros2 bag`` decode them) unless
  ``compression="none"``. Each topic's connection is written with the QoS its
  publishers offered (``set_qos``, rosbag2's ``offered_qos_profiles`` in
  metadata.yaml and in the MCAP channel): the connection is created at the
  topic's first message (by then the publishers are known) or at ``close()``.
  Every ``flush_period`` it makes what it has written durable on disk: mcap
  closes the pending chunk and flushes the file; sqlite3 commits. rosbags only
  does this at ``close()`` (1 MiB chunks / one transaction), so without it a
  crash would lose everything.
- A bag cut short by a crash (SIGKILL, power loss) has no ``metadata.yaml``
  and, for mcap, no summary/footer. :func:`iter_bag` reads it anyway, up to the
  last complete chunk / commit, and :func:`recover_bag` rewrites it as a
  clean bag (the original directory is kept as ``<bag>.crashed``).

The pinned rosbags (0.11.9) internals used: ``Writer.storage`` with
``McapWriter.close_chunk()/.bio`` and ``Sqlite3Writer.conn``.
"""

from __future__ import annotations

import queue
import shutil
import sqlite3
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional, Sequence

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from flexarm_node import topics

# The interface table of docs/CONTRACTS.md: what the recorder takes by default.
#: name -> type of the interface topics (the contract's home: flexarm_node.topics)
INTERFACE_TOPICS: dict[str, str] = topics.types(*topics.INTERFACE)

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
#: chunk compression of mcap bags: zstd by default (benchmarks/bench_recorder.py --compression:
#: see docs/analysis.md for what it costs the recorder)
COMPRESSIONS = ("zstd", "none")
DEFAULT_COMPRESSION = "zstd"


def qos_from_rclpy(profile) -> Qos:
    """An rclpy QoSProfile (e.g. a TopicEndpointInfo's) as rosbags' Qos (names map 1:1)."""

    def t(d) -> QosTime:
        ns = int(getattr(d, "nanoseconds", 0))
        return QosTime(*divmod(ns, 1_000_000_000))

    def enum(cls, policy):
        try:
            return cls[policy.name]
        except KeyError:
            return cls.UNKNOWN

    return Qos(
        history=enum(QosHistory, profile.history),
        depth=int(profile.depth),
        reliability=enum(QosReliability, profile.reliability),
        durability=enum(QosDurability, profile.durability),
        deadline=t(profile.deadline),
        lifespan=t(profile.lifespan),
        liveliness=enum(QosLiveliness, profile.liveliness),
        liveliness_lease_duration=t(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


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
class TopicStats:
    msgtype: str
    received: int = 0
    written: int = 0
    dropped: int = 0  # queue full: the writer thread fell behind


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    timestamp: int  # ns, receive time on the recorder's clock
    data: bytes  # CDR


class BagRecorder:
    """Thread-safe rosbag2 writer fed through a bounded queue."""

    def __init__(
        self,
        path,
        storage: str = "mcap",
        queue_size: int = 200_000,
        flush_period: float = 0.5,
        compression: str | None = None,
    ):
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if compression is None:
            compression = DEFAULT_COMPRESSION if storage == "mcap" else "none"
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, got {compression!r}")
        if compression != "none" and storage != "mcap":
            raise ValueError(
                f"compression {compression} is for mcap chunks; sqlite3 bags are "
                "written uncompressed (compression none)"
            )
        self.compression = compression
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if not flush_period > 0:
            raise ValueError("flush_period must be > 0 s")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag {self.path} already exists; refusing to overwrite it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.storage = storage
        self.flush_period = float(flush_period)
        self._conns: dict[str, object] = {}
        self._qos: dict[str, list] = {}  # topic -> offered QoS (rosbags Qos), set before its first put
        self.stats: dict[str, TopicStats] = {}
        self._q: "queue.Queue[tuple[str, int, bytes]]" = queue.Queue(maxsize=queue_size)
        # Registrations go to the writer thread too: sqlite3 objects may only be
        # used by the thread that made them, so the Writer lives in one thread.
        self._ctl: "queue.Queue[tuple]" = queue.Queue()
        self._stop = threading.Event()
        self._error: Optional[BaseException] = None
        self.flushes = 0
        self.compression_cpu_s = 0.0  # writer-thread CPU time spent compressing chunks
        self._types: dict[str, str] = {}
        self._closed = False
        ready: "queue.Queue[Optional[BaseException]]" = queue.Queue()
        self._thread = threading.Thread(target=self._run, args=(ready,), name="bag-writer", daemon=True)
        self._thread.start()
        err = ready.get()
        if err is not None:
            raise BagError(f"cannot open bag {self.path}: {err}") from err

    # -- producer side (any thread) -------------------------------------
    def add_topic(self, topic: str, msgtype: str, timeout: float = 10.0) -> None:
        """Register a topic (idempotent; a different type for a known topic is an error)."""
        st = self.stats.get(topic)
        if st is not None:
            if st.msgtype != msgtype:
                raise BagError(f"topic {topic} already recorded as {st.msgtype}, not {msgtype}")
            return
        if self._closed or not self._thread.is_alive():
            raise BagError("recorder is closed")
        self._register_on_writer(topic, msgtype, timeout)
        self.stats[topic] = TopicStats(msgtype)

    def _register_on_writer(self, topic: str, msgtype: str, timeout: float) -> None:
        """Have the writer thread open ``topic``'s connection as ``msgtype``; raise on failure."""
        done: "queue.Queue[Optional[BaseException]]" = queue.Queue()
        self._ctl.put((topic, msgtype, done))
        try:
            err = done.get(timeout=timeout)
        except queue.Empty:
            raise BagError(f"writer thread did not register {topic} within {timeout} s") from None
        if err is not None:
            raise BagError(f"cannot record {topic} [{msgtype}]: {err}") from err

    def retype(self, topic: str, msgtype: str, timeout: float = 10.0) -> None:
        """Record ``topic`` as ``msgtype`` instead (its graph type turned out to differ from the
        one it was registered with); only before its first message was written."""
        st = self.stats.get(topic)
        if st is None:
            raise BagError(f"topic {topic} not registered")
        if st.msgtype == msgtype:
            return
        if st.written or st.received or topic in self._conns:
            raise BagError(f"{topic} already has messages as {st.msgtype}")
        self._register_on_writer(topic, msgtype, timeout)
        st.msgtype = msgtype

    def set_qos(self, topic: str, profiles) -> None:
        """The QoS the topic's publishers offer (rosbags ``Qos`` or rclpy ``QoSProfile``), recorded
        with the topic; takes effect if set before the topic's first message is written."""
        self._qos[topic] = [p if isinstance(p, Qos) else qos_from_rclpy(p) for p in profiles]

    def put(self, topic: str, timestamp_ns: int, data: bytes) -> bool:
        """Queue one message; False (and a counted drop) if the queue is full."""
        st = self.stats.get(topic)
        if st is None:
            raise BagError(f"topic {topic} not registered")
        st.received += 1
        if self._closed:
            st.dropped += 1
            return False
        try:
            self._q.put_nowait((topic, int(timestamp_ns), bytes(data)))
            return True
        except queue.Full:
            st.dropped += 1
            return False

    @property
    def error(self) -> Optional[BaseException]:
        return self._error

    @property
    def queue_depth(self) -> int:
        return self._q.qsize()

    def totals(self) -> dict:
        stats = list(self.stats.values())
        return {
            "received": sum(s.received for s in stats),
            "written": sum(s.written for s in stats),
            "dropped": sum(s.dropped for s in stats),
            "queued": self._q.qsize(),
        }

    # -- writer thread ---------------------------------------------------
    def _flush(self, writer) -> None:
        st = writer.storage
        if self.storage == "mcap":
            if st.chunk.bio.tell():
                st.close_chunk()
            st.bio.flush()
        else:
            st.conn.commit()
        self.flushes += 1

    def _time_compressor(self, storage) -> None:
        """Count the writer thread's CPU time in zstd (``compression_cpu_s``: what compression
        costs, measured where it runs)."""
        inner = storage.compressor

        def timed(data):
            t0 = time.thread_time()
            try:
                return inner(data)
            finally:
                self.compression_cpu_s += time.thread_time() - t0

        storage.compressor = timed

    def _register_pending(self, writer) -> None:
        while True:
            try:
                topic, msgtype, done = self._ctl.get_nowait()
            except queue.Empty:
                return
            try:
                typestore().generate_msgdef(msgtype, ros_version=2)  # unknown type: refused now
                self._types[topic] = msgtype
                done.put(None)
            except Exception as exc:  # unknown type etc.: the caller gets it
                done.put(exc)

    def _connection(self, writer, topic: str):
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = writer.add_connection(
                topic, self._types[topic], typestore=typestore(), offered_qos_profiles=self._qos.get(topic, [])
            )
        return conn

    def _run(self, ready) -> None:
        try:
            writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
            if self.compression == "zstd":
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            writer.open()
            if self.compression == "zstd":
                self._time_compressor(writer.storage)
        except BaseException as exc:
            ready.put(exc)
            return
        ready.put(None)
        last_flush = time.monotonic()
        try:
            while True:
                self._register_pending(writer)
                try:
                    item = self._q.get(timeout=0.02)
                except queue.Empty:
                    item = None
                if item is not None:
                    n = 0
                    while True:
                        topic, ts, data = item
                        writer.write(self._connection(writer, topic), ts, data)
                        self.stats[topic].written += 1
                        n += 1
                        if n >= 5000:
                            break
                        try:
                            item = self._q.get_nowait()
                        except queue.Empty:
                            break
                now = time.monotonic()
                if now - last_flush >= self.flush_period:
                    self._flush(writer)
                    last_flush = now
                if self._stop.is_set() and self._q.empty():
                    break
        except BaseException as exc:  # disk full etc.: kept for the node to report
            self._error = exc
        finally:
            try:
                self._register_pending(writer)
                for topic in list(self._types):  # topics without a message: in the bag all the same
                    self._connection(writer, topic)
            except BaseException as exc:
                if self._error is None:
                    self._error = exc
            try:
                writer.close()
            except BaseException as exc:
                if self._error is None:
                    self._error = exc

    def close(self, timeout: float = 60.0) -> None:
        """Drain the queue, write the summary and metadata.yaml. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise BagError(f"bag writer did not finish within {timeout} s")
        if self._error is not None:
            raise BagError(f"bag writer failed: {self._error}") from self._error


# ------------------------------------------------------------------ reading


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
    parts = [p for p in text.split("\n" + "=" * 80 + "\n")]
    types = dict(get_types_from_msg(parts[0], msgtype))
    for p in parts[1:]:
        head, _, body = p.partition("\n")
        name = head.removeprefix("MSG: ").strip()
        if "/msg/" not in name and name.count("/") == 1:
            name = name.replace("/", "/msg/")
        types.update(get_types_from_msg(body, name))
    ts.register(types)


def _scan_mcap(path: Path) -> Iterator[BagMessage]:
    """Messages of an mcap file in file order, tolerant of a cut-off end: stops at
    the first incomplete top-level record (what a crash leaves)."""
    data = path.read_bytes()
    if not data.startswith(_MCAP_MAGIC):
        raise BagError(f"{path}: not an mcap file")
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, tuple[str, str]] = {}

    def records(buf, o, end):
        while o + 9 <= end:
            op = buf[o]
            n = struct.unpack_from("<Q", buf, o + 1)[0]
            if o + 9 + n > end:
                return  # cut short: everything before is intact
            yield op, memoryview(buf)[o + 9 : o + 9 + n]
            o += 9 + n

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

    o = len(_MCAP_MAGIC)
    for op, rec in records(data, o, len(data)):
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
            for iop, irec in records(payload, 0, len(payload)):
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


def _data_files(path: Path) -> list[Path]:
    files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
    if not files:
        raise BagError(f"{path}: no .mcap or .db3 file in the bag directory")
    return files


def bag_is_complete(path) -> bool:
    return (Path(path) / "metadata.yaml").is_file()


def iter_bag(path, topics: Optional[Sequence[str]] = None) -> Iterator[BagMessage]:
    """All messages of a bag in timestamp order (raw CDR), clean or crash-cut.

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
    for f in _data_files(path):
        scan = _scan_mcap(f) if f.suffix == ".mcap" else _scan_sqlite(f)
        try:
            msgs.extend(m for m in scan if want is None or m.topic in want)
        except (ValueError, struct.error, sqlite3.DatabaseError) as exc:
            raise BagError(f"{f}: unreadable ({exc})") from exc
    msgs.sort(key=lambda m: m.timestamp)  # stable: keeps file order on equal stamps
    yield from msgs


def bag_topics(path) -> dict[str, str]:
    """topic → type of a bag (clean or crash-cut)."""
    path = Path(path)
    if bag_is_complete(path):
        from rosbags.rosbag2 import Reader

        with Reader(path) as reader:
            return {c.topic: c.msgtype for c in reader.connections}
    return {m.topic: m.msgtype for m in iter_bag(path)}


def bag_qos(path) -> dict[str, list]:
    """topic -> the offered QoS profiles (rosbags ``Qos``) recorded in a clean bag's metadata
    ({} for a crash-cut bag or topics recorded without them)."""
    path = Path(path)
    if not bag_is_complete(path):
        return {}
    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:
        return {c.topic: list(getattr(c.ext, "offered_qos_profiles", []) or []) for c in reader.connections}


def bag_compression(path) -> dict[str, int]:
    """Chunk compression -> count of chunks, of the mcap files of a bag ({'': n} uncompressed)."""
    out: dict[str, int] = {}
    for f in sorted(Path(path).glob("*.mcap")):
        data = f.read_bytes()
        o = len(_MCAP_MAGIC)
        while o + 9 <= len(data):
            op = data[o]
            n = struct.unpack_from("<Q", data, o + 1)[0]
            if o + 9 + n > len(data):
                break
            if op == 0x06:
                rec = data[o + 9 : o + 9 + n]
                comp, _ = _str(rec, 28)
                out[comp] = out.get(comp, 0) + 1
            elif op in (0x0F, 0x02):
                break
            o += 9 + n
    return out


def recover_bag(path, storage: Optional[str] = None, compression: Optional[str] = None) -> dict:
    """Rewrite a crash-cut bag as a clean one in place; the original directory is
    kept as ``<bag>.crashed``. Returns {'messages': n, 'topics': {...}}."""
    path = Path(path)
    if bag_is_complete(path):
        raise BagError(f"{path} has metadata.yaml: nothing to recover")
    files = _data_files(path)
    if storage is None:
        storage = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
    msgs = list(iter_bag(path))
    crashed = path.with_name(path.name + ".crashed")
    if crashed.exists():
        raise BagError(f"{crashed} exists; move it away first")
    path.rename(crashed)
    try:
        w = Writer(path, version=9, storage_plugin=STORAGES[storage])
        if (compression or (DEFAULT_COMPRESSION if storage == "mcap" else "none")) == "zstd":
            w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        w.open()
        conns = {}
        counts: dict[str, int] = {}
        for m in msgs:
            if m.topic not in conns:
                conns[m.topic] = w.add_connection(m.topic, m.msgtype, typestore=typestore())
                counts[m.topic] = 0
            w.write(conns[m.topic], m.timestamp, m.data)
            counts[m.topic] += 1
        w.close()
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        crashed.rename(path)
        raise
    return {"messages": len(msgs), "topics": counts, "original": str(crashed)}


def deserialize(msg: BagMessage):
    """Decode a message's CDR with rosbags (no rclpy needed)."""
    return typestore().deserialize_cdr(msg.data, msg.msgtype)


def main(argv=None) -> int:
    """``python -m flexarm_bringup.recorder info|recover BAG``: inspect a bag, or
    rewrite a crash-cut one as a clean bag (the original kept as BAG.crashed)."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m flexarm_bringup.recorder", description="inspect or recover a rosbag2 (clean or crash-cut)"
    )
    ap.add_argument("action", choices=("info", "recover"))
    ap.add_argument("bag")
    a = ap.parse_args(argv)
    try:
        if a.action == "recover":
            r = recover_bag(a.bag)
            print(f"recovered {r['messages']} messages into {a.bag} (original: {r['original']})")
            for t, n in sorted(r["topics"].items()):
                print(f"  {t}: {n}")
            return 0
        counts: dict[str, list] = {}
        for m in iter_bag(a.bag):
            c = counts.setdefault(m.topic, [m.msgtype, 0, m.timestamp, m.timestamp])
            c[1] += 1
            c[3] = m.timestamp
        state = "complete" if bag_is_complete(a.bag) else "no metadata.yaml (crash-cut?)"
        chunks = bag_compression(a.bag)
        comp = (
            ", chunks: " + ", ".join(f"{n} {c or 'uncompressed'}" for c, n in sorted(chunks.items())) if chunks else ""
        )
        print(f"{a.bag}: {state}, {sum(c[1] for c in counts.values())} messages{comp}")
        qos = bag_qos(a.bag)
        for t, (ty, n, t0, t1) in sorted(counts.items()):
            offered = qos.get(t) or []
            q = (
                (
                    " (offered: "
                    + "; ".join(f"{p.reliability.name.lower()}, {p.durability.name.lower()}" for p in offered)
                    + ")"
                )
                if offered
                else ""
            )
            print(f"  {t} [{ty}]: {n} messages over {(t1 - t0) * 1e-9:.3f} s{q}")
        return 0
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
