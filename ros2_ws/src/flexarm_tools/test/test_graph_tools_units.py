"""Graph tools without a graph: YAML printing, rate statistics, names, argument parsing,
status table, the Foxglove schemas and layout (the live tests are tests/test_graph_tools.py)."""

from __future__ import annotations

import json
from collections import OrderedDict

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexarm_tools import cli, rostools, view
from flexarm_tools import introspection as ins


def test_message_yaml_is_ros2cli_block_yaml_in_msg_order():
    m = JointState(name=["theta"], position=[0.5], velocity=[-1.25], effort=[])
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 12, 34, "base_link"
    text = ins.message_to_yaml(m)
    assert text == (
        "header:\n  stamp:\n    sec: 12\n    nanosec: 34\n  frame_id: base_link\n"
        "name:\n- theta\nposition:\n- 0.5\nvelocity:\n- -1.25\neffort: []\n"
    )
    assert list(yaml.safe_load(text)) == ["header", "name", "position", "velocity", "effort"]
    assert ins.message_to_yaml(Float64(data=2.0)) == "data: 2.0\n"
    assert ins.message_to_yaml(Bool(data=True)) == "data: true\n"


def test_nested_sequences_truncation_and_no_arr():
    traj = JointTrajectory(
        joint_names=["theta"], points=[JointTrajectoryPoint(positions=[float(i) for i in range(200)])]
    )
    d = yaml.safe_load(ins.message_to_yaml(traj))
    pos = d["points"][0]["positions"]
    assert len(pos) == ins.DEFAULT_TRUNCATE_LENGTH + 1 and pos[-1] == "..."
    full = yaml.safe_load(ins.message_to_yaml(traj, truncate_length=None))
    assert len(full["points"][0]["positions"]) == 200
    short = yaml.safe_load(ins.message_to_yaml(traj, no_arr=True))
    assert short["joint_names"] == "<sequence type: string, length: 1>"
    assert short["points"] == "<sequence type: trajectory_msgs/msg/JointTrajectoryPoint, length: 1>"
    od = ins.message_to_ordereddict(PointStamped())
    assert isinstance(od, OrderedDict) and list(od) == ["header", "point"]


def test_field_selection():
    m = JointState(name=["theta"], position=[0.25])
    assert ins.select_field(m, "position") is m.position
    assert yaml.safe_load(ins.field_to_text(ins.select_field(m, "position"))) == [0.25]
    assert yaml.safe_load(ins.field_to_text(ins.select_field(m, "header.stamp"))) == {"sec": 0, "nanosec": 0}
    with pytest.raises(AttributeError, match="no 'nope'"):
        ins.select_field(m, "header.nope")


def test_get_message_from_graph_type_names():
    assert ins.get_message("sensor_msgs/msg/JointState") is JointState
    assert ins.get_message("std_msgs/Float64") is Float64
    for bad in ("nonexistent_pkg/msg/X", "sensor_msgs/msg/NoSuch", "not a type", "a/b/c/d"):
        with pytest.raises(ins.TypeNotFound):
            ins.get_message(bad)


def test_rate_window_matches_ros2_topic_hz_statistics():
    w = ins.RateWindow(window=3)
    assert w.stats() is None
    for t in (0, 1_000_000, 2_000_000, 4_000_000, 5_000_000):  # intervals 1, 1, 2, 1 ms
        w.add(t)
    st = w.stats()
    assert st.window == 3  # the last three intervals: 1, 2, 1 ms
    assert st.rate == pytest.approx(1e9 / (4e6 / 3))
    assert (st.min_delta, st.max_delta) == pytest.approx((1e-3, 2e-3))
    assert st.line().startswith("average rate: 750.000\n\tmin: 0.001s max: 0.002s std dev: 0.00047s window: 3")
    w.add(1_000)  # time went back (sim clock reset): the window restarts
    assert w.stats() is None
    with pytest.raises(ValueError):
        ins.RateWindow(0)


def test_names_and_hidden():
    assert ins.absolute_name("plant") == "/plant" and ins.absolute_name("/plant") == "/plant"
    assert ins.node_full_name("plant", "/") == "/plant" and ins.node_full_name("x", "/ns") == "/ns/x"
    assert ins.visible(["/a", "/_hidden", "/ns/_x/y", "/b"], False) == ["/a", "/b"]
    assert len(ins.visible(["/a", "/_hidden"], True)) == 2
    assert [ins.level_name(v) for v in (b"\x00", b"\x01", 2, b"\x03")] == ["OK", "WARN", "ERROR", "STALE"]


@pytest.mark.parametrize(
    "text, value",
    [("1000", 1000), ("1.5", 1.5), ("true", True), ("[1, 2]", [1, 2]), ("can0", "can0"), ("", ""), ("'7'", "7")],
)
def test_param_value_text(text, value):
    assert rostools.parse_parameter_text(text) == value


def test_status_table_keeps_the_latest_per_name():
    latest: dict = {}
    a = DiagnosticArray(
        status=[
            DiagnosticStatus(
                level=DiagnosticStatus.OK,
                name="flexarm_sim: plant",
                message="running",
                hardware_id="bus",
                values=[KeyValue(key="k", value="v")],
            )
        ]
    )
    b = DiagnosticArray(
        status=[
            DiagnosticStatus(
                level=DiagnosticStatus.ERROR, name="flexarm_sim: plant", message="broken", hardware_id="bus"
            )
        ]
    )
    rostools.collect_status(latest, a, 1.0)
    rostools.collect_status(latest, b, 2.0)
    lines = rostools.status_table(latest, 3.0, verbose=True)
    assert len(latest) == 1 and lines[1].startswith("ERROR  flexarm_sim: plant") and "broken" in lines[1]
    assert "hardware_id: bus" in lines[2]


@pytest.mark.parametrize(
    "argv",
    [
        ["topic", "--help"],
        ["topic", "echo", "--help"],
        ["topic", "hz", "--help"],
        ["node", "list", "--help"],
        ["param", "set", "--help"],
        ["status", "--help"],
        ["view", "--help"],
    ],
)
def test_every_tool_has_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 0 and "usage: flexarm" in capsys.readouterr().out


def test_bad_tool_arguments_exit_2(capsys):
    for argv in (["topic"], ["topic", "echo"], ["param", "get", "plant"], ["topic", "hz", "/x", "--duration", "-1"]):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 2, argv


def test_ros2msg_schema_is_the_mcap_definition():
    text = view.ros2msg_schema("sensor_msgs/msg/JointState").decode()
    assert text.startswith("std_msgs/Header header\n") and "\nMSG: std_msgs/Header\n" in text
    assert "float64[] position" in text
    with pytest.raises(Exception):  # noqa: B017 - rosbags raises TypesysError
        view.ros2msg_schema("nonexistent_pkg/msg/X")


def test_shipped_layout_is_the_generated_one_and_names_graph_topics():
    shipped = json.loads(view.layout_path().read_text())
    assert shipped == view.build_layout(), "regenerate: python -m flexarm_tools.view --write-layout"
    text = json.dumps(shipped)
    for path in (
        "/joint_states.position[0]",
        "/control/reference.points[0].positions[0]",
        f"{view.DERIVED_TOPIC}.dynamic",
        "/tip_deflection.position[0]",
        "/torque_command.effort[0]",
        "/tip_position.point.x",
        "/tip_position.point.z",
        "/diagnostics",
    ):
        assert path in text, path
    # every topic the layout plots is one of the contract's or the view's own
    from flexarm_bag.recorder_core import INTERFACE_TOPICS

    known = set(INTERFACE_TOPICS) | {"/control/reference", view.DERIVED_TOPIC, view.ARM_TOPIC}
    assert view.ARM_TOPIC in text
    import re

    used = set(re.findall(r'"(/[a-z_/]+)(?:\.|")', text))
    assert used <= known, used - known


def test_static_sag_is_the_models():
    from flexarm_model import ArmModel, load_params

    sag = view.StaticSag()
    model = ArmModel(load_params(), n_modes=4, dt=1e-3)
    for theta in (0.0, 0.7, 1.5):
        assert sag(theta) == pytest.approx(float(model.static_tip_deflection(theta)), abs=1e-7)
    assert -0.13 < sag(0.0) < -0.10  # about 0.117 m at θ = 0 (docs/model.md)


def test_arm_drawing_is_the_deflected_link_in_base_link():
    import math

    pts = view.arm_points(0.0, -0.117, 4.5)
    assert pts[0] == (0.0, 0.0) and pts[-1] == pytest.approx((4.5, -0.117))
    # the shape is clamped at the hub: no deflection or slope at the root
    assert abs(pts[1][1]) < 0.117 * 0.02
    up = view.arm_points(math.pi / 2, 0.05, 4.5)[-1]
    assert up == pytest.approx((-0.05, 4.5), abs=1e-9)  # positive ω towards increasing θ
    scene = view.arm_scene(0.3, -0.1, 4.5, (4.2, 0.0, 1.2), 1_500_000_000)
    encoded = scene.encode()  # the SDK's protobuf encoding, what the channel sends
    assert b"base_link" in encoded and len(encoded) > 200
    # REP-103: the arm is drawn in base_link's x-z plane (z up)
    link, rigid = view.arm_geometry(0.3, -0.1, 4.5)
    assert all(p[1] == 0.0 for p in link + rigid) and link[0] == rigid[0] == (0.0, 0.0, 0.0)
    assert rigid[1] == pytest.approx((4.5 * math.cos(0.3), 0.0, 4.5 * math.sin(0.3)))
    # the tip deflected by ω = -0.1 m along the normal (-sin θ, 0, cos θ)
    assert link[-1] == pytest.approx(
        (4.5 * math.cos(0.3) + 0.1 * math.sin(0.3), 0.0, 4.5 * math.sin(0.3) - 0.1 * math.cos(0.3))
    )
