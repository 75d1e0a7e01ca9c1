"""After `colcon test`: fail for packages whose tests silently vanished.

    python scripts/check_test_results.py [ros2_ws]

colcon passes pytest's exit 5 (no tests collected) as success. A package with
test files (test/test_*.py, test/*_test.py) must report at least one test that
ran (not all skipped, unless FLEXARM_ALLOW_ALL_SKIPPED=1); a package without
test files gets a warning. Prints one line per problem and exits 1 if any.
"""

from __future__ import annotations

import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path


def problems(ws: Path) -> list[str]:
    found = []
    for package_xml in sorted(ws.glob("src/*/package.xml")):
        pkg_dir = package_xml.parent
        name = pkg_dir.name
        test_files = list(pkg_dir.glob("test/test_*.py")) + list(pkg_dir.glob("test/*_test.py"))
        if not test_files:
            print(f"[run_tests] warning: package {name} has no tests", file=sys.stderr)
            continue
        xml = ws / "build" / name / "pytest.xml"
        if not xml.is_file():
            found.append(f"package {name}: no test results ({xml} missing)")
            continue
        try:
            root = ET.parse(xml).getroot()
        except ET.ParseError as exc:
            found.append(f"package {name}: unreadable {xml}: {exc}")
            continue
        suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
        total = sum(int(s.get("tests", 0)) for s in suites)
        skipped = sum(int(s.get("skipped", 0)) for s in suites)
        if total == 0:
            found.append(f"package {name}: has test files but pytest collected no test (exit 5)")
        elif total == skipped and os.environ.get("FLEXARM_ALLOW_ALL_SKIPPED") != "1":
            found.append(f"package {name}: all {total} tests were skipped")
    return found


if __name__ == "__main__":
    ws = Path(sys.argv[1] if len(sys.argv) > 1 else "ros2_ws")
    issues = problems(ws)
    for line in issues:
        print(line)
    sys.exit(1 if issues else 0)
