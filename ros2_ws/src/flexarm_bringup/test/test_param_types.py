"""--set values as the declared parameter types; one actuator mode per graph (issue 16, item 4)."""

from __future__ import annotations

import textwrap

import pytest

from flexarm_bringup import graph as g
from flexarm_bringup import param_types as pt
from flexarm_bringup.launch_support import launch_node_specs
from flexarm_tools import cli


@pytest.mark.parametrize(
    "value, reference, expected",
    [
        (1000, 1.0, 1000.0),
        (4.0, 3, 4),
        (4.5, 3, 4.5),  # not integral: left for the node to refuse
        (True, 1.0, True),  # a bool is no number here
        (7, "can0", "7"),
        ([1, 2.5], [0.0, 0.0], [1.0, 2.5]),
        ([1, 2], [0, 0], [1, 2]),
        ("hydraulic", "torque", "hydraulic"),
        (1000, None, 1000),
    ],
)
def test_coerce(value, reference, expected):
    out = pt.coerce(value, reference)
    assert out == expected and type(out) is type(expected)
    if isinstance(out, list):
        assert [type(x) for x in out] == [type(x) for x in expected]


def test_coerce_by_ros_parameter_type():
    assert pt.coerce_to_kind(1000, pt.TYPE_KINDS[3]) == 1000.0  # PARAMETER_DOUBLE
    assert isinstance(pt.coerce_to_kind(2.0, pt.TYPE_KINDS[2]), int)  # PARAMETER_INTEGER
    assert pt.coerce_to_kind([1, 2], pt.TYPE_KINDS[8]) == [1.0, 2.0]  # PARAMETER_DOUBLE_ARRAY


def test_set_numbers_take_the_declared_type():
    graph = g.load_graph("sim_full")
    sets = pt.convert_sets(
        graph, g.parse_set(["plant.rate_hz=1000", "plant.n_modes=4", "recorder.flush_period=1"], graph)
    )
    assert sets["plant"] == {"rate_hz": 1000.0, "n_modes": 4}
    assert type(sets["plant"]["rate_hz"]) is float and type(sets["plant"]["n_modes"]) is int
    assert type(sets["recorder"]["flush_period"]) is float
    argv = next(c for c in g.resolve_graph(graph, sets=sets) if c.spec.name == "plant").argv
    assert "rate_hz:=1000.0" in argv


def test_set_of_a_parameter_only_in_the_node_table():
    # K_p is in no parameter file (files hold deviations): the controller's dataclass says DOUBLE.
    graph = g.load_graph("sim_control")
    assert "K_p" not in g.node_parameters(graph, "pde_controller")
    sets = pt.convert_sets(graph, g.parse_set(["pde_controller.K_p=12000"], graph))
    assert sets["pde_controller"]["K_p"] == 12000.0 and type(sets["pde_controller"]["K_p"]) is float


def test_actuation_defaults_are_the_nodes_declared_defaults():
    for (package, executable), (param, default) in pt.ACTUATION_PARAMS.items():
        module = pt.executable_module(package, executable)
        table = pt.module_parameter_table(module)
        assert table.get(param) == default, (package, executable, param, table.get(param))


@pytest.mark.parametrize("name", sorted(g.available_graphs()))
def test_shipped_graphs_agree_on_the_actuator(name):
    assert pt.actuation_problems(g.load_graph(name)) is None
    launch_node_specs(name)  # does not raise


def test_disagreeing_actuator_is_refused_with_the_nodes_named(capsys):
    graph = g.load_graph("sim_control")
    msg = pt.actuation_problems(graph, g.parse_set(["plant.actuator=hydraulic"], graph))
    assert "plant.actuator=hydraulic" in msg and "valve_output.mode=torque" in msg
    assert "pde_controller.actuation=torque" in msg
    assert "--set valve_output.mode=hydraulic --set pde_controller.actuation=hydraulic" in msg
    assert cli.main(["launch", "sim_control", "--list", "--set", "plant.actuator=hydraulic"]) == 2
    err = capsys.readouterr().err
    assert "disagree on the actuator mode" in err and "valve_output.mode=torque" in err
    # all three set alike: fine
    ok = [
        "--set",
        "plant.actuator=hydraulic",
        "--set",
        "valve_output.mode=hydraulic",
        "--set",
        "pde_controller.actuation=hydraulic",
    ]
    assert cli.main(["launch", "sim_control", "--list", *ok]) == 0


def test_ros2_launch_refuses_a_disagreeing_graph(tmp_path):
    f = tmp_path / "bad_hydraulic.yaml"
    f.write_text(
        textwrap.dedent("""\
        description: hydraulic plant under torque drivers
        extends: sim_control
        nodes:
          - name: plant
            overrides: {actuator: hydraulic}
        """)
    )
    with pytest.raises(g.GraphError, match="valve_output.mode=torque"):
        launch_node_specs(str(f))
