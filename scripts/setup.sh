#!/usr/bin/env bash
# Set up flexarm: .venv with the pinned requirements, then colcon build of ros2_ws.
# Idempotent: an existing .venv whose installed versions match requirements.txt
# is re-used without touching the network; the workspace is always rebuilt
# (a few seconds; --symlink-install, so sources stay live between builds).
#
#   scripts/setup.sh [--no-build]
#
# Environment: PYTHON (interpreter for a new venv, default python3; must be 3.11:
# the ROS 2 Jazzy wheels are cp311), FLEXARM_TORCH_INDEX (optional extra pip
# index for torch, e.g. https://download.pytorch.org/whl/cpu).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
BUILD=1
for arg in "$@"; do
    case "$arg" in
        --no-build) BUILD=0 ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "setup.sh: unknown argument $arg" >&2; exit 2 ;;
    esac
done

log() { echo "[setup] $*"; }

if [ ! -x .venv/bin/python ]; then
    PY="${PYTHON:-python3}"
    if ! command -v "$PY" >/dev/null 2>&1; then
        echo "[setup] $PY not found: install Python 3.11 (Debian 12: apt-get install python3 python3-venv)" >&2
        exit 1
    fi
    ver="$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
    if [ "$ver" != "3.11" ]; then
        echo "[setup] $PY is Python $ver; the ROS 2 Jazzy wheels on PyPI need CPython 3.11 (set PYTHON=python3.11)" >&2
        exit 1
    fi
    log "creating .venv with $PY ($ver)"
    "$PY" -m venv .venv
fi

if .venv/bin/python scripts/check_requirements.py requirements.txt 2>/dev/null; then
    log ".venv up to date with requirements.txt"
else
    log "installing requirements.txt into .venv (first time: about 1.5 GB)"
    .venv/bin/python scripts/check_requirements.py requirements.txt || true
    extra=()
    if [ -n "${FLEXARM_TORCH_INDEX:-}" ]; then
        extra+=(--extra-index-url "$FLEXARM_TORCH_INDEX")
    fi
    # One resolver run over all pins keeps torch at exactly 2.13.0.
    .venv/bin/python -m pip install --no-input "${extra[@]}" -r requirements.txt
    .venv/bin/python scripts/check_requirements.py requirements.txt
fi

if [ "$BUILD" = 1 ]; then
    log "colcon build (ros2_ws)"
    # shellcheck disable=SC1091
    source scripts/env.sh
    # The venv is an ament prefix without colcon's local_setup files: keep it
    # out of the build's prefix chain (env.sh adds it back at run time).
    AMENT_PREFIX_PATH="$(printf '%s' "${AMENT_PREFIX_PATH:-}" | tr ':' '\n' | { grep -v -x -F "$ROOT/.venv" || true; } | paste -sd: -)"
    export AMENT_PREFIX_PATH
    [ -n "$AMENT_PREFIX_PATH" ] || unset AMENT_PREFIX_PATH
    cd ros2_ws
    mkdir -p log
    colcon build --symlink-install --base-paths src --event-handlers console_cohesion- summary+ \
        >"$ROOT/ros2_ws/log/flexarm_build.log" 2>&1 || {
        cat "$ROOT/ros2_ws/log/flexarm_build.log" >&2
        echo "[setup] colcon build failed (log above, also in ros2_ws/log/flexarm_build.log)" >&2
        exit 1
    }
    tail -n 3 "$ROOT/ros2_ws/log/flexarm_build.log"
fi
log "done"
