"""launch/<graph>.launch.py and the graph YAML stay one config.

``launch`` is not installed with the pip wheels, so the launch files are
checked statically (AST), and the graph -> launch_ros.actions.Node mapping
they call (launch_support.launch_node_specs) is tested directly.
"""

from __future__ import annotations

import ast
import importlib
import sys
import textwrap
from pathlib import Path

import pytest

from flexarm_bringup import graph as g
from flexarm_bringup.launch_support import launch_node_specs

LAUNCH_DIR = Path(__file__).resolve().parent.parent / "launch"
GRAPH_DIR = Path(__file__).resolve().parent.parent / "config" / "graphs"


def test_one_launch_file_per_graph():
    graphs = {p.stem for p in GRAPH_DIR.glob("*.yaml")}
    launches = {p.name[: -len(".launch.py")] for p in LAUNCH_DIR.glob("*.launch.py")}
    assert graphs and graphs == launches


@pytest.mark.parametrize("path", sorted(LAUNCH_DIR.glob("*.launch.py")), ids=lambda p: p.name)
def test_launch_file_reads_its_own_graph(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    imports = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert [(i.module, [a.name for a in i.names]) for i in imports] == [
        ("flexarm_bringup.launch_support", ["generate_graph_launch_description"])
    ]
    graph_const = [
        n
        for n in tree.body
        if isinstance(n, ast.Assign) and [t.id for t in n.targets if isinstance(t, ast.Name)] == ["GRAPH"]
    ]
    assert len(graph_const) == 1 and graph_const[0].value.value == path.name[: -len(".launch.py")]
    funcs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"]
    assert len(funcs) == 1 and not funcs[0].args.args
    (ret,) = [n for n in ast.walk(funcs[0]) if isinstance(n, ast.Return)]
    assert isinstance(ret.value, ast.Call) and ret.value.func.id == "generate_graph_launch_description"
    assert [a.id for a in ret.value.args] == ["GRAPH"]


@pytest.mark.parametrize("name", sorted(p.stem for p in GRAPH_DIR.glob("*.yaml")))
def test_node_kwargs_match_the_graph_yaml(name):
    graph = g.load_graph(name)
    specs = launch_node_specs(name, resolve_files=False)
    assert [s.name for s in specs] == graph.node_names()
    t = 0.0
    for spec, node in zip(specs, graph.nodes):
        t += node.delay_s
        assert spec.start_at_s == pytest.approx(t)
        assert spec.required == node.required
        kw = spec.node_kwargs
        assert (kw["package"], kw["executable"], kw["name"]) == (node.package, node.executable, node.name)
        assert kw["parameters"][: len(node.parameters)] == list(node.parameters)
        assert kw["remappings"] == list(node.remaps.items())
        # No lifecycle manager under ros2 launch: managed nodes configure and activate themselves.
        autostart = [p for p in kw["parameters"] if isinstance(p, dict) and "autostart" in p]
        assert (autostart and autostart[0]["autostart"] is True) if node.lifecycle else not autostart


def test_overrides_remaps_and_commands_map_to_launch_kwargs(tmp_path, monkeypatch):
    src = tmp_path / "src" / "lpkg"
    (src / "lpkg").mkdir(parents=True)
    (src / "lpkg" / "__init__.py").write_text("")
    (src / "config").mkdir()
    (src / "config" / "p.yaml").write_text("/**:\n  ros__parameters: {a: 1}\n")
    (src / "setup.py").write_text("from setuptools import setup\nsetup(name='lpkg')\n")
    monkeypatch.syspath_prepend(str(src))
    importlib.invalidate_caches()
    path = tmp_path / "lg.yaml"
    path.write_text(
        textwrap.dedent("""
        global_parameters: {use_sim_time: true}
        nodes:
          - name: n1
            package: lpkg
            executable: run
            parameters: [lpkg/config/p.yaml]
            overrides: {rate_hz: 500.0}
            remaps: {/a: /b}
            args: [--verbose]
            env: {X: "1"}
          - {name: helper, command: ["{python}", "-m", "http.server"], delay_s: 2.0, required: false}
    """)
    )
    n1, helper = launch_node_specs(str(path), env={"AMENT_PREFIX_PATH": ""})
    assert n1.node_kwargs == {
        "package": "lpkg",
        "executable": "run",
        "name": "n1",
        "parameters": [str(src / "config" / "p.yaml"), {"use_sim_time": True, "rate_hz": 500.0}],
        "remappings": [("/a", "/b")],
        "output": "screen",
        "arguments": ["--verbose"],
        "additional_env": {"X": "1"},
    }
    assert helper.node_kwargs is None and helper.required is False and helper.start_at_s == 2.0
    assert helper.process_kwargs["cmd"] == ["python3", "-m", "http.server"]
    sys.modules.pop("lpkg", None)
