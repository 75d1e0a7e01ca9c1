#!/usr/bin/env bash
# First run on a fresh machine: set up (.venv + colcon build), then the demo.
#
#   ./scripts/quickstart.sh [flexarm demo options]
#
# The demo (flexarm demo) runs the beam model, then the simulated rig with
# drivers, controller, planner and recorder (raise and lower the arm, with a
# progress line per sim second), then the analysis of the recorded bag, and
# judges each move: settled (dynamic tip within 1 mm) and max dynamic tip
# deflection within the bound it prints (2 mm; see flexarm demo --help).
# Exit code: 0 pass, 1 a stage failed, 3 a move did not settle or exceeded
# the bound. Stages whose parts do not exist yet are skipped and listed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
exec scripts/flexarm demo "$@"
