"""The recorder's decisions without ROS: which topics, as which type, what was lost, what to report.

:class:`RecorderCore` owns the bag (a :class:`flexarm_bag.bag_writer.BagRecorder`)
and everything :mod:`flexarm_bag.recorder_node` decides about it:

- topic selection: the configured topics (by default the interface table of
  docs/CONTRACTS.md, :data:`INTERFACE_TOPICS` from :mod:`flexarm_node.topics`); the
  table's ones are registered at start with the table's type, the others once the
  graph shows a type; a table topic whose publishers turn out to have another type
  is recorded as theirs (:meth:`RecorderCore.check_type`);
- losses, counted and never silent: ``dropped`` (writer queue full) and ``lost``
  (gaps in a single publisher's DDS sequence numbers), plus what was published before
  the subscription matched;
- when to report (:meth:`RecorderCore.update`: every ``diagnostics_period``, at once
  when a loss count grows) and what (:meth:`RecorderCore.status`).

The node subscribes, converts (graph queries, message info) and schedules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional

from flexarm_bag.bag_reader import BagError
from flexarm_bag.bag_writer import COMPRESSIONS, STORAGES, BagRecorder
from flexarm_node import topics as topic_table
from flexarm_node.config_params import ConfigError, repo_root

#: name -> type of the interface topics, what the recorder takes by default (the contract's
#: home: flexarm_node.topics)
INTERFACE_TOPICS: dict[str, str] = topic_table.types(*topic_table.INTERFACE)

_COUNT = (1, 2**31 - 1)


def _period(default: float, description: str):
    """A period or timeout [s], settable while recording."""
    return field(default=default, metadata={"description": description, "unit": "s", "range": (0.01, 60.0)})


def _fixed(default, description: str, **metadata):
    """A setting fixed at start (read-only: it shapes the bag or the subscriptions)."""
    return field(default=default, metadata={"description": description, "read_only": True, **metadata})


@dataclass(frozen=True)
class RecorderConfig:
    # A string array: declared by the node itself (config_params has double arrays only).
    topics: tuple[str, ...] = field(default=tuple(INTERFACE_TOPICS), metadata={"ros": False})
    output: str = _fixed(
        "",
        "Bag directory to create (must not exist); '' = runs/bags/flexarm_<UTC time> under the repository "
        "(else the working directory)",
    )
    storage: str = _fixed("mcap", "mcap or sqlite3", choices=tuple(STORAGES))
    compression: str = _fixed(
        "auto",
        "mcap chunk compression: auto (zstd for mcap, none for sqlite3), zstd or none",
        choices=("auto", *COMPRESSIONS),
    )
    queue_size: int = _fixed(200000, "Writer queue length; a full queue counts drops", unit="messages", range=_COUNT)
    flush_period: float = _period(0.5, "Time between flushes to disk (bound on data lost to a crash)")
    qos_depth: int = _fixed(10000, "Subscription history depth", unit="messages", range=_COUNT)
    qos_reliability: str = _fixed(
        "auto",
        "auto (best_effort for the 1 kHz streams and if a publisher is), reliable or best_effort",
        choices=("auto", "reliable", "best_effort"),
    )
    diagnostics_period: float = _period(1.0, "Time between /diagnostics reports")
    discovery_period: float = _period(0.5, "Time between graph checks for topics not yet subscribed")
    drain_timeout: float = _period(
        3.0, "At most this long, after SIGINT/SIGTERM, to take messages DDS already delivered before closing the bag"
    )
    executor: str = _fixed(
        "events",
        "events (rclpy.experimental.EventsExecutor: a fraction of the CPU per message) or single_threaded",
        choices=("events", "single_threaded"),
    )


# Fixed once the bag is open (changing them needs a new bag).
_STATIC = ("topics", "output", "storage", "compression", "queue_size", "qos_depth", "qos_reliability", "executor")
# Checks of the subscribed topics' publisher types go on until every topic has a publisher, or
# for this many discovery periods after the rest (60 s at the default 0.5 s).
_TYPE_CHECKS = 120


def default_output(now: datetime | None = None) -> Path:
    """runs/bags/flexarm_<UTC time> under the repository root if there is one, else the cwd."""
    stamp = (now or datetime.now(timezone.utc)).strftime("%Y%m%d_%H%M%S")
    root = repo_root()
    return (root if root is not None else Path.cwd()) / "runs" / "bags" / f"flexarm_{stamp}"


@dataclass(frozen=True)
class RecorderUpdate:
    report: bool  # publish status() now
    warning: Optional[str] = None  # a loss count grew: say so in the log


class RecorderCore:
    """See the module doc. ``configure`` opens the bag the first time; later calls change only
    what may change while it is open (``flush_period``, the periods)."""

    def __init__(self):
        self.config: Optional[RecorderConfig] = None
        self._bag: Optional[BagRecorder] = None
        self._path: Optional[Path] = None
        self._wanted: list[str] = []
        self._checked: set[str] = set()  # topics whose publishers' type was compared
        self._type_checks = _TYPE_CHECKS
        self._qos_taken: set[str] = set()
        self._received = 0
        self._lost: dict[str, int] = {}
        self._before_subscription: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}
        self._reported = (0, 0)
        self._last_report = -float("inf")

    # -- configuration ---------------------------------------------------
    def configure(self, cfg: RecorderConfig) -> None:
        """Check ``cfg`` (ConfigError with the reason); open the bag at the first call."""
        if not cfg.topics or any(not t.startswith("/") for t in cfg.topics):
            raise ConfigError("topics must be a non-empty list of absolute topic names")
        if self._bag is not None:
            fixed = [k for k in _STATIC if getattr(cfg, k) != getattr(self.config, k)]
            if fixed:
                raise ConfigError(f"{fixed[0]} is fixed while a bag is open")
            self._bag.flush_period = cfg.flush_period
            self.config = cfg
            return
        path = Path(cfg.output).resolve() if cfg.output else default_output()
        self._bag = BagRecorder(
            path,
            storage=cfg.storage,
            queue_size=cfg.queue_size,
            flush_period=cfg.flush_period,
            compression=None if cfg.compression == "auto" else cfg.compression,
        )
        self._path = path
        self._wanted = list(dict.fromkeys(cfg.topics))
        self.config = cfg

    @property
    def bag_path(self) -> Path:
        return self._path

    @property
    def compression(self) -> str:
        return self._bag.compression

    @property
    def error(self) -> Optional[BaseException]:
        """The writer thread's failure (disk full etc.), None while it is fine."""
        return self._bag.error

    @property
    def messages_received(self) -> int:
        return self._received

    # -- topic selection -------------------------------------------------
    @property
    def wanted(self) -> list[str]:
        return list(self._wanted)

    def interface_topics(self) -> list[tuple[str, str]]:
        """(topic, type) of the wanted topics of the interface table not registered yet."""
        return [(t, INTERFACE_TOPICS[t]) for t in self.missing() if t in INTERFACE_TOPICS]

    def missing(self) -> list[str]:
        """Wanted topics not registered (subscribed) yet: waiting for a publisher to show a type."""
        return [t for t in self._wanted if t not in self._bag.stats]

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` as ``msgtype``; on BagError it is no longer wanted."""
        try:
            self._bag.add_topic(topic, msgtype)
        except BagError:
            self._wanted.remove(topic)
            raise
        self._lost.setdefault(topic, 0)

    def recorded_type(self, topic: str) -> str:
        return self._bag.stats[topic].msgtype

    def unchecked(self) -> list[str]:
        """Registered topics whose publishers' type has not been compared yet."""
        return [t for t in self._bag.stats if t not in self._checked]

    def check_type(self, topic: str, publisher_types: set[str]) -> Optional[str]:
        """The type to record ``topic`` as instead, once its publishers all have another one
        than it was registered with (the interface table is out of date); None otherwise. No
        publishers yet: left unchecked. Our own subscription is on the graph too, so the
        publishers' types are what counts. Retyping (:meth:`retype`) raises BagError once
        something was recorded as the old type (the bag cannot hold both)."""
        if topic in self._checked or not publisher_types:
            return None
        self._checked.add(topic)
        if self.recorded_type(topic) in publisher_types:
            return None
        return sorted(publisher_types)[0]

    def retype(self, topic: str, msgtype: str) -> None:
        self._bag.retype(topic, msgtype)

    def discovery_done(self, settled: bool) -> bool:
        """Whether the graph checks can stop, called once nothing is missing: when every
        topic's type is checked (``settled``), or after a bounded number of further checks."""
        self._type_checks -= 1
        return settled or self._type_checks <= 0

    # -- messages --------------------------------------------------------
    def needs_qos(self, topic: str) -> bool:
        return topic not in self._qos_taken

    def set_qos(self, topic: str, profiles) -> None:
        """The QoS the topic's publishers offer, recorded with it (taken once: before its first
        message, or at close for a topic without one)."""
        self._qos_taken.add(topic)
        self._bag.set_qos(topic, profiles)

    def record(
        self, topic: str, stamp_ns: int, data: bytes, seq: Optional[int], single_publisher: Callable[[], bool]
    ) -> None:
        """One message: into the writer queue, its DDS sequence number (None: not known) into the
        loss count. Gaps count only with one publisher (numbers are per writer); asked lazily."""
        self._received += 1
        self._bag.put(topic, stamp_ns, data)
        if seq is None:
            return
        last = self._last_seq.get(topic)
        if last is None:
            if seq > 1 and single_publisher():
                # published before we matched: not a loss, but worth knowing
                self._before_subscription[topic] = seq - 1
        elif seq > last + 1 and single_publisher():
            self._lost[topic] = self._lost.get(topic, 0) + seq - last - 1
        self._last_seq[topic] = seq

    # -- reporting -------------------------------------------------------
    def update(self, now: float) -> RecorderUpdate:
        """``now``: monotonic [s]. Report every diagnostics_period, at once when a count grew."""
        counts = (self._bag.totals()["dropped"], sum(self._lost.values()))
        err = self._bag.error
        if not (
            counts != self._reported or err is not None or now - self._last_report >= self.config.diagnostics_period
        ):
            return RecorderUpdate(report=False)
        warning = f"recorder: {counts[0]} dropped, {counts[1]} lost so far" if counts != self._reported else None
        self._reported, self._last_report = counts, now
        return RecorderUpdate(report=True, warning=warning)

    def status(self) -> dict:
        """level, message, bag and values (texts) for /diagnostics."""
        tot = self._bag.totals()
        lost = sum(self._lost.values())
        if self._bag.error is not None:
            level, message = "ERROR", f"writer failed: {self._bag.error}"
        elif tot["dropped"] or lost:
            level, message = "WARN", f"{tot['dropped']} dropped, {lost} lost"
        else:
            level, message = "OK", f"{tot['written']} messages written"
        values = {k: str(v) for k, v in tot.items()}
        values["compression"] = self._bag.compression
        values["compression_cpu_s"] = f"{self._bag.compression_cpu_s:.4f}"
        values["lost"] = str(lost)
        values["published before subscription"] = str(sum(self._before_subscription.values()))
        for topic, s in self._bag.stats.items():
            values[f"{topic} received/written/dropped/lost"] = (
                f"{s.received}/{s.written}/{s.dropped}/{self._lost.get(topic, 0)}"
            )
        missing = self.missing()
        if missing:
            values["waiting for publishers"] = " ".join(missing)
        return {"level": level, "message": message, "bag": str(self._path), "values": values}

    def close(self) -> dict:
        """Close the bag (BagError if the writer failed); the final counts."""
        self._bag.close()
        tot = self._bag.totals()
        tot["lost"] = sum(self._lost.values())
        tot["before_subscription"] = sum(self._before_subscription.values())
        tot["compression"] = self._bag.compression
        tot["compression_cpu_s"] = self._bag.compression_cpu_s
        return tot
