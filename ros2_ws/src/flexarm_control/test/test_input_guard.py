"""The controller's input supervision on a real rclpy graph: the e-stop's release and
acknowledgement, the tip stamp gate, the joint continuity gate, the cycle's view of the samples."""

from __future__ import annotations

import math
import time

import pytest
import rclpy
from std_msgs.msg import Bool

from flexarm_control.config import defaults
from flexarm_control.input_guard import InputGuard, LatestSamples
from flexarm_control.timing import TimingStats
from flexarm_model.params import ArmParams
from flexarm_node.config_params import to_parameters
from flexarm_node.loopback import loopback_context
from flexarm_node.node_support import E_STOP_QOS


@pytest.fixture
def graph():
    with loopback_context() as ctx:
        nodes = []

        def make(name):
            n = rclpy.create_node(name, context=ctx, start_parameter_services=False)
            nodes.append(n)
            return n

        yield make
        for n in nodes:
            n.destroy_node()


def _guard(node):
    core, node_cfg = defaults("pde")
    values = {**to_parameters(core), **to_parameters(node_cfg)}
    # The counters the node hands the guard (controller_node: its TimingStats).
    timing, changes = TimingStats(core.dt, keep_run=False), []
    guard = InputGuard(node, values, ArmParams(), core.limits, timing, lambda: changes.append(1))
    return guard, timing, changes


def test_e_stop_engages_from_anyone_and_releases_only_from_its_source_and_an_acknowledgement(graph):
    guard, timing, _ = _guard(graph("pde_controller"))
    guard.on_e_stop(True)
    assert guard.e_stop and guard.e_stop_text() == "engaged"
    guard.on_e_stop(False)  # nobody publishes /e_stop: not its source
    assert guard.e_stop and timing.counters["e_stop_releases_ignored"] == 1
    ok, why = guard.acknowledge_e_stop(lambda: "")
    assert not ok and "has not released" in why

    source = graph("e_stop")  # the allowed source (sources.e_stop) comes up
    source.create_publisher(Bool, "/e_stop", E_STOP_QOS)
    end = time.monotonic() + 10.0
    while time.monotonic() < end and not guard.sources.may_lock("/e_stop"):
        guard.refresh()
        time.sleep(0.05)
    guard.on_e_stop(False)
    assert guard.e_stop_released_by_source and "acknowledge" in guard.e_stop_text()
    assert any("acknowledge_e_stop" in n for n in guard.notes())
    ok, why = guard.acknowledge_e_stop(lambda: "arm not at rest")
    assert not ok and why == "refused: arm not at rest" and guard.e_stop
    ok, why = guard.acknowledge_e_stop(lambda: "")
    assert ok and not guard.e_stop and guard.e_stop_text() == "clear"
    assert guard.acknowledge_e_stop(lambda: "")[1] == "no e-stop to acknowledge"


def test_tip_samples_in_stamp_order_and_not_ahead_of_the_joint_stream(graph):
    guard, timing, changes = _guard(graph("pde_controller"))
    assert guard.tip_ok(10.000, 10.000)
    assert guard.tip_ok(10.001, 10.001)
    assert not guard.tip_ok(10.001, 10.002)  # the same stamp again: a replay or a second source
    assert not guard.tip_ok(10.500, 10.002)  # 0.5 s ahead of /joint_states
    assert guard.tip_ok(10.003, 10.003)
    assert timing.counters["tip_deflection_refused"] == 2
    assert changes == [1]  # /diagnostics at once on the first refusal, not on every one
    assert any(n.startswith("tip_deflection refused") for n in guard.notes())
    assert guard.tip_ok(0.0, None)  # unstamped: judged on arrival only


def test_joint_gate_drops_a_jump_and_passes_non_finite_samples_to_the_core(graph):
    guard, timing, _ = _guard(graph("pde_controller"))
    for k in range(20):
        assert guard.joint_ok(1.0 + 1e-3 * k, 0.5, 0.0)
    assert not guard.joint_ok(1.020, 0.9, 0.0)  # 23 deg in 1 ms
    assert timing.counters["joint_states_refused"] == 1
    assert guard.joint_ok(1.021, math.nan, 0.0)  # the core latches on it, with the reason


def test_latest_samples_count_the_overwritten_and_date_a_lagging_tip_by_its_stamp():
    timing = TimingStats(1e-3, keep_run=False)
    s = LatestSamples(timing)
    assert s.take(1.0, 100.0) == (None, None, False, None)
    s.put_joint(0.5, 0.0, 1400.0, 0.990, 50.0)
    joint, tip, new, t_recv = s.take(1.0, 100.0)
    assert new and t_recv == 0.990 and joint[3] == pytest.approx(99.990) and joint[4] == 50.0
    assert s.take(1.001, 100.001)[2] is False  # no new sample since
    for k in range(4):
        s.put_joint(0.5, 0.0, 1400.0, 1.001 + 1e-3 * k, 50.001 + 1e-3 * k)
    s.put_tip(-0.1, 1.004, 49.994)  # arrived now, taken 10 ms before the newest joint sample
    joint, tip, new, _ = s.take(1.005, 100.005)
    assert new and timing.counters["samples_skipped"] == 3
    assert tip[1] == pytest.approx(100.005 - (1.005 - (1.004 - 0.010)))
