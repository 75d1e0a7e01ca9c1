"""The graph tools against a running sim_rig (issue 16): flexarm topic / node / param / status / view.

One `flexarm launch sim_rig` (free ports, the session's domain) serves every test of the
module; each tool runs as its own process, as a user runs it. Nothing here asserts a rate:
the machine is shared, so `hz` must report a rate, not 1 kHz.
"""

from __future__ import annotations

import asyncio
import json
import re
import struct
import subprocess
import sys
import time

import pytest
import yaml

from conftest import ProcessGroup
from flexarm_bringup.ports import free_port

# One sim_rig for the module: 45-95 s on 2 shared cores with the tools' process starts.
pytestmark = [pytest.mark.slow]

WAIT = ["--wait", "60"]


@pytest.fixture(scope="module")
def sim_rig(ros_env):
    can, trk = free_port(), free_port()
    sets = [
        f"plant.can.port={can}",
        f"plant.tracker.port={trk}",
        f"can_sensors.can.port={can}",
        f"valve_output.can.port={can}",
        f"tracker_bridge.tcp.port={trk}",
    ]
    group = ProcessGroup(ros_env)
    argv = [sys.executable, "-m", "flexarm_tools.cli", "launch", "sim_rig", "--duration", "600"]
    for s in sets:
        argv += ["--set", s]
    launch = group.start(argv, name="sim_rig")
    try:
        launch.wait_for_line(r"\[plant\s*\].*plant up", timeout=120)
        # Ready when the drivers publish: the tracker's tip deflection needs the encoder's theta.
        res = tool(ros_env, "topic", "echo", "/tip_deflection", "--once", "--timeout", "90", *WAIT)
        assert res.returncode == 0, f"sim_rig never published /tip_deflection: {res.stderr}\n{launch.tail()}"
        yield launch
    finally:
        group.stop_all()
        sys.stderr.write(f"----- sim_rig launch (exit {launch.returncode}) -----\n{launch.tail(40)}\n")


def tool(ros_env, *args, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "flexarm_tools.cli", *args],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def test_topic_and_node_list(sim_rig, ros_env):
    # No daemon caches the graph: a fresh participant on a loaded box needs seconds to learn
    # every endpoint (CI once missed /joint_states after 3 s).
    res = tool(ros_env, "topic", "list", "-t", "--spin-time", "10")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert "/joint_states [sensor_msgs/msg/JointState]" in lines
    assert "/tip_deflection [sensor_msgs/msg/JointState]" in lines
    res = tool(ros_env, "node", "list", "--spin-time", "10")
    assert res.returncode == 0, res.stderr
    assert {"/plant", "/can_sensors", "/tracker_bridge", "/valve_output"} <= set(res.stdout.split())
    assert not any(n.startswith("/_") for n in res.stdout.split())  # the tool's own node is hidden


def test_topic_echo_once_prints_yaml_fields(sim_rig, ros_env):
    res = tool(ros_env, "topic", "echo", "/tip_deflection", "--once", "--timeout", "60", *WAIT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.rstrip().endswith("---")
    msg = yaml.safe_load(res.stdout.rstrip()[:-3])
    assert list(msg) == ["header", "name", "position", "velocity", "effort"]  # .msg order
    assert msg["name"] == ["tip_deflection"] and len(msg["position"]) == 1
    assert -0.2 < msg["position"][0] < 0.0  # the gravity sag at θ = 0, about -0.117 m
    assert set(msg["header"]["stamp"]) == {"sec", "nanosec"}
    res = tool(ros_env, "topic", "echo", "/joint_states", "--once", "--field", "name", *WAIT)
    assert res.returncode == 0, res.stderr
    assert yaml.safe_load(res.stdout.rstrip()[:-3]) == ["theta"]


def test_topic_info_and_hz(sim_rig, ros_env):
    res = tool(ros_env, "topic", "info", "/joint_states", *WAIT)
    assert res.returncode == 0, res.stderr
    assert "Type: sensor_msgs/msg/JointState" in res.stdout
    assert int(re.search(r"Publisher count: (\d+)", res.stdout).group(1)) >= 1
    res = tool(ros_env, "topic", "hz", "/joint_states", "--duration", "4", *WAIT)
    assert res.returncode == 0, res.stderr
    rates = [float(x) for x in re.findall(r"average rate: ([0-9.]+)", res.stdout)]
    windows = [int(x) for x in re.findall(r"window: (\d+)", res.stdout)]
    assert rates and rates[-1] > 0 and windows[-1] > 10, res.stdout


def test_param_get_set_describe_list(sim_rig, ros_env):
    res = tool(ros_env, "param", "get", "plant", "rate_hz", *WAIT)
    assert (res.returncode, res.stdout.strip()) == (0, "Double value is: 1000.0"), res.stderr
    # An integer for a DOUBLE parameter: converted (ros2cli would send an INTEGER and be refused).
    res = tool(ros_env, "param", "set", "/plant", "noise.force", "6", *WAIT)
    assert res.returncode == 0 and "Set parameter successful" in res.stdout, res.stderr
    res = tool(ros_env, "param", "get", "plant", "noise.force", "--hide-type", *WAIT)
    assert res.stdout.strip() == "6.0"
    res = tool(ros_env, "param", "set", "plant", "rate_hz", "500", *WAIT)
    assert res.returncode == 1 and "read-only" in res.stderr
    res = tool(ros_env, "param", "describe", "plant", "rate_hz", *WAIT)
    assert "Type: double" in res.stdout and "Read only: true" in res.stdout, res.stdout
    res = tool(ros_env, "param", "list", "valve_output", "--param-type", *WAIT)
    assert res.returncode == 0 and "  mode (type: string)" in res.stdout.splitlines(), res.stdout


def test_status_shows_each_nodes_latest_diagnostics(sim_rig, ros_env):
    # 6 s: a 1 Hz publisher matched late by the new subscription (a loaded CI machine) still shows.
    res = tool(ros_env, "status", "--duration", "6", "-v", *WAIT)
    assert res.returncode in (0, 3), res.stderr  # 3: a driver reports ERROR on a loaded machine
    for name in ("flexarm_sim: plant", "flexarm_driver: can_sensors", "flexarm_driver: valve_output"):
        assert name in res.stdout, res.stdout
    assert re.search(r"^summary: ", res.stdout, re.M)


def test_lifecycle_nodes_driven_by_the_launcher_and_by_hand(sim_rig, ros_env):
    # The launcher brought each driver to active (flexarm_bringup.launcher, graph key lifecycle).
    for n in ("can_sensors", "tracker_bridge", "valve_output"):
        assert re.search(rf"node '{n}' configured and active \(lifecycle\)", "\n".join(sim_rig.lines)), n
    res = tool(ros_env, "lifecycle", "nodes", "--spin-time", "10")
    assert res.returncode == 0, res.stderr
    assert {"/can_sensors", "/tracker_bridge", "/valve_output"} <= set(res.stdout.split()), res.stdout
    assert "/plant" not in res.stdout.split()  # the simulator is not a managed node
    res = tool(ros_env, "lifecycle", "get", "tracker_bridge", *WAIT)
    assert res.returncode == 0 and res.stdout.strip() == "active [3]", (res.stdout, res.stderr)
    # By hand: the tracker bridge deactivated stops publishing (echo times out), then resumes.
    res = tool(ros_env, "lifecycle", "set", "tracker_bridge", "deactivate", *WAIT)
    assert res.returncode == 0, res.stderr
    assert tool(ros_env, "lifecycle", "get", "tracker_bridge", *WAIT).stdout.strip() == "inactive [2]"
    time.sleep(1.0)  # what was in flight at the transition
    res = tool(ros_env, "topic", "echo", "/tip_deflection", "--once", "--timeout", "4", *WAIT)
    assert res.returncode == 1, "inactive, yet /tip_deflection was published"
    res = tool(ros_env, "lifecycle", "set", "tracker_bridge", "activate", *WAIT)
    assert res.returncode == 0, res.stderr
    res = tool(ros_env, "topic", "echo", "/tip_deflection", "--once", "--timeout", "60", *WAIT)
    assert res.returncode == 0, res.stderr
    # A transition the state does not have: refused with exit 1, the node lives on.
    res = tool(ros_env, "lifecycle", "set", "tracker_bridge", "configure", *WAIT)
    assert res.returncode == 1 and "refused" in res.stderr, (res.stdout, res.stderr)
    assert tool(ros_env, "lifecycle", "get", "tracker_bridge", *WAIT).stdout.strip() == "active [3]"


async def _foxglove_client(port: int, want: set[str], n_each: int, timeout: float) -> dict:
    import websockets

    got: dict[str, list] = {t: [] for t in want}
    channels: dict[int, dict] = {}
    sub_topic: dict[int, str] = {}
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]
    ) as ws:
        end = time.monotonic() + timeout
        next_id = 1
        while time.monotonic() < end and any(len(v) < n_each for v in got.values()):
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in want:
                            subs.append({"id": next_id, "channelId": ch["id"]})
                            sub_topic[next_id] = ch["topic"]
                            next_id += 1
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == 0x01:  # MessageData: op, u32 subscription, u64 log time, payload
                sid, _ = struct.unpack_from("<IQ", frame, 1)
                topic = sub_topic.get(sid)
                if topic is not None:
                    got[topic].append(bytes(frame[13:]))
    return {"channels": {c["topic"]: c for c in channels.values()}, "messages": got}


def test_view_streams_topics_with_ros2msg_schemas(sim_rig, ros_env, processes):
    view = processes.start([sys.executable, "-m", "flexarm_tools.cli", "view", "--port", "0"], name="view")
    port = int(view.wait_for_line(r"serving ws://127\.0\.0\.1:(\d+)", timeout=60).group(1))
    view.wait_for_line(r"channel /tip_deflection", timeout=60)
    out = asyncio.run(
        _foxglove_client(
            port, {"/joint_states", "/tip_deflection", "/flexarm/dynamic_tip_deflection", "/flexarm/arm"}, 5, timeout=90
        )
    )
    assert out["channels"]["/flexarm/arm"]["schemaName"] == "foxglove.SceneUpdate"
    ch = out["channels"]["/joint_states"]
    assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", "sensor_msgs/msg/JointState", "ros2msg")
    assert "MSG: std_msgs/Header" in ch["schema"] and "float64[] position" in ch["schema"]
    msgs = out["messages"]
    assert all(len(v) >= 5 for v in msgs.values()), {k: len(v) for k, v in msgs.items()}
    from rosbags.typesys import Stores, get_typestore

    js = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(msgs["/joint_states"][0], "sensor_msgs/msg/JointState")
    assert list(js.name) == ["theta"] and len(js.position) == 1
    derived = [json.loads(m) for m in msgs["/flexarm/dynamic_tip_deflection"]]
    for d in derived:
        assert d["tip_deflection"] < -0.05  # raw ω(L): the sag, about -0.117 m at θ = 0
        assert abs(d["dynamic"]) < 0.01  # at rest in the equilibrium: no vibration
        assert d["dynamic"] == pytest.approx(d["tip_deflection"] - d["static"])
    view.stop(sigint_grace=30.0)  # closing the server and the node takes seconds on a loaded box
    assert "messages sent" in view.output()
