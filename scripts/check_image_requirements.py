"""Do the pinned requirements resolve for the docker image's Python? Checked against PyPI.

    python scripts/check_image_requirements.py [--json]

The image (docker/Dockerfile: ros:jazzy = Ubuntu 24.04) runs Python 3.12 and apt's numpy
1.26.4, where this machine runs 3.11 and numpy 2.4.6, and it cannot be built here. What
can be checked here, with pip against PyPI and nothing installed:

1. the set the Dockerfile installs (requirements.txt without the ROS wheels, colcon, torch and
   numpy, numpy constrained to apt's version) resolves, dependencies included, to wheels for
   CPython 3.12 on manylinux x86_64 (``pip install --dry-run --only-binary=:all: --target``);
   stable_baselines3 is resolved on its own (``--no-deps``) because it pulls torch, which the
   image takes from the PyTorch CPU index (not reachable here; PyPI's torch brings the CUDA
   stack), and its declared requirements are checked against the pins;
2. torch==2.13.0 is published for CPython 3.12 on manylinux x86_64 (the index, no download).

Exit 0 if all hold, 1 if something does not resolve (what pip said is printed), 3 if PyPI
could not be reached (nothing was concluded). The downloads are PyPI wheels into a
temporary directory (about 150 MB, a minute), thrown away after.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: ros:jazzy (Ubuntu 24.04 noble): python3 3.12, python3-numpy 1.26.4
IMAGE_PYTHON = "3.12"
IMAGE_NUMPY = "1.26.4"
#: the lines the Dockerfile's grep leaves out (keep equal to docker/Dockerfile)
DOCKER_EXCLUDE = r"^(ros-jazzy-|colcon-common-extensions|torch==|numpy==)"
#: taken from elsewhere in the image: resolved separately below
SEPARATE = ("stable_baselines3", "stable-baselines3")
PLATFORMS = (
    "manylinux_2_39_x86_64",
    "manylinux_2_35_x86_64",
    "manylinux_2_28_x86_64",
    "manylinux_2_27_x86_64",
    "manylinux_2_24_x86_64",
    "manylinux_2_17_x86_64",
    "manylinux2014_x86_64",
    "manylinux_2_5_x86_64",
    "manylinux1_x86_64",
    "linux_x86_64",
)
NETWORK_ERRORS = (
    "NewConnectionError",
    "Network is unreachable",
    "Temporary failure in name resolution",
    "Max retries exceeded",
    "ConnectTimeout",
    "ReadTimeoutError",
)


class Unreachable(RuntimeError):
    pass


def docker_requirements(path: Path = ROOT / "requirements.txt") -> list[str]:
    """requirements.txt as the Dockerfile's grep leaves it (comments dropped)."""
    out = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line and not re.match(DOCKER_EXCLUDE, line):
            out.append(line)
    return out


def pin_of(reqs: list[str], name: str) -> str | None:
    norm = lambda s: re.sub(r"[-_.]+", "-", s).lower()  # noqa: E731
    for r in reqs:
        m = re.match(r"^([A-Za-z0-9._-]+)(\[[^\]]*\])?==([^\s;]+)", r)
        if m and norm(m.group(1)) == norm(name):
            return m.group(3)
    return None


def _pip(args: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pip", *args]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0 and any(e in res.stdout + res.stderr for e in NETWORK_ERRORS):
        raise Unreachable((res.stdout + res.stderr)[-2000:])
    return res


def _target_args(tmp: str, python: str) -> list[str]:
    args = [
        "--dry-run",
        "--target",
        tmp,
        "--python-version",
        python,
        "--implementation",
        "cp",
        "--only-binary=:all:",
        "--no-input",
    ]
    for p in PLATFORMS:
        args += ["--platform", p]
    return args


def _dry_install(
    tmp: Path, name: str, lines: list[str], python: str, *extra: str
) -> tuple[subprocess.CompletedProcess, list[dict]]:
    """pip's dry-run install of the requirement ``lines`` for ``python`` (target and files
    named ``name`` under ``tmp``); pip's result and its report's installs ([] if it failed)."""
    req, report = tmp / f"{name}.txt", tmp / f"{name}.json"
    req.write_text("\n".join(lines) + "\n")
    res = _pip(["install", *_target_args(str(tmp / name), python), *extra, "--report", str(report), "-r", str(req)])
    return res, (json.loads(report.read_text())["install"] if res.returncode == 0 else [])


def resolve(reqs: list[str], python: str = IMAGE_PYTHON, numpy: str = IMAGE_NUMPY) -> dict:
    """Resolve the image's pip set; returns {'ok': bool, 'installs': {name: version}, 'log': str}."""
    main = [r for r in reqs if not any(r.lower().startswith(s.lower()) for s in SEPARATE)]
    sep = [r for r in reqs if r not in main]
    out: dict = {"python": python, "numpy": numpy, "checks": []}
    with tempfile.TemporaryDirectory() as tmp:
        res, report = _dry_install(Path(tmp), "req", main + [f"numpy=={numpy}"], python)
        ok = res.returncode == 0
        installs = {i["metadata"]["name"]: i["metadata"]["version"] for i in report}
        out["checks"].append(
            {
                "what": f"{len(main)} pins + numpy=={numpy}, with dependencies, cp{python}",
                "ok": ok,
                "tail": "" if ok else (res.stdout + res.stderr)[-3000:],
            }
        )
        for r in sep:
            res, report = _dry_install(Path(tmp), "sep", [r], python, "--no-deps")
            ok = res.returncode == 0
            problems = []
            if ok:
                meta = report[0]["metadata"]
                installs[meta["name"]] = meta["version"]
                problems = check_requires(
                    meta.get("requires_dist") or [],
                    {
                        **{k.lower(): v for k, v in installs.items()},
                        "torch": pin_of((ROOT / "requirements.txt").read_text().splitlines(), "torch") or "",
                    },
                    python,
                )
            out["checks"].append(
                {
                    "what": f"{r} (no deps) and its requirements against the pins",
                    "ok": ok and not problems,
                    "problems": problems,
                    "tail": "" if ok else (res.stdout + res.stderr)[-3000:],
                }
            )
    res = _pip(
        [
            "index",
            "versions",
            "torch",
            "--python-version",
            python,
            "--only-binary=:all:",
            "--platform",
            "manylinux_2_28_x86_64",
        ],
        timeout=120,
    )
    torch_pin = pin_of((ROOT / "requirements.txt").read_text().splitlines(), "torch")
    listed = re.search(r"Available versions: (.*)", res.stdout)
    have = [v.strip() for v in listed.group(1).split(",")] if listed else []
    out["checks"].append(
        {"what": f"torch=={torch_pin} published for cp{python} manylinux x86_64 (PyPI index)", "ok": torch_pin in have}
    )
    out["installs"] = installs
    out["ok"] = all(c["ok"] for c in out["checks"])
    return out


def check_requires(requires: list[str], have: dict[str, str], python: str) -> list[str]:
    """Requirements (PEP 508 strings) that the versions in ``have`` do not meet (markers
    evaluated for Linux x86_64 and ``python``; extras and packages not in ``have`` skipped)."""
    from packaging.requirements import Requirement
    from packaging.version import Version

    env = {
        "python_version": python,
        "python_full_version": python + ".0",
        "sys_platform": "linux",
        "platform_system": "Linux",
        "platform_machine": "x86_64",
        "implementation_name": "cpython",
        "os_name": "posix",
        "extra": "",
    }
    bad = []
    for text in requires:
        req = Requirement(text)
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        v = have.get(req.name.lower()) or have.get(req.name.lower().replace("_", "-"))
        if not v:
            continue
        if not req.specifier.contains(Version(v.split("+")[0]), prereleases=True):
            bad.append(f"{text}: have {req.name} {v}")
    return bad


def main(argv=None) -> int:
    as_json = "--json" in (argv if argv is not None else sys.argv[1:])
    try:
        out = resolve(docker_requirements())
    except Unreachable as exc:
        print(f"PyPI not reachable, nothing concluded:\n{exc}", file=sys.stderr)
        return 3
    if as_json:
        print(json.dumps(out, indent=2))
    else:
        for c in out["checks"]:
            print(f"{'ok  ' if c['ok'] else 'FAIL'} {c['what']}")
            for p in c.get("problems") or []:
                print(f"     {p}")
            if c.get("tail"):
                print(c["tail"])
        print(f"resolved {len(out['installs'])} packages for Python {out['python']} with numpy {out['numpy']}")
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
