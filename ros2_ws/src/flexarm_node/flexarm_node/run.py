"""main() of a node and publishing from a thread that is not the executor's (rclpy only)."""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any, Callable

import rclpy
import rclpy.executors
from rclpy.node import Node

from .config_params import EXECUTORS, ConfigError
from .node_support import clean_stop


def init_with_stop_event(args=None) -> threading.Event:
    """rclpy.init without rclpy's signal handlers: SIGINT/SIGTERM set the returned event, for a
    node whose own loop must end in order (the recorder closes its bag; EventsExecutor ignores
    rclpy's SIGTERM handling)."""
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def safe_publish(node: Node, pub, msg) -> bool:
    """Publish from a non-executor thread; False (no exception) once the context is shut down."""
    try:
        pub.publish(msg)
        return True
    except Exception:
        if node.context.ok():
            raise
        return False


def _invalid_parameter(exc: BaseException) -> str:
    return f"[ERROR] invalid parameter: {exc}"


def make_executor(kind: str, context):
    """``single``: SingleThreadedExecutor; ``events``: rclpy's EventsExecutor (a tenth of the CPU)."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind != "single":
        raise ValueError(f"executor {kind!r} not one of {EXECUTORS}")
    return rclpy.executors.SingleThreadedExecutor(context=context)


def _run(
    factory: Callable[[], Node],
    spin: Callable[[Node], int],
    close: Callable[[Node, int], int],
    refused: tuple[type[BaseException], ...],
    refusal_text: Callable[[BaseException], str | None],
) -> int:
    """The body of every node's main() once rclpy is up: build the node, ``spin`` it (its exit
    code), a ``refused`` exception said with ``refusal_text`` (exit 2; None: say nothing, keep the
    code), the stop race a clean stop; ``close(node, code)`` once the node exists gives the final
    code; rclpy shut down last."""
    node = None
    code = 0
    try:
        node = factory()
        code = spin(node)
    except refused as exc:
        text = refusal_text(exc)
        if text is not None:
            print(text, file=sys.stderr, flush=True)
            code = 2
    except BaseException as exc:
        # A signal can shut the context down between two executor calls (rclpy then
        # raises RCLError / RuntimeError instead of ExternalShutdownException): clean stop.
        if not clean_stop(exc):
            raise
    finally:
        if node is not None:
            code = close(node, code)
        rclpy.try_shutdown()
    return code


def run_node(
    factory: Callable[[], Node],
    args=None,
    *,
    executor: Callable[[Node], Any] | None = None,
    refused: tuple[type[BaseException], ...] = (ConfigError,),
    refusal_text: Callable[[BaseException], str] = _invalid_parameter,
) -> int:
    """main() of every node: init, spin, clean exit on SIGINT/SIGTERM; 2 on a refused config.

    ``executor``: builds the node's executor; without it, a node with an ``executor_kind``
    attribute (its read-only ``executor`` parameter: ``single`` | ``events``) gets that one
    (:func:`make_executor`), any other ``rclpy.spin``. An executor is spun with a timeout so a
    signal (rclpy's handlers shut the context down) ends the loop.
    ``refused``: the exceptions that mean "configuration refused" (said with
    ``refusal_text``, exit 2) rather than a crash."""
    rclpy.init(args=args)
    ex = None

    def spin(node: Node) -> int:
        nonlocal ex
        build = executor
        if build is None and getattr(node, "executor_kind", None):
            build = lambda n: make_executor(n.executor_kind, n.context)  # noqa: E731
        if build is None:
            rclpy.spin(node)
        else:
            ex = build(node)
            ex.add_node(node)
            while rclpy.ok(context=node.context):
                ex.spin_once(timeout_sec=0.2)
        return 0

    def close(node: Node, code: int) -> int:
        close_node = getattr(node, "close", None)
        if close_node is not None:
            close_node()
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        return code

    def said_if_up(exc: BaseException) -> str | None:
        # Once the context is down, the stop race raised one of them: a clean stop, not a refusal.
        return refusal_text(exc) if rclpy.ok() else None

    return _run(factory, spin, close, refused, said_if_up)


def run_until_stopped(
    factory: Callable[[], Node],
    spin: Callable[[Node, threading.Event], int],
    close: Callable[[Node, int], int],
    args=None,
    *,
    refused: tuple[type[BaseException], ...],
    refusal_text: Callable[[BaseException], str],
) -> int:
    """main() of a node whose own loop must end in order (the recorder closes its bag, replay
    lets DDS deliver its tail): :func:`init_with_stop_event`, then ``spin(node, stop)`` until the
    event is set (its return value is the exit code); ``refused`` exceptions are said with
    ``refusal_text`` (exit 2); ``close(node, code)`` runs once the node exists, whatever happened,
    and returns the final exit code."""
    stop = init_with_stop_event(args)
    return _run(factory, lambda node: spin(node, stop), close, refused, refusal_text)
