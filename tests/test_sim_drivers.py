"""Plant + the three drivers as separate processes over real DDS and the emulated bus.

Checks, against the plant's ground truth matched by stamp: /joint_states (theta,
theta_dot, r F) and /tip_deflection agree within quantisation and noise; faults at
run time (corrupted CAN frames, beam interrupt, encoder drop-out) are counted and never
published as data; /tip_position is the true tip in base_link (REP-103: (x, 0, z)) though the
plant sends it in the frame of a tracker standing elsewhere (the shipped, non-identity
tracker_to_base of plant.yaml = driver.yaml); the valve refuses malformed torque commands
(wrong joint, no effort: counted, no command) and trips on silence, NaN and e-stop, and the
drive then holds the arm (its lock).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import yaml

from conftest import REPO_ROOT
from flexarm_bringup.ports import free_port

SRC = REPO_ROOT / "ros2_ws" / "src"
PLANT_YAML = SRC / "flexarm_sim" / "config" / "plant.yaml"
DRIVER_YAML = SRC / "flexarm_driver" / "config" / "driver.yaml"

THETA0 = 0.5
COUNT = 2 * math.pi / (1 << 18)  # encoder LSB [rad]
SIGMA_V, SIGMA_F, SIGMA_TRK = 2e-4, 5.0, 1.5e-5
LC_STALE = 0.2  # load-cell stale limit in the test [s]


def _overrides(tmp_path: Path, can_port: int, trk_port: int) -> Path:
    # Generous timeouts where the behaviour is not under test: 2 shared cores.
    doc = {
        "plant": {
            "ros__parameters": {
                "can.port": can_port,
                "tracker.port": trk_port,
                "theta0": THETA0,
                "seed": 7,
                "noise.encoder_velocity": SIGMA_V,
                "noise.force": SIGMA_F,
                "noise.tracker": SIGMA_TRK,
                "device_timeout": 10.0,
                # Equal latencies: the load-cell frame of a tick precedes its encoder frame, so
                # each joint state's effort is that tick's force, comparable to its truth.
                "latency.encoder": 0.0003,
                "latency.load_cell": 0.0003,
                # Truth every 2nd tick: halves what a starved test process must keep up with.
                "ground_truth.decimation": 2,
            }
        },
        "can_sensors": {
            "ros__parameters": {"can.port": can_port, "stale_timeout": 0.2, "load_cell_stale_timeout": LC_STALE}
        },
        # A starved test process must not trip the watchdog before step 5 tests it.
        # The probe stands in for the controller and the e-stop panel (single-source rule).
        "valve_output": {
            "ros__parameters": {
                "can.port": can_port,
                "command_timeout": 10.0,
                "sources.command": ["sim_drivers_probe"],
                "sources.e_stop": ["sim_drivers_probe"],
            }
        },
        # A real-time plant on a loaded box stalls for tens of ms: for the bridge a real silence.
        "tracker_bridge": {"ros__parameters": {"tcp.port": trk_port, "stale_timeout": 0.5, "silence_timeout": 0.5}},
    }
    path = tmp_path / "ports.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


class _Commander:
    """A node in a context of its own, spun by a thread of its own."""

    def __init__(self, domain_id: int, name: str):
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def _spin(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.005)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _t(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _stamp_matched(received, truth) -> list[tuple]:
    """(message, the ground truth of its stamp) for each received (wall, message) whose stamp the
    truth holds (the truth is decimated, and a loaded test process drops some)."""
    by_stamp = {round(_t(g), 6): g for g in truth}
    return [(m, by_stamp[k]) for _, m in received if (k := round(_t(m), 6)) in by_stamp]


@pytest.mark.slow
def test_plant_and_drivers(processes, ros_node, tmp_path, request):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool
    from std_srvs.srv import Trigger

    from flexarm_model import ArmModel, load_params
    from flexarm_model.linkage import moment_arm

    over = _overrides(tmp_path, free_port(), free_port())
    plant = processes.start_module(
        "flexarm_sim.plant_node", name="plant", ros_args=["--params-file", str(PLANT_YAML), "--params-file", str(over)]
    )
    plant.wait_for_line(r"plant up", timeout=30)
    drivers = [
        processes.start_module(
            f"flexarm_driver.{n}",
            name=n,
            ros_args=["--params-file", str(DRIVER_YAML), "--params-file", str(over), "-p", "autostart:=true"],
        )  # managed: no launcher here
        for n in ("can_sensors", "tracker_bridge", "valve_output")
    ]

    # Two nodes: this one records everything (a deep backlog on a loaded box), the commander
    # (the allowed command and e-stop source) spins in a thread of its own on the newest
    # /joint_states only, so its soft PD below acts on fresh samples, not on the backlog.
    node = ros_node("sim_drivers_rx")
    qos = QoSProfile(depth=2000)
    rx = {k: [] for k in ("js", "tip", "pos", "gt_js", "gt_tip", "gt_pos")}
    diag: dict[str, list] = {}
    state = {"theta": THETA0, "theta_dot": 0.0}
    commander = _Commander(ros_node.domain_id, "sim_drivers_probe")
    request.addfinalizer(commander.close)

    def on_state(m):
        state["theta"], state["theta_dot"] = m.position[0], m.velocity[0]

    commander.node.create_subscription(JointState, "/joint_states", on_state, QoSProfile(depth=1))
    node.create_subscription(JointState, "/joint_states", lambda m: rx["js"].append((time.monotonic(), m)), qos)
    node.create_subscription(JointState, "/tip_deflection", lambda m: rx["tip"].append((time.monotonic(), m)), qos)
    node.create_subscription(JointState, "/sim/ground_truth/joint_states", lambda m: rx["gt_js"].append(m), qos)
    node.create_subscription(JointState, "/sim/ground_truth/tip_deflection", lambda m: rx["gt_tip"].append(m), qos)
    node.create_subscription(PointStamped, "/sim/ground_truth/tip_position", lambda m: rx["gt_pos"].append(m), qos)

    def on_diag(m):
        for s in m.status:
            diag.setdefault(s.name, []).append(
                (time.monotonic(), s.level, s.message, {kv.key: kv.value for kv in s.values})
            )

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    pub_tau = commander.node.create_publisher(JointState, "/torque_command", 10)

    def tau_msg(v, name=("theta",), effort=None):
        # The controller's stamped command: name [theta], effort [tau] (docs/CONTRACTS.md).
        m = JointState(name=list(name), effort=[float(v)] if effort is None else effort)
        m.header.stamp = commander.node.get_clock().now().to_msg()
        return m

    from flexarm_driver.valve_output import E_STOP_QOS

    pub_estop = commander.node.create_publisher(Bool, "/e_stop", E_STOP_QOS)
    sending = {"on": True, "value": None, "bad": None}
    t_start = time.monotonic()

    model = ArmModel(load_params())

    def command():
        if not sending["on"]:
            return
        if sending["bad"] is not None:
            pub_tau.publish(sending["bad"]())
            return
        if sending["value"] is not None:
            pub_tau.publish(tau_msg(sending["value"]))
            return
        # Holding a torque-driven arm open loop is unstable (gravity torque falls as it
        # rises), so a soft PD on /joint_states keeps it near THETA0 (slow enough for a
        # starved test process), with a slow set-point wobble: the arm moves, so the
        # stamp matching below is a real test.
        th, thd = state["theta"], state["theta_dot"]
        ref = THETA0 + 0.01 * math.sin(2 * math.pi * 0.3 * (time.monotonic() - t_start))
        v = model.holding_torque(th) + 1500.0 * (ref - th) - 800.0 * thd
        pub_tau.publish(tau_msg(v))

    commander.node.create_timer(0.01, command)
    commander.start()
    clients = {n: node.create_client(SetParameters, f"/{n}/set_parameters") for n in ("plant", "valve_output")}

    def set_params(target, **kw):
        cli = clients[target]
        assert cli.wait_for_service(timeout_sec=10.0)
        req = SetParameters.Request(
            parameters=[Parameter(k.replace("__", "."), value=v).to_parameter_msg() for k, v in kw.items()]
        )
        fut = cli.call_async(req)
        assert ros_node.spin_until(fut.done, timeout=10.0)
        return [r.successful for r in fut.result().results]

    def set_plant(**kw):
        return set_params("plant", **kw)

    def last_diag(name):
        return diag[name][-1] if diag.get(name) else None

    def alive():
        for p in [plant, *drivers]:
            assert p.poll() is None, f"{p.name} died:\n{p.tail()}"

    # 1. Live data that agrees with the ground truth, once the arm moves: until valve_output
    # is active (a managed node on its own) the drive is locked and the arm stands still.
    def moving():
        th = [m.position[0] for _, m in rx["js"]]
        return len(th) > 600 and len(rx["tip"]) > 300 and max(th) - min(th) > 10 * COUNT

    assert ros_node.spin_until(moving, timeout=60), f"js {len(rx['js'])} tip {len(rx['tip'])}\n" + "\n".join(
        p.tail(10) for p in [plant, *drivers]
    )
    # Exactly our graph on this domain (another session on the same id would mix data).
    for topic in ("/joint_states", "/sim/ground_truth/joint_states", "/tip_deflection"):
        assert node.count_publishers(topic) == 1, f"{node.count_publishers(topic)} publishers on {topic}"
    # Let the truth for what we received catch up (a loaded test process lags).
    t_tip, t_js = _t(rx["tip"][-1][1]), _t(rx["js"][-1][1])
    assert ros_node.spin_until(
        lambda: rx["gt_tip"] and _t(rx["gt_tip"][-1]) > t_tip and _t(rx["gt_js"][-1]) > t_js, timeout=30
    )
    alive()
    js_matched = _stamp_matched(rx["js"], rx["gt_js"])
    n_eff = 0
    for m, g in js_matched:
        assert m.name == ["theta"]
        assert abs(m.position[0] - g.position[0]) <= 0.5 * COUNT + 1e-12
        assert abs(m.velocity[0] - g.velocity[0]) <= 6 * SIGMA_V + 0.5e-4
        if m.effort:
            n_eff += 1
            th, thd = g.position[0], g.velocity[0]
            r = float(moment_arm(th))
            # The rod force of a step was set at the step's start angle; r(theta) moved on
            # by theta_dot * dt since (matters only at large torques and speeds).
            zoh = abs(g.effort[0]) * abs(r - float(moment_arm(th - thd * 1e-3))) / r
            assert abs(m.effort[0] - g.effort[0]) <= r * (6 * SIGMA_F + 0.05) + zoh + 0.5, (m.effort[0], g.effort[0])
    n_js = len(js_matched)
    assert n_js > 100 and n_eff > 0.8 * n_js, (n_js, n_eff, len(rx["js"]), len(rx["gt_js"]))
    tip_matched = _stamp_matched(rx["tip"], rx["gt_tip"])
    for m, g in tip_matched:
        assert m.name == ["tip_deflection"] and list(m.velocity) == []
        assert abs(m.position[0] - g.position[0]) <= 4.5 * 0.5 * COUNT + 6 * SIGMA_TRK * math.sqrt(2)
    n_tip = len(tip_matched)
    assert n_tip > 50, (
        n_tip,
        len(rx["tip"]),
        len(rx["gt_tip"]),
        [_t(m) for _, m in rx["tip"][:3]],
        [_t(m) for m in rx["gt_tip"][:3]],
    )
    # The arm really moved during the comparison (not a trivial static check).
    thetas = [m.position[0] for _, m in rx["js"]]
    assert max(thetas) - min(thetas) > 10 * COUNT

    # 2. Corrupted CAN frames: counted by can_sensors, never published.
    assert set_plant(fault__can_corrupt_rate=0.3) == [True]
    n0 = len(rx["js"])

    def bad_frames():
        d = last_diag("flexarm_driver: can_sensors")
        return int(d[3].get("bad_frames", 0)) if d else 0

    t_fault = time.time()
    assert ros_node.spin_until(lambda: bad_frames() > 50 and _t(rx["gt_js"][-1]) > t_fault + 1.5, timeout=30), (
        bad_frames()
    )
    assert set_plant(fault__can_corrupt_rate=0.0) == [True]
    t_js = _t(rx["js"][-1][1])
    assert ros_node.spin_until(lambda: _t(rx["gt_js"][-1]) > t_js, timeout=30)
    burst_matched = _stamp_matched(rx["js"][n0:], rx["gt_js"])
    for m, g in burst_matched:
        assert abs(m.position[0] - g.position[0]) <= 0.5 * COUNT + 1e-12
    checked = len(burst_matched)
    assert checked > 5, checked  # (truth is decimated and a loaded test process drops some)
    # An invalid fault value is refused by the plant's parameter validation.
    assert set_plant(fault__can_loss_rate=2.0) == [False]

    node.create_subscription(PointStamped, "/tip_position", lambda m: rx["pos"].append((time.monotonic(), m)), qos)
    assert ros_node.spin_until(lambda: len(rx["pos"]) > 20, timeout=20)
    # /tip_position is the tip in base_link, REP-103: the true (x, 0, z) of the plant, though the
    # line came in the frame of a tracker standing elsewhere (the shipped pose is not identity).
    pose = {
        k: yaml.safe_load(f.read_text())["/**"]["ros__parameters"][f"tracker_to_base.{k}"]
        for f in (PLANT_YAML, DRIVER_YAML)
        for k in ("translation", "rpy")
    }
    assert pose["translation"] != [0.0, 0.0, 0.0] and pose["rpy"] != [0.0, 0.0, 0.0], pose
    assert ros_node.spin_until(lambda: len(rx["pos"]) > 300, timeout=30)  # truth every 10 ticks: 30 to match
    t_pos = _t(rx["pos"][-1][1])
    assert ros_node.spin_until(lambda: rx["gt_pos"] and _t(rx["gt_pos"][-1]) > t_pos, timeout=30)
    pos_matched = _stamp_matched(rx["pos"], rx["gt_pos"])
    for m, truth in pos_matched:
        g = truth.point
        assert m.header.frame_id == "base_link" and g.y == 0.0
        err = (m.point.x - g.x, m.point.y - g.y, m.point.z - g.z)
        assert max(map(abs, err)) <= 6 * SIGMA_TRK + 1e-8, err  # tracker noise (rotated: same per axis)
        assert 4.0 < math.hypot(g.x, g.z) < 4.6 and g.z > 0.0  # the tip, up at THETA0
    n_pos = len(pos_matched)
    assert n_pos > 10, (n_pos, len(rx["pos"]), len(rx["gt_pos"]))
    # 3. Beam interrupt: flagged on /diagnostics, nothing published meanwhile.  The
    # plant's world clock never runs ahead of the wall clock, so anything stamped after
    # the wall time at which the fault was acknowledged was sampled during the fault.
    assert set_plant(fault__tracker_beam_interrupt=True) == [True]
    t_fault = time.time()
    assert ros_node.spin_until(lambda: rx["gt_tip"] and _t(rx["gt_tip"][-1]) > t_fault + 0.8, timeout=30)
    during = [m for _, m in rx["tip"] + rx["pos"] if _t(m) > t_fault]
    assert during == [], f"{len(during)} tip messages published during a beam interrupt"
    assert ros_node.spin_until(
        lambda: int(last_diag("flexarm_driver: tracker_bridge")[3].get("beam_interrupts", 0)) > 100, timeout=10
    )
    d = last_diag("flexarm_driver: tracker_bridge")
    assert d[1] == b"\x01" and "beam interrupted" in d[2], d
    assert set_plant(fault__tracker_beam_interrupt=False) == [True]
    n_tip = len(rx["tip"])
    assert ros_node.spin_until(lambda: len(rx["tip"]) > n_tip + 50, timeout=20)

    # 4. Encoder drop-out: stale -> /joint_states withheld and said on /diagnostics.
    assert set_plant(fault__encoder_dropout=True) == [True]
    t_fault = time.time()
    assert ros_node.spin_until(lambda: _t(rx["gt_js"][-1]) > t_fault + 0.8, timeout=30)
    assert [m for _, m in rx["js"] if _t(m) > t_fault] == []
    assert ros_node.spin_until(
        lambda: "stale" in (last_diag("flexarm_driver: can_sensors") or (0, 0, ""))[2], timeout=10
    )
    assert last_diag("flexarm_driver: can_sensors")[1] == b"\x02"
    assert set_plant(fault__encoder_dropout=False) == [True]
    n_js = len(rx["js"])
    assert ros_node.spin_until(lambda: len(rx["js"]) > n_js + 100, timeout=20)

    # 5. Valve watchdog: non-finite command, e-stop, then silence -> safe state.
    assert set_params("valve_output", command_timeout=-1.0) == [False]  # refused at run time
    assert set_params("valve_output", command_timeout=0.1) == [True]

    def valve_msg():
        d = last_diag("flexarm_driver: valve_output")
        return (d[1], d[2]) if d else (None, "")

    sending["value"] = float("nan")
    assert ros_node.spin_until(lambda: "non-finite" in valve_msg()[1], timeout=5), valve_msg()
    sending["value"] = None
    assert ros_node.spin_until(lambda: valve_msg()[0] == b"\x00", timeout=5), valve_msg()

    # A torque command that is not one (another joint's name, no effort) is refused with its
    # reason, counted, and is no command: the watchdog (0.1 s) trips, saying why.
    def malformed():
        d = last_diag("flexarm_driver: valve_output")
        return (int(d[3].get("malformed_commands", 0)), d[3].get("last_malformed_command", "")) if d else (0, "")

    for bad, why in (
        (lambda: tau_msg(0.0, name=("tip_deflection",)), "name"),
        (lambda: tau_msg(0.0, effort=[]), "0 effort values"),
    ):
        n_bad = malformed()[0]
        sending["bad"] = bad
        assert ros_node.spin_until(lambda: malformed()[0] > n_bad + 5 and why in malformed()[1], timeout=10), (
            malformed()
        )
        assert ros_node.spin_until(lambda: "watchdog" in valve_msg()[1] and "refused" in valve_msg()[1], timeout=5), (
            valve_msg()
        )
        assert valve_msg()[0] == b"\x02"
        sending["bad"] = None
        assert ros_node.spin_until(lambda: valve_msg()[0] == b"\x00", timeout=5), valve_msg()
    pub_estop.publish(Bool(data=True))
    assert ros_node.spin_until(lambda: "e-stop" in valve_msg()[1], timeout=5), valve_msg()
    pub_estop.publish(Bool(data=False))
    # Released by its source, still safe until acknowledged.
    assert ros_node.spin_until(lambda: "acknowledge" in valve_msg()[1], timeout=5), valve_msg()
    ack = node.create_client(Trigger, "/valve_output/acknowledge_e_stop")
    assert ack.wait_for_service(timeout_sec=10.0)
    fut = ack.call_async(Trigger.Request())
    assert ros_node.spin_until(fut.done, timeout=10.0) and fut.result().success, fut.result()
    assert ros_node.spin_until(lambda: valve_msg()[0] == b"\x00", timeout=5), valve_msg()
    # The lock is judged from a controlled arm: the soft PD has it back near THETA0 (after the
    # e-stop's lock and release) before the commands stop, not swinging on an end stop.
    assert ros_node.spin_until(
        lambda: abs(state["theta"] - THETA0) < math.radians(3.0) and abs(state["theta_dot"]) < math.radians(5.0),
        timeout=30,
    ), state
    sending["on"] = False
    assert ros_node.spin_until(lambda: "watchdog" in valve_msg()[1], timeout=5), valve_msg()
    assert valve_msg()[0] == b"\x02"
    # The drive got the safe (disabled) frames: it locks as the rig's closed valve does (the
    # torque of that instant trapped in the oil, docs/sim.md): the plant says so, and the true
    # arm stays where it was (the old drive gave exactly 0 N m and the arm fell onto its stop).
    t_trip, n_gt = time.monotonic(), len(rx["gt_js"])

    def locked():
        d = last_diag("flexarm_sim: plant")
        return d is not None and d[0] > t_trip and d[3].get("drive_lock", "").startswith("engaged")

    assert ros_node.spin_until(locked, timeout=10), last_diag("flexarm_sim: plant")
    # "engaged at <deg> deg, <torque> N m": where it locked. Judged on the truth that comes after
    # (this process' backlog lags the plant), 2 s of it: the starved PD above may have left the arm
    # swinging when it locked, so it comes to rest near the lock angle, never on an end stop.
    theta_lock = math.radians(float(last_diag("flexarm_sim: plant")[3]["drive_lock"].split()[2]))
    n_gt = len(rx["gt_js"])
    assert ros_node.spin_until(lambda: len(rx["gt_js"]) > n_gt + 1000, timeout=20)
    held = [m.position[0] for m in rx["gt_js"][n_gt:]]
    rest = sum(held[-100:]) / 100
    assert abs(rest - theta_lock) < math.radians(1.0), (math.degrees(theta_lock), math.degrees(rest))
    assert 0.0 < min(held) and max(held) < math.pi / 2, (math.degrees(min(held)), math.degrees(max(held)))
    alive()
