"""Managed (lifecycle) nodes for the hardware path: the three drivers and the controller.

The standard ROS 2 node lifecycle (design.ros2.org/articles/node_lifecycle.html), as a
rig engineer drives it with ``flexarm lifecycle set NODE TRANSITION`` (``ros2 lifecycle``):

* **unconfigured** (after construction): parameters declared and validated,
  /diagnostics published; no hardware opened, nothing published on the data topics.
* **configure** opens the hardware (CAN bus, tracker stream) or builds the control core;
  a failure leaves the node unconfigured and says why on the console.
* **activate** starts the output: sensor topics published, commands forwarded/computed.
* **deactivate** stops it: the valve driver goes to its safe state at once, the controller
  stops commanding (the valve watchdog follows), the sensor drivers stop publishing.
* **cleanup** closes the hardware; **shutdown** (or the process's end) closes it too.

``flexarm launch`` drives the transitions (configure → activate at start, deactivate before
the stop signal, controller first); a node run on its own with ``autostart:=true`` takes
configure and activate itself.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn


class ManagedNode(LifecycleNode):
    """A LifecycleNode whose subclass says what its hardware and its output are.

    Subclasses implement ``open_hardware()`` (raise with a reason to refuse configure),
    ``close_hardware()``, and optionally ``on_active_changed(active: bool)``; they read
    ``self.active`` to gate their output.
    """

    def __init__(self, node_name: str, **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self.active = False
        self.configured = False
        self.declare_parameter(
            "autostart",
            False,
            ParameterDescriptor(
                description="configure and activate at start (a node run on its own); "
                "under flexarm launch the launcher drives the transitions",
                read_only=True,
            ),
        )
        # rclpy 7.1 raises out of the change_state service on a transition the current state
        # does not have (activate while unconfigured): that would end the node's spin. Refuse it.
        svc = getattr(self, "_service_change_state", None)
        if svc is not None:
            svc.callback = self._guarded_change_state(svc.callback)

    def _guarded_change_state(self, callback):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        def guarded(request, response):
            try:
                return callback(request, response)
            except (_rclpy.RCLError, RuntimeError) as exc:
                label = request.transition.label or f"id {request.transition.id}"
                self.get_logger().error(
                    f"lifecycle transition '{label}' refused in state '{self.lifecycle_state}': {exc}".splitlines()[0]
                )
                response.success = False
                return response

        return guarded

    @property
    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def autostart(self) -> None:
        """Configure and activate now if ``autostart`` is set (call at the end of __init__)."""
        if not self.get_parameter("autostart").value:
            self.get_logger().info("unconfigured: waiting for configure (lifecycle)")
            return
        if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            self.trigger_activate()

    # --- hooks for the subclass -----------------------------------------------------------
    def open_hardware(self) -> None:
        """Open the hardware / build what the output needs; raise to refuse configure."""

    def close_hardware(self) -> None:
        """Close what open_hardware opened (idempotent)."""

    def on_active_changed(self, active: bool) -> None:
        """Called after activate (True) and deactivate (False)."""

    # --- lifecycle callbacks ----------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.open_hardware()
        except Exception as exc:  # a refused configure, not a dead node
            self.get_logger().error(f"configure failed: {exc}")
            try:
                self.close_hardware()
            except Exception:
                pass
            return TransitionCallbackReturn.FAILURE
        self.configured = True
        self.get_logger().info("configured (inactive): waiting for activate")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)
        self.active = True
        self.on_active_changed(True)
        self.get_logger().info("active")
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.on_active_changed(False)
        self.get_logger().warning("deactivated (inactive)")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.active = False
            self.on_active_changed(False)
        self._release()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.on_active_changed(False)
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        if self.configured:
            self.configured = False
            self.close_hardware()
