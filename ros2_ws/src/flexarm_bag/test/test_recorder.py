"""Recorder: core round trip, crash-cut bags, and the real node over DDS."""

import re
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader
from test_recorder_helpers import PREFIX, publisher_argv, recorder_argv, start, stop, wait_for_text

from flexarm_bag import bag_reader as R
from flexarm_bag import bag_writer as W
from flexarm_tools.bag_cli import bag_main

TS = R.typestore()


def joint_state(i):
    JS, H, T = (
        TS.types[n] for n in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    m = JS(
        header=H(stamp=T(sec=i // 1000, nanosec=(i % 1000) * 1_000_000), frame_id="base_link"),
        name=["theta"],
        position=np.array([i * 1e-3]),
        velocity=np.array([0.5]),
        effort=np.array([-3.0]),
    )
    return TS.serialize_cdr(m, "sensor_msgs/msg/JointState")


def f64(x):
    return TS.serialize_cdr(TS.types["std_msgs/msg/Float64"](data=x), "std_msgs/msg/Float64")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_core_round_trip_every_message_in_order(tmp_path, storage):
    bag = tmp_path / "bag"
    rec = W.BagRecorder(bag, storage=storage, flush_period=0.05)
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    rec.add_topic("/target_angle", "std_msgs/msg/Float64")
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")  # idempotent
    with pytest.raises(R.BagError):
        rec.add_topic("/joint_states", "std_msgs/msg/Float64")
    sent = []
    for i in range(2500):
        ts = 10_000 + i * 1_000_000
        rec.put("/joint_states", ts, joint_state(i))
        sent.append(("/joint_states", ts))
        if i % 500 == 0:
            rec.put("/target_angle", ts, f64(i / 1000))
            sent.append(("/target_angle", ts))
    rec.close()
    assert rec.totals() == {"received": len(sent), "written": len(sent), "dropped": 0, "queued": 0}
    # read with rosbags' own reader (what ros2 bag would see) and with iter_bag
    with Reader(bag) as r:
        assert r.message_count == len(sent)
    got = list(R.iter_bag(bag))
    assert [(m.topic, m.timestamp) for m in got] == sent
    js = [R.deserialize(m) for m in got if m.topic == "/joint_states"]
    assert [round(m.position[0] * 1000) for m in js] == list(range(2500))
    assert js[1234].header.stamp.sec == 1 and js[1234].header.stamp.nanosec == 234_000_000
    assert R.bag_topics(bag) == {"/joint_states": "sensor_msgs/msg/JointState", "/target_angle": "std_msgs/msg/Float64"}


@pytest.mark.parametrize(
    "storage, compression, chunks",
    [("mcap", None, "zstd"), ("mcap", "zstd", "zstd"), ("mcap", "none", ""), ("sqlite3", None, None)],
)
def test_compression_and_qos_in_the_bag(tmp_path, storage, compression, chunks):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    bag = tmp_path / "bag"
    rec = W.BagRecorder(bag, storage=storage, flush_period=0.05, compression=compression)
    latched = Qos(
        QosHistory.KEEP_LAST,
        1,
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL,
        QosTime(9223372036, 854775807),
        QosTime(9223372036, 854775807),
        QosLiveliness.AUTOMATIC,
        QosTime(9223372036, 854775807),
        False,
    )
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    rec.add_topic("/e_stop", "std_msgs/msg/Bool")
    rec.add_topic("/target_angle", "std_msgs/msg/Float64")  # no message: still in the bag
    rec.set_qos("/e_stop", [latched])
    for i in range(3000):
        rec.put("/joint_states", i * 1_000_000, joint_state(i))
    rec.put("/e_stop", 5, TS.serialize_cdr(TS.types["std_msgs/msg/Bool"](data=True), "std_msgs/msg/Bool"))
    rec.close()
    if chunks is None:
        assert R.bag_compression(bag) == {}
    else:
        assert set(R.bag_compression(bag)) == {chunks}
    with Reader(bag) as r:  # rosbags' reader (ros2 bag's format) decodes the chunks
        assert r.message_count == 3001
        assert {c.topic: c.msgcount for c in r.connections} == {"/joint_states": 3000, "/e_stop": 1, "/target_angle": 0}
    assert [round(R.deserialize(m).position[0] * 1000) for m in R.iter_bag(bag, ["/joint_states"])] == list(range(3000))
    qos = R.bag_qos(bag)
    assert qos["/e_stop"] == [latched] and qos["/joint_states"] == []
    meta = (bag / "metadata.yaml").read_text()
    assert "transient_local" in meta and "offered_qos_profiles" in meta


def test_compressed_bag_is_smaller_and_bad_options_refused(tmp_path):
    sizes = {}
    for comp in ("zstd", "none"):
        bag = tmp_path / comp
        rec = W.BagRecorder(bag, flush_period=0.05, compression=comp)
        rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for i in range(5000):
            rec.put("/joint_states", i * 1_000_000, joint_state(i))
        rec.close()
        sizes[comp] = sum(f.stat().st_size for f in bag.glob("*.mcap"))
    assert sizes["zstd"] < 0.5 * sizes["none"], sizes
    with pytest.raises(ValueError, match="sqlite3"):
        W.BagRecorder(tmp_path / "s", storage="sqlite3", compression="zstd")
    with pytest.raises(ValueError, match="compression"):
        W.BagRecorder(tmp_path / "s", compression="lz4")


def test_refuses_existing_bag_bad_storage_and_unknown_type(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(R.BagError, match="already exists"):
        W.BagRecorder(tmp_path / "exists")
    with pytest.raises(ValueError):
        W.BagRecorder(tmp_path / "b1", storage="rosbag1")
    rec = W.BagRecorder(tmp_path / "b2")
    with pytest.raises(R.BagError, match="cannot record"):
        rec.add_topic("/x", "no_pkg/msg/Nothing")
    with pytest.raises(R.BagError, match="not registered"):
        rec.put("/y", 0, b"")
    rec.close()


def test_full_queue_counts_drops(tmp_path):
    rec = W.BagRecorder(tmp_path / "b", queue_size=1, flush_period=10.0)
    rec.add_topic("/target_angle", "std_msgs/msg/Float64")
    results = [rec.put("/target_angle", i, f64(float(i))) for i in range(20000)]
    rec.close()
    s = rec.stats["/target_angle"]
    assert s.dropped == results.count(False) > 0
    assert s.written + s.dropped == s.received == 20000
    assert len(list(R.iter_bag(tmp_path / "b"))) == s.written


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_unclosed_bag_readable_and_recoverable(tmp_path, storage, capsys):
    """What a crash leaves: the files as they are on disk mid-recording."""
    bag = tmp_path / "live"
    rec = W.BagRecorder(bag, storage=storage, flush_period=0.05)
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range(1500):
        rec.put("/joint_states", i * 1_000_000, joint_state(i))
    import time

    time.sleep(0.4)  # > flush_period: all flushed
    crash = tmp_path / "crash"
    shutil.copytree(bag, crash)  # a snapshot of the disk before close()
    rec.close()
    assert not R.bag_is_complete(crash)
    data = next(crash.iterdir())
    if storage == "mcap":  # cut the file mid-record too, as a kill mid-write would
        with open(data, "ab") as f:
            f.write(b"\x06\xff\xff\x00\x00\x00\x00\x00\x00partial")
    got = [R.deserialize(m).position[0] for m in R.iter_bag(crash)]
    assert np.allclose(got, np.arange(1500) * 1e-3)
    assert bag_main(["info", str(crash)]) == 0
    assert "crash-cut" in capsys.readouterr().out
    if storage == "mcap":  # the crash-cut chunks were zstd: the scanner decoded them
        assert set(R.bag_compression(crash)) == {"zstd"}
    info = W.recover_bag(crash)
    assert info["messages"] == 1500 and R.bag_is_complete(crash)
    if storage == "mcap":
        assert set(R.bag_compression(crash)) == {"zstd"}
    with Reader(crash) as r:
        assert r.message_count == 1500
    assert (tmp_path / "crash.crashed").is_dir()
    with pytest.raises(R.BagError, match="nothing to recover"):
        W.recover_bag(crash)
    assert bag_main(["recover", str(crash)]) == 2


@settings(max_examples=60, deadline=None)
@given(cut=st.integers(min_value=0, max_value=10_000), junk=st.binary(max_size=64))
def test_mcap_scanner_never_crashes_on_truncation(tmp_path_factory, cut, junk):
    """Property: any prefix of a valid mcap (plus junk) reads as a prefix of its
    messages or fails with BagError, never another exception."""
    base = tmp_path_factory.getbasetemp() / "scan_src"
    if not base.exists():
        rec = W.BagRecorder(base, flush_period=0.01)
        rec.add_topic("/target_angle", "std_msgs/msg/Float64")
        for i in range(300):
            rec.put("/target_angle", i, f64(float(i)))
            if i % 50 == 0:
                import time

                time.sleep(0.03)  # several chunks
        rec.close()
    raw = (base / "scan_src.mcap").read_bytes()
    d = tmp_path_factory.mktemp("cut")
    (d / "x.mcap").write_bytes(raw[:cut] + junk)
    try:
        vals = [R.deserialize(m).data for m in R.iter_bag(d)]
    except R.BagError:
        return
    assert vals == [float(i) for i in range(len(vals))]


def test_node_refuses_invalid_parameters(tmp_path):
    p = subprocess.run(
        recorder_argv(tmp_path / "b", "storage:=tape"),
        capture_output=True,
        text=True,
        timeout=60,
        env=__import__("test_recorder_helpers").ros_env(),
    )
    assert p.returncode == 2 and "storage must be one of" in p.stderr
    assert not (tmp_path / "b").exists()


def _run_graph(tmp_path, bag, n, rate, params=(), stop_sig=signal.SIGINT):
    # PREFIX-ed topics are outside the interface table: types come from discovery
    rec = start(
        recorder_argv(bag, f"topics:=[{PREFIX}/joint_states,{PREFIX}/torque_command]", *params), tmp_path / "rec.log"
    )
    try:
        assert wait_for_text(tmp_path / "rec.log", "recording", 30, rec), (tmp_path / "rec.log").read_text()
        pub = subprocess.run(
            publisher_argv(n, rate),
            capture_output=True,
            text=True,
            timeout=90,
            env=__import__("test_recorder_helpers").ros_env(),
        )
        assert pub.returncode == 0, pub.stderr
    finally:
        rc = stop(rec, stop_sig)
    return rc, (tmp_path / "rec.log").read_text()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_node_records_1khz_every_message_or_counts_it(tmp_path, sig):
    """Every message sent arrives in the bag, in order, with its stamps, and
    anything DDS did not deliver (only under heavy CPU contention) is counted
    exactly: written + lost == sent, never a silent loss."""
    bag = tmp_path / "bag"
    n = 2000  # 2 s at 1 kHz on two topics
    rc, log = _run_graph(tmp_path, bag, n, 1000.0, stop_sig=sig)
    m = re.search(r"closed .*: (\d+) written, (\d+) dropped, (\d+) lost", log)
    assert m, log
    written, dropped, lost = map(int, m.groups())
    assert dropped == 0 and written + lost == 2 * n, log
    assert rc == (0 if lost == 0 else 3), log
    assert R.bag_is_complete(bag)
    msgs = list(R.iter_bag(bag))
    assert len(msgs) == written
    assert {x.topic for x in msgs} == {f"{PREFIX}/joint_states", f"{PREFIX}/torque_command"}
    js = [R.deserialize(x) for x in msgs if x.topic.endswith("/joint_states")]
    tq = [int(R.deserialize(x).effort[0]) for x in msgs if x.topic.endswith("/torque_command")]
    seq = [int(x.position[0]) for x in js]
    for s in (seq, tq):  # strictly increasing: in order, no duplicates
        assert s and all(b > a for a, b in zip(s, s[1:])) and s[-1] < n
    if lost == 0:
        assert seq == list(range(n)) and tq == list(range(n))
    # zstd chunks by default, and the publisher's offered QoS in the metadata (reliable, volatile)
    assert set(R.bag_compression(bag)) == {"zstd"}
    qos = R.bag_qos(bag)[f"{PREFIX}/joint_states"]
    assert qos and qos[0].reliability.name == "RELIABLE" and qos[0].durability.name == "VOLATILE"
    # header stamps survive: message i carries i ms
    assert all(x.header.stamp.sec * 1000 + x.header.stamp.nanosec // 1_000_000 == i for x, i in zip(js, seq))
    ts = np.array([x.timestamp for x in msgs if x.topic.endswith("/joint_states")]) * 1e-9
    assert np.all(np.diff(ts) >= 0)
    assert ts[-1] - ts[0] >= 0.8 * (seq[-1] - seq[0]) / 1000.0  # ≥ recorded 1 kHz spacing


def test_node_sigkill_leaves_readable_bag(tmp_path):
    bag = tmp_path / "bag"
    # interface-table names (types known up front), remapped to our PREFIX
    rec = start(
        recorder_argv(
            bag,
            "topics:=[/joint_states,/torque_command]",
            "flush_period:=0.1",
            "storage:=mcap",
            remap=("/joint_states", "/torque_command"),
        ),
        tmp_path / "rec.log",
    )
    try:
        assert wait_for_text(tmp_path / "rec.log", "recording", 30, rec)
        pub = start(publisher_argv(100000, 1000.0), tmp_path / "pub.log")
        assert wait_for_text(tmp_path / "pub.log", "publishing", 30, pub)
        import time

        time.sleep(1.5)
        stop(rec, signal.SIGKILL)  # mid-stream
        stop(pub)
    finally:
        stop(rec)
    assert not R.bag_is_complete(bag)
    vals = [int(R.deserialize(m).position[0]) for m in R.iter_bag(bag, ["/joint_states"])]
    # everything up to the last flush, in order, without gaps
    assert len(vals) > 500 and vals == list(range(vals[0], vals[0] + len(vals)))
    assert W.recover_bag(bag)["messages"] >= len(vals)
    with Reader(bag) as r:
        assert r.message_count >= len(vals)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))


RETYPED_PUBLISHER = r"""
import sys, time, rclpy
from geometry_msgs.msg import WrenchStamped
rclpy.init()
n = rclpy.create_node('retyped_publisher')
p = n.create_publisher(WrenchStamped, sys.argv[1], 10)
deadline = time.monotonic() + 30
while p.get_subscription_count() == 0 and time.monotonic() < deadline:
    rclpy.spin_once(n, timeout_sec=0.05)
print('publishing', flush=True)
for i in range(200):
    m = WrenchStamped()
    m.wrench.torque.z = float(i)
    p.publish(m)
    time.sleep(0.01)
time.sleep(1.0)
"""


def test_node_follows_the_graphs_type_of_an_interface_topic(tmp_path):
    """/torque_command in the interface table is sensor_msgs/JointState; a graph where it is
    another type (a wrench) is recorded with the graph's type, not silently missed."""
    bag = tmp_path / "bag"
    rec = start(
        recorder_argv(bag, "topics:=[/torque_command]", "discovery_period:=0.1", remap=("/torque_command",)),
        tmp_path / "rec.log",
    )
    try:
        assert wait_for_text(tmp_path / "rec.log", "recording", 30, rec)
        pub = subprocess.run(
            [sys.executable, "-c", RETYPED_PUBLISHER, f"{PREFIX}/torque_command"],
            env=__import__("test_recorder_helpers").ros_env(),
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert pub.returncode == 0, pub.stderr
    finally:
        stop(rec)
    log = (tmp_path / "rec.log").read_text()
    assert "recording it as geometry_msgs/msg/WrenchStamped" in log, log
    assert R.bag_topics(bag) == {"/torque_command": "geometry_msgs/msg/WrenchStamped"}  # as remapped from
    vals = [R.deserialize(m).wrench.torque.z for m in R.iter_bag(bag)]
    assert vals and vals == [float(i) for i in range(int(vals[0]), int(vals[0]) + len(vals))]
