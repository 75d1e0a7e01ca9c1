"""Writing a rosbag2 (ROS-free): the recorder's writer thread over ``rosbags``, and crash recovery.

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
  and, for mcap, no summary/footer; :mod:`flexarm_bag.bag_reader` reads it
  anyway, and :func:`recover_bag` rewrites it as a clean bag (the original
  directory is kept as ``<bag>.crashed``).

The pinned rosbags (0.11.9) internals used: ``Writer.storage`` with
``McapWriter.close_chunk()/.bio`` and ``Sqlite3Writer.conn``.
"""

from __future__ import annotations

import queue
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from flexarm_bag.bag_reader import BagError, bag_is_complete, data_files, iter_bag, typestore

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


def _open_writer(path: Path, storage: str, compression: str) -> Writer:
    writer = Writer(path, version=9, storage_plugin=STORAGES[storage])
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    return writer


@dataclass
class TopicStats:
    msgtype: str
    received: int = 0
    written: int = 0
    dropped: int = 0  # queue full: the writer thread fell behind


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
            writer = _open_writer(self.path, self.storage, self.compression)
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


def recover_bag(path, storage: Optional[str] = None, compression: Optional[str] = None) -> dict:
    """Rewrite a crash-cut bag as a clean one in place; the original directory is
    kept as ``<bag>.crashed``. Returns {'messages': n, 'topics': {...}}."""
    path = Path(path)
    if bag_is_complete(path):
        raise BagError(f"{path} has metadata.yaml: nothing to recover")
    files = data_files(path)
    if storage is None:
        storage = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
    msgs = list(iter_bag(path))
    crashed = path.with_name(path.name + ".crashed")
    if crashed.exists():
        raise BagError(f"{crashed} exists; move it away first")
    path.rename(crashed)
    try:
        w = _open_writer(path, storage, compression or (DEFAULT_COMPRESSION if storage == "mcap" else "none"))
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
