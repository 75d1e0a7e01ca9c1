"""Lifecycle transitions of managed nodes over their standard services (as ``launch_ros`` and
``ros2 lifecycle`` drive them): ``<node>/get_state`` and ``<node>/change_state``
(lifecycle_msgs). Used by the launcher and by ``flexarm lifecycle``.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

#: The transitions a user asks for by name, as ``ros2 lifecycle set`` takes them, and the
#: state each one ends in.
TARGET_STATE = {
    "configure": "inactive",
    "activate": "active",
    "deactivate": "inactive",
    "cleanup": "unconfigured",
    "shutdown": "finalized",
}
TRANSITIONS = tuple(TARGET_STATE)
#: One request's wait for its answer [s]. A service's response can be lost while the
#: server has not yet matched the client's response reader (rmw_fastrtps: "failed to send
#: response (timeout)"): the state is then asked for, and the request sent again if needed.
ATTEMPT_S = 3.0
#: Wait after a service first shows as ready before the first request: its server has then
#: matched our response reader too (service_is_ready only says that it hears our requests).
SETTLE_S = 0.25


class LifecycleClient:
    """One rclpy node of its own (its own context, no signal handlers: the caller keeps
    SIGINT) that calls the lifecycle services of other nodes."""

    def __init__(self, node_name: str = "flexarm_lifecycle", domain_id: int | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(node_name, context=self.context, start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="lifecycle-client", daemon=True)
        self._thread.start()
        self._clients: dict[tuple[str, str], object] = {}

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # context going down under us at close
                if self._stop.is_set() or not self.context.ok():
                    return
                raise

    def prepare(self, node: str) -> None:
        """Make the node's service clients now (before its process is up): by the time it
        serves, each side has discovered the other, and the first answer is not lost."""
        self._client(node, "change_state")
        self._client(node, "get_state")

    def _client(self, node: str, service: str):
        from lifecycle_msgs.srv import ChangeState, GetState

        key = (node, service)
        if key not in self._clients:
            srv_type = ChangeState if service == "change_state" else GetState
            name = node if node.startswith("/") else "/" + node
            self._clients[key] = self.node.create_client(srv_type, f"{name}/{service}")
        return self._clients[key]

    def _call(self, client, request, timeout: float, cancelled: Callable[[], bool]):
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline or cancelled():
                return None
            time.sleep(0.02)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > deadline or cancelled():
                client.remove_pending_request(future)
                return None
            time.sleep(0.005)
        return future.result()

    def get_state(self, node: str, timeout: float = 5.0, cancelled: Callable[[], bool] = lambda: False) -> str | None:
        """The node's current state label ('unconfigured', 'inactive', 'active', ...) or None."""
        from lifecycle_msgs.srv import GetState

        res = self._call(self._client(node, "get_state"), GetState.Request(), timeout, cancelled)
        return None if res is None else res.current_state.label

    def change_state(
        self, node: str, transition: str, timeout: float = 10.0, cancelled: Callable[[], bool] = lambda: False
    ) -> tuple[bool, str]:
        """Ask for a transition by label; (succeeded, what happened in words)."""
        from lifecycle_msgs.srv import ChangeState

        if transition not in TRANSITIONS:
            raise ValueError(f"unknown transition {transition!r} (one of {', '.join(TRANSITIONS)})")
        req = ChangeState.Request()
        req.transition.label = transition
        client = self._client(node, "change_state")
        deadline = time.monotonic() + timeout
        # The server's discovery of us first: a request it can answer (service_is_ready only
        # says that it can hear us).
        waited = False
        while not client.service_is_ready():
            if time.monotonic() > deadline or cancelled():
                return False, (
                    f"no {node}/change_state service within {timeout:g} s" if not cancelled() else "cancelled"
                )
            waited = True
            time.sleep(0.02)
        if waited:
            time.sleep(SETTLE_S)
        attempts = 0
        while True:
            attempts += 1
            left = deadline - time.monotonic()
            if left <= 0 or cancelled():
                return False, (
                    f"no answer from {node}/change_state within {timeout:g} s" if not cancelled() else "cancelled"
                )
            res = self._call(client, req, min(ATTEMPT_S, left), cancelled)
            if res is not None:
                if res.success:
                    return True, f"{node}: {transition} done"
                state = self.get_state(node, timeout=ATTEMPT_S, cancelled=cancelled)
                if attempts > 1 and state == TARGET_STATE[transition]:
                    # A request sent again after an answer that was late, not lost: done by the first.
                    return True, f"{node}: {transition} done"
                return False, f"'{transition}' refused by {node} (now {state or 'unknown'}; its log says why)"
            # No answer: the transition may have happened with its response lost.
            state = self.get_state(
                node, timeout=min(ATTEMPT_S, max(0.1, deadline - time.monotonic())), cancelled=cancelled
            )
            if state == TARGET_STATE[transition]:
                return True, f"{node}: {transition} done (its answer was lost; the state says so)"

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        except Exception:
            pass
        self._rclpy.try_shutdown(context=self.context)
