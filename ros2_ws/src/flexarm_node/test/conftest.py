"""Shared by the loop's tests: a node on loopback DDS, a stand-in for the timing counters, a wait."""

from __future__ import annotations

import time

import pytest
import rclpy

from flexarm_node.loopback import loopback_context


class Counts:
    """What ControlLoop needs of the node's timing statistics: ``count(key, n)`` and ``missed``."""

    def __init__(self):
        self.counts, self.missed = {}, 0

    def count(self, key, n=1):
        self.counts[key] = self.counts.get(key, 0) + n


@pytest.fixture
def node():
    with loopback_context() as ctx:
        n = rclpy.create_node("loop_test", context=ctx, start_parameter_services=False)
        yield n
        n.destroy_node()


def wait_until(predicate, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        time.sleep(0.002)
    return predicate()
