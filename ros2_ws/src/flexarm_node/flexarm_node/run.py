"""main() of a node and publishing from a thread that is not the executor's (rclpy only)."""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.node import Node

from .node_support import clean_stop
from .params import ParamError


def safe_publish(node: Node, pub, msg) -> bool:
    """Publish from a non-executor thread; False (no exception) once the context is shut down."""
    try:
        pub.publish(msg)
        return True
    except Exception:
        if node.context.ok():
            raise
        return False


def run_node(factory: Callable[[], Node], args=None) -> int:
    """main() of every node: init, spin, clean exit on SIGINT/SIGTERM; 2 on a refused config."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except ParamError as exc:
        print(f"[ERROR] invalid parameter: {exc}", file=sys.stderr, flush=True)
        code = 2
    except BaseException as exc:
        # A signal can shut the context down between two executor calls (rclpy then
        # raises RCLError / RuntimeError instead of ExternalShutdownException): clean stop.
        if not clean_stop(exc):
            raise
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
