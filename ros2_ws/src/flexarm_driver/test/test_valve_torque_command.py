"""valve_output takes /torque_command only as the controller's stamped JointState
(name [joint_name], exactly one effort): anything else is refused, counted with its reason,
and is no command (the watchdog goes safe on its timeout); a NaN effort trips at once, as a
non-finite command always did.

In process: the node on python-can's ``virtual`` bus (a channel of its own), a second
virtual bus on that channel reads the torque frames back (decoded with flexarm_driver.wire);
a helper node named ``pde_controller`` (the allowed source) publishes the commands.
"""

from __future__ import annotations

import math
import os
import threading
import time

import pytest

from conftest import wait_until
from flexarm_driver.wire import WireConfig, decode_torque

TIMEOUT = 0.3  # command_timeout [s]: generous on 2 shared cores


@pytest.fixture
def valve(in_process_graph):
    import can

    from flexarm_driver.valve_output import ValveOutputNode

    g = in_process_graph(spin_period=0.005)
    channel = f"flexarm_valve_test_{os.getpid()}"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node = g.start(
        ValveOutputNode,
        {
            "can.interface": "virtual",
            "can.channel": channel,
            "mode": "torque",
            "command_timeout": TIMEOUT,
            "autostart": True,
        },
    )
    helper = g.helper("pde_controller")
    stop = threading.Event()
    frames = []  # (monotonic, TorqueCommand)
    wire = WireConfig()

    def read():
        while not stop.is_set():
            m = bus.recv(timeout=0.05)
            if m is not None and m.arbitration_id == wire.torque_id:
                frames.append((time.monotonic(), decode_torque(m.arbitration_id, bytes(m.data), wire)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        yield node, helper, frames
    finally:
        stop.set()
        reader.join(2.0)
        bus.shutdown()


def _wait(pred, timeout=15.0):
    return wait_until(pred, timeout)


@pytest.mark.slow
def test_malformed_torque_commands_are_refused_counted_and_time_out(valve):
    from sensor_msgs.msg import JointState

    node, helper, frames = valve
    pub = helper.create_publisher(JointState, "/torque_command", 10)
    send = {"msg": None}

    def cmd(tau=None, name=("theta",), effort=None):
        m = JointState(name=list(name), effort=[tau] if effort is None else effort)
        m.header.stamp = helper.get_clock().now().to_msg()
        return m

    def tick():
        if send["msg"] is not None:
            pub.publish(send["msg"]())

    helper.create_timer(0.02, tick)

    def enabled_with(tau):
        return lambda: frames and frames[-1][1].enable and frames[-1][1].torque == pytest.approx(tau, abs=1e-3)

    def safe_since(t):
        return lambda: any(f.enable is False for w, f in frames if w > t) and not frames[-1][1].enable

    # A good command is forwarded as an enabled torque frame (the graph check must first see
    # the helper as the one publisher: commands before that are ignored and counted).
    send["msg"] = lambda: cmd(1234.5)
    assert _wait(enabled_with(1234.5), 30), (node.diag.message, frames[-1:] if frames else None)

    for label, bad, why in (
        ("wrong joint name", lambda: cmd(1234.5, name=("tip_deflection",)), "name"),
        ("two joints", lambda: cmd(effort=[1.0, 2.0], name=("theta", "q1")), "name"),
        ("empty effort", lambda: cmd(effort=[]), "0 effort values"),
        ("two efforts", lambda: cmd(effort=[1.0, 2.0]), "2 effort values"),
    ):
        n0 = node.diag.counters.get("malformed_commands", 0)
        t0 = time.monotonic()
        send["msg"] = bad
        assert _wait(lambda: node.diag.counters.get("malformed_commands", 0) > n0 + 3), label
        assert why in node.diag.values["last_malformed_command"], (label, node.diag.values)
        # No command: the valve stays live until the watchdog's timeout, then goes safe and says why.
        assert _wait(safe_since(t0)), label
        t_safe = next(w for w, f in frames if w > t0 and not f.enable)
        assert t_safe - t0 >= TIMEOUT * 0.9, (label, t_safe - t0)
        assert _wait(lambda: "watchdog" in node.diag.message and "refused" in node.diag.message), node.diag.message
        assert node.diag.level == "ERROR"
        send["msg"] = lambda: cmd(-321.0)
        assert _wait(enabled_with(-321.0)), label

    # A NaN effort is a non-finite command: safe at once (not after the timeout), counted.
    n0 = node.diag.counters.get("nonfinite_commands", 0)
    t0 = time.monotonic()
    send["msg"] = lambda: cmd(math.nan)
    assert _wait(safe_since(t0)) and node.diag.counters.get("nonfinite_commands", 0) > n0
    assert next(w for w, f in frames if w > t0 and not f.enable) - t0 < TIMEOUT * 0.9
    assert "non-finite" in node.diag.message, node.diag.message
    send["msg"] = lambda: cmd(10.0)
    assert _wait(enabled_with(10.0))
    # Silence: the watchdog, as ever.
    t0 = time.monotonic()
    send["msg"] = None
    assert _wait(safe_since(t0)) and _wait(lambda: "watchdog" in node.diag.message)
    assert "refused" not in node.diag.message
