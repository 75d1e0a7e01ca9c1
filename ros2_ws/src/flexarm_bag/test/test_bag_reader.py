"""bag_reader: metadata of clean and crash-cut bags, and the fast decoders against rosbags'."""

import math
import shutil

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_bag import bag_reader as R
from flexarm_bag.bag_writer import BagRecorder

TS = R.typestore()
T = TS.types


def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def joint_state_cdr(ns, names, pos, vel, eff, frame="base_link"):
    m = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame),
        name=list(names),
        position=np.asarray(pos, dtype=float),
        velocity=np.asarray(vel, dtype=float),
        effort=np.asarray(eff, dtype=float),
    )
    return TS.serialize_cdr(m, "sensor_msgs/msg/JointState")


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=80, deadline=None)
@given(
    ns=st.integers(min_value=0, max_value=2**31 * 10**9 - 1),
    names=st.lists(st.text(max_size=7), max_size=3),
    frame=st.text(max_size=9),
    pos=st.lists(floats, max_size=3),
    vel=st.lists(floats, max_size=2),
    eff=st.lists(floats, max_size=2),
)
def test_fast_joint_state_is_what_rosbags_decodes(ns, names, frame, pos, vel, eff):
    cdr = joint_state_cdr(ns, names, pos, vel, eff, frame)
    st_ns, values = R.decode_fast("sensor_msgs/msg/JointState", cdr)
    assert st_ns == ns and R.header_stamp_ns(cdr) == ns
    np.testing.assert_array_equal(np.asarray(values), np.asarray([*pos, *vel, *eff], dtype=float))


def test_fast_point_stamped_float64_and_clock():
    ps = T["geometry_msgs/msg/PointStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp(1_500_000_007), frame_id="tracker"),
        point=T["geometry_msgs/msg/Point"](x=0.1, y=-2.0, z=math.inf),
    )
    cdr = TS.serialize_cdr(ps, "geometry_msgs/msg/PointStamped")
    assert R.decode_fast("geometry_msgs/msg/PointStamped", cdr) == (1_500_000_007, (0.1, -2.0, math.inf))
    f = TS.serialize_cdr(T["std_msgs/msg/Float64"](data=0.785), "std_msgs/msg/Float64")
    assert R.decode_fast("std_msgs/msg/Float64", f) == (None, (0.785,))
    clock = TS.serialize_cdr(T["rosgraph_msgs/msg/Clock"](clock=stamp(42_000_000_123)), "rosgraph_msgs/msg/Clock")
    assert R.header_stamp_ns(clock) == 42_000_000_123


def _bag(path):
    rec = BagRecorder(path, flush_period=0.01)
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    rec.add_topic("/target_angle", "std_msgs/msg/Float64")
    for i in range(50):
        rec.put("/joint_states", 1000 + i, joint_state_cdr(i, ["theta"], [i], [0], [0]))
    rec.put("/target_angle", 5000, TS.serialize_cdr(T["std_msgs/msg/Float64"](data=1.0), "std_msgs/msg/Float64"))
    rec.close()


def test_bag_info_of_a_clean_and_a_crash_cut_bag(tmp_path):
    bag = tmp_path / "bag"
    _bag(bag)
    info = R.bag_info(bag)
    assert info.complete and info.message_count == 51 and info.start_ns == 1000
    assert {t: (i.msgtype, i.count) for t, i in info.topics.items()} == {
        "/joint_states": ("sensor_msgs/msg/JointState", 50),
        "/target_angle": ("std_msgs/msg/Float64", 1),
    }
    assert R.bag_start_ns(bag) == 1000
    # the same data without metadata.yaml: read by scanning, no QoS
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    (cut / "metadata.yaml").unlink()
    cinfo = R.bag_info(cut)
    assert not cinfo.complete and cinfo.message_count == 51 and cinfo.start_ns == 1000
    assert R.bag_topics(cut) == R.bag_topics(bag) and R.bag_qos(cut) == {}
