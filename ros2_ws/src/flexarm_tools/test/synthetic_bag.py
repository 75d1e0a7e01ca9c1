"""Messages of the synthetic bags that the analyze tests write with rosbags directly
(test_analyze, test_tip_rate): written once, so both bags carry what the nodes publish."""

import numpy as np

from flexarm_bag import bag_reader as R

TS = R.typestore()


def stamp(ns):
    """builtin_interfaces/Time of ``ns`` nanoseconds."""
    sec, nsec = divmod(int(ns), 10**9)
    return TS.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def header(ns, frame_id=""):
    return TS.types["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame_id)


def joint_state(hdr, names, position=(), velocity=(), effort=()):
    """A sensor_msgs/JointState of ``names``; a field left empty is one its publisher does not fill."""
    return TS.types["sensor_msgs/msg/JointState"](
        header=hdr, name=list(names), position=np.array(position), velocity=np.array(velocity), effort=np.array(effort)
    )


def write_message(writer, connection, ns, msg):
    """``msg`` into the bag at receive time ``ns``, CDR as rosbag2 stores it."""
    writer.write(connection, ns, TS.serialize_cdr(msg, msg.__msgtype__))
