"""The flexarm command: dispatch, lazy imports, clear errors for parts that do not exist yet."""

from __future__ import annotations

import importlib
import sys

import pytest

from flexarm_tools import cli


@pytest.fixture
def fake_tool(tmp_path, monkeypatch):
    """A real module with a main() that records sys.argv, registered as a subcommand."""
    (tmp_path / "fake_flexarm_tool.py").write_text(
        "import sys\nseen = []\ndef main(argv=None):\n    seen.append(list(sys.argv))\n    return 7\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setitem(cli.SUBCOMMANDS, "train", (("no_such_module_x:main", "fake_flexarm_tool:main"), "t"))
    yield importlib.import_module("fake_flexarm_tool")
    sys.modules.pop("fake_flexarm_tool", None)


def test_dispatch_passes_arguments_and_exit_code(fake_tool):
    argv_before = list(sys.argv)
    assert cli.main(["train", "--config", "x.yaml", "-v"]) == 7
    assert fake_tool.seen == [["flexarm train", "--config", "x.yaml", "-v"]]
    assert sys.argv == argv_before  # restored


def test_missing_subcommand_module_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(cli.SUBCOMMANDS, "reproduce", (("flexarm_bringup.no_such_thing:main",), "r"))
    assert cli.main(["reproduce"]) == 2
    err = capsys.readouterr().err
    assert "'flexarm reproduce' is not available yet" in err and "flexarm_bringup.no_such_thing" in err


def test_module_without_the_function_is_reported(monkeypatch, capsys):
    monkeypatch.setitem(cli.SUBCOMMANDS, "report", (("flexarm_bringup.graph:no_main_here",), "r"))
    assert cli.main(["report"]) == 2
    assert "has no function no_main_here()" in capsys.readouterr().err


def test_help_and_unknown(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in cli.SUBCOMMANDS)
    assert cli.main([]) == 2
    assert cli.main(["fly"]) == 2
    assert "unknown subcommand 'fly'" in capsys.readouterr().err


def test_launch_lists_graphs(capsys):
    assert cli.main(["launch"]) == 0
    out = capsys.readouterr().out
    for name in ("sim_rig", "sim_control", "sim_full"):
        assert name in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["launch", "sim_rig", "--duration", "0"], "--duration must be > 0"),
        (["launch", "sim_rig", "--domain", "999"], "outside 0..232"),
        (["launch", "sim_rig", "--exclude", "nobody"], "has no node 'nobody'"),
        (["launch", "sim_rig", "--set", "plant.rate"], "expected node.param=value"),
    ],
)
def test_launch_refuses_bad_options(args, message, capsys):
    assert cli.main(args) == 2
    assert message in capsys.readouterr().err


def test_every_subcommand_target_is_well_formed():
    for name, (targets, text) in cli.SUBCOMMANDS.items():
        assert targets and text
        for target in targets:
            module, sep, func = target.partition(":")
            assert sep and module and func.isidentifier(), (name, target)
