"""flexarm record / replay / report front ends (issue 16, item 3)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_recorder_helpers import ros_env

from flexarm_bag import bag_reader as R
from flexarm_bag.recorder_core import default_output
from flexarm_tools import bag_cli, cli, report

REPO = Path(__file__).resolve().parents[4]


@pytest.mark.parametrize("name", ["record", "replay", "report"])
def test_help_prints_usage_and_starts_nothing(name, capsys):
    before = sorted((REPO / "runs").rglob("*")) if (REPO / "runs").is_dir() else []
    with pytest.raises(SystemExit) as e:
        cli.main([name, "--help"])
    assert e.value.code == 0
    assert f"usage: flexarm {name}" in capsys.readouterr().out
    after = sorted((REPO / "runs").rglob("*")) if (REPO / "runs").is_dir() else []
    assert after == before


def test_record_options_become_parameters(tmp_path):
    a = bag_cli.build_record_parser().parse_args(
        ["-o", str(tmp_path / "b"), "--topics", "/joint_states", "/e_stop", "--compression", "none"]
    )
    args = bag_cli.record_arguments(a, ["-p", "flush_period:=0.2"])
    assert args[:2] == ["flexarm record", "--ros-args"]
    assert args[args.index("--params-file") + 1].endswith("config/recorder.yaml")
    assert f"output:={tmp_path / 'b'}" in args and "topics:=[/joint_states, /e_stop]" in args
    assert "compression:=none" in args and args[-2:] == ["-p", "flush_period:=0.2"]
    with pytest.raises(SystemExit):
        bag_cli.record_arguments(bag_cli.build_record_parser().parse_args(["--topics", "joint_states"]))


def test_replay_options_become_parameters(tmp_path, capsys):
    a = bag_cli.build_replay_parser().parse_args([str(tmp_path), "-r", "2", "--loop", "--clock"])
    args = bag_cli.replay_arguments(a)
    for p in (f"bag:={tmp_path}", "rate:=2.0", "loop:=true", "clock:=true", "start_offset:=0.0"):
        assert p in args
    assert cli.main(["replay", str(tmp_path / "nope")]) == 2
    assert "not a bag directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bag_cli.build_replay_parser().parse_args([str(tmp_path), "--rate", "0"])


def test_default_output_is_under_runs_and_ignored():
    out = default_output()
    assert out.parent == REPO / "runs" / "bags" and out.name.startswith("flexarm_")
    ignored = subprocess.run(["git", "-C", str(REPO), "check-ignore", "-q", str(out / "x.mcap")])
    assert ignored.returncode == 0


def test_record_duration_closes_a_compressed_bag(tmp_path):
    bag = tmp_path / "bag"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "flexarm_tools.cli",
            "record",
            "-o",
            str(bag),
            "--topics",
            "/flexarm_test_nothing",
            "--duration",
            "2",
        ],
        env=ros_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert R.bag_is_complete(bag) and "compression zstd" in res.stdout + res.stderr
    assert cli.main(["record", "-o", str(bag)]) == 2  # exists: refused before anything starts


def _metrics(path: Path, **m):
    path.mkdir(parents=True)
    (path / "metrics.json").write_text(json.dumps({"metrics": {"moves": [{}, {}], **m}}))


def test_report_compares_analysed_runs(tmp_path, capsys):
    _metrics(tmp_path / "a_report", max_tip_deflection_dynamic=0.0012, tracking_rmse_deg=0.05, tip_rate_rmse_raw=None)
    _metrics(tmp_path / "demo" / "bag_report", max_tip_deflection_dynamic=0.002)
    out = tmp_path / "cmp.md"
    assert cli.main(["report", str(tmp_path / "a"), str(tmp_path / "demo"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = [ln for ln in text.splitlines() if ln.startswith("| a ") or ln.startswith("| demo ")]
    assert len(rows) == 2 and "1.20" in rows[0] and "n/a" in rows[0] and "2.00" in rows[1]
    assert out.read_text() == text
    assert cli.main(["report", str(tmp_path / "missing")]) == 2
    assert "flexarm analyze" in capsys.readouterr().err
    assert report.find_metrics(tmp_path / "a_report" / "metrics.json").name == "metrics.json"


def test_replay_uses_the_recorded_qos():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    from flexarm_bag.replay_node import playback_qos

    def q(rel, dur):
        return Qos(
            QosHistory.KEEP_LAST,
            1,
            rel,
            dur,
            QosTime(0, 0),
            QosTime(0, 0),
            QosLiveliness.AUTOMATIC,
            QosTime(0, 0),
            False,
        )

    default = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    latched = playback_qos([q(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)], default)
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1000
    be = playback_qos([q(QosReliability.BEST_EFFORT, QosDurability.VOLATILE)], default)
    assert be.reliability == ReliabilityPolicy.BEST_EFFORT
    mixed = playback_qos(
        [
            q(QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
            q(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL),
        ],
        default,
    )
    assert mixed.reliability == ReliabilityPolicy.RELIABLE and mixed.durability == DurabilityPolicy.VOLATILE
    assert playback_qos([], default).reliability == ReliabilityPolicy.RELIABLE
