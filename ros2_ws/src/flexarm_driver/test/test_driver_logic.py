"""Driver logic without a bus: counters, theta interpolation, tip projection, config refusal."""

import math
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexarm_driver.can_sensors_core import _Track
from flexarm_driver.tip_matching import ThetaHistory, TipMatcher, tip_deflection
from flexarm_node.loopback import loopback_env


def test_track_counts_losses_and_freezes():
    t = _Track()
    assert t.counter(3, 5) == (True, 0)
    assert t.counter(4, 5) == (True, 0)
    assert t.counter(7, 5) == (True, 2)  # 5, 6 lost
    assert t.counter(7, 5) == (False, 0)  # duplicate: dropped
    for _ in range(3):
        t.counter(7, 5)
    assert t.frozen  # 5 identical counters: frozen producer
    assert t.counter(8, 5) == (True, 0) and not t.frozen
    assert t.counter(0, 5) == (True, 7)  # wrap-around 8 -> 0 skips 9..15


@given(st.floats(-math.pi, math.pi), st.floats(-0.2, 0.2), st.floats(4.0, 5.0))
def test_tip_projection_inverts_the_model_kinematics(theta, w, L):
    # tip = L e_link + w e_normal (flexarm_model.ArmModel.outputs): the projection gives w back.
    x = L * math.cos(theta) - w * math.sin(theta)
    y = L * math.sin(theta) + w * math.cos(theta)
    omega, along = tip_deflection(x, y, theta)
    assert omega == pytest.approx(w, abs=1e-12) and along == pytest.approx(L, abs=1e-12)


def test_theta_history_interpolates_and_refuses_gaps():
    h = ThetaHistory()
    for k in range(10):
        h.add(k * 1e-3, 0.1 * k, 100.0)
    assert h.at(3e-3, 0.0) == pytest.approx(0.3)
    assert h.at(3.5e-3, 0.0, max_gap=2e-3) == pytest.approx(0.35)
    assert h.at(-1e-3, 0.0) is None  # before the history
    assert h.at(10e-3, 2e-3) == pytest.approx(0.9 + 100.0 * 1e-3)  # bounded extrapolation
    assert h.at(20e-3, 2e-3) is None
    h.add(20e-3, 2.0, 0.0)  # a 11 ms hole (lost samples)
    assert h.at(15e-3, 0.0, max_gap=2.5e-3) is None
    h.add(20e-3, 5.0, 0.0)  # duplicate stamp: ignored
    assert h.at(20e-3, 0.0) == 2.0
    h.add(1e-3, 7.0, 0.0)  # time went back (sim restart): fresh history
    assert h.newest() == 1e-3 and h.at(1e-3, 0.0) == 7.0


def test_tip_matcher_waits_for_late_theta_on_the_stamps_not_the_wall_clock():
    """Lock-step: θ arrives seconds of wall time after the tracker line of its tick, yet no
    sample is lost; a sample is given up once the lines are `wait` past it on their stamps, or
    once θ and the lines have stood still for `stall_s` of wall time."""
    m = TipMatcher(ThetaHistory(size=2000))
    wait = 0.1
    # Tick k (1 ms of sim, 100 ms of wall: a loaded lock-step graph): its line arrives at wall
    # 0.1 s * k, its θ 3.5 ticks later (0.35 s of wall, beyond `wait`; 3.5 ms of stamps).
    events = sorted([(0.1 * k, 0, k) for k in range(200)] + [(0.1 * k + 0.35, 1, k) for k in range(-10, 150)])
    out = []
    for wall, kind, k in events:
        if kind == 0:
            m.add(k, k * 1e-3, wall)
        else:
            m.add_theta(k * 1e-3, 0.01 * k, 10.0, wall)  # θ̇ = 10 rad/s: exact extrapolation
        out += m.resolve(wall, wait, 1.5e-3, 1.5e-3)
    out += m.resolve(21.0, wait, 1.5e-3, 1.5e-3)  # the bridge's 10 ms timer, later
    # Ticks 0..149 matched exactly, in order; θ stops after tick 149, so the lines after it
    # are given up: 150..(199 - wait) once the lines run `wait` past them, the rest after `stall_s`
    # of wall time; tick 150 extrapolated (1 ms <= max_age), the rest unknown.
    assert [i for i, _, _, _ in out] == list(range(200))
    assert all(th == pytest.approx(0.01 * i) and why == "" for i, _, th, why in out[:151])
    assert all(th is None and why == "late" for _, _, th, why in out[151:]) and len(m) == 0
    m2 = TipMatcher(ThetaHistory())
    for k in range(3):
        m2.add_theta(k * 1e-3, 0.0, 0.0, wall=0.0)
    m2.add("late", 10e-3, wall=0.0)  # beyond θ by 8 ms: waits
    assert m2.resolve(0.05, wait, 1.5e-3, 1.5e-3) == []
    m2.add("next", 150e-3, wall=0.06)  # the stream moved on 0.14 s: give up (no θ at 10 ms)
    assert m2.resolve(0.06, wait, 1.5e-3, 1.5e-3) == [("late", 10e-3, None, "late")]
    m2.add_theta(3e-3, 0.0, 0.0, wall=0.06)
    assert m2.resolve(0.10, wait, 1.5e-3, 1.5e-3) == []  # θ still coming: "next" waits
    assert m2.resolve(0.50, wait, 1.5e-3, 1.5e-3) == []  # both streams still 0.44 s: a pause, waits
    assert m2.resolve(1.10, wait, 1.5e-3, 1.5e-3) == [("next", 150e-3, None, "late")]  # stood still 1.04 s: flushed
    # Why a sample has no θ: its encoder sample lost ("gap"), or older than the history kept.
    m3 = TipMatcher(ThetaHistory(size=4))
    for k in (3, 4, 6, 7):  # 5 lost; 0..2 not kept (size 4)
        m3.add_theta(k * 1e-3, 0.1 * k, 0.0, wall=0.0)
    for k in (1, 4, 5):
        m3.add(k, k * 1e-3, wall=0.0)
    assert m3.resolve(0.0, wait, 1.5e-3, 1.5e-3) == [
        (1, 1e-3, None, "evicted"),
        (4, 4e-3, pytest.approx(0.4), ""),
        (5, 5e-3, None, "gap"),
    ]


def _run_node(module, *ros_args):
    root = Path(__file__).resolve().parents[4]
    env = dict(os.environ)
    src = root / "ros2_ws" / "src"
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in sorted(src.iterdir()) if (p / "package.xml").exists())
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env = loopback_env(env, os.environ.get("FLEXARM_TEST_DOMAIN_ID") or random.SystemRandom().randint(100, 200))
    return subprocess.run(
        [sys.executable, "-m", module, "--ros-args", *ros_args], env=env, capture_output=True, text=True, timeout=120
    )


@pytest.mark.slow
def test_nodes_refuse_invalid_parameters_at_start():
    r = _run_node("flexarm_driver.valve_output", "-p", "mode:=pneumatic")
    assert r.returncode == 2 and "mode must be one of" in r.stderr
    r = _run_node("flexarm_driver.can_sensors", "-p", "stale_timeout:=-1.0")
    assert r.returncode == 2 and "stale_timeout" in r.stderr
    # the tracker's pose: three finite numbers each (a pair, or a NaN, is refused with its name)
    r = _run_node("flexarm_driver.tracker_bridge", "-p", "tracker_to_base.translation:=[1.0, 2.0]")
    assert r.returncode == 2 and "tracker_to_base.translation must be 3 finite numbers" in r.stderr, r.stderr
    r = _run_node("flexarm_driver.tracker_bridge", "-p", "tracker_to_base.rpy:=[0.0, .nan, 0.0]")
    assert r.returncode == 2 and "tracker_to_base.rpy must be 3 finite numbers" in r.stderr, r.stderr
