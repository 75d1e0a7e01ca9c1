"""The PDE controller against the simulated rig, over real DDS and the emulated CAN bus.

Processes: flexarm_sim plant (ideal-torque drive, lock-step timing), and either the three
drivers (CAN sensors, tracker bridge, valve output) and flexarm_control's pde_controller, or
the rig process (rig_controller: the drivers and the controller in one loop). The test plays
the planner: a CPT move 10 deg -> 80 deg and back, published as /desired_trajectory at 10 Hz,
and checks the tracking RMSE of theta (from /joint_states) against the paper's nominal
0.1875 deg, plus what the controller says on /diagnostics and /control/estimate.

Why lock-step: on 2 shared cores a Python 1 kHz loop over DDS + CAN sees
10-40 ms stalls, which no controller of this plant survives (see
docs/control.md, timing). In lock-step the plant advances one 1 ms tick per
command frame and stamps sim time (/clock), the controller runs one cycle per
encoder sample (``loop_mode: sensor``, ``use_sim_time``): every process and
message is real, only wall-clock speed is taken out of the test.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import REPO_ROOT
from flexarm_bringup.ports import free_port

SRC = REPO_ROOT / "ros2_ws" / "src"
PLANT_YAML = SRC / "flexarm_sim" / "config" / "plant.yaml"
DRIVER_YAML = SRC / "flexarm_driver" / "config" / "driver.yaml"
CONTROLLER_YAML = SRC / "flexarm_control" / "config" / "controller.yaml"

THETA_A, THETA_B = math.radians(10.0), math.radians(80.0)
T_MOVE = 6.0  # s per direction (the paper's 5 deg/s planner needs 21 s; faster is harder)
T_REST = 1.0
PAPER_RMSE_DEG = 0.1875


CONTROLLER_OVERRIDES = {
    # 2 shared, busy cores: a 20 ms scheduling stall is not a dead sensor here.
    "safety.joint_timeout": 0.5,
    "safety.tip_timeout": 0.2,
    "loop_mode": "sensor",
    "use_sim_time": True,
    # the probe is the planner here (single-source rule)
    "sources.desired_trajectory": ["control_rig_probe"],
}


def _overrides(tmp_path: Path) -> Path:
    can_port, trk_port = free_port(), free_port()
    doc = {
        "plant": {
            "ros__parameters": {
                "can.port": can_port,
                "tracker.port": trk_port,
                "theta0": THETA_A,
                "device_timeout": 1.0,
                "timing": "lockstep",
                "lockstep_timeout": 1.0,
            }
        },
        "can_sensors": {"ros__parameters": {"can.port": can_port}},
        "valve_output": {"ros__parameters": {"can.port": can_port, "command_timeout": 0.5}},
        "tracker_bridge": {"ros__parameters": {"tcp.port": trk_port}},
        "pde_controller": {"ros__parameters": copy.deepcopy(CONTROLLER_OVERRIDES)},  # no YAML aliases
        # The rig process: the same controller, the drivers' settings as theirs above.
        "rig_controller": {
            "ros__parameters": {
                **copy.deepcopy(CONTROLLER_OVERRIDES),
                "can.port": can_port,
                "tracker.tcp.port": trk_port,
                "valve.command_timeout": 0.5,
            }
        },
    }
    path = tmp_path / "overrides.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _cpt(t, t0):
    """10 -> 80 deg over T_MOVE from t0, rest, back: (p, v, a)."""

    def one(t, ts, a, b):
        s = min(max((t - ts) / T_MOVE, 0.0), 1.0)
        inside = ts <= t <= ts + T_MOVE
        return (
            a + (b - a) * (3 * s * s - 2 * s**3),
            (b - a) * (6 * s - 6 * s * s) / T_MOVE if inside else 0.0,
            (b - a) * (6 - 12 * s) / T_MOVE**2 if inside else 0.0,
        )

    t_down = t0 + T_MOVE + T_REST
    return one(t, t0, THETA_A, THETA_B) if t < t_down else one(t, t_down, THETA_B, THETA_A)


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _start_controller(processes, over: Path, module: str, name: str) -> str:
    ctrl = processes.start_module(
        module,
        name=name,
        ros_args=["--params-file", str(CONTROLLER_YAML), "--params-file", str(over), "-p", "autostart:=true"],
    )
    ctrl.wait_for_line(r"law=pde", timeout=60)
    return name


def _start_drivers_and_controller(processes, over: Path) -> str:
    """The three drivers and pde_controller, each a process; returns the controller's name."""
    for n in ("can_sensors", "tracker_bridge", "valve_output"):
        processes.start_module(
            f"flexarm_driver.{n}",
            name=n,
            ros_args=["--params-file", str(DRIVER_YAML), "--params-file", str(over), "-p", "autostart:=true"],
        )  # managed nodes, no launcher here
    return _start_controller(processes, over, "flexarm_control.pde_controller", "pde_controller")


def _start_rig_process(processes, over: Path) -> str:
    """rig_controller: the drivers and the controller in one process (flexarm_control.rig_node)."""
    return _start_controller(processes, over, "flexarm_control.rig_node", "rig_controller")


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("start", [_start_drivers_and_controller, _start_rig_process], ids=["drivers", "rig_process"])
def test_cpt_move_tracks_below_paper_rmse(processes, ros_node, tmp_path, start):
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    over = _overrides(tmp_path)
    plant = processes.start_module(
        "flexarm_sim.plant_node", name="plant", ros_args=["--params-file", str(PLANT_YAML), "--params-file", str(over)]
    )
    plant.wait_for_line(r"plant up", timeout=60)
    controller = start(processes, over)

    node = ros_node("control_rig_probe", parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    samples = []  # (stamp, theta)
    estimates = []
    diags = []
    node.create_subscription(
        JointState, "/joint_states", lambda m: samples.append((_stamp(m), m.position[0])), qos_profile_sensor_data
    )
    node.create_subscription(JointState, "/control/estimate", lambda m: estimates.append(m), 10)
    node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diags.extend(s for s in m.status if s.name == f"flexarm_control: {controller}"),
        10,
    )
    pub = node.create_publisher(JointTrajectory, "/desired_trajectory", 10)

    # Wait until the controller is armed (holding the start angle) on a live sensor stream.
    assert ros_node.spin_until(lambda: any(d.message == "armed" for d in diags), timeout=120), [
        d.message for d in diags[-3:]
    ]
    n_diag_before = len(diags)
    # The move starts 1 s after the first plan goes out (on the probe's own clock), so the first
    # plans hold the start angle however late a loaded machine runs the probe's timer.
    start: list = []

    def publish():
        now = node.get_clock().now().nanoseconds * 1e-9
        if not start:
            start.append(now + 1.0)
        t0 = start[0]
        msg = JointTrajectory()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.joint_names = ["theta"]
        # The rest of the move every 20 ms (at least 0.2 s): a probe timer that a loaded machine
        # runs late must not leave the reference at rest mid-move (the next plan would then be
        # refused as unreachable, and every one after it: seen in CI with the rig process).
        horizon = max(0.2, t0 + 2 * T_MOVE + T_REST + 0.5 - now)
        for k in range(int(horizon / 0.02) + 1):
            dt = 0.02 * k
            p, v, a = _cpt(now + dt, t0)
            pt = JointTrajectoryPoint(positions=[p], velocities=[v], accelerations=[a])
            pt.time_from_start = Duration(sec=int(dt), nanosec=int(round((dt % 1.0) * 1e9)))
            msg.points.append(pt)
        pub.publish(msg)

    node.create_timer(0.1, publish)
    # sim time: however slowly the machine runs it (wall timeout generous)
    ros_node.spin_until(
        lambda: bool(start) and node.get_clock().now().nanoseconds * 1e-9 > start[0] + 2 * T_MOVE + T_REST + 1.0,
        timeout=480,
    )
    assert start, "no plan was published"
    t0 = start[0]
    t_end = t0 + 2 * T_MOVE + T_REST

    s = np.array([x for x in samples if t0 <= x[0] <= t_end + 1.0])
    assert s.shape[0] > 0.5 * (t_end + 1.0 - t0) * 1000, "lost most of /joint_states"
    ref = np.array([_cpt(t, t0)[0] for t in s[:, 0]])
    err = ref - s[:, 1]
    rmse_deg = math.degrees(float(np.sqrt(np.mean(err**2))))
    print(
        f"CPT 10->80->10 deg over DDS/CAN: tracking RMSE {rmse_deg:.4f} deg "
        f"(max {math.degrees(float(np.max(np.abs(err)))):.4f} deg, {s.shape[0]} samples)"
    )
    assert math.degrees(abs(s[-1, 1] - THETA_A)) < 0.5  # came back
    assert rmse_deg < PAPER_RMSE_DEG
    # The controller stayed armed during the move and published finite estimates.
    moving = [d for d in diags[n_diag_before:] if d.message.startswith("safe")]
    assert not moving, moving[-1].message
    assert estimates and all(all(math.isfinite(v) for v in m.position) for m in estimates[-100:])
