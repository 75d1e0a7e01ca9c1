"""The whole graph under faults (issue 7, part 1).

Plant (ideal torque, lock-step), can_sensors, tracker_bridge, valve_output,
pde_controller, the planner (ZVD: deterministic) and the recorder run as
separate processes over DDS, started by ``flexarm launch`` (tests/faultrig.py).
A probe node in this process records every judged topic, sends targets and
sets the plant's fault parameters with a real SetParameters call, mid-move.

For each fault the documented behaviour (docs/faults.md) is asserted with a
reaction-time bound: fault injection (the SetParameters call) -> first
/diagnostics message that says it, on wall and on sim time, measured in the
probe. The measured times go to benchmarks/results/faults.json, the table of
docs/faults.md.

Lock-step notes: the plant steps once per command frame, so the wall clock
is what the drivers' and the controller's stale/watchdog timers run on (they
measure silence on the monotonic clock), and while a sensor is silent sim
time nearly stops; sim-time reactions are therefore a few ticks at most.

Graphs: one module graph for the sensor and bus faults (each fault cleared
before the next move), one fresh graph for the planner kill, one for the
controller kill (whose recorder is SIGKILLed: the crash-cut bag is read).
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import re
import time

import numpy as np
import pytest

import faultrig as fr
from conftest import ProcessGroup
from flexarm_planner.config import PlannerConfig

pytestmark = [pytest.mark.slow]

THETA_A, THETA_B = 10.0, 25.0  # deg: the moves go back and forth between these
PAPER_RMSE_DEG = 0.1875
MOVE_TIMEOUT = 240.0  # wall s per move (lock-step runs ~3x slower than real time here)

# Reaction bounds [wall s] (the timers that set them, lock-step config, plus margin for a loaded box)
# and [sim s] (while a sensor is silent the lock-step plant barely steps).
BOUNDS = {
    "tracker_beam_interrupt": {
        "wall": 5.0,
        "sim": 1.0,
        "mechanism": "tracker_bridge at the first BI line; controller after safety.tip_timeout (0.2 s)",
    },
    "load_cell_frozen": {"wall": 5.0, "sim": 0.1, "mechanism": "can_sensors after frozen_frames (5) repeats"},
    "can_corrupt_burst": {
        "wall": 5.0,
        "sim": 1.0,
        "mechanism": "CRC check of every frame (bad_frames counter, reported on the next 1 s diagnostics)",
    },
    "encoder_dropout": {
        "wall": 5.0,
        "sim": 0.1,
        "mechanism": "can_sensors stale_timeout (10 ms); controller safety.joint_timeout (0.5 s lock-step)",
    },
    "planner_killed": {
        "wall": 20.0,
        "sim": 1.5,
        "mechanism": "controller trajectory_warn_timeout (0.5 s sim) + its diagnostics",
    },
    "controller_killed": {"wall": 5.0, "sim": 0.1, "mechanism": "valve_output command_timeout (2 s wall in lock-step)"},
}

_measured: dict[str, dict] = {}


def _record(r: fr.Reaction, behaviour: str, **extra) -> None:
    b = BOUNDS[r.fault]
    sim = round(r.sim_s, 4) if math.isfinite(r.sim_s) else None
    _measured[r.fault] = {
        "reaction_wall_s": round(r.wall_s, 4),
        "wall_measured_from": r.wall_how,
        "reaction_sim_s": sim,
        "bound_wall_s": b["wall"],
        "bound_sim_s": b["sim"] if sim is not None else None,
        "what": r.what,
        "behaviour": behaviour,
        "mechanism": b["mechanism"],
        **extra,
    }
    print(f"{r.fault}: {r.what} after {r.wall_s:.3f} s wall ({r.wall_how}) / {sim} s sim")
    assert 0.0 <= r.wall_s <= b["wall"], f"{r.fault}: reaction {r.wall_s:.2f} s wall, bound {b['wall']} s"
    if sim is not None:
        assert -0.002 <= r.sim_s <= b["sim"], f"{r.fault}: reaction {r.sim_s:.3f} s sim, bound {b['sim']} s"


def _update_results(doc: dict) -> None:
    doc.setdefault("faults", {}).update(_measured)
    doc["command"] = ".venv/bin/python -m pytest tests/test_fault_suite.py -s"
    doc["updated"] = fr.utc_now()
    doc["load_average_1min"] = round(os.getloadavg()[0], 2)
    doc["graph"] = "sim_full_lockstep (ideal-torque plant), planner zvd, moves 10 <-> 25 deg"


_write_results = fr.results_writer(_measured, _update_results)


# --------------------------------------------------------------------------- helpers


# What the suite judges (a Python probe on every 1 kHz topic falls behind on a loaded machine).
PROBE_TOPICS = (
    "/joint_states",
    "/tip_deflection",
    "/tip_position",
    "/desired_trajectory",
    "/diagnostics",
    "/torque_command",
    "/target_angle",
    "/control/estimate",
    "/control/reference",
    "/sim/ground_truth/joint_states",
)


@contextlib.contextmanager
def _graph(ros_env, ros_domain_id, tmp):
    """A ready graph of its own and its probe (faultrig.running_graph): (graph, probe)."""
    with fr.running_graph(ProcessGroup(ros_env), tmp, ros_domain_id, PROBE_TOPICS) as (graph, probe, _):
        yield graph, probe


def _wait_stamped(probe, topic: str, t_s: float, timeout: float, what: str) -> None:
    """A ``topic`` sample stamped at t_s [s] or later (judged on stamps: the probe's backlog lags the
    plant under load; the newest 50 samples are looked at)."""
    probe.wait(
        lambda: any(
            fr.stamp_s(x.header.stamp) >= t_s for _, _, x in probe.snapshot(topic, max(probe.count(topic) - 50, 0))
        ),
        timeout,
        what,
    )


def _safe_states(probe, since_wall: float) -> list[fr.Diag]:
    return [d for d in probe.diags_since(since_wall) if fr.controller_diag(d) and d.message.startswith("safe state")]


def _diag_sim(d: fr.Diag) -> float:
    """A diagnostic's sim time: its stamp (the node's clock, sim time in lock-step), else when the probe got it."""
    return d.stamp if math.isfinite(d.stamp) else d.sim


def _rest_reference(probe, since_wall: float, t_plan_end: float, theta_plan_end: float) -> tuple[float, str]:
    """Where the arm should come to rest after the planner died: the last plan's end, unless the
    controller went safe before that end; it then re-arms holding the measured angle (safety.py),
    so the arm rests at the angle measured when it re-armed. (angle [rad], which)"""
    safe_before_end = [d for d in _safe_states(probe, since_wall) if _diag_sim(d) < t_plan_end]
    if not safe_before_end:
        return theta_plan_end, "the last plan's end"
    t_safe = _diag_sim(safe_before_end[-1])
    ctrl = (d for d in probe.diags_since(since_wall) if fr.controller_diag(d))
    rearm = next((d for d in ctrl if d.message.startswith("armed") and _diag_sim(d) > t_safe), None)
    assert rearm is not None, f"no re-arm after the safe state at {t_safe:.3f} s sim"
    t_rearm = _diag_sim(rearm)
    js = min(probe.snapshot("/joint_states"), key=lambda x: abs(fr.stamp_s(x[2].header.stamp) - t_rearm))[2]
    return js.position[0], f"re-armed at {t_rearm:.3f} s sim, before the last plan's end {t_plan_end:.3f} s"


def _start_move(probe, target_deg: float) -> dict:
    """Send a target once the planner is idle; returns the move's start (wall, sim, theta)."""
    target = math.radians(target_deg)
    probe.wait(lambda: math.isfinite(probe.theta()), 60, "a /joint_states sample at the probe")
    start = {"wall": time.monotonic(), "sim": probe.now(), "theta": probe.theta(), "target": target}
    for _attempt in range(3):
        since = probe.count("/desired_trajectory")
        probe.send_target(target)
        try:
            # Taken when a plan sent after the target ends at it (judged by content, not by receive order).
            start["plan_stamp"] = probe.wait(
                lambda: probe.plan_ends_at(target, since), 30, "the planner to start the move"
            )
            return start
        except AssertionError:
            continue  # the planner did not take it (e.g. lost): send again, as a user would
    raise AssertionError(f"planner never started the move to {target_deg} deg")


def _wait_fraction(probe, start: dict, fraction: float) -> None:
    goal = start["theta"] + fraction * (start["target"] - start["theta"])
    sign = math.copysign(1.0, start["target"] - start["theta"])
    probe.wait(lambda: sign * (probe.theta() - goal) >= 0, MOVE_TIMEOUT, f"theta to pass {math.degrees(goal):.2f} deg")


def _wait_settled(probe, start: dict, tol_deg: float = 0.2) -> float:
    """Wait until theta is within tol of the target and the planner holds there (its plan is
    over, so the next target starts a plan of its own); returns the sim time."""
    target = start["target"]

    def settled():
        return abs(probe.theta() - target) < math.radians(tol_deg) and probe.holding_at(target)

    probe.wait(settled, MOVE_TIMEOUT, f"the move to {math.degrees(target):.1f} deg to complete")
    return probe.now()


def _tracking_rmse_deg(probe, t0_sim: float, t1_sim: float) -> float:
    """RMSE of theta_d (/control/reference) - theta (/joint_states, same tick stamp) over [t0, t1] sim."""
    js = {round(fr.stamp_s(m.header.stamp), 3): m.position[0] for _, _, m in probe.snapshot("/joint_states")}
    err = []
    for _, _, r in probe.snapshot("/control/reference"):
        t = round(fr.stamp_s(r.header.stamp), 3)
        if t0_sim <= t <= t1_sim and t in js:
            err.append(r.points[0].positions[0] - js[t])
    assert len(err) > 50, f"only {len(err)} reference samples matched /joint_states"
    return math.degrees(float(np.sqrt(np.mean(np.square(err)))))


def _tracked_within_spec(rig, m: dict, t_end: float, r: fr.Reaction) -> float:
    """The move ``m`` (to t_end, sim s) tracked within the paper's RMSE through the fault ``r``,
    which the bag check covers from then on; returns the RMSE [deg]."""
    rmse = _tracking_rmse_deg(rig["probe"], m["sim"], t_end)
    assert rmse < PAPER_RMSE_DEG
    rig["faults"].append((r.fault, r.t_inject_sim))
    return rmse


def _counter(probe, node: str, key: str, since_wall: float) -> int:
    """The newest value of a node's /diagnostics counter received after since_wall (0 if none yet)."""
    ds = [d for d in probe.diags_since(since_wall) if d.name.endswith(node) and key in d.values]
    return int(ds[-1].values[key]) if ds else 0


def _first_diag(probe, r: fr.Reaction, match, timeout: float, what: str) -> fr.Diag:
    d = probe.wait_diag(r.t_inject_wall, match, timeout, what)
    if not r.what:
        r.react(d, what)
    return d


# --------------------------------------------------------------------------- the module graph


@pytest.fixture(scope="module")
def rig(ros_env, ros_domain_id, tmp_path_factory):
    with _graph(ros_env, ros_domain_id, tmp_path_factory.mktemp("faults_sensor")) as (graph, probe):
        yield {"graph": graph, "probe": probe, "faults": []}


@pytest.fixture
def own_graph(ros_env, ros_domain_id, tmp_path):
    """A fresh graph of the test's own (a process kill is for good): (graph, probe)."""
    with _graph(ros_env, ros_domain_id, tmp_path) as graph_probe:
        yield graph_probe


@pytest.mark.timeout(900)
def test_raise_and_lower_within_spec(rig):
    probe = rig["probe"]
    for target in (THETA_B, THETA_A):
        m = _start_move(probe, target)
        t_end = _wait_settled(probe, m)
        rmse = _tracking_rmse_deg(probe, m["sim"], t_end)
        print(
            f"move -> {target} deg: {t_end - m['sim']:.2f} s sim, {time.monotonic() - m['wall']:.1f} s wall, "
            f"tracking RMSE {rmse:.4f} deg"
        )
        assert rmse < PAPER_RMSE_DEG
        assert not _safe_states(probe, m["wall"]), _safe_states(probe, m["wall"])[0].message
        # Judged on stamps (the probe's receive times lag the plant under load): from the plan's
        # time base to the first sample from which theta stays within 0.2 deg of the target.
        # ZVD at 5 deg/s: 15 deg in 3 s plus the shaper's 0.65 s; 1.5 s to come inside the band.
        t_settled = probe.settled_at(m["target"], math.radians(0.2), m["plan_stamp"])
        take = m["plan_stamp"] - PlannerConfig().plan_lead_s - m["sim"]
        print(
            f"  planner took the target {take:.3f} s sim after it was sent; settled "
            f"{t_settled - m['plan_stamp']:.3f} s sim after the plan's start"
        )
        assert t_settled - m["plan_stamp"] < 15.0 / 5.0 + 0.65 + 1.5


@pytest.mark.timeout(900)
def test_tracker_beam_interrupt_is_ridden_through_on_the_observer(rig):
    probe = rig["probe"]
    m = _start_move(probe, THETA_B)
    _wait_fraction(probe, m, 0.3)
    bi_before = _counter(probe, "tracker_bridge", "beam_interrupts", since_wall=0.0)
    r = probe.inject("tracker_beam_interrupt", {"fault.tracker_beam_interrupt": True})
    _first_diag(
        probe,
        r,
        lambda d: d.name.endswith("tracker_bridge") and "beam interrupted" in d.message,
        60,
        "tracker_bridge WARN beam interrupted",
    )
    ctrl = probe.wait_diag(
        r.t_inject_wall,
        lambda d: fr.controller_diag(d) and "estimator predicting" in d.message,
        60,
        "controller: estimator predicting",
    )
    r_ctrl = fr.Reaction("controller", r.t_inject_wall, r.t_inject_sim, t_tick=r.t_tick)
    r_ctrl.react(ctrl, "controller predicting")
    assert 0.0 <= r_ctrl.sim_s <= BOUNDS["tracker_beam_interrupt"]["sim"], r_ctrl.sim_s
    assert r_ctrl.wall_s <= BOUNDS["tracker_beam_interrupt"]["wall"], r_ctrl.wall_s
    # Keep the beam off for 0.5 s of sim time, mid-move.
    probe.wait_sim(0.5, 60, "0.5 s sim of beam interrupt")
    clear = probe.inject("clear", {"fault.tracker_beam_interrupt": False})
    t_end = _wait_settled(probe, m)
    # Judged on stamps against the plant's fault ticks (the probe lags the plant under load):
    # no /tip_deflection for a tick of the interrupt, and the bridge counted as many BI lines.
    # (counters come with the bridge's 1 s diagnostics: read one sent well after the clear)
    n_bi = probe.wait(
        lambda: _counter(probe, "tracker_bridge", "beam_interrupts", since_wall=clear.t_inject_wall + 1.5) - bi_before,
        30,
        "the tracker_bridge to count the BI lines",
    )
    tips = [fr.stamp_s(msg.header.stamp) for _, _, msg in probe.snapshot("/tip_deflection")]
    during = [t for t in tips if r.t_tick + 0.0005 < t < clear.t_tick - 0.0005]
    assert not during, f"{len(during)} /tip_deflection published during the beam interrupt"
    window = np.array(sorted(t for t in tips if r.t_tick - 1.0 <= t <= clear.t_tick + 1.0))
    gap = float(np.max(np.diff(window)))
    ticks = round((clear.t_tick - r.t_tick) * 1e3)
    assert abs(n_bi - ticks) <= 2, f"{n_bi} BI lines for {ticks} ticks of interrupt"
    est = [
        m_
        for _, _, m_ in probe.snapshot("/control/estimate")
        if ctrl.stamp + 0.002 <= fr.stamp_s(m_.header.stamp) <= clear.t_tick - 0.002
    ]
    assert len(est) > 10 and all(m_.header.frame_id == "" for m_ in est)  # joint space: no state in frame_id
    # The estimator's mode is on the controller's /diagnostics (key estimator_predicting).
    pred = [d for d in probe.diags if fr.controller_diag(d) and ctrl.stamp <= d.stamp <= clear.t_tick - 0.002]
    assert pred and all(d.values.get("estimator_predicting") == "True" for d in pred), [
        (d.stamp, d.values.get("estimator_predicting")) for d in pred
    ]
    assert not _safe_states(probe, m["wall"]), _safe_states(probe, m["wall"])[0].message
    rmse = _tracked_within_spec(rig, m, t_end, r)
    _record(
        r,
        "graceful continuation: the observer predicts (controller WARN 'estimator predicting', "
        "/diagnostics estimator_predicting True), no /tip_deflection during the loss, the move completes",
        controller_predicting_wall_s=round(r_ctrl.wall_s, 4),
        controller_predicting_sim_s=round(r_ctrl.sim_s, 4),
        tracking_rmse_deg=round(rmse, 5),
        beam_interrupt_lines=n_bi,
        tip_gap_ms=round(gap * 1e3, 1),
    )


@pytest.mark.timeout(900)
def test_frozen_load_cell_withholds_the_effort_and_the_move_goes_on(rig):
    probe = rig["probe"]
    m = _start_move(probe, THETA_A)
    _wait_fraction(probe, m, 0.3)
    r = probe.inject("load_cell_frozen", {"fault.load_cell_frozen": True})
    d = _first_diag(
        probe,
        r,
        lambda d: d.name.endswith("can_sensors") and "load cell frozen" in d.message,
        60,
        "can_sensors WARN load cell frozen",
    )
    assert d.level == 1, d
    probe.wait_sim(0.5, 60, "0.5 s sim with a frozen load cell")
    clear = probe.inject("clear", {"fault.load_cell_frozen": False})
    t_end = _wait_settled(probe, m)
    # From the 5th repeated frame on (frozen_frames; 10 ticks allowed), no effort: duplicates are
    # dropped, the last good force is used only within load_cell_stale_timeout. Judged on stamps
    # against the plant's fault ticks.
    during = [
        js
        for _, _, js in probe.snapshot("/joint_states")
        if r.t_tick + 0.010 <= fr.stamp_s(js.header.stamp) <= clear.t_tick
    ]
    assert len(during) > 100
    with_effort = [js for js in during if len(js.effort)]
    assert not with_effort, f"{len(with_effort)} of {len(during)} /joint_states carry an effort while frozen"
    assert not _safe_states(probe, m["wall"]), _safe_states(probe, m["wall"])[0].message
    rmse = _tracked_within_spec(rig, m, t_end, r)
    _record(
        r,
        "graceful continuation in torque mode: effort withheld (empty) while frozen, the controller uses "
        "its own command as the applied torque; hydraulic mode: safe state (no force feedback)",
        tracking_rmse_deg=round(rmse, 5),
    )


@pytest.mark.timeout(900)
def test_corrupt_can_burst_is_dropped_and_ridden_through(rig):
    probe = rig["probe"]
    m = _start_move(probe, THETA_B)
    _wait_fraction(probe, m, 0.3)
    n0 = probe.count("/joint_states")
    bad0 = _counter(probe, "can_sensors", "bad_frames", 0.0)
    corrupted0 = _counter(probe, "plant", "corrupted_frames", 0.0)
    r = probe.inject("can_corrupt_burst", {"fault.can_corrupt_rate": 0.02})
    probe.wait_sim(0.4, 120, "0.4 s sim of corrupt frames")
    clear = probe.inject("clear", {"fault.can_corrupt_rate": 0.0})
    _first_diag(
        probe,
        r,
        lambda d: d.name.endswith("can_sensors") and int(d.values.get("bad_frames", 0)) > bad0,
        30,
        "can_sensors bad_frames counted",
    )
    t_end = _wait_settled(probe, m)
    # Every corrupted frame the plant sent was rejected by the driver's CRC and counted (the counters
    # come with the nodes' 1 s diagnostics: read them after that).
    probe.wait(
        lambda: (
            [d for d in probe.diags_since(clear.t_inject_wall + 1.5) if d.name.endswith("can_sensors")]
            and [d for d in probe.diags_since(clear.t_inject_wall + 1.5) if d.name.endswith("plant")]
        ),
        30,
        "the counters after the burst",
    )
    bad = _counter(probe, "can_sensors", "bad_frames", 0.0) - bad0
    corrupted = _counter(probe, "plant", "corrupted_frames", 0.0) - corrupted0
    assert corrupted > 5 and abs(bad - corrupted) <= 2, f"plant corrupted {corrupted} frames, driver rejected {bad}"
    # No wrong value reached /joint_states: every sample equals the plant's truth of its tick
    # (to the encoder's quantisation, 2^-18 rev = 2.4e-5 rad).
    truth = {
        round(fr.stamp_s(msg.header.stamp), 3): msg.position[0]
        for _, _, msg in probe.snapshot("/sim/ground_truth/joint_states")
    }
    burst = [js for _, _, js in probe.snapshot("/joint_states", n0)]
    matched = [
        (js.position[0], truth[round(fr.stamp_s(js.header.stamp), 3)])
        for js in burst
        if round(fr.stamp_s(js.header.stamp), 3) in truth
    ]
    assert len(matched) > 0.9 * len(burst) > 100
    worst = max(abs(a - b) for a, b in matched)
    assert worst < 5e-5, f"a /joint_states theta {worst:.2e} rad off the truth"
    assert all(math.isfinite(v) for js in burst for v in (*js.position, *js.velocity, *js.effort))
    ticks = {round(fr.stamp_s(js.header.stamp), 3) for js in burst}
    # Isolated lost samples are ridden through. Consecutive ones (0.02^2 per tick) leave no sample for
    # joint_timeout (in lock-step that is wall time: 2 x joint_timeout/2): then the documented transient
    # safe state '/joint_states stale', which re-arms by itself on the next sample. Nothing else.
    safe = _safe_states(probe, m["wall"])
    assert all("/joint_states stale" in d.message and "latched" not in d.message for d in safe), [
        d.message for d in safe
    ]
    rmse = _tracked_within_spec(rig, m, t_end, r)
    _record(
        r,
        "bad frames CRC-rejected and counted, never published; each lost encoder sample is a 1 ms gap "
        "the controller rides through (watchdog cycle on the last sample at joint_timeout/2); move completes",
        corrupted_frames=corrupted,
        bad_frames=bad,
        samples_checked=len(matched),
        transient_stale_safe_states=len(safe),
        max_theta_error_rad=worst,
        tracking_rmse_deg=round(rmse, 5),
        ticks_in_window=len(ticks),
    )


def _said_since(graph, node: str, pattern: str, t0: float) -> bool:
    """A console line of ``node`` matching ``pattern`` logged at or after t0 (wall, rcutils' stamp)."""
    rx = re.compile(pattern)
    for line in graph.node_log(node).splitlines():
        m = re.search(r"\[(\d{9,}\.\d+)\]", line)
        if m and float(m.group(1)) >= t0 and rx.search(line):
            return True
    return False


@pytest.mark.timeout(900)
def test_encoder_dropout_closes_the_loop_safely_and_rearms(rig):
    probe, graph = rig["probe"], rig["graph"]
    said_safe = r"WARN.*safe state until the inputs recover: /joint_states stale"
    said_armed = r"INFO.*armed again"
    m = _start_move(probe, THETA_A)
    _wait_fraction(probe, m, 0.3)
    r = probe.inject("encoder_dropout", {"fault.encoder_dropout": True})
    drv = probe.wait_diag(
        r.t_inject_wall,
        lambda d: d.name.endswith("can_sensors") and "encoder stale" in d.message,
        60,
        "can_sensors ERROR encoder stale",
    )
    assert drv.level == 2
    _first_diag(
        probe,
        r,
        lambda d: fr.controller_diag(d) and d.message.startswith("safe state") and "/joint_states stale" in d.message,
        60,
        "controller safe state: /joint_states stale",
    )
    time.sleep(2.0)  # the dropout lasts 2 s wall (sim time barely moves: no samples, no commands)
    vo = [x for x in probe.diags_since(r.t_inject_wall) if x.name.endswith("valve_output")]
    assert not any("watchdog" in x.message for x in vo), [x.message for x in vo]
    clear = probe.inject("clear", {"fault.encoder_dropout": False})
    rearm = probe.wait_diag(
        clear.t_inject_wall,
        lambda d: fr.controller_diag(d) and d.message.startswith("armed"),
        60,
        "controller to re-arm by itself",
    )

    # The console said both (issue 15: faults visible), not only /diagnostics.
    def said():
        return _said_since(graph, "pde_controller", said_safe, r.t_inject_realtime) and _said_since(
            graph, "pde_controller", said_armed, clear.t_inject_realtime
        )

    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not said():
        time.sleep(0.2)
    log = graph.node_log("pde_controller")
    assert _said_since(graph, "pde_controller", said_safe, r.t_inject_realtime), log[-4000:]
    assert _said_since(graph, "pde_controller", said_armed, clear.t_inject_realtime), log[-4000:]
    t_end = _wait_settled(probe, m)
    # While safe, the controller sent its holding torque and the valve driver forwarded it: the arm
    # stayed. Judged on stamps (the probe lags the plant under load): the dropout is the largest gap
    # of /joint_states in the window; the true theta across it.
    js = np.array(
        sorted(
            fr.stamp_s(x.header.stamp)
            for _, _, x in probe.snapshot("/joint_states")
            if r.t_inject_sim - 2.0 <= fr.stamp_s(x.header.stamp) <= t_end
        )
    )
    i = int(np.argmax(np.diff(js)))
    t_a, t_b = float(js[i]), float(js[i + 1])
    truth = {
        round(fr.stamp_s(x.header.stamp), 3): x.position[0]
        for _, _, x in probe.snapshot("/sim/ground_truth/joint_states")
    }
    moved = abs(truth[round(t_b, 3)] - truth[round(t_a, 3)])
    print(
        f"encoder dropout: /joint_states gap {t_a:.3f} -> {t_b:.3f} s sim, true theta moved "
        f"{math.degrees(moved):.4f} deg across it"
    )
    assert moved < math.radians(0.2), f"the arm moved {math.degrees(moved):.3f} deg while the encoder was silent"
    rig["faults"].append(("encoder_dropout", r.t_inject_sim))
    _record(
        r,
        "controller safe state ('/joint_states stale': holding torque / valve closed) while the encoder "
        "is silent, can_sensors ERROR 'encoder stale'; re-arms by itself on fresh samples, move completes",
        driver_stale_wall_s=round(drv.wall - r.t_inject_wall, 4),
        rearm_wall_s=round(rearm.wall - clear.t_inject_wall, 4),
        joint_states_gap_sim_s=round(t_b - t_a, 4),
        theta_moved_in_gap_deg=round(math.degrees(moved), 5),
    )
    assert t_end > 0


@pytest.mark.timeout(900)
def test_bag_holds_every_message_and_no_nan_anywhere(rig):
    """Stop the graph (the recorder closes its bag), then compare the bag with the probe."""
    probe, graph = rig["probe"], rig["graph"]
    assert rig["faults"], "no fault ran before the bag check"
    t_last_fault = max(t for _, t in rig["faults"])
    time.sleep(1.0)
    graph.stop()
    _check_bag(probe, graph.bag, t_last_fault)


def _bag_messages(bag):
    from flexarm_bag.bag_reader import deserialize, iter_bag

    out: dict[str, list] = {}
    for m in iter_bag(bag):
        out.setdefault(m.topic, []).append((m.timestamp * 1e-9, deserialize(m)))
    return out


def _recorder_dropped_lost(status: fr.Diag, topic: str) -> int:
    """The messages of ``topic`` the recorder said (its /diagnostics status) it dropped or lost."""
    counts = status.values.get(f"{topic} received/written/dropped/lost", "0/0/0/0").split("/")
    return int(counts[2]) + int(counts[3])


def _check_bag(probe, bag, t_fault: float, slack_frac: float = 0.01, slack_min: int = 3) -> dict:
    """Every stamped message the probe got up to t_fault is in the bag (but the last in-flight few);
    no NaN on any recorded topic; the probe's own data has no NaN either."""
    msgs = _bag_messages(bag)
    report = {}
    rec = [d for d in probe.diags if "recorder" in d.name]
    assert rec, "no recorder diagnostics"
    for topic in ("/joint_states", "/tip_deflection", "/tip_position", "/desired_trajectory", "/torque_command"):
        bag_keys = {round(fr.stamp_s(m.header.stamp), 4) for _, m in msgs.get(topic, [])}
        assert bag_keys, f"the bag has no {topic}"
        # From the recorder's first message on (it may match a publisher later than the probe).
        probe_keys = [fr.stamp_s(m.header.stamp) for _, _, m in probe.snapshot(topic)]
        probe_keys = {round(t, 4) for t in probe_keys if min(bag_keys) <= t <= t_fault}
        missing = probe_keys - bag_keys
        # Best-effort sensor topics can lose a sample on the way to the recorder under load; the
        # recorder counts every such loss (DDS sequence gaps) and says so on /diagnostics. So the bag
        # must hold every message but those it reported lost or dropped (and the last in-flight few).
        accounted = _recorder_dropped_lost(rec[-1], topic)
        report[topic] = {
            "probe": len(probe_keys),
            "bag": len(bag_keys),
            "missing": len(missing),
            "recorder_dropped_lost": accounted,
        }
        assert probe_keys, f"probe got no {topic} before the fault"
        assert len(missing) <= accounted + slack_min, (topic, report[topic])
        assert len(missing) <= slack_frac * len(probe_keys) + slack_min, (topic, report[topic])
    # /diagnostics: each (node, stamp, message) the probe saw before the fault is in the bag.
    # Each node's publisher is matched by the recorder at its own time: compare per node from that
    # node's first status in the bag (stamps are monotonic per node).
    bd = {
        (st.name, round(fr.stamp_s(a.header.stamp), 4), st.message)
        for _, a in msgs.get("/diagnostics", [])
        for st in a.status
    }
    first = {}
    for name, stamp, _ in bd:
        first[name] = min(first.get(name, math.inf), stamp)
    pd = {
        (st.name, round(fr.stamp_s(a.header.stamp), 4), st.message)
        for s, _, a in probe.snapshot("/diagnostics")
        if s <= t_fault
        for st in a.status
        if round(fr.stamp_s(a.header.stamp), 4) >= first.get(st.name, math.inf)
    }
    assert len(first) >= 7, f"diagnostics of only {sorted(first)} in the bag"
    report["/diagnostics"] = {"probe": len(pd), "bag": len(bd), "missing": len(pd - bd)}
    assert len(pd - bd) <= slack_min, sorted(pd - bd)[:5]
    # Unstamped topics: every value the probe got (recorder matched .. fault) is in the bag as often
    # (multisets: receive clocks of two subscribers differ, values do not), but reported losses.
    for topic in ("/target_angle",):
        bag_vals = [round(float(m.data), 9) for _, m in msgs.get(topic, [])]
        got = [(s, round(m.data, 9)) for s, _, m in probe.snapshot(topic)]
        # From the recorder's first message of the topic (it matches each publisher at its own time).
        i0 = next((i for i, (_, v) in enumerate(got) if bag_vals and v == bag_vals[0]), len(got))
        cp = collections.Counter(v for s, v in got[i0:] if s <= t_fault)
        cb = collections.Counter(bag_vals)
        missing = sum(max(0, n - cb[v]) for v, n in cp.items())
        accounted = _recorder_dropped_lost(rec[-1], topic)
        report[topic] = {
            "probe": sum(cp.values()),
            "bag": sum(cb.values()),
            "missing": missing,
            "recorder_dropped_lost": accounted,
        }
        assert missing <= accounted + slack_min, (topic, report[topic])
    for topic, items in msgs.items():
        for t, m in items:
            bad = fr.finite_msg(m)
            assert not bad, f"{topic} at {t:.3f} s: non-finite {bad}"
    for topic in fr.Probe.RECORDED:
        for s, _, m in probe.snapshot(topic):
            assert not fr.finite_msg(m), f"probe {topic} at {s:.3f}: non-finite {fr.finite_msg(m)}"
    print("bag vs probe up to the fault:", json.dumps(report))
    return report


# --------------------------------------------------------------------------- process kills


def _kill_mid_move(graph, probe, node: str, fault: str) -> tuple[dict, fr.Reaction]:
    """Kill ``node`` 40 % into the move to THETA_B: the move's start and the Reaction, whose clocks
    start at the kill."""
    m = _start_move(probe, THETA_B)
    _wait_fraction(probe, m, 0.4)
    r = fr.Reaction(fault, time.monotonic(), probe.now())
    graph.kill(node)
    return m, r


@pytest.mark.timeout(900)
def test_planner_killed_mid_move_controller_comes_to_rest(own_graph):
    graph, probe = own_graph
    m, r = _kill_mid_move(graph, probe, "sac_planner", "planner_killed")
    d = _first_diag(
        probe,
        r,
        lambda d: fr.controller_diag(d) and "no /desired_trajectory" in d.message,
        120,
        "controller WARN no /desired_trajectory",
    )
    assert d.level == 1 and d.message.startswith("armed"), d.message
    # Judged on stamps (the probe's /joint_states backlog lags the plant under load): the last plan
    # the planner sent (it carries the whole rest of the move: the controller follows it to its
    # end), and /joint_states from 2 to 2.5 s of sim time after that end.
    last_plan = max(
        enumerate(m_ for _, _, m_ in probe.snapshot("/desired_trajectory")),
        key=lambda im: (fr.stamp_s(im[1].header.stamp), im[0]),
    )[1]
    end = last_plan.points[-1].time_from_start
    t_plan = fr.stamp_s(last_plan.header.stamp) + end.sec + 1e-9 * end.nanosec
    _wait_stamped(probe, "/joint_states", t_plan + 2.5, 120, "/joint_states 2.5 s sim after the last plan's end")
    theta_kill = last_plan.points[-1].positions[0]
    # Sim reaction from the last plan message the probe received (a plan's stamp is its time base).
    r.t_tick = max(sim for sim, _, _ in probe.snapshot("/desired_trajectory"))
    r.react(d, r.what)
    js = sorted(
        (
            x
            for _, _, x in probe.snapshot("/joint_states")
            if t_plan + 2.0 <= fr.stamp_s(x.header.stamp) <= t_plan + 2.5
        ),
        key=lambda x: fr.stamp_s(x.header.stamp),
    )
    assert len(js) > 300
    theta_end = js[-1].position[0]
    theta_rest, why = _rest_reference(probe, m["wall"], t_plan, theta_kill)
    # At rest at the last plan's end (the move completes on the plan the controller holds), or
    # where it re-armed after a transient safe state before that end; no runaway.
    assert abs(theta_end - theta_rest) < math.radians(2.0), (why, math.degrees(theta_end - theta_rest))
    # At rest: no drift over the last 0.5 s (the hub still rings a little with the beam's first mode).
    drift = abs(js[-1].position[0] - js[0].position[0])
    peak = max(abs(x.velocity[0]) for x in js)
    print(
        f"planner killed: at rest {math.degrees(theta_end - theta_rest):.3f} deg past {why}; "
        f"2-2.5 s after: drift {math.degrees(drift):.4f} deg, peak speed {math.degrees(peak):.3f} deg/s"
    )
    # Bounded, not running away: every sample 2-2.5 s after the last plan within 2 deg of where it
    # rests and slower than the planner ever asks (5 deg/s); what remains is the beam's ringing.
    assert all(abs(x.position[0] - theta_rest) < math.radians(2.0) for x in js)
    assert peak < math.radians(5.0), "faster than the planner ever asked (5 deg/s)"
    # No fault of the arm: at most the transient '/joint_states stale' (a DDS stall after the
    # SIGKILL of a participant can hold the lock-step loop for joint_timeout of wall time; seen
    # once in four runs), which re-arms by itself; the controller is armed at the end.
    safe = _safe_states(probe, m["wall"])
    assert all("/joint_states stale" in x.message and "latched" not in x.message for x in safe), [
        x.message for x in safe
    ]
    last = [x for x in probe.diags if fr.controller_diag(x)][-1]
    assert last.message.startswith("armed"), last.message
    assert not graph.alive("sac_planner") and graph.alive("pde_controller")
    _record(
        r,
        "graceful: the controller stays armed, its reference comes to rest at the last plan's end "
        "(interp.stop_time), WARN 'no /desired_trajectory for ...'; no runaway",
        rest_past_reference_deg=round(math.degrees(theta_end - theta_rest), 4),
        rest_reference=why,
        drift_last_half_s_deg=round(math.degrees(drift), 5),
        peak_speed_last_half_s_deg_s=round(math.degrees(peak), 4),
        transient_stale_safe_states=len(safe),
    )
    time.sleep(0.5)
    graph.stop()
    _check_bag(probe, graph.bag, r.t_inject_sim)


@pytest.mark.timeout(900)
def test_controller_killed_mid_move_valve_watchdog_goes_safe(own_graph):
    graph, probe = own_graph
    m, r = _kill_mid_move(graph, probe, "pde_controller", "controller_killed")
    d = _first_diag(
        probe,
        r,
        lambda d: d.name.endswith("valve_output") and "watchdog" in d.message,
        60,
        "valve_output ERROR safe state: watchdog",
    )
    assert d.level == 2 and d.message.startswith("safe state"), d.message
    # The drive gets disabled frames from then on: the plant's torque drive locks as the rig's
    # closed valve does (trapped oil at the torque of that instant, about the angle it locked).
    # In lock-step the plant hardly steps between the kill and the watchdog (no command frames).
    # Judged on stamps (the probe's ground-truth backlog lags the plant under load).
    _wait_stamped(probe, "/sim/ground_truth/joint_states", r.t_inject_sim + 2.0, 240, "2 s sim of the plant")
    truth = sorted(
        (x for _, _, x in probe.snapshot("/sim/ground_truth/joint_states")),
        key=lambda x: fr.stamp_s(x.header.stamp),
    )
    assert all(all(math.isfinite(v) for v in (*x.position, *x.velocity, *x.effort)) for x in truth)
    before = [x for x in truth if fr.stamp_s(x.header.stamp) <= r.t_inject_sim]
    theta_fault = before[-1].position[0]  # the true arm when the controller died
    after = [x for x in truth if fr.stamp_s(x.header.stamp) > r.t_inject_sim]
    assert len(after) > 1500
    dev = [math.degrees(x.position[0] - theta_fault) for x in after]
    # Held near where the fault began (issue 12: within 1 deg), never at an end stop (they sit
    # 2 deg outside [0, 90] deg), the hub torque the trapped oil's (push-only cylinder: > 0).
    assert max(abs(v) for v in dev) < 1.0, (min(dev), max(dev))
    assert all(0.0 < math.degrees(x.position[0]) < 90.0 for x in after)
    assert all(x.effort[0] > 0.0 for x in after), min(x.effort[0] for x in after)
    # The plant says its drive locked (its 1 s diagnostics).
    lock = probe.wait_diag(
        d.wall,
        lambda x: x.name.endswith("plant") and x.values.get("drive_lock", "").startswith("engaged"),
        30,
        "the plant's drive lock",
    )
    assert int(lock.values["drive_locks"]) >= 1, lock.values
    assert graph.alive("valve_output") and not graph.alive("pde_controller")
    # The console said it (issue 15: faults visible).
    assert _said_since(graph, "valve_output", r"WARN.*valve safe state: watchdog: no command", r.t_inject_realtime), (
        graph.node_log("valve_output")[-3000:]
    )
    tail = [x.position[0] for x in after[-500:]]
    _record(
        r,
        "valve_output watchdog: safe state (drive disabled / spool 0) within command_timeout, "
        "ERROR 'safe state: watchdog: no command for 2000 ms' (lock-step); ideal-torque sim: "
        "the disabled drive locks (trapped oil), the arm is held where it was",
        theta_at_fault_deg=round(math.degrees(theta_fault), 3),
        excursion_after_deg=round(max(abs(v) for v in dev), 4),
        theta_range_after_deg=[
            round(math.degrees(theta_fault) + min(dev), 3),
            round(math.degrees(theta_fault) + max(dev), 3),
        ],
        last_500_ticks_span_deg=round(math.degrees(max(tail) - min(tail)), 4),
        plant_drive_lock=lock.values["drive_lock"],
    )
    # The recorder dies too (SIGKILL): the crash-cut bag still holds everything up to the fault.
    time.sleep(1.5)  # > recorder flush_period (0.5 s): what came before the fault is on disk
    graph.kill("recorder")
    probe.wait(lambda: not graph.alive("recorder"), 10, "the recorder to die")
    from flexarm_bag.bag_reader import bag_is_complete

    assert not bag_is_complete(graph.bag)
    _check_bag(probe, graph.bag, r.t_inject_sim)
