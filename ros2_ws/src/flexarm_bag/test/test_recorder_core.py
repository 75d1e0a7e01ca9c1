"""RecorderCore without ROS: topic selection, loss counting, report scheduling, status."""

import dataclasses

import pytest

from flexarm_bag import bag_reader as R
from flexarm_bag.recorder_core import INTERFACE_TOPICS, RecorderConfig, RecorderCore
from flexarm_node.config_params import ConfigError, from_parameters

TS = R.typestore()


def f64(x):
    return TS.serialize_cdr(TS.types["std_msgs/msg/Float64"](data=x), "std_msgs/msg/Float64")


def core_for(tmp_path, **kw) -> RecorderCore:
    core = RecorderCore()
    core.configure(RecorderConfig(output=str(tmp_path / "bag"), **kw))
    return core


def one_publisher():
    return True


def test_defaults_are_the_interface_table_and_the_shipped_values(tmp_path):
    cfg = RecorderConfig()
    assert set(cfg.topics) == set(INTERFACE_TOPICS) and "/joint_states" in cfg.topics
    assert (cfg.storage, cfg.compression, cfg.queue_size, cfg.flush_period) == ("mcap", "auto", 200000, 0.5)
    assert (cfg.qos_depth, cfg.qos_reliability, cfg.executor) == (10000, "auto", "events")
    core = core_for(tmp_path, topics=("/target_angle", "/not/in/table"))
    # table topics are registered at start with the table's type, the rest wait for the graph
    assert core.interface_topics() == [("/target_angle", "std_msgs/msg/Float64")]
    assert core.missing() == ["/target_angle", "/not/in/table"]
    core.add_topic("/target_angle", "std_msgs/msg/Float64")
    assert core.missing() == ["/not/in/table"] and core.interface_topics() == []
    assert core.status()["values"]["waiting for publishers"] == "/not/in/table"
    core.close()


def test_invalid_values_are_refused_before_a_bag_exists(tmp_path):
    with pytest.raises(ConfigError, match="storage must be one of"):
        from_parameters(RecorderConfig(), {"storage": "tape"})
    with pytest.raises(ConfigError, match="flush_period"):
        from_parameters(RecorderConfig(), {"flush_period": 100.0})
    with pytest.raises(ConfigError, match="queue_size"):
        from_parameters(RecorderConfig(), {"queue_size": 0})
    with pytest.raises(ConfigError, match="absolute"):
        RecorderCore().configure(RecorderConfig(output=str(tmp_path / "b"), topics=("joint_states",)))
    assert not (tmp_path / "b").exists()


def test_only_flush_and_periods_change_while_the_bag_is_open(tmp_path):
    core = core_for(tmp_path)
    cfg = core.config
    core.configure(dataclasses.replace(cfg, flush_period=2.0, diagnostics_period=5.0))
    assert core.config.flush_period == 2.0
    for change in ({"storage": "sqlite3"}, {"topics": ("/a",)}, {"queue_size": 5}):
        with pytest.raises(ConfigError, match="fixed while a bag is open"):
            core.configure(dataclasses.replace(core.config, **change))
    core.close()


def test_sequence_gaps_count_as_lost_only_with_one_publisher(tmp_path):
    core = core_for(tmp_path, topics=("/target_angle",))
    core.add_topic("/target_angle", "std_msgs/msg/Float64")
    # first seen at sequence number 5: 4 published before the subscription matched, not lost
    for seq in (5, 6, 7, 10, 11):  # 8 and 9 missing: 2 lost
        core.record("/target_angle", seq * 1000, f64(seq), seq, one_publisher)
    core.record("/target_angle", 20_000, f64(20.0), 20, lambda: False)  # a second publisher: no verdict
    core.record("/target_angle", 21_000, f64(21.0), None, one_publisher)  # no sequence number
    st = core.status()
    assert st["level"] == "WARN" and st["message"] == "0 dropped, 2 lost"
    assert st["values"]["lost"] == "2" and st["values"]["published before subscription"] == "4"
    assert st["values"]["/target_angle received/written/dropped/lost"].startswith("7/")
    assert core.messages_received == 7
    tot = core.close()
    assert (tot["written"], tot["lost"], tot["before_subscription"], tot["compression"]) == (7, 2, 4, "zstd")
    assert [R.deserialize(m).data for m in R.iter_bag(tmp_path / "bag")] == [5, 6, 7, 10, 11, 20, 21]


def test_reports_every_period_and_at_once_when_a_loss_count_grows(tmp_path):
    core = core_for(tmp_path, topics=("/target_angle",), diagnostics_period=1.0)
    core.add_topic("/target_angle", "std_msgs/msg/Float64")
    assert core.update(100.0).report  # the first one at once
    assert not core.update(100.5).report
    assert core.update(101.0).report and core.update(101.0).warning is None
    core.record("/target_angle", 1, f64(1.0), 1, one_publisher)
    core.record("/target_angle", 2, f64(3.0), 3, one_publisher)  # one lost
    out = core.update(101.1)
    assert out.report and out.warning == "recorder: 0 dropped, 1 lost so far"
    assert not core.update(101.2).report
    assert core.status()["level"] == "WARN"
    core.close()


def test_a_table_topic_follows_its_publishers_type_until_it_has_messages(tmp_path):
    core = core_for(tmp_path, topics=("/torque_command", "/target_angle"))
    for t, ty in core.interface_topics():
        core.add_topic(t, ty)
    assert core.check_type("/torque_command", set()) is None  # no publisher yet: not decided
    assert set(core.unchecked()) == {"/torque_command", "/target_angle"}
    new = core.check_type("/torque_command", {"geometry_msgs/msg/WrenchStamped"})
    assert new == "geometry_msgs/msg/WrenchStamped"
    core.retype("/torque_command", new)
    assert core.recorded_type("/torque_command") == new
    assert core.check_type("/torque_command", {"std_msgs/msg/Bool"}) is None  # decided once
    assert core.check_type("/target_angle", {"std_msgs/msg/Float64"}) is None  # as the table says
    assert core.unchecked() == []
    assert core.discovery_done(settled=True)
    core.record("/target_angle", 1, f64(1.0), None, one_publisher)
    with pytest.raises(R.BagError, match="already has messages"):
        core.retype("/target_angle", "std_msgs/msg/Float32")
    core.close()
    assert R.bag_topics(tmp_path / "bag")["/torque_command"] == "geometry_msgs/msg/WrenchStamped"


def test_discovery_stops_after_bounded_checks_without_every_publisher(tmp_path):
    core = core_for(tmp_path, topics=("/target_angle",))
    assert [core.discovery_done(settled=False) for _ in range(120)][-2:] == [False, True]
    core.close()


def test_an_unknown_type_is_not_recorded_and_no_longer_waited_for(tmp_path):
    core = core_for(tmp_path, topics=("/x", "/target_angle"))
    with pytest.raises(R.BagError, match="cannot record /x"):
        core.add_topic("/x", "no_pkg/msg/Nothing")
    assert core.wanted == ["/target_angle"] and core.missing() == ["/target_angle"]
    core.close()
