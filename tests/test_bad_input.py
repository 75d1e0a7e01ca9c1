"""Bad input across the whole graph (issue 7, part 2): refused with a clear message, nothing moves.

The lock-step graph of the fault suite (tests/faultrig.py: plant, drivers,
pde_controller, ZVD planner, recorder as processes over DDS) holds the arm at
rest; a probe sends bad targets, bad trajectories, publishers of the wrong
type and invalid run-time parameters. For each: the node that owns the input
refuses it and says why (log and /diagnostics, or the SetParameters reason),
keeps its previous value, and the plant's true theta does not move.
"""

from __future__ import annotations

import math
import time

import pytest

import faultrig as fr
from conftest import ProcessGroup

pytestmark = [pytest.mark.slow]

_refusals: list[dict] = []  # what each refusal said, for the table of docs/faults.md


def _update_results(doc: dict) -> None:
    old = {r["input"]: r for r in doc.get("bad_input", {}).get("refusals", [])}
    old.update({r["input"]: r for r in _refusals})  # a partial run (-k) updates its own rows only
    doc["bad_input"] = {
        "command": ".venv/bin/python -m pytest tests/test_bad_input.py -s",
        "updated": fr.utc_now(),
        "refusals": list(old.values()),
    }


_write_results = fr.results_writer(_refusals, _update_results)


THETA0_DEG = 20.0
STILL_RAD = math.radians(0.02)  # "nothing moves": the true theta stays within this of where it was


@pytest.fixture(scope="module")
def rig(ros_env, ros_domain_id, tmp_path_factory):
    with fr.running_graph(
        ProcessGroup(ros_env),
        tmp_path_factory.mktemp("bad_input"),
        ros_domain_id,
        ("/desired_trajectory", "/diagnostics", "/sim/ground_truth/joint_states"),
        theta0_deg=THETA0_DEG,
    ) as (graph, probe, armed):
        probe.wait(lambda: probe.count("/sim/ground_truth/joint_states") > 0, 60, "ground truth")
        yield {"graph": graph, "probe": probe, "theta0": probe.truth_theta(), "armed_wall": armed.wall}


def _assert_still(rig, since_index: int = 0) -> None:
    """The true theta never left the start angle, every node is alive, the controller never went safe."""
    truth = rig["probe"].snapshot("/sim/ground_truth/joint_states", since_index)
    assert truth
    worst = max(abs(m.position[0] - rig["theta0"]) for _, _, m in truth)
    assert worst < STILL_RAD, f"theta moved {math.degrees(worst):.4f} deg"
    for name in fr.Graph.NODES:
        assert rig["graph"].alive(name), f"{name} died"
    safe = [
        d
        for d in rig["probe"].diags_since(rig["armed_wall"])
        if fr.controller_diag(d) and d.message.startswith("safe state")
    ]
    assert not safe, safe[-1].message


def _planner_line(rig, pattern: str, timeout: float = 30.0):
    return rig["graph"].launcher.wait_for_line(r"\[sac_planner\s*\].*" + pattern, timeout=timeout)


@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    "value, why",
    [
        (math.nan, "finite"),
        (math.inf, "finite"),
        (-math.inf, "finite"),
        (math.radians(-1.0), "outside"),
        (math.radians(91.0), "outside"),
    ],
)
def test_bad_target_angle_refused_nothing_moves(rig, value, why):
    probe = rig["probe"]
    n_traj = probe.count("/desired_trajectory")
    n_truth = probe.count("/sim/ground_truth/joint_states")
    t0 = time.monotonic()
    probe.send_target(value)
    d = probe.wait_diag(
        t0,
        lambda d: d.name.endswith("planner") and d.level == 2 and "refused target" in d.message,
        60,
        "planner ERROR refused target",
    )
    assert why in d.message, d.message
    assert "nothing moves" in d.message
    _refusals.append({"input": f"/target_angle = {value!r} rad", "refused_by": "sac_planner", "said": d.message})
    # /desired_trajectory unchanged: the planner goes on holding the start angle.
    probe.wait_sim(0.5, 60, "0.5 s sim after the refusal")
    after = probe.snapshot("/desired_trajectory", n_traj)
    assert len(after) >= 3
    for _, _, tr in after:
        assert all(
            abs(p.positions[0] - rig["theta0"]) < math.radians(0.01) and p.velocities[0] == 0.0 for p in tr.points
        ), "the plan changed after a refused target"
    _assert_still(rig, n_truth)


def _traj(points, names=("theta",), stamp_s: float | None = None):
    """JointTrajectory from [(t, [pos...], [vel...], [acc...])]."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory()
    msg.joint_names = list(names)
    if stamp_s is not None:
        msg.header.stamp.sec = int(stamp_s)
        msg.header.stamp.nanosec = int(round((stamp_s % 1.0) * 1e9))
    for t, pos, vel, acc in points:
        ns = int(round(t * 1e9))
        msg.points.append(
            JointTrajectoryPoint(
                positions=list(pos),
                velocities=list(vel),
                accelerations=list(acc),
                time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9),
            )
        )
    return msg


def _bad_trajectories(theta0: float, now: float):
    nan, inf = math.nan, math.inf
    th = theta0

    def ramp(p1, **kw):  # two knots 0.1 s apart, stamped now
        return _traj([(0.0, [th], [0.0], [0.0]), (0.1, [p1], [0.0], [0.0])], stamp_s=now, **kw)

    return [
        ("NaN position", ramp(nan), "non-finite"),
        ("+inf velocity", _traj([(0.0, [th], [0.0], [0.0]), (0.1, [th], [inf], [0.0])], stamp_s=now), "non-finite"),
        (
            "-inf acceleration",
            _traj([(0.0, [th], [0.0], [0.0]), (0.1, [th], [0.0], [-inf])], stamp_s=now),
            "non-finite",
        ),
        (
            "above 90 deg",
            _traj([(0.0, [math.radians(95.0)], [], []), (0.2, [math.radians(95.0)], [], [])], stamp_s=now),
            "joint range",
        ),
        (
            "below 0 deg",
            _traj([(0.0, [math.radians(-5.0)], [], []), (0.2, [math.radians(-5.0)], [], [])], stamp_s=now),
            "joint range",
        ),
        (
            "two positions for one joint",
            _traj([(0.0, [th, th], [], []), (0.1, [th, th], [], [])], stamp_s=now),
            "positions for 1 joint",
        ),
        (
            "velocities on some points only",
            _traj([(0.0, [th], [0.0], []), (0.1, [th], [], [])], stamp_s=now),
            "velocities given for 1 of 2 points",
        ),
        ("wrong joint name", ramp(th, names=("phi",)), "has no 'theta'"),
        ("no points", _traj([], stamp_s=now), "no points"),
        (
            "non-monotonic times",
            _traj([(0.0, [th], [], []), (0.2, [th], [], []), (0.1, [th], [], [])], stamp_s=now),
            "strictly increasing",
        ),
        # A stamp older than the current plan's: a message of an older plan (docs/CONTRACTS.md).
        (
            "jump (stale stamp, 10 deg away)",
            _traj([(0.0, [th + math.radians(10.0)], [0.0], [0.0])], stamp_s=max(now - 5.0, 1e-3)),
            "older plan",
        ),
        (
            "jump (10 deg away, now)",
            _traj([(0.0, [th + math.radians(10.0)], [0.0], [0.0])], stamp_s=now + 1e-3),
            "joining it needs",
        ),
        ("knots too fast", ramp(th + math.radians(10.0)), "deg/s apart"),
    ]


@pytest.mark.timeout(600)
def test_bad_desired_trajectories_refused_and_held(rig):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    probe = rig["probe"]
    pub = probe.node.create_publisher(
        JointTrajectory, "/desired_trajectory", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    probe.wait(lambda: pub.get_subscription_count() > 0, 30, "the controller to subscribe")
    n_truth = probe.count("/sim/ground_truth/joint_states")
    seen = []
    for name, msg, why in _bad_trajectories(rig["theta0"], probe.now()):
        t0 = time.monotonic()
        pub.publish(msg)
        d = probe.wait_diag(
            t0,
            lambda d: (
                fr.controller_diag(d) and why in d.values.get("last_trajectory_error", "") and "refused" in d.message
            ),
            60,
            f"controller refusing '{name}'",
        )
        assert d.message.startswith("armed; ") and d.level == 1, d.message
        seen.append((name, d.values["last_trajectory_error"]))
        time.sleep(0.3)  # immediate refusal diagnostics are rate-limited to 10 Hz
    for name, reason in seen:
        print(f"{name}: {reason}")
        _refusals.append({"input": f"/desired_trajectory: {name}", "refused_by": "pde_controller", "said": reason})
    rig["graph"].launcher.wait_for_line(
        r"\[pde_controller\s*\].*desired trajectory refused \(previous reference kept\)", timeout=10
    )
    probe.node.destroy_publisher(pub)
    _assert_still(rig, n_truth)


@pytest.mark.timeout(600)
def test_wrong_type_publishers_are_named_and_ignored(rig, ros_domain_id):
    import rclpy
    from std_msgs.msg import String

    probe = rig["probe"]
    n_truth = probe.count("/sim/ground_truth/joint_states")
    # Another participant: DDS refuses two types for one topic in one participant.
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    bad = rclpy.create_node("wrong_type_publisher", context=ctx)
    try:
        pubs = {t: bad.create_publisher(String, t, 10) for t in ("/target_angle", "/desired_trajectory")}
        t0 = time.monotonic()
        for _ in range(20):
            for p in pubs.values():
                p.publish(String(data="0.7"))
            time.sleep(0.05)
        # (named once discovery has the node's name; "a node not discovered yet" until then)
        dp = probe.wait_diag(
            t0,
            lambda d: (
                d.name.endswith("planner")
                and "wrong-type publisher" in d.message
                and "/target_angle: std_msgs/msg/String from /wrong_type_publisher" in d.message
            ),
            90,
            "planner WARN wrong-type publisher on /target_angle",
        )
        assert dp.level >= 1 and "wrong_type_publisher" in dp.values["foreign_publishers"]
        dc = probe.wait_diag(
            t0,
            lambda d: (
                fr.controller_diag(d)
                and "/desired_trajectory: std_msgs/msg/String from /wrong_type_publisher"
                in d.values.get("foreign_publishers", "")
            ),
            90,
            "controller naming the wrong-type publisher on /desired_trajectory",
        )
        assert "wrong-type publisher" in dc.message and dc.level == 1, dc.message
        _planner_line(rig, r"publisher of the wrong type on an input topic: /target_angle")
        _refusals.append(
            {
                "input": "std_msgs/String publisher on /target_angle",
                "refused_by": "sac_planner (DDS)",
                "said": dp.message,
            }
        )
        _refusals.append(
            {
                "input": "std_msgs/String publisher on /desired_trajectory",
                "refused_by": "pde_controller (DDS)",
                "said": dc.message,
            }
        )
    finally:
        bad.destroy_node()
        ctx.try_shutdown()
    t1 = time.monotonic()
    probe.wait_diag(
        t1,
        lambda d: fr.controller_diag(d) and d.values.get("foreign_publishers") == "none",
        90,
        "controller diagnostics clear once the publisher is gone",
    )
    _assert_still(rig, n_truth)


INVALID = [
    # node, parameter, bad value, words the reason must contain
    ("pde_controller", "K_p", "12000", "type"),
    ("pde_controller", "K_p", math.nan, ""),
    ("pde_controller", "K_d", 10.0, "condition"),  # alpha I_m = 15 > K_d: Lemma 2
    ("pde_controller", "K_p", -1.0, ""),
    ("pde_controller", "safety.joint_timeout", 0.0, ""),
    ("pde_controller", "interp.max_speed_deg_s", math.inf, ""),
    ("sac_planner", "theta_dot_max_deg_s", 0.0, ""),
    ("sac_planner", "theta_dot_max_deg_s", -5.0, ""),
    ("sac_planner", "stale_timeout_s", math.nan, ""),
    ("sac_planner", "planner", "teleport", "planner must be one of"),
    ("plant", "fault.can_corrupt_rate", 2.0, ""),
    ("plant", "fault.encoder_dropout", "yes", "type"),
    ("valve_output", "command_timeout", 0.0, ""),
    ("can_sensors", "stale_timeout", math.nan, ""),
    ("tracker_bridge", "along_tolerance", -0.1, ""),
]


@pytest.mark.timeout(600)
def test_invalid_runtime_parameters_refused_old_value_kept(rig):
    probe = rig["probe"]
    n_truth = probe.count("/sim/ground_truth/joint_states")
    for node, name, value, words in INVALID:
        before = probe.get_parameters(node, [name])[name]
        res = probe.set_parameters(node, {name: value})
        assert len(res) == 1 and not res[0].successful, f"{node}.{name} = {value!r} was accepted"
        reason = res[0].reason
        assert reason.strip(), f"{node}.{name} = {value!r} refused without a reason"
        assert words.lower() in reason.lower(), f"{node}.{name} = {value!r}: reason {reason!r} lacks {words!r}"
        after = probe.get_parameters(node, [name])[name]
        assert after == before or (isinstance(before, float) and math.isnan(before) and math.isnan(after)), (
            f"{node}.{name} changed from {before!r} to {after!r}"
        )
        print(f"{node}.{name} = {value!r}: refused: {reason}")
        _refusals.append({"input": f"SetParameters {node}.{name} = {value!r}", "refused_by": node, "said": reason})
    # A valid change is still taken (the callbacks refuse only what is wrong), then put back.
    old = probe.get_parameters("pde_controller", ["K_p"])["K_p"]
    assert probe.set_parameters("pde_controller", {"K_p": old * 0.9})[0].successful
    assert probe.set_parameters("pde_controller", {"K_p": old})[0].successful
    _assert_still(rig, n_truth)
