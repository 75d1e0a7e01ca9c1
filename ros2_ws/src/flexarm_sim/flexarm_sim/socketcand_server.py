"""A socketcand server (rawmode subset) on loopback: the simulator's CAN bus.

Kernel vcan is not available on the CI machines, so the plant serves the socketcand
ASCII protocol (https://github.com/linux-can/socketcand, doc/protocol.md) and the
drivers use python-can's ``socketcand`` interface, exactly as they would talk to a
socketcand daemon in front of a real bus; on the rig the drivers use SocketCAN.

Handshake as python-can 4.6's client expects it (``can/interfaces/socketcand``): it
reads each reply with a single ``recv`` and compares the whole string, so every reply
is written on its own and only after the request arrived:

    server: < hi >        client: < open can0 >
    server: < ok >        client: < rawmode >
    server: < ok >        then frames both ways:
    client: < send 181 8 1 2 3 4 5 6 7 8 >     server: < frame 181 12.000345 0102030405060708 >

Frames from one client go to the plant's callback and to every other client in
rawmode (a CAN bus is a broadcast medium; a sender does not receive its own frame).
Malformed client input is counted and answered with ``< error ... >`` where the
protocol allows it; it never reaches the plant.
"""

from __future__ import annotations

import logging
import re
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

__all__ = [
    "SocketcandError",
    "SocketcandServer",
    "parse_send",
    "format_frame",
    "MAX_COMMAND",
]

log = logging.getLogger(__name__)

#: Longest command accepted from a client (a "< send XXXXXXXX 8 ff ff ... >" is 43 chars).
MAX_COMMAND = 96
#: Delay between the rawmode "< ok >" and the first frame to a client, so the client's
#: single recv() of the "< ok >" never sees a frame glued to it.
RAW_START_DELAY = 0.05
#: A client whose unsent output exceeds this is dead or stuck: drop it, do not block.
MAX_OUTBUF = 1 << 20


class SocketcandError(ValueError):
    """A malformed socketcand command."""


_SEND_RE = re.compile(r"< send ([0-9A-Fa-f]{1,8}) ([0-8]) ((?:[0-9A-Fa-f]{1,2} )*) ?>")


def parse_send(command: str) -> tuple[int, bytes, bool]:
    """Parse ``< send <id> <dlc> <b0> ... >`` -> (can_id, data, is_extended).

    The id is standard (11-bit) when written with 3 hex digits, extended otherwise
    (socketcand's rule, which python-can follows).  DLC must equal the byte count.
    """
    if len(command) > MAX_COMMAND:
        raise SocketcandError("command too long")
    m = _SEND_RE.fullmatch(command)
    if m is None:
        raise SocketcandError(f"not a send command: {command[:40]!r}")
    id_txt, dlc_txt, data_txt = m.groups()
    can_id = int(id_txt, 16)
    extended = len(id_txt) != 3
    if extended and can_id > 0x1FFFFFFF:
        raise SocketcandError("extended id beyond 29 bits")
    if not extended and can_id > 0x7FF:
        raise SocketcandError("standard id beyond 11 bits")
    parts = data_txt.split()
    dlc = int(dlc_txt)
    if len(parts) != dlc:
        raise SocketcandError(f"DLC {dlc} but {len(parts)} data bytes")
    return can_id, bytes(int(p, 16) for p in parts), extended


def format_frame(can_id: int, data: bytes, timestamp: float, extended: bool = False) -> bytes:
    """Server -> client frame: ``< frame <id> <sec>.<usec> <hexdata> >``."""
    if not (0 <= len(data) <= 8):
        raise SocketcandError("classic CAN frames carry 0..8 bytes")
    if extended:
        if not 0 <= can_id <= 0x1FFFFFFF:
            raise SocketcandError("extended id beyond 29 bits")
        cid = f"{can_id:08X}"
    else:
        if not 0 <= can_id <= 0x7FF:
            raise SocketcandError("standard id beyond 11 bits")
        cid = f"{can_id:03X}"
    sec = int(timestamp)
    usec = int(round((timestamp - sec) * 1e6))
    if usec >= 1_000_000:
        sec, usec = sec + 1, usec - 1_000_000
    return f"< frame {cid} {sec}.{usec:06d} {bytes(data).hex().upper()} >".encode("ascii")


@dataclass
class _Client:
    sock: socket.socket
    addr: tuple
    fd: int = -1
    state: str = "hello"  # hello -> open -> raw
    raw_since: float = 0.0
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)


@dataclass
class BusStats:
    rx_frames: int = 0  # frames received from clients
    tx_frames: int = 0  # frames sent to clients (per client)
    bad_commands: int = 0  # malformed client input
    dropped_clients: int = 0
    clients: int = 0


class SocketcandServer:
    """Serve one CAN channel over the socketcand protocol on a loopback port.

    on_frame(can_id, data, is_extended) is called from the server thread for every
    well-formed frame a client sends.
    """

    def __init__(
        self,
        on_frame: Callable[[int, bytes, bool], None] | None = None,
        host: str = "127.0.0.1",
        port: int = 29536,
        channel: str = "can0",
    ):
        if not host.startswith("127."):
            # The simulated bus is for this machine only (no traffic off loopback).
            raise ValueError(f"socketcand server binds to loopback only, got {host!r}")
        self.on_frame = on_frame
        self.channel = channel
        self.stats = BusStats()
        self._lock = threading.Lock()
        self._clients: dict[int, _Client] = {}
        self._sel = selectors.DefaultSelector()
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind((host, port))
        self._lsock.listen(8)
        self._lsock.setblocking(False)
        self.port = self._lsock.getsockname()[1]
        self._sel.register(self._lsock, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._running = False
        self._thread: threading.Thread | None = None

    # --- lifecycle -----------------------------------------------------------------
    def start(self) -> "SocketcandServer":
        self._running = True
        self._thread = threading.Thread(target=self._run, name="socketcand", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            for c in list(self._clients.values()):
                self._close(c)
        for s in (self._lsock, self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass
        self._sel.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass

    # --- plant side ------------------------------------------------------------------
    def send_frame(
        self, can_id: int, data: bytes, timestamp: float, extended: bool = False, exclude: socket.socket | None = None
    ) -> int:
        """Broadcast a frame to every rawmode client; returns how many got it.

        Never blocks: output a client cannot take now is buffered and flushed by the
        server thread; a client that falls MAX_OUTBUF behind is dropped.
        """
        msg = format_frame(can_id, data, timestamp, extended)
        now = time.monotonic()
        n = 0
        need_wake = False
        with self._lock:
            for c in list(self._clients.values()):
                if c.state != "raw" or now < c.raw_since or c.sock is exclude:
                    continue
                # A backlog is sent from here too, not only by the server thread: a bus delivers
                # each frame when it is sent, and under load the server thread (not the real-time
                # tick loop) can run seldom, which held every later frame back by tens of ms.
                out = c.outbuf + msg if c.outbuf else msg
                try:
                    sent = c.sock.send(out)
                except BlockingIOError:
                    sent = 0
                except OSError:
                    self._close(c)
                    continue
                if sent < len(out) or c.outbuf:
                    c.outbuf = bytearray(out[sent:])
                if c.outbuf:
                    need_wake = True
                    if len(c.outbuf) > MAX_OUTBUF:
                        log.warning("socketcand: client %s fell behind, dropping it", c.addr)
                        self._close(c)
                        continue
                n += 1
            self.stats.tx_frames += n
        if need_wake:
            self._wake()
        return n

    # --- server thread -------------------------------------------------------------------
    def _close(self, c: _Client) -> None:
        if self._clients.pop(c.fd, None) is None:
            return  # already closed
        try:
            self._sel.unregister(c.sock)
        except (KeyError, ValueError, OSError):
            pass
        try:
            c.sock.close()
        except OSError:
            pass
        self.stats.dropped_clients += 1
        self.stats.clients = len(self._clients)

    def _reply(self, c: _Client, text: str) -> None:
        try:
            c.sock.sendall(text.encode("ascii"))
        except OSError:
            self._close(c)

    def _run(self) -> None:
        while self._running:
            with self._lock:
                for c in self._clients.values():
                    ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if c.outbuf else 0)
                    try:
                        self._sel.modify(c.sock, ev, c)
                    except (KeyError, ValueError, OSError):
                        pass
            try:
                events = self._sel.select(timeout=0.1)
            except OSError:
                break
            for key, mask in events:
                if key.data is None:
                    self._accept()
                elif key.data == "wake":
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except (BlockingIOError, OSError):
                        pass
                else:
                    c: _Client = key.data
                    if mask & selectors.EVENT_WRITE:
                        self._flush(c)
                    if mask & selectors.EVENT_READ:
                        self._read(c)

    def _accept(self) -> None:
        try:
            sock, addr = self._lsock.accept()
        except (BlockingIOError, OSError):
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = _Client(sock=sock, addr=addr, fd=sock.fileno())
        with self._lock:
            self._clients[c.fd] = c
            self.stats.clients = len(self._clients)
            self._sel.register(sock, selectors.EVENT_READ, c)
            # Blocking sendall for the tiny handshake replies, then non-blocking.
            self._reply(c, "< hi >")
            sock.setblocking(False)

    def _flush(self, c: _Client) -> None:
        with self._lock:
            if not c.outbuf:
                return
            try:
                sent = c.sock.send(bytes(c.outbuf))
            except BlockingIOError:
                return
            except OSError:
                self._close(c)
                return
            del c.outbuf[:sent]

    def _read(self, c: _Client) -> None:
        try:
            chunk = c.sock.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            chunk = b""
        if not chunk:
            with self._lock:
                self._close(c)
            return
        c.inbuf += chunk
        while True:
            start = c.inbuf.find(b"<")
            if start < 0:
                if c.inbuf.strip():
                    self.stats.bad_commands += 1
                c.inbuf.clear()
                return
            end = c.inbuf.find(b">", start)
            if end < 0:
                if len(c.inbuf) - start > MAX_COMMAND:
                    self.stats.bad_commands += 1
                    c.inbuf.clear()
                elif start:
                    del c.inbuf[:start]
                return
            if c.inbuf[:start].strip():
                self.stats.bad_commands += 1
            raw = bytes(c.inbuf[start : end + 1])
            del c.inbuf[: end + 1]
            self._command(c, raw)

    def _command(self, c: _Client, raw: bytes) -> None:
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            self.stats.bad_commands += 1
            return
        with self._lock:
            if c.state == "hello":
                if text == f"< open {self.channel} >":
                    c.state = "open"
                    self._reply(c, "< ok >")
                else:
                    self.stats.bad_commands += 1
                    self._reply(c, "< error unknown channel or command >")
                return
            if c.state == "open":
                if text == "< rawmode >":
                    c.state = "raw"
                    c.raw_since = time.monotonic() + RAW_START_DELAY
                    self._reply(c, "< ok >")
                else:
                    self.stats.bad_commands += 1
                    self._reply(c, "< error expected rawmode >")
                return
        # raw mode
        try:
            can_id, data, ext = parse_send(text)
        except SocketcandError:
            self.stats.bad_commands += 1
            return
        self.stats.rx_frames += 1
        if self.on_frame is not None:
            try:
                self.on_frame(can_id, data, ext)
            except Exception:  # a plant-side bug must not kill the bus thread
                log.exception("socketcand: frame callback failed")
        self.send_frame(can_id, data, time.time(), ext, exclude=c.sock)
