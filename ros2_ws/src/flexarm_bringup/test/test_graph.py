"""Graph configs: the shipped graphs, validation of bad configs, resolution, --set parsing."""

from __future__ import annotations

import importlib
import math
import os
import stat
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_bringup import graph as g

# The executables and parameter files each graph must name (CONTRACTS / issue 3).
PLANT = ("plant", "flexarm_sim", "plant", "flexarm_sim/config/plant.yaml")
DRIVERS = [
    ("can_sensors", "flexarm_driver", "can_sensors", "flexarm_driver/config/driver.yaml"),
    ("tracker_bridge", "flexarm_driver", "tracker_bridge", "flexarm_driver/config/driver.yaml"),
    ("valve_output", "flexarm_driver", "valve_output", "flexarm_driver/config/driver.yaml"),
]
PDE = ("pde_controller", "flexarm_control", "pde_controller", "flexarm_control/config/controller.yaml")
PID = ("pid_controller", "flexarm_control", "pid_controller", "flexarm_control/config/controller.yaml")
# the wall-clock graphs' controller profiles (docs/results/loop_timing.md)
REALTIME_PDE = PDE + (
    "flexarm_control/config/controller_damped.yaml",
    "flexarm_control/config/controller_realtime.yaml",
)
REALTIME_PID = PID + ("flexarm_control/config/controller_realtime.yaml",)
# the rig process: the drivers and the PDE controller in one node (flexarm_control rig_node)
RIG_PROCESS = ("rig_controller", "flexarm_control", "rig_controller", *REALTIME_PDE[3:])
PLANNER = ("sac_planner", "flexarm_planner", "sac_planner", "flexarm_planner/config/planner.yaml")
LOCKSTEP = "flexarm_bringup/config/lockstep.yaml"
RECORDER = ("recorder", "flexarm_bag", "recorder", "flexarm_bag/config/recorder.yaml")
# lock-step: lockstep.yaml layered over the timing-relevant nodes; the controller and planner
# get their packages' lockstep profiles
LOCKSTEP_RIG = [PLANT + (LOCKSTEP,), DRIVERS[0], DRIVERS[1] + (LOCKSTEP,), DRIVERS[2] + (LOCKSTEP,)]
LOCKSTEP_CONTROLLER = "flexarm_control/config/controller_lockstep.yaml"
LOCKSTEP_PLANNER = PLANNER + ("flexarm_planner/config/planner_lockstep.yaml",)
LOCKSTEP_RECORDER = RECORDER + (LOCKSTEP,)

EXPECTED = {
    "sim_rig": [PLANT, *DRIVERS],
    "sim_control": [PLANT, *DRIVERS, REALTIME_PDE],
    "sim_pid": [PLANT, *DRIVERS, REALTIME_PID],
    "sim_full": [PLANT, *DRIVERS, REALTIME_PDE, PLANNER, RECORDER],
    "rig": [*DRIVERS, REALTIME_PDE, PLANNER, RECORDER],
    "sim_hydraulic": [PLANT, *DRIVERS, PDE + ("flexarm_control/config/controller_hydraulic.yaml",), PLANNER, RECORDER],
    # sim_full with the lock-step profiles above
    "sim_full_lockstep": [*LOCKSTEP_RIG, PDE + (LOCKSTEP_CONTROLLER,), LOCKSTEP_PLANNER, LOCKSTEP_RECORDER],
    # sim_full_lockstep with the damped PDE profile
    "sim_damped_lockstep": [
        *LOCKSTEP_RIG,
        PDE + (LOCKSTEP_CONTROLLER, "flexarm_control/config/controller_damped.yaml"),
        LOCKSTEP_PLANNER,
        LOCKSTEP_RECORDER,
    ],
    "sim_process": [PLANT, PLANNER, RECORDER, RIG_PROCESS],
    "rig_process": [PLANNER, RECORDER, RIG_PROCESS],
    "sim_process_lockstep": [
        PLANT + (LOCKSTEP,),
        LOCKSTEP_PLANNER,
        LOCKSTEP_RECORDER,
        RIG_PROCESS[:4] + (LOCKSTEP_CONTROLLER,),
    ],
    # sim_full_lockstep with the PID baseline (the parity benchmark's PID runs)
    "sim_pid_lockstep": [*LOCKSTEP_RIG, LOCKSTEP_PLANNER, LOCKSTEP_RECORDER, PID + (LOCKSTEP_CONTROLLER,)],
}


def _summary(graph: g.Graph):
    return [(n.name, n.package, n.executable, *n.parameters) for n in graph.nodes]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_shipped_graphs_name_the_contract_nodes(name):
    graph = g.load_graph(name)
    assert _summary(graph) == EXPECTED[name]
    assert graph.description


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_drivers_and_controllers_are_managed_nodes_in_every_graph(name):
    managed = {n.name for n in g.load_graph(name).nodes if n.lifecycle}
    want = {
        n
        for n in ("can_sensors", "tracker_bridge", "valve_output", "pde_controller", "pid_controller", "rig_controller")
        if n in g.load_graph(name).node_names()
    }
    assert managed == want


def test_every_shipped_graph_is_tested():
    assert set(g.available_graphs()) == set(EXPECTED)


def test_plant_first_and_required_recorder_optional():
    full = g.load_graph("sim_full")
    assert full.nodes[0].name == "plant" and full.nodes[0].required
    assert full.node("can_sensors").delay_s > 0  # drivers connect to the plant's servers
    assert full.node("recorder").required is False
    assert all(n.required for n in full.nodes if n.name != "recorder")
    hyd = g.load_graph("sim_hydraulic")
    assert hyd.node("plant").overrides == {"actuator": "hydraulic"}
    assert hyd.node("valve_output").overrides == {"mode": "hydraulic"}
    rig = g.load_graph("rig")
    assert "plant" not in rig.node_names()


def _write(tmp_path: Path, text: str, name: str = "g") -> str:
    path = tmp_path / f"{name}.yaml"
    path.write_text(textwrap.dedent(text))
    return str(path)


@pytest.mark.parametrize(
    "text, message",
    [
        ("nodes: []", "has no nodes"),
        ("[1, 2]", "top level must be a mapping"),
        ("nodes: {a: 1}", "nodes must be a list"),
        ("colour: red\nnodes: []", "unknown keys ['colour']"),
        ("nodes:\n  - {name: a, package: p, executable: e, flavour: x}", "unknown keys ['flavour']"),
        ("nodes:\n  - {name: 9lives, package: p, executable: e}", "not a valid ROS node name"),
        ("nodes:\n  - {name: a, package: p}", "needs package and executable"),
        ("nodes:\n  - {name: a, command: [x], package: p}", "either command or package"),
        ("nodes:\n  - {name: a, command: []}", "command must not be empty"),
        ("nodes:\n  - {name: a, command: x}", "command must be a list"),
        ("nodes:\n  - {name: a, command: [x]}\n  - {name: a, command: [y]}", "duplicate node names ['a']"),
        ("nodes:\n  - {name: a, command: [x], delay_s: -1}", "delay_s must be a finite number"),
        ("nodes:\n  - {name: a, command: [x], delay_s: .nan}", "delay_s must be a finite number"),
        ("nodes:\n  - {name: a, command: [x], required: 'yes'}", "required must be true or false"),
        ("nodes:\n  - {name: a, command: [x], wait_for: '(unclosed'}", "not a valid regex"),
        ("nodes:\n  - {name: a, command: [x], overrides: {'bad name': 1}}", "invalid parameter name"),
        ("nodes:\n  - {name: a, command: [x], overrides: {p: {nested: 1}}}", "is not a ROS parameter value"),
        ("nodes:\n  - {name: a, command: [x], overrides: {p: [1, 'x']}}", "is not a ROS parameter value"),
        ("nodes:\n  - {name: a, command: [x], remaps: {a: 3}}", "must map a name to a name"),
        ("nodes: [\n", "invalid YAML"),
    ],
)
def test_malformed_graphs_are_refused_with_a_clear_message(tmp_path, text, message):
    with pytest.raises(g.GraphError) as err:
        g.load_graph(_write(tmp_path, text))
    assert message in str(err.value)


def test_extends_replaces_merges_and_disables(tmp_path):
    _write(
        tmp_path,
        """
        global_parameters: {use_sim_time: true}
        nodes:
          - {name: a, package: pa, executable: ea, overrides: {x: 1}}
          - {name: b, package: pb, executable: eb}
    """,
        "base",
    )
    child = _write(
        tmp_path,
        f"""
        extends: {tmp_path / "base.yaml"}
        nodes:
          - {{name: a, overrides: {{x: 2}}, required: false}}
          - {{name: b, enabled: false}}
          - {{name: c, command: ["{{python}}", "-V"]}}
    """,
        "child",
    )
    graph = g.load_graph(child)
    assert graph.node_names() == ["a", "c"]
    a = graph.node("a")
    assert (a.package, a.executable, dict(a.overrides), a.required) == ("pa", "ea", {"x": 2}, False)
    assert graph.global_parameters == {"use_sim_time": True}
    assert graph.node("c").ros is False


def test_extends_cycle_is_refused(tmp_path):
    _write(tmp_path, f"extends: {tmp_path / 'two.yaml'}\nnodes: []", "one")
    _write(tmp_path, f"extends: {tmp_path / 'one.yaml'}\nnodes: []", "two")
    with pytest.raises(g.GraphError, match="extends itself"):
        g.load_graph(str(tmp_path / "one.yaml"))


def test_parse_set():
    graph = g.load_graph("sim_full")
    sets = g.parse_set(
        [
            "plant.rate_hz=500",
            "plant.faults.tracker_loss=true",
            "recorder.output=bags/x",
            "sac_planner.gains=[1.0, 2.5]",
        ],
        graph,
    )
    assert sets == {
        "plant": {"rate_hz": 500, "faults.tracker_loss": True},
        "recorder": {"output": "bags/x"},
        "sac_planner": {"gains": [1.0, 2.5]},
    }
    for bad, message in [
        ("plant", "expected node.param=value"),
        ("plant=1", "expected node.param=value"),
        ("nobody.x=1", "no node 'nobody'"),
        ("plant.x y=1", "invalid parameter name"),
        ("plant.x={a: 1}", "not a ROS parameter value"),
        ("plant.x=[1", "not valid YAML"),
    ]:
        with pytest.raises(g.GraphError, match=message.replace("[", r"\[")):
            g.parse_set([bad], graph)


ros_scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=30),
)


@settings(max_examples=300, deadline=None)
@given(
    value=st.one_of(
        ros_scalars,
        st.lists(st.booleans(), min_size=1, max_size=5),
        st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=5),
        st.lists(st.text(alphabet="abc xyz:-'\"", max_size=8), min_size=1, max_size=4),
    )
)
def test_parameter_values_survive_the_command_line(value):
    """rcl parses ``-p name:=text`` as YAML: the text we write must read back as the value."""
    text = g.format_parameter_value(value)
    assert "\n" not in text
    back = yaml.safe_load(text)
    if isinstance(value, float):
        assert isinstance(back, float) and (back == value or math.isclose(back, value))
    else:
        assert back == value


SIM_RIG = g.load_graph("sim_rig")


@settings(max_examples=200, deadline=None)
@given(
    item=st.one_of(
        st.text(max_size=40),
        st.builds(
            lambda n, p, v: f"{n}.{p}={v}",
            st.sampled_from(SIM_RIG.node_names()),
            st.from_regex(r"[a-z_][a-z0-9_.]{0,12}", fullmatch=True),
            st.text(max_size=12),
        ),
    )
)
def test_parse_set_never_crashes_on_arbitrary_text(item):
    graph = SIM_RIG
    try:
        out = g.parse_set([item], graph)
    except g.GraphError:
        return
    ((node, params),) = out.items()
    assert node in graph.node_names() and len(params) == 1


def test_console_scripts_are_read_statically(tmp_path):
    setup = tmp_path / "setup.py"
    setup.write_text(
        textwrap.dedent("""
        from setuptools import setup
        raise SystemExit("never executed")
        setup(name="x", entry_points={"console_scripts": [
            "plant = flexarm_sim.plant_node:main",
            "odd=pkg.mod:run",
        ]})
    """)
    )
    assert g.console_scripts_from_setup(setup) == {"plant": "flexarm_sim.plant_node:main", "odd": "pkg.mod:run"}


def _fake_workspace(tmp_path: Path, monkeypatch, scripts: list[str]) -> Path:
    """A real (tiny) ament_python package tree: sources importable, optionally an install prefix."""
    src = tmp_path / "src" / "demo_pkg"
    (src / "demo_pkg").mkdir(parents=True)
    (src / "demo_pkg" / "__init__.py").write_text("")
    (src / "demo_pkg" / "node.py").write_text("def main():\n    return 0\n\ndef other():\n    return 0\n")
    (src / "config").mkdir()
    (src / "config" / "demo.yaml").write_text("/**:\n  ros__parameters: {a: 1}\n")
    (src / "setup.py").write_text(
        "from setuptools import setup\nsetup(name='demo_pkg', entry_points={'console_scripts': %r})\n" % scripts
    )
    monkeypatch.syspath_prepend(str(src))
    for mod in [m for m in sys.modules if m == "demo_pkg" or m.startswith("demo_pkg.")]:
        monkeypatch.delitem(sys.modules, mod)  # each test has its own tree
    importlib.invalidate_caches()
    return src


def test_resolve_falls_back_to_entry_point(tmp_path, monkeypatch):
    _fake_workspace(
        tmp_path,
        monkeypatch,
        ["demo = demo_pkg.node:main", "alt = demo_pkg.node:other", "ghost = demo_pkg.missing:main"],
    )
    env = {"AMENT_PREFIX_PATH": ""}
    assert g.resolve_executable("demo_pkg", "demo", env, python="py").argv == ("py", "-m", "demo_pkg.node")
    alt = g.resolve_executable("demo_pkg", "alt", env, python="py")
    assert alt.argv[:2] == ("py", "-c") and "from demo_pkg.node import other" in alt.argv[2]
    with pytest.raises(g.GraphError, match="no executable 'nope'.*demo, alt, ghost|no executable 'nope'"):
        g.resolve_executable("demo_pkg", "nope", env)
    with pytest.raises(g.GraphError, match="does not exist yet"):
        g.resolve_executable("demo_pkg", "ghost", env)
    with pytest.raises(g.GraphError, match="package 'no_such_pkg_xyz' not found"):
        g.resolve_executable("no_such_pkg_xyz", "x", env)


def test_resolve_prefers_installed_executable_and_share_files(tmp_path, monkeypatch):
    src = _fake_workspace(tmp_path, monkeypatch, ["demo = demo_pkg.node:main"])
    prefix = tmp_path / "install" / "demo_pkg"
    exe = prefix / "lib" / "demo_pkg" / "demo"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    index = prefix / "share" / "ament_index" / "resource_index" / "packages" / "demo_pkg"
    index.parent.mkdir(parents=True)
    index.write_text("")
    env = {"AMENT_PREFIX_PATH": os.pathsep.join([str(tmp_path / "elsewhere"), str(prefix)])}
    resolved = g.resolve_executable("demo_pkg", "demo", env)
    assert resolved.argv == (str(exe),) and resolved.how == "installed"
    # Parameter files: share first, then the sources.
    assert g.resolve_package_file("demo_pkg/config/demo.yaml", env) == src / "config" / "demo.yaml"
    shared = prefix / "share" / "demo_pkg" / "config" / "demo.yaml"
    shared.parent.mkdir(parents=True)
    shared.write_text("/**:\n  ros__parameters: {a: 2}\n")
    assert g.resolve_package_file("demo_pkg/config/demo.yaml", env) == shared
    with pytest.raises(g.GraphError, match="not found"):
        g.resolve_package_file("demo_pkg/config/absent.yaml", env)
    with pytest.raises(g.GraphError, match="must be '<package>/<path>'"):
        g.resolve_package_file("justafile.yaml", env)


def test_resolve_graph_collects_every_problem(tmp_path, monkeypatch):
    _fake_workspace(tmp_path, monkeypatch, ["demo = demo_pkg.node:main"])
    path = _write(
        tmp_path,
        """
        nodes:
          - {name: good, package: demo_pkg, executable: demo, parameters: [demo_pkg/config/demo.yaml]}
          - {name: bad_exe, package: demo_pkg, executable: nope}
          - {name: bad_file, package: demo_pkg, executable: demo, parameters: [demo_pkg/config/x.yaml]}
    """,
    )
    graph = g.load_graph(path)
    with pytest.raises(g.GraphError) as err:
        g.resolve_graph(graph, {"AMENT_PREFIX_PATH": ""})
    text = str(err.value)
    assert "bad_exe:" in text and "bad_file:" in text and "good:" not in text
    good = g.resolve_node(graph.node("good"), graph, {"AMENT_PREFIX_PATH": ""}, {"a": 5}, python="py")
    assert good.argv[:3] == ("py", "-m", "demo_pkg.node")
    assert list(good.argv[3:]) == [
        "--ros-args",
        "-r",
        "__node:=good",
        "--params-file",
        str(good.parameter_files[0]),
        "-p",
        "a:=5",
    ]
