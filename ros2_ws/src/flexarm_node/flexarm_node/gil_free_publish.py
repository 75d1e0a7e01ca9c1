"""A publish that lets go of the GIL while the middleware sends.

rclpy's ``Publisher.publish`` (and ``publish_raw``) hold the GIL for the whole ``rcl_publish``.
A send can block there: when a writer first sends to a participant it has just discovered, Fast
DDS's shared-memory transport opens that participant's port and waits until its idle listeners
have woken once (``Port::healthy_check``, up to a third of ``healthy_check_timeout_ms``: 333 ms by
default). Every Python thread of the process waits with it: in the rig process the control loop,
and the checks thread, so the sensors go stale and the valve trips (docs/realtime.md).

:class:`GilFreePublisher` serializes the message with the GIL held (``rclpy.serialization``, a few
microseconds) and hands the bytes to ``rcl_publish_serialized_message`` through ctypes, which
releases the GIL for the call: a send that blocks holds only the thread that made it. The message
on the wire is the same CDR the publisher would have sent.
"""

from __future__ import annotations

import ctypes
import threading

from rclpy.serialization import serialize_message


class _Allocator(ctypes.Structure):  # rcutils_allocator_t
    _fields_ = [(name, ctypes.c_void_p) for name in ("allocate", "deallocate", "reallocate", "zero_allocate", "state")]


class _SerializedMessage(ctypes.Structure):  # rcl_serialized_message_t (rcutils_uint8_array_t)
    _fields_ = [
        ("buffer", ctypes.c_char_p),
        ("buffer_length", ctypes.c_size_t),
        ("buffer_capacity", ctypes.c_size_t),
        ("allocator", _Allocator),
    ]


_lock = threading.Lock()
_rcl_publish_serialized = None


def _loaded_librcl() -> str:
    """The path of the librcl rclpy loaded (the same library, so the same rcl_publisher_t layout)."""
    with open("/proc/self/maps", encoding="utf-8") as maps:
        for line in maps:
            path = line.rstrip().split(" ")[-1]
            if path.endswith("/librcl.so"):
                return path
    raise OSError("librcl.so is not loaded in this process (import rclpy first)")


def rcl_publish_serialized():
    """``rcl_publish_serialized_message`` of the loaded librcl, through ctypes (GIL released)."""
    global _rcl_publish_serialized
    with _lock:
        if _rcl_publish_serialized is None:
            fn = ctypes.CDLL(_loaded_librcl()).rcl_publish_serialized_message
            fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage), ctypes.c_void_p]
            fn.restype = ctypes.c_int  # rcl_ret_t
            _rcl_publish_serialized = fn
    return _rcl_publish_serialized


class GilFreePublisher:
    """``publish(msg)`` of an rclpy publisher, the send outside the GIL. Raises OSError at
    construction where the library cannot be reached (the caller then publishes as before)."""

    def __init__(self, publisher):
        self.publisher = publisher
        self.msg_type = publisher.msg_type
        self._send = rcl_publish_serialized()

    def publish(self, msg) -> None:
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"expected {self.msg_type.__name__}, got {type(msg).__name__}")
        data = serialize_message(msg)
        serialized = _SerializedMessage(data, len(data), len(data), _Allocator())
        handle = self.publisher.handle
        with handle:  # the publisher is not destroyed while the call runs
            ret = self._send(handle.pointer, ctypes.byref(serialized), None)
        if ret != 0:
            raise RuntimeError(f"rcl_publish_serialized_message on {self.publisher.topic_name}: rcl_ret_t {ret}")


def gil_free_publish(publisher, logger=None):
    """``publisher``'s publish, the send outside the GIL where the library is reachable, else
    rclpy's own (said once on ``logger``); anything else that publishes, its own publish."""
    if not (hasattr(publisher, "handle") and hasattr(publisher, "msg_type")):
        return publisher.publish
    try:
        return GilFreePublisher(publisher).publish
    except OSError as exc:
        if logger is not None:
            logger.warning(f"{publisher.topic_name}: publishing with the GIL held ({exc})", once=True)
        return publisher.publish
