"""A CAN connection that survives a dead or late peer (reconnects in its own thread).

Used by the sensor and valve nodes: the receive loop runs in a thread of its own so
frames are handled the moment they arrive (not at the executor's pace).
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from .common import CanBusConfig

log = logging.getLogger(__name__)
# python-can's socketcand client warns on every TCP read that splits a frame (normal
# on a 1 kHz stream); keep its real errors only.
logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)

#: Malformed socketcand tokens skipped in this process (see _tolerant_socketcand_parser).
MALFORMED_TOKENS = [0]


def _tolerant_socketcand_parser() -> None:
    """python-can 4.6's socketcand client raises on a token it cannot parse (``< frame zz ... >``),
    the receive buffer keeps the token, and every later recv raises again: the link has to be
    dropped (issue 12: a 0.255 s gap). Wrap its parser so such a token is counted and skipped
    (its loop then moves past it) and the frames around it are kept."""
    try:
        from can.interfaces.socketcand import socketcand as sc
    except ImportError:
        return
    if getattr(sc.convert_ascii_message_to_can_message, "_flexarm_tolerant", False):
        return
    original = sc.convert_ascii_message_to_can_message

    def tolerant(ascii_msg):
        try:
            msg = original(ascii_msg)
        except (ValueError, IndexError, TypeError):
            msg = None
        if msg is None and not ascii_msg.startswith(("< hi", "< ok")):
            MALFORMED_TOKENS[0] += 1
        return msg

    tolerant._flexarm_tolerant = True
    sc.convert_ascii_message_to_can_message = tolerant


DRAIN_PERIOD = 0.005  # [s] between batches of a send-only link's receive side
DRAIN_MAX = 10_000  # frames per batch at most (a flood must not starve the loop's checks)
BATCH_MAX = 256  # frames handed to on_frames at once at most


class CanLink:
    """Open the bus ``bus`` (the can.* parameters), call on_frame for each frame, reconnect.

    on_frame(can_id, data: bytes, timestamp: float); on_frames([(can_id, data, timestamp), ...]),
    if given, instead takes each frame with those already waiting behind it; both None: a link
    that only sends (its receive side is drained in batches); on_state(connected, reason).
    """

    def __init__(
        self,
        bus: CanBusConfig,
        on_frame: Callable[[int, bytes, float], None] | None,
        on_state: Callable[[bool, str], None],
        retry_period: float = 0.5,
        silence_timeout: float = 2.0,
        on_realtime: Callable[[Any], None] | None = None,
        on_frames: Callable[[list[tuple[int, bytes, float]]], None] | None = None,
    ):
        self.bus_config = bus
        self.on_frame = on_frame
        self.on_frames = on_frames
        self._receives = on_frame is not None or on_frames is not None
        self.on_state = on_state
        self.retry_period = retry_period
        self.silence_timeout = silence_timeout
        self._bus = None
        self._lock = threading.Lock()
        self._running = True
        self._failed: str | None = None
        self._on_realtime = on_realtime
        self._thread = threading.Thread(target=self._run, name="can-rx", daemon=True)
        self._thread.start()

    @property
    def connected(self) -> bool:
        return self._bus is not None

    def send(self, can_id: int, data: bytes) -> bool:
        """Send a standard-id frame; False if the bus is down (the caller reports it)."""
        import can

        bus = self._bus
        if bus is None:
            return False
        try:
            with self._lock:
                bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            return True
        except (can.CanError, OSError) as exc:
            # Only the receive thread closes the bus (closing under its recv() makes
            # python-can log a traceback); tell it to.
            self._failed = f"send failed: {exc}"
            return False

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        if not self._thread.is_alive():
            self._drop("closed", report=False)

    def _drop(self, reason: str, report: bool = True) -> None:
        with self._lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:
                pass
            if report:
                self.on_state(False, reason)

    def _open(self):
        return open_bus(self.bus_config)

    def _run(self) -> None:
        import can

        priority = int(self.bus_config.rx_realtime_priority)
        if priority > 0:
            from flexarm_node.realtime import make_current_thread_realtime

            res = make_current_thread_realtime(priority)
            if self._on_realtime is not None:
                self._on_realtime(res)
        while self._running:
            if self._bus is None:
                try:
                    bus = self._open()
                except (OSError, can.CanError, TimeoutError, ValueError) as exc:
                    self.on_state(False, f"bus unavailable: {exc}")
                    time.sleep(self.retry_period)
                    continue
                with self._lock:
                    self._bus = bus
                self._failed = None
                last_rx = time.monotonic()
                self.on_state(True, "connected")
            if self._failed is not None:
                reason, self._failed = self._failed, None
                self._drop(reason)
                continue
            try:
                msg = self._bus.recv(timeout=0.1) if self._receives else self._drain()
            except (can.CanError, OSError, AttributeError) as exc:
                self._drop(f"receive failed: {exc}")
                continue
            now = time.monotonic()
            if msg is None:
                # python-can's socketcand client reads a closed peer as "no frame", so a
                # silent bus (the plant emits 3 kHz of sensor frames) means a dead peer.
                if self.bus_config.interface == "socketcand":
                    if peer_closed(self._bus):
                        self._drop("socketcand server closed the connection")
                    elif now - last_rx > self.silence_timeout:
                        self._drop(f"no frames for {self.silence_timeout:.1f} s: peer dead?")
                continue
            last_rx = now
            if not self._receives:
                continue
            if self.on_frames is None:
                self.on_frame(*frame_tuple(msg))
                continue
            # The frames already waiting behind this one, in one batch: a reader that fell
            # behind hands its owner the backlog at once (the owner may skip all but the newest).
            batch = [frame_tuple(msg)]
            while len(batch) < BATCH_MAX:
                more = self._bus.recv(timeout=0.0)
                if more is None:
                    break
                batch.append(frame_tuple(more))
            self.on_frames(batch)

    def _drain(self):
        """For a link that only sends (the valve driver): the bus's traffic, which it ignores, is
        taken every DRAIN_PERIOD in one batch instead of one wake per frame (the sensors' 2 kHz
        cost the valve driver a tenth of a core). Returns the last frame, or None if none came."""
        time.sleep(DRAIN_PERIOD)
        last = None
        for _ in range(DRAIN_MAX):
            msg = self._bus.recv(timeout=0.0)
            if msg is None:
                break
            last = msg
        return last


def open_bus(b: CanBusConfig):
    """The bus the can.* parameters name (python-can), with the simulator's tolerant parser."""
    _tolerant_socketcand_parser()
    if b.interface == "socketcand":
        # Probe first: python-can's client retries connect() in a busy loop for 10 s.
        with socket.create_connection((b.host, int(b.port)), timeout=0.5):
            pass
    return b.open()


def frame_tuple(msg) -> tuple[int, bytes, float]:
    """(can_id, data, timestamp); id -1 for an error, remote or extended frame (counted as foreign)."""
    if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
        return -1, b"", msg.timestamp
    return msg.arbitration_id, bytes(msg.data), msg.timestamp


def peer_closed(bus) -> bool:
    """True if the socketcand TCP peer has closed (a peek reads EOF).

    python-can keeps the socket private; without it, fall back to the silence timeout.
    """
    sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
    if sock is None:
        return False
    try:
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True
