"""Static checks: the Python lint, and what cannot run here: shell scripts, the Dockerfile, the Fast DDS profile.

shellcheck and hadolint come from PyPI wheels that carry the binaries
(pinned in requirements.txt), so these checks need no system package.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import REPO_ROOT

BIN = Path(sys.executable).parent
SHELL_SCRIPTS = sorted(
    [p for p in (REPO_ROOT / "scripts").iterdir() if p.suffix == ".sh" or p.name == "flexarm"]
    + [REPO_ROOT / ".ci" / "run", REPO_ROOT / "docker" / "entrypoint.sh", REPO_ROOT / "docker" / "smoke.sh"]
)
DOCKERFILE = REPO_ROOT / "docker" / "Dockerfile"


def _tool(name: str) -> str:
    path = BIN / name
    assert path.is_file(), f"{name} missing from the venv: scripts/setup.sh installs it (requirements.txt)"
    return str(path)


@pytest.mark.parametrize("script", SHELL_SCRIPTS, ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_shellcheck(script):
    res = subprocess.run(
        [_tool("shellcheck"), "-x", "-S", "warning", str(script)],
        cwd=script.parent,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stdout + res.stderr


def test_ruff_lint():
    """The whole tree against ruff.toml (pyflakes, pycodestyle, bugbear, import order)."""
    res = subprocess.run(
        [_tool("ruff"), "check", "--no-cache", "--output-format", "concise", str(REPO_ROOT)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr


def _test_files() -> list[Path]:
    return sorted((REPO_ROOT / "tests").glob("test_*.py")) + sorted(
        (REPO_ROOT / "ros2_ws" / "src").glob("*/test/test_*.py")
    )


def test_pytest_marks_sit_on_tests():
    """A @pytest.mark on a helper does nothing, silently: the test below it runs without its mark
    (a timeout of 900 s becomes the default 180 s)."""
    misplaced = []
    for path in _test_files():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) or node.name.startswith("test"):
                continue
            for dec in node.decorator_list:
                if "pytest.mark." in ast.unparse(dec):
                    misplaced.append(f"{path.relative_to(REPO_ROOT)}:{node.lineno} {node.name}")
    assert not misplaced, misplaced


def test_ruff_format():
    """The whole tree is as `ruff format` writes it (ruff.toml: line length 120)."""
    res = subprocess.run(
        [_tool("ruff"), "format", "--check", "--no-cache", str(REPO_ROOT)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr


def test_hadolint():
    res = subprocess.run([_tool("hadolint"), "--no-color", str(DOCKERFILE)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


def _instructions(text: str) -> list[tuple[str, str]]:
    joined = re.sub(r"\\\n", " ", text)
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def test_dockerfile_builds_the_workspace_on_ros_jazzy():
    ins = _instructions(DOCKERFILE.read_text())
    ops = [op for op, _ in ins]
    assert ins[0] == ("FROM", "ros:jazzy")
    runs = [arg for op, arg in ins if op == "RUN"]
    torch = [r for r in runs if "torch==" in r]
    assert torch and "--index-url https://download.pytorch.org/whl/cpu" in torch[0] and "torch==2.13.0" in torch[0]
    # The pins come from requirements.txt itself (no second list to drift), ROS wheels excluded.
    assert any("requirements.txt" in r and "pip install -r" in r for r in runs)
    assert any("ros-jazzy-rosbag2" in r and "ros-jazzy-launch-ros" in r for r in runs)
    copies = [arg for op, arg in ins if op == "COPY"]
    for src in ("requirements.txt", "config", "scripts", "ros2_ws/src", "docker/entrypoint.sh"):
        assert any(c.split()[0] == src for c in copies), f"COPY {src} missing"
    build = [r for r in runs if "colcon build" in r]
    assert build and "/opt/ros/jazzy/setup.bash" in build[0]
    # The workspace must be copied before it is built, requirements before they are installed.
    assert ops.index("ENTRYPOINT") > max(i for i, (op, a) in enumerate(ins) if "colcon build" in a)
    entry = (REPO_ROOT / "docker" / "entrypoint.sh").read_text()
    assert "source /opt/ros/jazzy/setup.bash" in entry and "source /ws/scripts/env.sh" in entry
    assert 'exec "$@"' in entry
    ignore = (REPO_ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignore and "ros2_ws/install" in ignore


def test_requirements_used_by_docker_keep_torch_pinned():
    req = (REPO_ROOT / "requirements.txt").read_text().splitlines()
    kept = [ln for ln in req if not re.match(r"^(ros-jazzy-|colcon-common-extensions|torch==)", ln)]
    assert not any(ln.startswith("torch") for ln in kept)
    assert any(ln.startswith("stable_baselines3==") for ln in kept)  # depends on torch: satisfied by 2.13.0


NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_fastdds_profile_is_loopback_udp_plus_shm_only():
    root = ET.parse(REPO_ROOT / "config" / "fastdds_localhost.xml").getroot()
    transports = {
        t.findtext("f:transport_id", namespaces=NS): t for t in root.iterfind(".//f:transport_descriptor", NS)
    }
    kinds = sorted(t.findtext("f:type", namespaces=NS) for t in transports.values())
    assert kinds == ["SHM", "UDPv4"]
    udp = next(t for t in transports.values() if t.findtext("f:type", namespaces=NS) == "UDPv4")
    assert [a.text for a in udp.iterfind("f:interfaceWhiteList/f:address", NS)] == ["127.0.0.1"]
    participants = root.findall(".//f:participant", NS)
    assert len(participants) == 1 and participants[0].get("is_default_profile") == "true"
    rtps = participants[0].find("f:rtps", NS)
    assert rtps.findtext("f:useBuiltinTransports", namespaces=NS) == "false"
    used = [t.text for t in rtps.iterfind("f:userTransports/f:transport_id", NS)]
    assert sorted(used) == sorted(transports)
