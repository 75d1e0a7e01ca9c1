"""The docker image, as far as it can be checked without docker (issue 16, item 6).

Static: the Dockerfile installs the pip packages into a venv over apt's Python
(--system-site-packages), never over apt's files, keeps apt's numpy, builds with the venv's
Python, and ships the smoke script; hadolint and shellcheck run in test_static_checks.py.
Resolution (slow, PyPI): the pins the Dockerfile installs resolve for the image's Python 3.12
with apt's numpy 1.26.4 (scripts/check_image_requirements.py).
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from test_static_checks import DOCKERFILE, _instructions

from conftest import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "scripts"))
import check_image_requirements as cir  # noqa: E402


def _runs():
    return [a for op, a in _instructions(DOCKERFILE.read_text()) if op == "RUN"]


def test_pip_goes_into_a_venv_over_apts_python():
    text = DOCKERFILE.read_text()
    ins = _instructions(text)
    assert not any("PIP_BREAK_SYSTEM_PACKAGES" in a for op, a in ins)  # only the comment says why
    venv = [r for r in _runs() if "-m venv" in r]
    assert venv and "python3 -m venv --system-site-packages /ws/.venv" in venv[0]
    env = " ".join(a for op, a in ins if op == "ENV")
    assert "PATH=/ws/.venv/bin:$PATH" in env and "VIRTUAL_ENV=/ws/.venv" in env
    ops = [(op, a) for op, a in ins]
    i_venv = next(i for i, (op, a) in enumerate(ops) if op == "RUN" and "venv --system-site-packages" in a)
    i_pip = [i for i, (op, a) in enumerate(ops) if op == "RUN" and "pip install" in a]
    assert i_pip and min(i_pip) > i_venv  # every pip install runs in the venv
    assert any("python3-venv" in r for r in _runs())


def test_numpy_stays_apts_and_the_grep_is_the_checked_one():
    pip_run = next(r for r in _runs() if "requirements-docker.txt" in r and "pip install -r" in r)
    assert f"grep -v -E '{cir.DOCKER_EXCLUDE}' requirements.txt" in pip_run
    assert "numpy==" in cir.DOCKER_EXCLUDE
    assert 'import numpy; print(f"numpy=={numpy.__version__}")' in pip_run and "-c /tmp/constraints-apt.txt" in pip_run
    reqs = cir.docker_requirements()
    assert not any(re.match(r"^(numpy|torch|ros-jazzy-)", r) for r in reqs)
    assert "foxglove-sdk==0.30.3" in reqs and "rosbags==0.11.9" in reqs


def test_workspace_built_by_the_venvs_python_and_smoke_shipped():
    build = next(r for r in _runs() if "colcon build" in r)
    assert "python3 -m colcon build" in build  # the venv's python3 (PATH): its shebang in the scripts
    copies = [a for op, a in _instructions(DOCKERFILE.read_text()) if op == "COPY"]
    assert "docker/smoke.sh /ws/docker/smoke.sh" in copies
    smoke = (REPO_ROOT / "docker" / "smoke.sh").read_text()
    for step in (
        "ros2 launch flexarm_bringup sim_rig.launch.py",
        "ros2 topic echo /tip_deflection --once",
        "ros2 bag record",
        "ros2 bag info",
        "flexarm record",
        "flexarm topic echo",
    ):
        assert step in smoke, step


def test_requirement_checker_finds_a_conflict():
    have = {"numpy": "1.26.4", "gymnasium": "1.4.0", "torch": "2.13.0"}
    assert (
        cir.check_requires(
            ["numpy>=1.20", "gymnasium<1.5,>=0.29", "torch>=2.3,<3", "pandas; extra == 'extra'", "tqdm"], have, "3.12"
        )
        == []
    )
    bad = cir.check_requires(["numpy>=2.0", 'torch<2; python_version >= "3.10"'], have, "3.12")
    assert len(bad) == 2 and "numpy>=2.0" in bad[0]
    assert cir.check_requires(['numpy>=2; python_version < "3.9"'], have, "3.12") == []
    assert cir.pin_of(["stable_baselines3==2.9.2", "ros-jazzy-rclpy[fastrtps]==7.1.6"], "ros_jazzy_rclpy") == "7.1.6"


@pytest.mark.slow
def test_pinned_requirements_resolve_for_the_images_python():
    res = subprocess.run(
        [sys.executable, str(REPO_ROOT / "scripts" / "check_image_requirements.py")],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    if res.returncode == 3:
        pytest.skip("PyPI not reachable: " + res.stderr[-300:])
    assert res.returncode == 0, res.stdout + res.stderr
    assert "with numpy 1.26.4" in res.stdout
