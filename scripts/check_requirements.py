"""Exit 0 if the running interpreter has every pinned requirement of a requirements file.

    python scripts/check_requirements.py requirements.txt

Used by scripts/setup.sh to re-use an existing .venv without touching the
network. Compares installed distribution versions (importlib.metadata) with
``name==version`` pins; a local version suffix (torch 2.13.0+cpu) satisfies a
pin without one. Lines that are not exact pins are checked for presence only.
"""

from __future__ import annotations

import importlib.metadata as md
import re
import sys

_REQ = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*(==\s*([^\s;#]+))?")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def missing(path: str) -> list[str]:
    problems = []
    for raw in open(path, encoding="utf-8"):
        line = raw.split("#", 1)[0].strip()
        if not line or line.startswith("-"):
            continue
        m = _REQ.match(line)
        if not m:
            problems.append(f"unparsed requirement line: {line}")
            continue
        name, pin = m.group(1), m.group(4)
        try:
            have = md.version(_norm(name))
        except md.PackageNotFoundError:
            problems.append(f"{name}: not installed")
            continue
        if pin and have != pin and have.split("+", 1)[0] != pin:
            problems.append(f"{name}: {have} installed, {pin} pinned")
    return problems


if __name__ == "__main__":
    found = missing(sys.argv[1] if len(sys.argv) > 1 else "requirements.txt")
    for p in found:
        print(f"  {p}", file=sys.stderr)
    sys.exit(1 if found else 0)
