"""The install/test scripts: env.sh, check_requirements.py, README <-> .ci/run, pytest.ini."""

from __future__ import annotations

import configparser
import importlib.metadata as md
import os
import re
import subprocess
import sys

import pytest

from conftest import REPO_ROOT

ENV_SH = REPO_ROOT / "scripts" / "env.sh"


def _sourced_env(extra: dict[str, str] | None = None, script: str = "") -> dict[str, str]:
    """Environment after `source scripts/env.sh` in a clean bash (set -euo pipefail, like our scripts)."""
    base = {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": os.environ.get("HOME", "/root")}
    base.update(extra or {})
    out = subprocess.run(
        ["bash", "-c", f"set -euo pipefail; source '{ENV_SH}'; {script} env -0"],
        env=base,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    return dict(item.split("=", 1) for item in out.split("\0") if "=" in item)


def test_env_sh_confines_dds_and_makes_packages_importable():
    env = _sourced_env()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(REPO_ROOT / "config" / "fastdds_localhost.xml")
    assert 100 <= int(env["ROS_DOMAIN_ID"]) <= 200
    assert str(REPO_ROOT / ".venv") in env["AMENT_PREFIX_PATH"].split(":")
    assert env["FLEXARM_ROOT"] == str(REPO_ROOT)
    probe = subprocess.run(
        ["python", "-c", "import flexarm_bringup, flexarm_model; import rclpy; print('ok')"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert probe.returncode == 0 and probe.stdout.strip() == "ok", probe.stderr


def test_env_sh_keeps_a_user_domain_and_is_idempotent():
    env = _sourced_env({"ROS_DOMAIN_ID": "42"}, script=f"source '{ENV_SH}';")
    assert env["ROS_DOMAIN_ID"] == "42"
    for var in ("AMENT_PREFIX_PATH", "PYTHONPATH"):
        parts = env[var].split(":")
        assert len(parts) == len(set(parts)), f"{var} has duplicates after sourcing twice: {parts}"


def test_env_sh_network_opt_in_keeps_user_dds_settings():
    env = _sourced_env({"FLEXARM_DDS_NETWORK": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env


def _check(tmp_path, text: str) -> subprocess.CompletedProcess:
    req = tmp_path / "requirements.txt"
    req.write_text(text)
    return subprocess.run(
        [sys.executable, str(REPO_ROOT / "scripts" / "check_requirements.py"), str(req)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_check_requirements_accepts_installed_pins(tmp_path):
    pytest_version = md.version("pytest")
    torch_public = md.version("torch").split("+")[0]  # 2.13.0+cpu satisfies torch==2.13.0
    ok = _check(
        tmp_path,
        f"# comment\npytest=={pytest_version}\ntorch=={torch_public}\n"
        f"ros-jazzy-rclpy[fastrtps]=={md.version('ros-jazzy-rclpy')}\nPyYAML\n",
    )
    assert ok.returncode == 0, ok.stderr


@pytest.mark.parametrize(
    "line, message",
    [
        ("pytest==0.0.1", "pinned"),
        ("surely-not-installed-flexarm-pkg==1.0", "not installed"),
        ("stable_baselines3==0.0", "pinned"),
    ],
)
def test_check_requirements_reports_drift(tmp_path, line, message):
    bad = _check(tmp_path, line + "\n")
    assert bad.returncode == 1 and message in bad.stderr


def test_repository_requirements_are_satisfied_here():
    assert _check_file(REPO_ROOT / "requirements.txt") == 0


def _check_file(path) -> int:
    return subprocess.run(
        [sys.executable, str(REPO_ROOT / "scripts" / "check_requirements.py"), str(path)],
        capture_output=True,
        timeout=60,
    ).returncode


def test_torch_pin_is_exact():
    pins = (REPO_ROOT / "requirements.txt").read_text()
    assert re.search(r"^torch==2\.13\.0$", pins, re.M)


def test_readme_quick_start_is_two_commands_and_ci_runs_the_test_one():
    readme = (REPO_ROOT / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1]
    block = re.search(r"```(?:bash|sh)?\n(.*?)```", section, re.S).group(1)
    commands = [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    assert commands == ["./scripts/quickstart.sh", "./scripts/run_tests.sh"]
    ci = (REPO_ROOT / ".ci" / "run").read_text()
    assert re.search(r"^exec \./scripts/run_tests\.sh$", ci, re.M), ci
    for script in ("scripts/quickstart.sh", "scripts/run_tests.sh", "scripts/setup.sh", "scripts/flexarm"):
        assert os.access(REPO_ROOT / script, os.X_OK), f"{script} is not executable"


def test_pytest_ini_marks_slow_sets_timeout_and_skips_benchmarks():
    ini = configparser.ConfigParser()
    ini.read(REPO_ROOT / "pytest.ini")
    cfg = ini["pytest"]
    assert "slow:" in cfg["markers"]
    assert int(cfg["timeout"]) > 0
    assert "benchmarks" in cfg["norecursedirs"].split()
    collected = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "--collect-only",
            "-q",
            "-p",
            "no:cacheprovider",
            str(REPO_ROOT / "benchmarks"),
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    # Given explicitly, pytest looks inside but finds no test_* files: benchmarks hold scripts only.
    assert "benchmarks/" not in "\n".join(ln for ln in collected.stdout.splitlines() if "::" in ln)


def _ws(tmp_path, pkg: str, test_file: bool, xml: str | None):
    src = tmp_path / "src" / pkg
    (src / "test").mkdir(parents=True)
    (src / "package.xml").write_text("<package/>")
    if test_file:
        (src / "test" / "test_a.py").write_text("def test_a():\n    pass\n")
    if xml is not None:
        (tmp_path / "build" / pkg).mkdir(parents=True)
        (tmp_path / "build" / pkg / "pytest.xml").write_text(xml)
    return tmp_path


@pytest.mark.parametrize(
    "test_file, xml, expect_rc, message",
    [
        (True, '<testsuites><testsuite tests="3" skipped="0"/></testsuites>', 0, ""),
        (True, '<testsuites><testsuite tests="0" skipped="0"/></testsuites>', 1, "collected no test (exit 5)"),
        (True, '<testsuite tests="2" skipped="2"/>', 1, "all 2 tests were skipped"),
        (True, None, 1, "no test results"),
        (True, "<testsuites", 1, "unreadable"),
        (False, None, 0, ""),
    ],
)
def test_check_test_results(tmp_path, test_file, xml, expect_rc, message):
    ws = _ws(tmp_path, "pkg_a", test_file, xml)
    res = subprocess.run(
        [sys.executable, str(REPO_ROOT / "scripts" / "check_test_results.py"), str(ws)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == expect_rc, res.stdout + res.stderr
    assert message in res.stdout
    if not test_file:
        assert "has no tests" in res.stderr
