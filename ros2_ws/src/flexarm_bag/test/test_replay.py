"""Replay: the Player core's timing/filter/offset/loop, and the node feeding a
real subscriber over DDS the recorded sequence (and /clock)."""

import signal
import threading
import time

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from test_recorder_helpers import PREFIX, apply_ros_env_here, replay_argv, start, stop, wait_for_text

from flexarm_bag import bag_reader as R
from flexarm_bag.replay import Player

TS = R.typestore()
T0 = 1_700_000_000_000_000_000  # bag start [ns]
DT = 5_000_000  # 5 ms between /joint_states messages
N = 200


def make_bag(path, storage="mcap"):
    """/joint_states position=i at T0 + i·DT; /target_angle at 0, 0.5 s; written by rosbags."""
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    w.open()
    cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
    ct = w.add_connection("/target_angle", "std_msgs/msg/Float64", typestore=TS)
    JS, H, T = (
        TS.types[n] for n in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    for i in range(N):
        ts = T0 + i * DT
        if i in (0, 100):
            w.write(ct, ts, TS.serialize_cdr(TS.types["std_msgs/msg/Float64"](data=i / 100.0), "std_msgs/msg/Float64"))
        sec, ns = divmod(ts, 1_000_000_000)
        m = JS(
            header=H(stamp=T(sec=sec, nanosec=ns), frame_id=""),
            name=["theta"],
            position=np.array([float(i)]),
            velocity=np.array([]),
            effort=np.array([]),
        )
        w.write(cj, ts, TS.serialize_cdr(m, "sensor_msgs/msg/JointState"))
    w.close()
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return make_bag(tmp_path_factory.mktemp("replay") / "bag")


def test_player_timing_and_order(bag):
    got = []
    st = Player(bag, lambda m: got.append((time.monotonic(), m)), rate=2.0).run()
    assert st.published == N + 2
    assert [m.timestamp for _, m in got] == sorted(m.timestamp for _, m in got)
    js = [(t, m) for t, m in got if m.topic == "/joint_states"]
    assert [int(R.deserialize(m).position[0]) for _, m in js] == list(range(N))
    # at rate 2 the 0.995 s of bag take ~0.4975 s; deadlines are absolute: no drift
    span = js[-1][0] - js[0][0]
    assert span == pytest.approx((N - 1) * DT * 1e-9 / 2.0, abs=0.1)


def test_player_filter_offset_clock_loop(bag):
    got, clock = [], []
    Player(
        bag, got.append, clock=clock.append, topics=["/joint_states"], start_offset=0.5, rate=4.0, clock_period=0.1
    ).run()
    assert all(m.topic == "/joint_states" for m in got)
    assert [int(R.deserialize(m).position[0]) for m in got] == list(range(100, N))
    # /clock: bag time from the offset on, every 0.1 s of bag time, before the messages it covers
    assert clock[0] == T0 + 500_000_000
    assert np.allclose(np.diff(clock), 100_000_000)
    assert clock[-1] <= got[-1].timestamp
    # loop: stop after a while; more than one pass, each pass in order
    stop_ev = threading.Event()
    looped = []
    p = Player(bag, looped.append, loop=True, rate=20.0, topics=["/target_angle"], stop_event=stop_ev)
    th = threading.Thread(target=p.run)
    th.start()
    time.sleep(0.4)
    stop_ev.set()
    th.join(5)
    assert not th.is_alive() and p.stats.loops >= 2
    vals = [R.deserialize(m).data for m in looped]
    assert vals[:4] == [0.0, 1.0, 0.0, 1.0]


def test_player_rejects_bad_arguments(bag, tmp_path):
    with pytest.raises(ValueError):
        Player(bag, print, rate=0.0)
    with pytest.raises(ValueError):
        Player(bag, print, start_offset=-1.0)
    with pytest.raises(R.BagError, match="no messages"):
        Player(bag, print, start_offset=100.0).run()
    with pytest.raises(R.BagError):
        Player(tmp_path / "nope", print)


def _collect(node_name, topics_types, until, timeout=40.0):
    """Subscribe in this process (own rclpy context) until ``until(received)``."""
    apply_ros_env_here()
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from flexarm_bag.recorder_node import message_class

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    received = {t: [] for t in topics_types}
    try:
        node = rclpy.create_node(node_name, context=ctx)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for t, ty in topics_types.items():
            node.create_subscription(
                message_class(ty), t, lambda m, t=t: received[t].append((time.monotonic(), m)), qos
            )
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        yield_ = {"node": node, "executor": ex, "received": received}
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end and not until(received, yield_):
            ex.spin_once(timeout_sec=0.02)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return received


def test_replay_node_feeds_subscriber_the_same_sequence(bag, tmp_path):
    log = tmp_path / "replay.log"
    proc = None

    def until(rx, h):
        nonlocal proc
        if proc is None:  # start once our subscriptions exist
            proc = start(
                replay_argv(
                    bag,
                    "wait_for_subscribers:=1",
                    "clock:=true",
                    "clock_period:=0.05",
                    remap=("/joint_states", "/target_angle", "/clock"),
                ),
                log,
            )
        return proc.poll() is not None and len(rx[f"{PREFIX}/joint_states"]) >= N

    try:
        rx = _collect(
            "replay_probe",
            {
                f"{PREFIX}/joint_states": "sensor_msgs/msg/JointState",
                f"{PREFIX}/target_angle": "std_msgs/msg/Float64",
                f"{PREFIX}/clock": "rosgraph_msgs/msg/Clock",
            },
            until,
        )
        rx = {k[len(PREFIX) :]: v for k, v in rx.items()}
    finally:
        rc = stop(proc) if proc else None
    out = log.read_text()
    assert rc == 0, out
    assert "replay done: 202 messages" in out
    js = rx["/joint_states"]
    assert [int(m.position[0]) for _, m in js] == list(range(N))
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in js[:2]] == [
        divmod(T0, 10**9),
        divmod(T0 + DT, 10**9),
    ]
    assert [m.data for _, m in rx["/target_angle"]] == [0.0, 1.0]
    # Recorded timing at 1x: 0.995 s from first to last. Arrival times also carry
    # the subscriber's own delays (this test process may lag on busy cores), so
    # only a loose bound here; the Player test checks the timing itself.
    span = js[-1][0] - js[0][0]
    assert 0.45 < span < 2.5
    clk = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in rx["/clock"]]
    assert clk[0] == T0 and np.all(np.diff(clk) == 50_000_000) and len(clk) >= 19


def test_replay_node_refuses_bad_parameters(bag, tmp_path):
    for params, msg in ((["rate:=-1.0"], "rate must be"), (["topics:=[/nope]"], "topics not in bag")):
        proc = start(replay_argv(bag, *params), tmp_path / "bad.log")
        assert proc.wait(60) == 2
        assert msg in (tmp_path / "bad.log").read_text()


def test_replay_node_loop_stops_on_sigterm(bag, tmp_path):
    log = tmp_path / "loop.log"
    proc = start(replay_argv(bag, "loop:=true", "rate:=10.0"), log)
    try:
        assert wait_for_text(log, "playing", 30, proc)
        time.sleep(1.0)
        assert proc.poll() is None  # still looping
    finally:
        rc = stop(proc, signal.SIGTERM)
    assert rc == 0, log.read_text()
    assert "replay done" in log.read_text()
