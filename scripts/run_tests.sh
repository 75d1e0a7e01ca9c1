#!/usr/bin/env bash
# Run flexarm's whole test suite: package tests (colcon test over ros2_ws) and
# cross-package integration tests (pytest tests/). Exit non-zero if anything failed.
#
#   scripts/run_tests.sh [--fast] [--no-setup] [--packages-only | --tests-only]
#
#   --fast           skip tests marked slow (CI always runs them)
#   --no-setup       do not run scripts/setup.sh first (venv + colcon build)
#   --packages-only  only colcon test;  --tests-only: only pytest tests/
#
# A package with test files whose run collects no test (pytest exit 5) fails,
# as does an empty tests/ run. Benchmarks are never collected (pytest.ini).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT" || exit 1
FAST=0 SETUP=1 PACKAGES=1 TESTS=1
for arg in "$@"; do
    case "$arg" in
        --fast) FAST=1 ;;
        --no-setup) SETUP=0 ;;
        --packages-only) TESTS=0 ;;
        --tests-only) PACKAGES=0 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        *) echo "run_tests.sh: unknown argument $arg" >&2; exit 2 ;;
    esac
done

T0=$(date +%s)
phase_times=()
stamp() { phase_times+=("$1: $(( $(date +%s) - $2 )) s"); }

if [ "$SETUP" = 1 ]; then
    t=$(date +%s)
    scripts/setup.sh || { echo "[run_tests] setup failed" >&2; exit 1; }
    stamp setup "$t"
fi
# shellcheck disable=SC1091
source scripts/env.sh
# A domain of this run's own (tests pick their own on top of it).
export ROS_DOMAIN_ID=$((100 + RANDOM % 101))
MARK=() COLCON_PYTEST=()
if [ "$FAST" = 1 ]; then
    MARK=(-m "not slow")
    # colcon wants a leading space on pytest options that look like its own.
    COLCON_PYTEST=(--pytest-args " -m" "not slow")
fi

failures=()
# Without a terminal (CI) each phase has a hard limit: a hang fails the run instead of
# holding it until CI's own limit (colcon or pytest and their children get SIGTERM, then
# SIGKILL). At a terminal there is none: timeout(1) would take the run out of the
# terminal's foreground group, and Ctrl-C would no longer reach it.
PACKAGES_LIMIT_S=${FLEXARM_PACKAGES_LIMIT_S:-1800}
TESTS_LIMIT_S=${FLEXARM_TESTS_LIMIT_S:-2400}
PACKAGES_TIMEOUT=() TESTS_TIMEOUT=()
if [ ! -t 0 ]; then
    PACKAGES_TIMEOUT=(timeout -k 30 "$PACKAGES_LIMIT_S")
    TESTS_TIMEOUT=(timeout -k 30 "$TESTS_LIMIT_S")
fi

if [ "$PACKAGES" = 1 ]; then
    t=$(date +%s)
    echo "[run_tests] colcon test (ros2_ws), ROS_DOMAIN_ID=$ROS_DOMAIN_ID"
    (
        cd ros2_ws || exit 1
        # Fresh results only: colcon test-result reads every pytest.xml under build/.
        find build -maxdepth 2 -name pytest.xml -delete 2>/dev/null
        "${PACKAGES_TIMEOUT[@]}" colcon test --base-paths src --executor sequential --event-handlers console_direct+ \
            "${COLCON_PYTEST[@]}"
    )
    rc_test=$?
    [ "$rc_test" = 124 ] && failures+=("colcon test: over its ${PACKAGES_LIMIT_S} s limit, stopped")
    [ "$rc_test" = 0 ] || failures+=("colcon test exited $rc_test")
    (cd ros2_ws && colcon test-result --test-result-base build --verbose)
    rc_result=$?
    [ "$rc_result" = 0 ] || failures+=("colcon test-result: failures or errors in package tests")
    # colcon passes pytest's exit 5 (no tests collected): catch packages whose tests vanished.
    python scripts/check_test_results.py ros2_ws || failures+=("package tests missing (see above)")
    stamp "package tests" "$t"
fi

if [ "$TESTS" = 1 ]; then
    t=$(date +%s)
    echo "[run_tests] pytest tests/ (cross-package integration)"
    "${TESTS_TIMEOUT[@]}" python -m pytest tests/ -p no:cacheprovider "${MARK[@]}"
    rc=$?
    case "$rc" in
        0) ;;
        124) failures+=("pytest tests/: over its ${TESTS_LIMIT_S} s limit, stopped") ;;
        5) failures+=("pytest tests/: no tests collected") ;;
        *) failures+=("pytest tests/ exited $rc") ;;
    esac
    stamp "integration tests" "$t"
fi

echo "[run_tests] ---- summary ----"
for p in "${phase_times[@]}"; do echo "[run_tests] $p"; done
echo "[run_tests] total: $(( $(date +%s) - T0 )) s"
if [ "${#failures[@]}" -gt 0 ]; then
    for f in "${failures[@]}"; do echo "[run_tests] FAILED: $f"; done
    exit 1
fi
echo "[run_tests] all tests passed"
