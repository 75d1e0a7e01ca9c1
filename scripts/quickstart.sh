#!/usr/bin/env bash
# First run on a fresh machine: set up (.venv + colcon build), then the demo.
#
#   ./scripts/quickstart.sh [flexarm demo options]
#
# The demo (flexarm demo) runs the beam model, then the simulated rig with
# drivers, controller, planner and recorder (raise and lower the arm), then
# the analysis of the recorded bag; stages whose parts do not exist yet are
# skipped and listed as such.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
exec scripts/flexarm demo "$@"
