"""The laser tracker's line stream opened, ROS-free: a TCP socket or a serial tty set raw 8N1.

The tracker bridge node (:mod:`flexarm_driver.tracker_bridge`) reads it on a thread of its own;
a ROS-free reader opens it alike.
"""

from __future__ import annotations

import os
import socket
import termios

from .tracker_core import TrackerBridgeConfig


def set_raw_8n1(fd: int, baud: int) -> None:
    """A serial tty raw 8N1 at ``baud``, reads returning at once (VMIN 0, VTIME 0): waiting is the
    reader's (select()); on a refused setting the fd is closed and termios.error raised."""
    try:
        attrs = termios.tcgetattr(fd)
        attrs[0] = attrs[1] = attrs[3] = 0
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
        attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
        attrs[6][termios.VMIN] = 0
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error:
        os.close(fd)
        raise


def open_stream(cfg: TrackerBridgeConfig):
    """(socket, None) for TCP or (None, fd) for a serial tty set raw 8N1."""
    if cfg.transport == "tcp":
        s = socket.create_connection((cfg.tcp.host, int(cfg.tcp.port)), timeout=1.0)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return s, None
    fd = os.open(cfg.serial.device, os.O_RDONLY | os.O_NOCTTY)
    set_raw_8n1(fd, cfg.serial.baud)
    return None, fd
