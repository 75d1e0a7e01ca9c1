"""Tracker stream servers of the simulator: TCP on loopback and a serial line via a pty."""

from __future__ import annotations

import errno
import logging
import os
import socket
import termios
import threading
import tty

log = logging.getLogger(__name__)

MAX_BACKLOG = 64 * 1024  # bytes a slow TCP client may lag before it is dropped


class TrackerTcpServer:
    """Broadcast tracker lines to every connected client (never blocks the plant)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 29537):
        if not host.startswith("127."):
            raise ValueError(f"tracker server binds to loopback only, got {host!r}")
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind((host, port))
        self._lsock.listen(4)
        self.port = self._lsock.getsockname()[1]
        self._clients: dict[socket.socket, bytearray] = {}
        self._lock = threading.Lock()
        self._running = True
        self._thread = threading.Thread(target=self._accept_loop, name="tracker-tcp", daemon=True)
        self._thread.start()

    @property
    def clients(self) -> int:
        return len(self._clients)

    def _accept_loop(self) -> None:
        self._lsock.settimeout(0.2)
        while self._running:
            try:
                s, _ = self._lsock.accept()
            except socket.timeout:
                with self._lock:
                    for c, buf in list(self._clients.items()):
                        if buf:
                            self._try_send(c, buf)
                continue
            except OSError:
                break
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
            with self._lock:
                self._clients[s] = bytearray()

    def _try_send(self, c: socket.socket, buf: bytearray) -> None:
        try:
            n = c.send(bytes(buf))
            del buf[:n]
        except BlockingIOError:
            pass
        except OSError:
            self._drop(c)
            return
        if len(buf) > MAX_BACKLOG:
            self._drop(c)

    def _drop(self, c: socket.socket) -> None:
        self._clients.pop(c, None)
        try:
            c.close()
        except OSError:
            pass

    def send(self, line: bytes) -> None:
        with self._lock:
            for c, buf in list(self._clients.items()):
                buf += line
                self._try_send(c, buf)

    def stop(self) -> None:
        self._running = False
        self._thread.join(timeout=1.0)
        with self._lock:
            for c in list(self._clients):
                self._drop(c)
        self._lsock.close()


class TrackerPty:
    """A pseudo-terminal whose slave end is the tracker's serial line.

    ``link`` (a path) becomes a symlink to the slave device so the bridge's
    ``serial.device`` can be fixed in YAML.  Lines nobody reads are dropped once the
    tty buffer is full (as on a real serial line with no listener).
    """

    def __init__(self, link: str | None = None):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave, termios.TCSANOW)
        os.set_blocking(self.master, False)
        self.slave_name = os.ttyname(self._slave)
        self.link = link
        self.dropped = 0
        if link:
            try:
                if os.path.islink(link):
                    os.unlink(link)
                os.symlink(self.slave_name, link)
            except OSError as exc:
                log.warning("tracker pty: cannot create %s -> %s: %s", link, self.slave_name, exc)
                self.link = None

    def send(self, line: bytes) -> None:
        try:
            os.write(self.master, line)
        except BlockingIOError:
            self.dropped += 1
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            self.dropped += 1

    def stop(self) -> None:
        if self.link and os.path.islink(self.link):
            try:
                os.unlink(self.link)
            except OSError:
                pass
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
