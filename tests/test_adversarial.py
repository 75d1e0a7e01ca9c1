"""Adversarial suite (issue 12): men in the middle, rogue publishers, e-stop sequences.

The whole lock-step graph (tests/faultrig.py, ``sim_full_lockstep``) runs with
can_sensors and tracker_bridge reaching the plant through loopback TCP proxies
(faultrig.TokenProxy) that rewrite the socketcand frames and tracker lines they
carry, with valid CRCs, counters and checksums: the drivers see what a broken
or hostile device would send. valve_output goes through a pass-through proxy of
its own: the CAN link drop cuts both. Rogue rclpy nodes in this process publish the
right types on the command and sensor topics, and an ``e_stop`` node plays the
configured e-stop source.

For each case: the published values against /sim/ground_truth (stamp-matched),
the true arm's excursion from where it was when the case began, the torque the
controller commanded, and the reaction (injection -> the first /diagnostics that
names it; sim: the probe's sim clock at receipt minus at injection, an upper
bound). Written to benchmarks/results/faults.json (key ``adversarial``); the
table in docs/faults.md is copied from it.

Command: ``.venv/bin/python -m pytest tests/test_adversarial.py -s``
"""

from __future__ import annotations

import collections
import math
import os
import time

import numpy as np
import pytest

import faultrig as fr
from conftest import ProcessGroup

# The module's graph starts in the first test's setup: its timeout covers that too.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

THETA0 = 20.0  # deg, the pose the holding cases start from
ENC_ID = 0x181
COMMAND = ".venv/bin/python -m pytest tests/test_adversarial.py -s"
JOINT_ERR_MAX = 1e-4  # rad: 4 encoder LSB
TIP_ERR_MAX = 2e-3  # m: tracker noise + theta interpolation, far below the faults (mm to m)
EXCURSION_MAX = 1.0  # deg (issue 12 target)
# s: every link recovers by itself once the input is good (issue 12). On sim time, the lock-step
# graph's clock (a loaded machine stretches wall time, not the graph's: 1.3 s of sim took 12.7 s
# of wall with two busy processes beside the suite); the CAN link drop, whose reconnects and drive
# watchdog run on wall time, on wall time.
RECOVERY_MAX = 2.0
TOPICS = (
    "/joint_states",
    "/tip_deflection",
    "/torque_command",
    "/diagnostics",
    "/desired_trajectory",
    "/sim/ground_truth/joint_states",
    "/sim/ground_truth/tip_deflection",
    "/target_angle",
)

_results: dict[str, dict] = {}


def _update_results(doc: dict) -> None:
    adv = doc.setdefault("adversarial", {})
    adv.setdefault("cases", {}).update(_results)
    adv["command"] = COMMAND
    adv["updated"] = fr.utc_now()
    adv["load_average_1min"] = round(os.getloadavg()[0], 2)
    adv["graph"] = (
        "sim_full_lockstep (ideal-torque plant), planner zvd, theta0 20 deg; can_sensors and "
        "tracker_bridge behind loopback TCP proxies, valve_output behind a pass-through one"
    )


_write_results = fr.results_writer(_results, _update_results)


# --------------------------------------------------------------------------- the graph


@pytest.fixture(scope="module")
def rig(ros_env, ros_domain_id, tmp_path_factory):
    group = ProcessGroup(ros_env)
    with fr.running_graph(
        group,
        tmp_path_factory.mktemp("adversarial"),
        ros_domain_id,
        TOPICS,
        tail_lines=30,
        theta0_deg=THETA0,
        proxies=True,
    ) as (graph, probe, _):
        # Every case measures from the probe's own samples: its subscriptions must deliver first
        # (on a slow machine they match after the controller arms; the first case then saw no
        # ground truth at its start).
        measured = (
            "/joint_states",
            "/tip_deflection",
            "/torque_command",
            "/sim/ground_truth/joint_states",
            "/sim/ground_truth/tip_deflection",
        )
        probe.wait(lambda: all(probe.count(t) > 10 for t in measured), 120, "the probe's sensor samples")
        yield {"group": group, "graph": graph, "probe": probe, "domain": ros_domain_id}


# --------------------------------------------------------------------------- measuring


def _truth(probe, topic="/sim/ground_truth/joint_states") -> dict:
    return {round(fr.stamp_s(m.header.stamp), 3): m.position[0] for _, _, m in probe.snapshot(topic)}


class Case:
    """One adversarial case: its clocks, then what reached the topics against the truth."""

    def __init__(self, probe, name: str):
        self.probe, self.name = probe, name
        self.t0_wall, self.t0_sim = time.monotonic(), probe.now()
        self.theta0 = probe.truth_theta()
        self.n0 = {t: probe.count(t) for t in TOPICS}
        self.reactions: dict[str, dict] = {}

    def sim_wait(self, dt: float, timeout: float = 120.0) -> None:
        t = self.probe.now()
        self.probe.wait(lambda: self.probe.now() - t >= dt, timeout, f"{dt} s of sim time ({self.name})")

    def react(
        self,
        label: str,
        match,
        timeout: float = 60.0,
        since_wall: float | None = None,
        since_sim: float | None = None,
        rogue=None,
    ) -> fr.Diag:
        """Reaction from the case start, or since_*, or a rogue's first publish."""
        if rogue is not None:
            self.probe.wait(lambda: rogue.t_first_wall is not None, 30, "the rogue to match")
            since_wall, since_sim = rogue.t_first_wall, rogue.t_first_sim
        t_wall = self.t0_wall if since_wall is None else since_wall
        t_sim = self.t0_sim if since_sim is None else since_sim
        d = self.probe.wait_diag(t_wall, match, timeout, f"{self.name}: {label}")
        self.reactions[label] = {
            "wall_s": round(d.wall - t_wall, 4),
            "sim_s": round(d.sim - t_sim, 4),
            "message": d.message[:200],
        }
        print(f"{self.name}: {label} after {d.wall - t_wall:.3f} s wall / {d.sim - t_sim:.3f} s sim: {d.message[:160]}")
        return d

    def measure(self, settle_sim: float = 0.3) -> dict:
        self.sim_wait(settle_sim)
        p = self.probe
        t1 = p.now()
        truth = _truth(p)
        tip_truth = _truth(p, "/sim/ground_truth/tip_deflection")
        win = [v for k, v in sorted(truth.items()) if self.t0_sim - 0.001 <= k <= t1]  # in time order
        excursion = max((abs(math.degrees(v - self.theta0)) for v in win), default=math.nan)
        js = [m for _, _, m in p.snapshot("/joint_states", self.n0["/joint_states"])]
        errs = [
            abs(m.position[0] - truth[round(fr.stamp_s(m.header.stamp), 3)])
            for m in js
            if round(fr.stamp_s(m.header.stamp), 3) in truth
        ]
        stamps = [fr.stamp_s(m.header.stamp) for m in js]
        backwards = sum(1 for a, b in zip(stamps, stamps[1:]) if b <= a)
        tips = [m for _, _, m in p.snapshot("/tip_deflection", self.n0["/tip_deflection"])]
        tip_errs = [
            abs(m.position[0] - tip_truth[round(fr.stamp_s(m.header.stamp), 3)])
            for m in tips
            if round(fr.stamp_s(m.header.stamp), 3) in tip_truth
        ]
        taus = [m.effort[0] for _, _, m in p.snapshot("/torque_command", self.n0["/torque_command"]) if m.effort]
        states = []
        for d in p.diags_since(self.t0_wall):
            if fr.controller_diag(d) and (not states or states[-1] != d.message.split(";")[0][:90]):
                states.append(d.message.split(";")[0][:90])
        lo = min(win, default=math.nan)
        hi = max(win, default=math.nan)
        out = {
            "excursion_deg": round(excursion, 4),
            "theta_start_deg": round(math.degrees(self.theta0), 3),
            "theta_end_deg": round(math.degrees(win[-1]), 3) if win else None,
            "joint_states": len(js),
            "joint_states_matched": len(errs),
            "joint_max_error_rad": float(f"{max(errs, default=0.0):.3g}"),
            "joint_stamps_backwards": backwards,
            "tip_deflection": len(tips),
            "tip_matched": len(tip_errs),
            "tip_max_error_mm": round(1e3 * max(tip_errs, default=0.0), 3),
            "torque_min_Nm": round(min(taus), 1) if taus else None,
            "torque_max_Nm": round(max(taus), 1) if taus else None,
            "theta_range_deg": [round(math.degrees(lo), 3), round(math.degrees(hi), 3)],
            "controller_states": states[:8],
            "sim_s": round(t1 - self.t0_sim, 3),
            "wall_s": round(time.monotonic() - self.t0_wall, 2),
            "reactions": self.reactions,
        }
        print(f"{self.name}: {out}")
        return out

    def counters(self, node: str, keys: tuple[str, ...]) -> dict:
        """The node's counters from its periodic /diagnostics (1 s) sent after now; 0 if never counted."""
        t = time.monotonic()
        d = self.probe.wait_diag(
            t,
            lambda d: (
                d.name.endswith(node)
                and d.values.get("published", "x") != "x"
                or (d.name.endswith(node) and any(k in d.values for k in keys))
            ),
            30,
            f"{node} counters {keys}",
        )
        return {k: d.values.get(k, "0") for k in keys}


def _record(name: str, result: dict, **extra) -> None:
    _results[name] = {**result, **extra}


def _assert_targets(r: dict, excursion: float = EXCURSION_MAX, joint: bool = True, tip: bool = True) -> None:
    assert r["excursion_deg"] < excursion, r
    if joint:
        assert r["joint_max_error_rad"] < JOINT_ERR_MAX, r
        assert r["joint_stamps_backwards"] == 0, r
    if tip:
        assert r["tip_max_error_mm"] < TIP_ERR_MAX * 1e3, r


def _recovery(probe, predicate, what: str) -> tuple[float, float]:
    """(wall s, sim s) from now until ``predicate`` holds (at most 60 s wall)."""
    t_wall, t_sim = time.monotonic(), probe.now()
    probe.wait(predicate, 60, what)
    return time.monotonic() - t_wall, probe.now() - t_sim


def _diag_of(node: str):
    return lambda d: d.name.endswith(node)


def _wait_in_service(probe, since_wall: float) -> tuple[fr.Diag, fr.Diag]:
    """After a safe state: the controller armed again and valve_output forwarding again, both said
    after since_wall (wall s); their diagnostics (armed, forwarding)."""
    armed = probe.wait_diag(
        since_wall, lambda d: fr.controller_diag(d) and d.message.startswith("armed"), 30, "the controller to re-arm"
    )
    fwd = probe.wait_diag(
        since_wall,
        lambda d: d.name.endswith("valve_output") and d.message.startswith("forwarding"),
        30,
        "valve_output to forward again",
    )
    return armed, fwd


def _wait_at_rest(probe, timeout: float = 180.0) -> None:
    """The true hub slower than 0.1 deg/s over the last 500 ground-truth samples. The timeout is
    wall time for a settling that runs on sim time: the lock-step graph runs at about 0.06x real
    time here, so 60 s of wall (a CI timeout once) is only 3-4 s of sim."""
    topic = "/sim/ground_truth/joint_states"

    def still():
        xs = probe.snapshot(topic, max(probe.count(topic) - 500, 0))
        return len(xs) >= 500 and max(abs(m.velocity[0]) for _, _, m in xs) < math.radians(0.1)

    probe.wait(still, timeout, "the arm at rest before the case")


def _planner_names(d, who: str) -> bool:
    return d.name.endswith("planner") and who in d.values.get("second_sources", "")


def _start_move(probe, target_deg: float) -> None:
    target = math.radians(target_deg)
    for _ in range(3):
        since = probe.count("/desired_trajectory")
        probe.send_target(target)
        try:
            probe.wait(lambda: probe.plan_ends_at(target, since), 30, "the move to start")
            return
        except AssertionError:
            continue
    raise AssertionError(f"the planner never started the move to {target_deg} deg")


# --------------------------------------------------------------------------- mutators (the MITM)


def _first(log: list, first: dict, probe) -> None:
    """The reaction clock starts at the first altered item on the wire (wall; sim from the probe)."""
    if not log and probe is not None:
        first["wall"], first["sim"] = time.monotonic(), probe.now()


def _encoder_mutator(n_frames: int, change, log: list, first: dict | None = None, probe=None):
    """Rewrite the next n encoder frames with change(sample) -> (theta, theta_dot); valid CRC, same counter."""
    from flexarm_driver.wire import decode_encoder, encode_encoder

    left = [n_frames]
    first = {} if first is None else first

    def m(tok):
        f = fr.parse_frame_token(tok)
        if f is None or f[0] != ENC_ID or left[0] <= 0:
            return [tok]
        cid, ts, data = f
        s = decode_encoder(cid, data)
        left[0] -= 1
        _first(log, first, probe)
        log.append(ts)
        th, thd = change(s)
        return [fr.frame_token(cid, ts, encode_encoder(th, thd, s.counter))]

    return m, left


def _replay_mutator(n_frames: int, lag: int, log: list, first: dict, probe):
    """After each of the next n encoder frames, replay the one from ``lag`` frames before."""
    past = collections.deque(maxlen=lag)
    left = [n_frames]

    def m(tok):
        f = fr.parse_frame_token(tok)
        if f is None or f[0] != ENC_ID:
            return [tok]
        out = [tok]
        if left[0] > 0 and len(past) == lag:
            out.append(past[0])
            left[0] -= 1
            _first(log, first, probe)
            log.append(f[1])
        past.append(tok)
        return out

    return m, left


def _line_mutator(n_lines: int, change, log: list, first: dict, probe, window_s: float = math.inf):
    """Rewrite the next n valid tracker lines: change(sample) -> [(seq, stamp, (x, y, z)), ...] (the
    first item of the list is the line itself, further items are added lines), checksum valid;
    at most those within ``window_s`` of the first altered line's stamp."""
    from flexarm_driver.wire import WireFormatError, decode_tracker_line, encode_tracker_line

    left = [n_lines]

    def m(tok):
        if left[0] <= 0:
            return [tok]
        try:
            s = decode_tracker_line(tok)
        except WireFormatError:
            return [tok]
        if not s.beam_ok:
            return [tok]
        if log and s.stamp - log[0] > window_s:
            left[0] = 0
            return [tok]
        left[0] -= 1
        out = change(s)
        if out != [(s.seq, s.stamp, (s.x, s.y, s.z))]:
            _first(log, first, probe)
            log.append(s.stamp)
        return [encode_tracker_line(*o) for o in out]

    return m, left


def _run_mutator(c: Case, proxy, make_mutator, items: str, label: str, match) -> list:
    """Rewrite what ``proxy`` carries with ``make_mutator(log, first) -> (mutate, left)`` until its
    items have passed; the reaction ``label`` is timed from the first altered item on the wire.
    Returns the log (the altered items' stamps)."""
    log: list = []
    first: dict = {}
    mutate, left = make_mutator(log, first)
    proxy.mutate = mutate
    try:
        c.probe.wait(lambda: log, 30, f"the first of the {items}")
        c.react(label, match, since_wall=first["wall"], since_sim=first["sim"])
        c.probe.wait(lambda: left[0] <= 0, 180, f"the {items} to pass")
    finally:
        proxy.mutate = None
    return log


def _across(theta: float, d: float):
    """A shift of d metres across the link at theta (the deflection direction: base_link
    (-d sin, 0, d cos), z up) as the tracker line carries it: in the tracker's own frame."""
    return fr.shipped_tracker_pose().vector_to_tracker((-d * math.sin(theta), 0.0, d * math.cos(theta)))


# --------------------------------------------------------------------------- baseline


def test_baseline_hold(rig):
    """No fault: the figures every case is judged against (sensor noise on the published values)."""
    probe = rig["probe"]
    c = Case(probe, "baseline_hold")
    r = c.measure(settle_sim=1.0)
    _assert_targets(r, excursion=0.2)
    _record("baseline_hold", r, how="no fault, holding 20 deg", behaviour="reference")


# --------------------------------------------------------------------------- rogue publishers


def test_rogue_torque_command_is_ignored(rig):
    from sensor_msgs.msg import JointState

    probe = rig["probe"]
    c = Case(probe, "rogue_torque_command")
    rogue = fr.RogueNode(rig["domain"], "rogue")  # names are what the graph check sees
    # A well-formed command (the controller's layout and type) from the wrong node.
    rogue.publish_at(
        rogue.node.create_publisher(JointState, "/torque_command", 10),
        lambda: JointState(name=["theta"], effort=[0.0]),
        200,
        probe.now,
        lambda: probe.node.count_subscribers("/torque_command"),
    )
    try:
        c.react(
            "valve_output names it",
            lambda d: (
                d.name.endswith("valve_output")
                and ("rogue" in d.values.get("foreign_publishers", "") or "ignoring another" in d.message)
            ),
            rogue=rogue,
        )
        time.sleep(2.0)
        cnt = c.counters("valve_output", ("ignored_commands", "foreign_publishers"))
    finally:
        rogue.close()
    r = c.measure()
    vo = [d for d in probe.diags_since(c.t0_wall) if d.name.endswith("valve_output")]
    # A lock-step stall of 0.5 s wall (DDS discovery of the new participant on a loaded machine) can
    # trip the valve's watchdog for one command: counted, not the rogue's doing. A rogue whose
    # sequence numbers come near the controller's (it publishes faster than the lock-step loop
    # runs) cannot be told from it: the valve's safe state, named. Nothing else.
    bad = [
        d.message
        for d in vo
        if d.message.startswith("safe state")
        and "watchdog" not in d.message
        and "cannot be told apart" not in d.message
    ]
    assert not bad, bad[:3]
    r["valve_watchdog_trips"] = sum(1 for d in vo if "watchdog" in d.message)
    r["valve_safe_ambiguous"] = sum(1 for d in vo if "cannot be told apart" in d.message)
    assert int(cnt["ignored_commands"]) > 100 and "rogue" in cnt["foreign_publishers"], cnt
    _assert_targets(r)
    _record(
        "rogue_torque_command",
        r,
        how="rogue node: /torque_command 0 N m at 200 Hz for 2 s wall",
        counters=cnt,
        behaviour="valve_output forwards only the controller's stream (DDS publication "
        "sequence numbers + graph); WARN names the rogue; a rogue within the sequence window of the "
        "controller's stream: safe state (cannot be told apart); the arm holds",
    )


def test_rogue_joint_states_are_ignored(rig):
    from sensor_msgs.msg import JointState

    probe = rig["probe"]
    c = Case(probe, "rogue_joint_states")
    rogue = fr.RogueNode(rig["domain"], "rogue")

    def make():
        m = JointState(name=["theta"], position=[math.radians(22.0)], velocity=[0.0], effort=[1300.0])
        m.header.stamp = probe.node.get_clock().now().to_msg()  # sim time: close to the encoder's stamps
        return m

    rogue.publish_at(
        rogue.node.create_publisher(JointState, "/joint_states", 10),
        make,
        200,
        probe.now,
        lambda: probe.node.count_subscribers("/joint_states"),
    )
    try:
        c.react(
            "controller names it",
            lambda d: (
                fr.controller_diag(d)
                and ("joint_states refused" in d.message or "rogue" in d.values.get("second_sources", ""))
            ),
            rogue=rogue,
        )
        time.sleep(2.0)
        cnt = c.counters("pde_controller", ("joint_states_refused", "second_sources"))
        cnt.update(c.counters("tracker_bridge", ("ignored_joint_states",)))
        # The planner cannot tell the rogue's samples from the sensors' either: it names it and
        # takes no target while it is there (the arm stays, judged below with the rest).
        named = probe.wait_diag(c.t0_wall, lambda d: _planner_names(d, "rogue"), 30, "the planner names it")
        t_target = time.monotonic()
        probe.send_target(math.radians(25.0))
        refused = probe.wait_diag(
            t_target,
            lambda d: d.name.endswith("planner") and d.level == 2 and "refused target: a second source" in d.message,
            30,
            "the planner refuses the target",
        )
    finally:
        rogue.close()
    t_gone = time.monotonic()
    probe.wait_diag(
        t_gone,
        lambda d: d.name.endswith("planner") and d.values.get("second_sources") == "none",
        30,
        "the planner to drop it",
    )
    r = c.measure()
    assert int(cnt["joint_states_refused"]) > 50 and int(cnt["ignored_joint_states"]) > 50, cnt
    # The probe hears the rogue too: judge /joint_states by what the consumers did with it.
    _assert_targets(r, joint=False)
    # Issue 12, before: -956 ... 4893 N m. A loaded box adds transient '/joint_states stale' re-arms
    # (lock-step stalls), which swing the torque too: bounded, not zero.
    assert 0.0 < r["torque_min_Nm"] and r["torque_max_Nm"] < 3000.0, r
    _record(
        "rogue_joint_states",
        r,
        how="rogue node: /joint_states theta 22 deg (arm at 20), stamped with sim time, 200 Hz for 2 s wall",
        counters=cnt,
        behaviour="controller drops samples that do not follow the encoder stream (continuity gate on "
        "stamps, position, velocity) and names the second source; tracker_bridge drops them by sequence; "
        "the planner names it and refuses targets while it is there",
        planner_named_s=round(named.wall - c.t0_wall, 3),
        planner_refusal=refused.message,
    )


# --------------------------------------------------------------------------- CAN man in the middle


def _encoder_step_case(rig, name: str, step_deg: float, n_frames: int, move_to: float | None = None):
    probe, graph = rig["probe"], rig["graph"]
    if move_to is not None:
        _start_move(probe, move_to)
        probe.wait_sim(0.5, 120, "0.5 s into the move")
    c = Case(probe, name)
    log = _run_mutator(
        c,
        graph.can_proxy,
        lambda log, first: _encoder_mutator(
            n_frames, lambda s: (s.theta + math.radians(step_deg), s.theta_dot), log, first, probe
        ),
        "altered frames",
        "can_sensors names it",
        lambda d: d.name.endswith("can_sensors") and "encoder_implausible" in d.message,
    )
    wall, sim = _recovery(
        probe,
        lambda: (
            probe.count("/joint_states") > c.n0["/joint_states"]
            and fr.stamp_s(probe.snapshot("/joint_states", probe.count("/joint_states") - 1)[0][2].header.stamp)
            > log[-1]
        ),
        "good /joint_states again",
    )
    r = c.measure(settle_sim=0.5)
    cnt = c.counters("can_sensors", ("encoder_implausible", "bad_frames"))
    r["recovery_wall_s"], r["recovery_sim_s"] = round(wall, 3), round(sim, 3)
    assert int(cnt["encoder_implausible"]) >= n_frames, cnt
    assert sim < RECOVERY_MAX, r
    return c, r, cnt


def test_encoder_step_30deg_is_dropped_at_the_wire(rig):
    c, r, cnt = _encoder_step_case(rig, "encoder_step_30deg", 30.0, 20)
    _assert_targets(r)
    _record(
        "encoder_step_30deg",
        r,
        counters=cnt,
        how="CAN MITM: 20 encoder frames +30 deg (valid CRC and counters, velocity field untouched)",
        behaviour="can_sensors refuses each (continuity gate), "
        "/joint_states withheld (the controller holds on its last trusted angle), none published wrong",
    )


def test_encoder_offset_3deg_during_a_move(rig):
    c, r, cnt = _encoder_step_case(rig, "encoder_offset_3deg_move", 3.0, 20, move_to=30.0)
    _assert_targets(r, excursion=15.0)  # the move itself goes on
    _record(
        "encoder_offset_3deg_move",
        r,
        counters=cnt,
        how="CAN MITM during a 20 -> 30 deg move: 20 encoder frames +3 deg",
        behaviour="refused at the wire; the move resumes and ends at its target",
    )


def test_replayed_encoder_frames_are_refused(rig):
    probe, graph = rig["probe"], rig["graph"]
    # Still in (the end of) the 20 -> 30 deg move of the previous case.
    c = Case(probe, "encoder_replay_move")
    _run_mutator(
        c,
        graph.can_proxy,
        lambda log, first: _replay_mutator(200, 30, log, first, probe),
        "replayed frames",
        "can_sensors names it",
        lambda d: (
            d.name.endswith("can_sensors") and ("counter_out_of_window" in d.message or "stamp_backwards" in d.message)
        ),
    )
    r = c.measure()
    cnt = c.counters("can_sensors", ("counter_out_of_window", "stamp_backwards", "encoder_implausible"))
    refused = sum(int(v) for v in cnt.values())
    assert refused >= 190, cnt
    _assert_targets(r, excursion=15.0)
    # The move (20 -> 30 deg, offset and replays in it) ends where it was going, not 74 deg away (issue 12).
    probe.wait(
        lambda: (
            abs(probe.truth_theta() - math.radians(30.0)) < math.radians(0.1)
            and abs(probe.theta_d_end() - math.radians(30.0)) < 1e-9
        ),
        180,
        "the arm to settle at 30 deg",
    )
    r["move_final_theta_deg"] = round(math.degrees(probe.truth_theta()), 3)
    _record(
        "encoder_replay_move",
        r,
        counters=cnt,
        how="CAN MITM late in the 20 -> 30 deg move: after each of 200 "
        "encoder frames, the frame from 30 frames earlier (old counter and stamp, valid CRC)",
        behaviour="refused by the counter window / stamp order; no /joint_states stamp goes backwards",
    )


def test_malformed_socketcand_token_is_skipped(rig):
    probe, graph = rig["probe"], rig["graph"]
    c = Case(probe, "malformed_token")
    before = c.counters("can_sensors", ("malformed_tokens", "bus_errors"))
    sent = [False]

    def m(tok):
        if not sent[0] and fr.parse_frame_token(tok) is not None:
            sent[0] = True
            return [b"< frame ZZZ 1.0 00 >", tok]
        return [tok]

    graph.can_proxy.mutate = m
    probe.wait(lambda: sent[0], 30, "the malformed token to go out")
    graph.can_proxy.mutate = None
    r = c.measure()
    after = c.counters("can_sensors", ("malformed_tokens", "bus_errors"))
    js = sorted(fr.stamp_s(m.header.stamp) for _, _, m in probe.snapshot("/joint_states", c.n0["/joint_states"]))
    gap = float(np.max(np.diff(js))) if len(js) > 1 else math.nan
    r["joint_states_max_gap_ms"] = round(gap * 1e3, 2)
    assert int(after["malformed_tokens"]) == int(before["malformed_tokens"]) + 1, (before, after)
    cs = sorted({d.message for d in probe.diags_since(c.t0_wall) if d.name.endswith("can_sensors")})
    assert int(after["bus_errors"]) == int(before["bus_errors"]), (before, after, cs)
    assert gap < 0.0025, gap
    _assert_targets(r)
    _record(
        "malformed_token",
        r,
        counters={"before": before, "after": after},
        how="CAN MITM: one '< frame ZZZ 1.0 00 >' token",
        behaviour="counted and skipped; no reconnect, no /joint_states gap",
    )


def test_can_link_drop_recovers_by_itself(rig):
    """The socketcand link drops while holding (both drivers' connections cut, new ones refused):
    both drivers say so, the drive's own watchdog closes the valve (the plant's lock holds the arm),
    and once the link is available again the drivers reconnect by themselves."""
    probe, graph = rig["probe"], rig["graph"]
    proxies = (graph.can_proxy, graph.valve_proxy)
    locks_before = int(Case(probe, "-").counters("plant", ("drive_locks",))["drive_locks"])
    c = Case(probe, "can_link_drop")
    conns = [px.connections for px in proxies]
    n_js = probe.count("/joint_states")
    for px in proxies:
        px.cut()
    try:
        c.react("can_sensors says so", lambda d: d.name.endswith("can_sensors") and d.message.startswith("CAN"))
        c.react(
            "valve_output safe state",
            lambda d: d.name.endswith("valve_output") and d.message.startswith("safe state: CAN"),
        )
        c.react("controller safe state", lambda d: fr.controller_diag(d) and d.message.startswith("safe state"))
        # The drive hears no command: its watchdog (lock-step: on wall time, the plant stepping
        # without one after lockstep_timeout) closes the valve and the oil holds the arm.
        lock = c.react(
            "plant: the drive locked",
            lambda d: (
                d.name.endswith("plant")
                and d.values.get("drive_lock", "").startswith("engaged")
                and int(d.values.get("drive_locks", "0")) > locks_before
            ),
        )
        js_down = probe.count("/joint_states")
    finally:
        t_avail = time.monotonic()
        for px in proxies:
            px.restore()
    probe.wait(lambda: probe.count("/joint_states") > js_down, 30, "/joint_states again")
    t_data = time.monotonic()
    armed, fwd = _wait_in_service(probe, t_avail)
    recovery = max(t_data, armed.wall) - t_avail
    print(
        f"can_link_drop: data after {t_data - t_avail:.3f} s, armed after {armed.wall - t_avail:.3f} s, "
        f"valve forwarding after {fwd.wall - t_avail:.3f} s wall of the link being available"
    )
    r = c.measure(settle_sim=0.5)
    r["recovery_wall_s"] = round(recovery, 3)
    r["recovery_detail_wall_s"] = {
        "joint_states": round(t_data - t_avail, 3),
        "armed": round(armed.wall - t_avail, 3),
        "valve_forwarding": round(fwd.wall - t_avail, 3),
    }
    r["joint_states_during_cut"] = js_down - n_js
    r["plant_drive_lock"] = lock.values["drive_lock"]
    r["reconnects"] = [px.connections - n for px, n in zip(proxies, conns)]  # (a probe connect + the bus) each
    for node in ("can_sensors", "valve_output"):
        seen = []
        for d in probe.diags_since(c.t0_wall):
            if d.name.endswith(node) and (not seen or seen[-1] != d.message[:120]):
                seen.append(d.message[:120])
        r[f"{node}_states"] = seen[:12]
    assert all(k >= 1 for k in r["reconnects"]), r["reconnects"]
    assert recovery < RECOVERY_MAX, r["recovery_detail_wall_s"]
    _assert_targets(r)
    assert 0.0 < r["theta_range_deg"][0] and r["theta_range_deg"][1] < 90.0, r  # never at an end stop
    _record(
        "can_link_drop",
        r,
        how="CAN MITM: both drivers' socketcand connections cut, new ones refused until "
        "the drive has locked, then the link is available again",
        behaviour="can_sensors ERROR 'CAN ...', valve_output safe state, controller safe state "
        "(/joint_states stale); the drive's own watchdog closes the valve: the plant's lock holds the arm; "
        "both drivers reconnect by themselves (retry_period 0.5 s), the controller re-arms",
    )


# --------------------------------------------------------------------------- tracker man in the middle


def _tracker_case(
    rig,
    name: str,
    change,
    n_lines: int,
    counter: str,
    how,
    behaviour,
    expect_refused: int,
    window_s: float = math.inf,
):
    """The tracker MITM rewrites n_lines lines with change; tracker_bridge names its ``counter`` (the
    lines it refused for that reason) and counts at least expect_refused of them."""
    probe, graph = rig["probe"], rig["graph"]
    c = Case(probe, name)
    log = _run_mutator(
        c,
        graph.trk_proxy,
        lambda log, first: _line_mutator(n_lines, change, log, first, probe, window_s),
        "altered lines",
        "tracker_bridge names it",
        lambda d: d.name.endswith("tracker_bridge") and counter in d.message,
    )
    wall, sim = _recovery(
        probe,
        lambda: any(
            fr.stamp_s(m.header.stamp) > log[-1]
            for _, _, m in probe.snapshot("/tip_deflection", max(probe.count("/tip_deflection") - 5, 0))
        ),
        "good /tip_deflection again",
    )
    r = c.measure()
    r["recovery_wall_s"], r["recovery_sim_s"] = round(wall, 3), round(sim, 3)
    cnt = c.counters("tracker_bridge", (counter,))
    # every altered line but a few at the edges (fewer than asked when the window ended them)
    assert int(cnt[counter]) >= min(expect_refused, len(log) - 5), (cnt, len(log))
    assert sim < RECOVERY_MAX, r
    _assert_targets(r)
    _record(name, r, counters=cnt, how=how, behaviour=behaviour)
    return r


def _tracker_shift_case(rig, name: str, d_m: float, how: str, behaviour: str, **kw):
    """150 tracker lines moved d_m metres across the link (valid checksum): refused as implausible."""
    dx, dy, dz = _across(rig["probe"].truth_theta(), d_m)
    return _tracker_case(
        rig,
        name,
        lambda s: [(s.seq, s.stamp, (s.x + dx, s.y + dy, s.z + dz))],
        150,
        "implausible_lines",
        how,
        behaviour,
        145,
        **kw,
    )


def test_tracker_line_off_the_link_is_refused(rig):
    _tracker_shift_case(
        rig,
        "tracker_off_link_1m",
        1.0,
        "tracker MITM: 150 lines moved 1 m across the link (valid checksum)",
        "refused (deflection beyond the model's sag + allowance); ERROR by the dropped share",
    )


def test_tracker_bias_3cm_is_refused(rig):
    _tracker_shift_case(
        rig,
        "tracker_bias_3cm",
        0.03,
        "tracker MITM: 150 lines biased 3 cm across the link",
        "refused (a 3 cm step in one line is beyond the beam's rate); the controller predicts",
        # A bias held longer than plausibility.relock_time (0.5 s of line stamps) is a new stream
        # the gate takes again, by design; 150 lines are 0.45 s at the plant's rate, more when a
        # loaded bridge makes the plant drop lines, so the burst is bounded in time too.
        window_s=0.3,
    )


def test_replayed_tracker_lines_are_refused(rig):
    past = collections.deque(maxlen=50)

    def replay(s):
        out = [(s.seq, s.stamp, (s.x, s.y, s.z))]
        if len(past) == past.maxlen:
            out.append(past[0])
        past.append(out[0])
        return out

    _tracker_case(
        rig,
        "tracker_replay",
        replay,
        200,
        "replayed_lines",
        "tracker MITM: after each of lines 51..200, the line from 50 before (old seq and stamp)",
        "refused by sequence number",
        145,
    )


def test_delayed_tracker_stream_is_stale_by_stamp(rig):
    probe, graph = rig["probe"], rig["graph"]
    c = Case(probe, "tracker_delayed")
    fifo = collections.deque()
    n = [0]
    first: dict = {}

    def delay(tok):  # hold back 200 lines: a flooded link delivering old samples
        n[0] += 1
        fifo.append(tok)
        if len(fifo) > 200:
            if not first:
                first["wall"], first["sim"] = time.monotonic(), probe.now()
            return [fifo.popleft()]
        return []

    graph.trk_proxy.mutate = delay
    try:
        c.react("controller predicts", lambda d: fr.controller_diag(d) and "predicting" in d.message)
        probe.wait(lambda: first, 60, "the first delayed line")
        c.react(
            "tracker_bridge names it",
            lambda d: d.name.endswith("tracker_bridge") and "stale_lines" in d.message,
            since_wall=first["wall"],
            since_sim=first["sim"],
        )
        probe.wait(lambda: n[0] > 350, 180, "350 delayed lines")
    finally:
        graph.trk_proxy.mutate = None
    wall, sim = _recovery(
        probe,
        lambda: (
            any(True for _ in probe.snapshot("/tip_deflection", probe.count("/tip_deflection") - 1))
            and probe.count("/tip_deflection") > c.n0["/tip_deflection"] + 10
        ),
        "/tip_deflection again",
    )
    r = c.measure()
    r["recovery_wall_s"], r["recovery_sim_s"] = round(wall, 3), round(sim, 3)
    cnt = c.counters("tracker_bridge", ("stale_lines",))
    assert int(cnt["stale_lines"]) > 100, cnt
    assert sim < RECOVERY_MAX, r
    _assert_targets(r)
    _record(
        "tracker_delayed",
        r,
        counters=cnt,
        how="tracker MITM: the stream held 200 lines behind (a flooded, late link)",
        behaviour="lines judged by their stamps against the encoder's: stale, dropped; "
        "controller predicts on its observer",
    )


def test_half_open_tracker_link_is_reconnected(rig):
    probe, graph = rig["probe"], rig["graph"]
    c = Case(probe, "tracker_half_open")
    conns = graph.trk_proxy.connections
    before = c.counters("tracker_bridge", ("silence_reconnects",))
    t_wall, t_sim = time.monotonic(), probe.now()
    graph.trk_proxy.hold = True  # the socket stays open, nothing arrives
    try:
        c.react(
            "tracker_bridge reconnects",
            lambda d: d.name.endswith("tracker_bridge") and "silent" in d.message,
            since_wall=t_wall,
            since_sim=t_sim,
        )
        probe.wait(lambda: graph.trk_proxy.connections > conns, 30, "a new connection")
        time.sleep(1.0)
    finally:
        graph.trk_proxy.hold = False
    n = probe.count("/tip_deflection")
    wall, sim = _recovery(probe, lambda: probe.count("/tip_deflection") > n + 10, "/tip_deflection again")
    # Back on a live link: no further silence reconnects (no flapping).
    mid = c.counters("tracker_bridge", ("silence_reconnects",))
    r = c.measure(settle_sim=0.5)
    after = c.counters("tracker_bridge", ("silence_reconnects",))
    r["recovery_wall_s"], r["recovery_sim_s"] = round(wall, 3), round(sim, 3)
    r["reconnects"] = graph.trk_proxy.connections - conns
    r["silence_reconnects"] = {
        "before": before["silence_reconnects"],
        "after_recovery": mid["silence_reconnects"],
        "end": after["silence_reconnects"],
    }
    assert sim < RECOVERY_MAX, r
    # Named within 50 ms of sim time (issue 12): silence_timeout 0.03 s on sim and wall time.
    assert c.reactions["tracker_bridge reconnects"]["sim_s"] <= 0.05, c.reactions
    assert after["silence_reconnects"] == mid["silence_reconnects"], r["silence_reconnects"]
    _assert_targets(r)
    _record(
        "tracker_half_open",
        r,
        how="tracker MITM: plant's lines swallowed, socket kept open",
        behaviour="bridge reconnects after silence_timeout (0.03 s, on sim and on wall time, judged only "
        "after a read found no byte); data back within 2 s of the link",
    )


# --------------------------------------------------------------------------- e-stop


def test_e_stop_sequence(rig):
    """Engage from the source; a rogue release and an early acknowledgement are refused; the source's
    release plus the acknowledgement release the valve; the controller re-arms only at rest in range."""
    from std_msgs.msg import Bool
    from std_srvs.srv import Trigger

    from flexarm_node.node_support import E_STOP_QOS

    probe = rig["probe"]
    # Earlier cases can leave the arm settling back onto the planner's hold (a re-arm holds the
    # measured angle, the next hold message moves the reference back): start the case at rest,
    # or that return counts in its excursion (CI: from 29.72 deg at 1.1 deg/s, 1.58 deg).
    _wait_at_rest(probe)
    c = Case(probe, "e_stop_sequence")
    panel = fr.RogueNode(rig["domain"], "e_stop")  # the configured e-stop source
    src = panel.node.create_publisher(Bool, "/e_stop", E_STOP_QOS)
    acks = {
        n: probe.node.create_client(Trigger, f"/{n}/acknowledge_e_stop") for n in ("pde_controller", "valve_output")
    }

    def ack(n):
        assert acks[n].wait_for_service(timeout_sec=30)
        fut = acks[n].call_async(Trigger.Request())
        probe.wait(fut.done, 30, f"{n} acknowledge_e_stop")
        res = fut.result()
        print(f"ack {n}: {res.success} {res.message}")
        return res

    steps = {}

    def matched(pub, node):  # every subscriber the probe knows of has matched (discovery done)
        probe.wait(
            lambda: 0 < pub.get_subscription_count() >= probe.node.count_subscribers("/e_stop"),
            30,
            "the /e_stop publisher to match",
        )

    matched(src, panel.node)
    t_wall, t_sim = time.monotonic(), probe.now()
    src.publish(Bool(data=True))
    c.react(
        "controller safe state",
        lambda d: fr.controller_diag(d) and "e-stop" in d.message and d.message.startswith("safe state"),
        since_wall=t_wall,
        since_sim=t_sim,
    )
    c.react(
        "valve_output e-stop",
        lambda d: d.name.endswith("valve_output") and "e-stop" in d.message,
        since_wall=t_wall,
        since_sim=t_sim,
    )
    # A rogue release: ignored by both.
    rogue_node = fr.RogueNode(rig["domain"], "rogue")
    rogue = rogue_node.node.create_publisher(Bool, "/e_stop", E_STOP_QOS)
    t = time.monotonic()
    matched(rogue, rogue_node.node)
    rogue.publish(Bool(data=False))
    # Both say so (console and the counter on /diagnostics) before anything else is tried.
    for node, key in (("valve_output", "ignored_e_stop_releases"), ("pde_controller", "e_stop_releases_ignored")):
        probe.wait(
            lambda: any(d.name.endswith(node) and int(d.values.get(key, "0")) >= 1 for d in probe.diags_since(t)),
            30,
            f"{node} to count the rogue release",
        )
    res = ack("pde_controller")
    steps["controller_ack_after_rogue_release"] = res.message
    assert not res.success
    res = ack("valve_output")
    steps["valve_ack_after_rogue_release"] = res.message
    assert not res.success
    vo = [d for d in probe.diags_since(t) if d.name.endswith("valve_output")]
    assert vo and all("e-stop" in d.message for d in vo), [
        (d.message, d.values) for d in vo if "e-stop" not in d.message
    ]
    cnt = c.counters("valve_output", ("ignored_e_stop_releases",))
    cnt.update(c.counters("pde_controller", ("e_stop_releases_ignored",)))
    assert int(cnt["ignored_e_stop_releases"]) >= 1 and int(cnt["e_stop_releases_ignored"]) >= 1, cnt
    rogue_node.close()
    probe.wait(lambda: probe.node.count_publishers("/e_stop") == 1, 10, "the rogue gone")
    time.sleep(0.5)  # the nodes' graph checks (0.2 s)
    # The source releases: nothing moves until acknowledged.
    t_wall, t_sim = time.monotonic(), probe.now()
    src.publish(Bool(data=False))
    c.react(
        "valve waits for the acknowledgement",
        lambda d: d.name.endswith("valve_output") and "acknowledge" in d.message,
        since_wall=t_wall,
        since_sim=t_sim,
    )
    t_ack = time.monotonic()
    res = ack("pde_controller")
    steps["controller_ack_right_after_release"] = res.message
    controller_acked = res.success
    steps["theta_at_first_ack_deg"] = round(math.degrees(probe.truth_theta()), 3)
    res_v = ack("valve_output")
    steps["valve_ack"] = res_v.message
    assert res_v.success
    # The locked arm is at rest in range: the controller takes the acknowledgement once it has been
    # at rest for safety.rest_time (0.5 s of sim time: in lock-step many seconds of wall time on a
    # loaded machine) and re-arms; the valve forwards again.
    t_sim_ack = probe.now()
    end = time.monotonic() + 120.0
    while not controller_acked and probe.now() - t_sim_ack < 2.0 and time.monotonic() < end:
        time.sleep(0.5)
        res = ack("pde_controller")
        controller_acked = res.success
        steps["controller_ack_refused_last" if not res.success else "controller_ack"] = res.message
    steps["controller_ack_after_sim_s"] = round(probe.now() - t_sim_ack, 3)
    assert controller_acked, steps
    armed, fwd = _wait_in_service(probe, t_ack)
    steps["controller_rearmed"] = f"armed {armed.wall - t_ack:.3f} s wall after the acknowledgements"
    steps["valve_forwarding"] = f"{fwd.message} {fwd.wall - t_ack:.3f} s wall after the acknowledgements"
    released = probe.wait_diag(
        max(armed.wall, fwd.wall),
        lambda d: d.name.endswith("plant") and d.values.get("drive_lock") == "released",
        30,
        "the plant's drive to take commands",
    )
    steps["plant_drive_lock"] = released.values["drive_lock"]
    r = c.measure()
    panel.close()
    _assert_targets(r)
    assert 0.0 < r["theta_range_deg"][0] and r["theta_range_deg"][1] < 90.0, r  # never at an end stop
    _record(
        "e_stop_sequence",
        r,
        counters=cnt,
        steps=steps,
        how="e_stop node: /e_stop true; rogue node: /e_stop false; acknowledgements (std_srvs/Trigger) on "
        "pde_controller and valve_output",
        behaviour="engaged by any true; a rogue false and an unreleased or moving arm are refused; valve "
        "released by the source's false + its acknowledgement; the controller re-arms only at rest in range. "
        "Ideal-torque plant: while the valve disables the drive the drive's lock (trapped oil) holds the arm",
    )
