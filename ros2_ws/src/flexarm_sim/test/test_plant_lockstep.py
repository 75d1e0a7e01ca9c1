"""The plant node in lock-step, driven tick by tick over its real socketcand bus.

Starts ``python -m flexarm_sim.plant_node`` as a process (own process group, always
killed), talks to it with python-can's socketcand client like a driver would, and
checks: no tick without a command; frames stamped k*dt; the encoder trajectory equals
an in-test ArmModel run with the same torques (the wire's quantisation aside); /clock.
"""

import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from flexarm_driver.wire import WireConfig, decode_encoder, encode_torque
from flexarm_model import ArmModel, load_params
from flexarm_node.loopback import confine_this_process, free_port, loopback_env

W = WireConfig()
ROOT = Path(__file__).resolve().parents[4]
SRC = ROOT / "ros2_ws" / "src"


def _env(domain):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(p) for p in sorted(SRC.iterdir()) if (p / "package.xml").exists()]
        + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    return loopback_env(env, domain)


@pytest.fixture
def plant(tmp_path):
    port = free_port()
    over = tmp_path / "lockstep.yaml"
    # A node section in a later params file is what overrides the shipped plant.yaml.
    over.write_text(
        "plant:\n  ros__parameters:\n"
        f"    timing: lockstep\n    can.port: {port}\n    tracker.port: 0\n    theta0: 0.7\n"
        "    lockstep_timeout: 30.0\n    seed: 5\n"
    )
    domain = int(os.environ.get("FLEXARM_TEST_DOMAIN_ID") or random.SystemRandom().randint(100, 200))
    env = _env(domain)
    # Output to a file: a pipe nobody drains could fill and block the plant.
    log = open(tmp_path / "plant.log", "w")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "flexarm_sim.plant_node",
            "--ros-args",
            "--params-file",
            str(SRC / "flexarm_sim" / "config" / "plant.yaml"),
            "--params-file",
            str(over),
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    p.log_path = tmp_path / "plant.log"
    try:
        yield p, port, domain
    finally:
        log.close()
        try:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=5)
        assert p.returncode is not None


def _connect(port, timeout=40.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                pass
            return can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port)
        except OSError:
            time.sleep(0.2)
    raise TimeoutError("plant's socketcand server did not come up")


def _next_encoder(bus, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = bus.recv(timeout=0.5)
        if m is not None and m.arbitration_id == W.encoder_id:
            return m
    return None


@pytest.mark.slow
def test_lockstep_ticks_only_on_commands(plant):
    proc, port, domain = plant
    bus = _connect(port)
    try:
        p = load_params()
        model = ArmModel(p)
        tau_hold = model.holding_torque(0.7)
        # Tick 0 goes out once the plant's loop starts, before or after we connected: taken
        # here if it came. A first (holding) command then releases tick 1.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            bus.recv(timeout=0.05)
        bus.send(
            can.Message(arbitration_id=W.torque_id, data=encode_torque(tau_hold, 15, True, W), is_extended_id=False)
        )
        first = _next_encoder(bus)
        assert first is not None, proc.log_path.read_text()[-3000:]
        k0 = round(first.timestamp * 1000)
        assert k0 >= 1
        # Nothing more arrives while no command is sent: the plant waits.
        time.sleep(0.3)
        extra = []
        while (m := bus.recv(timeout=0.05)) is not None:
            extra.append(m)
        assert not [m for m in extra if m.arbitration_id == W.encoder_id and round(m.timestamp * 1000) > k0]

        # The holding torque kept the start (equilibrium) state up to tick k0, to within
        # the torque frame's 1 mN m quantisation.
        x = model.equilibrium(0.7)
        for _ in range(k0 - 1):
            x = model.step(x, tau_hold)
        x = model.step(x, round(tau_hold / W.torque_lsb) * W.torque_lsb)
        taus = tau_hold + 150.0 * np.sin(np.arange(150) * 0.05)
        thetas = []
        for k, tau in enumerate(taus):
            bus.send(
                can.Message(
                    arbitration_id=W.torque_id, data=encode_torque(float(tau), k % 16, True, W), is_extended_id=False
                )
            )
            m = _next_encoder(bus)
            assert m is not None, f"no frame after command {k}"
            assert round(m.timestamp * 1000) == k0 + k + 1  # stamped (k0+k+1) * dt
            thetas.append(decode_encoder(m.arbitration_id, bytes(m.data), W).theta)
            x = model.step(x, round(float(tau) / W.torque_lsb) * W.torque_lsb)
            assert abs(thetas[-1] - x[0]) <= 0.5 * W.rad_per_count + 1e-12
        assert max(thetas) - min(thetas) > 100 * W.rad_per_count  # it moved
        _check_clock(bus, domain, tau_hold)
    finally:
        bus.shutdown()
    assert proc.poll() is None


def _check_clock(bus, domain, tau):
    """/clock carries the tick's time: equal to the stamp of that tick's encoder frame."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    confine_this_process()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("clock_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    clocks = []
    node.create_subscription(
        Clock, "/clock", lambda m: clocks.append(m.clock.sec + m.clock.nanosec * 1e-9), QoSProfile(depth=100)
    )
    try:
        frames = []
        end = time.monotonic() + 30
        while time.monotonic() < end and not (clocks and frames and abs(clocks[-1] - frames[-1]) < 1e-6):
            # Each command releases one tick; keep going until discovery lets /clock through.
            bus.send(can.Message(arbitration_id=W.torque_id, data=encode_torque(tau, 3, True, W), is_extended_id=False))
            m = _next_encoder(bus)
            assert m is not None
            frames.append(m.timestamp)
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.05)
        assert clocks, "no /clock from the lock-step plant"
        assert abs(clocks[-1] - frames[-1]) < 1e-6
        assert all(b > a for a, b in zip(clocks, clocks[1:]))
    finally:
        ex.shutdown()
        node.destroy_node()
        ctx.try_shutdown()


@pytest.mark.parametrize(
    "override, words",
    [
        ("can.host:=10.0.0.1", "can.host must be a loopback address"),
        ("hardware_file:=/nonexistent/hardware.yaml", "cannot read hardware description"),
        ("disturbance.payload_change:=-1000.0", "disturbance.payload_change"),
    ],
)
def test_an_invalid_start_value_is_refused_with_one_line_and_exit_2(override, words):
    env = _env(int(os.environ.get("FLEXARM_TEST_DOMAIN_ID") or random.SystemRandom().randint(100, 200)))
    res = subprocess.run(
        [sys.executable, "-m", "flexarm_sim.plant_node", "--ros-args", "-p", "can.port:=0", "-p", "tracker.port:=0"]
        + ["-p", override],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], res.stderr
