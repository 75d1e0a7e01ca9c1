"""valve_output as a managed node, over its real lifecycle services and a loopback socketcand
server of the test's (the frames it sends are decoded with the wire format):

unconfigured: no connection to the bus; configure: connected, disabled (safe) frames only;
activate: a command goes out enabled; deactivate: disabled frames at once, commands refused;
a transition the state does not have (activate while unconfigured) is refused, the node lives on.
"""

import time

import pytest

from conftest import SocketcandDevice
from conftest import wait_until as _wait
from flexarm_driver.wire import WireConfig, decode_valve

W = WireConfig()


class _Socketcand(SocketcandDevice):
    """The valve's side of the bus: the frames valve_output sends, decoded."""

    def since(self, t):
        return [decode_valve(W.valve_id, d, W) for d in self.sent_since(t, W.valve_id)]


@pytest.fixture
def graph(in_process_graph):
    from flexarm_driver.valve_output import ValveOutputNode

    g = in_process_graph(threads=3)
    server = _Socketcand()
    valve = g.start(ValveOutputNode, {"can.port": server.port, "mode": "hydraulic", "command_timeout": 5.0})
    # The test's own nodes: the command's allowed publisher (sources.command) and a lifecycle client.
    ctrl, client = g.helper("pde_controller"), g.helper("lifecycle_probe")
    try:
        yield valve, ctrl, client, server
    finally:
        server.close()


def _transition(client, label: str) -> bool:
    from lifecycle_msgs.srv import ChangeState

    cli = client.create_client(ChangeState, "/valve_output/change_state")
    assert cli.wait_for_service(timeout_sec=20.0)
    req = ChangeState.Request()
    req.transition.label = label
    fut = cli.call_async(req)
    assert _wait(fut.done)
    return fut.result().success


def _state(client) -> str:
    from lifecycle_msgs.srv import GetState

    cli = client.create_client(GetState, "/valve_output/get_state")
    assert cli.wait_for_service(timeout_sec=20.0)
    fut = cli.call_async(GetState.Request())
    assert _wait(fut.done)
    return fut.result().current_state.label


@pytest.mark.slow
def test_valve_output_lifecycle_over_its_services(graph):
    from std_msgs.msg import Float64

    valve, ctrl, client, server = graph
    pub = ctrl.create_publisher(Float64, "/valve_command", 10)
    assert _state(client) == "unconfigured"
    time.sleep(0.5)
    assert server.clients == 0, "unconfigured, yet connected to the bus"
    # A transition this state does not have: refused, the node answers on.
    assert not _transition(client, "activate")
    assert _state(client) == "unconfigured"

    assert _transition(client, "configure")
    assert _state(client) == "inactive"
    assert _wait(lambda: server.clients == 1)
    t0 = time.monotonic()
    assert _wait(lambda: len(server.since(t0)) >= 20), "inactive: no safe frames"
    pub.publish(Float64(data=0.4))
    time.sleep(0.3)
    assert not any(f.enable for f in server.since(t0)), "inactive, yet a command went out"

    assert _transition(client, "activate")
    assert _state(client) == "active"
    # The publisher may need a moment to be matched: send until the enabled frame shows.
    t1 = time.monotonic()

    def forwarded():
        pub.publish(Float64(data=0.4))
        return any(f.enable and abs(f.spool - 0.4) < 1e-4 for f in server.since(t1))

    assert _wait(forwarded), "active: the command did not go out"

    assert _transition(client, "deactivate")
    t2 = time.monotonic()
    for _ in range(20):
        pub.publish(Float64(data=0.4))
        time.sleep(0.01)
    after = server.since(t2)
    assert after and not any(f.enable for f in after), "deactivated, yet an enabled frame went out"
    assert valve.diag.message.startswith("safe state: inactive")

    assert _transition(client, "cleanup")
    assert _state(client) == "unconfigured"
