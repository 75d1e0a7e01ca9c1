# shellcheck shell=bash
# flexarm environment: `source scripts/env.sh` (bash). Sourced by the other
# scripts, by tests (tests/conftest.py mirrors it) and usable by hand.
#
# Sets:
#   FLEXARM_ROOT                     repo root
#   VIRTUAL_ENV, PATH                .venv activated (if it exists)
#   AMENT_PREFIX_PATH, PYTHONPATH    ros2_ws/install/setup.bash if built, else the
#                                    package sources; the venv is always an ament prefix
#                                    (the pip ROS wheels install message type support there)
#   ROS_AUTOMATIC_DISCOVERY_RANGE    LOCALHOST
#   FASTRTPS_DEFAULT_PROFILES_FILE   config/fastdds_localhost.xml (UDP on 127.0.0.1 + SHM)
#   ROS_DOMAIN_ID                    kept if already set, else random in [100, 200]
#
# On the rig, to let DDS reach other hosts on purpose, set FLEXARM_DDS_NETWORK=1
# before sourcing: the discovery range and profile you set yourself are then kept.

_flexarm_src="${BASH_SOURCE[0]:-$0}"
FLEXARM_ROOT="$(cd "$(dirname "$_flexarm_src")/.." && pwd)"
export FLEXARM_ROOT
unset _flexarm_src

# Activate the venv unless it (or another one) already is.
if [ -f "$FLEXARM_ROOT/.venv/bin/activate" ] && [ "${VIRTUAL_ENV:-}" != "$FLEXARM_ROOT/.venv" ]; then
    # shellcheck disable=SC1091
    . "$FLEXARM_ROOT/.venv/bin/activate"
fi

_flexarm_prepend() {  # _flexarm_prepend VAR DIR: put DIR first in the :-list VAR, once
    local cur
    eval "cur=\"\${$1:-}\""
    case ":$cur:" in
        *":$2:"*) ;;
        *) if [ -n "$cur" ]; then eval "export $1=\"\$2:\$cur\""; else eval "export $1=\"\$2\""; fi ;;
    esac
}

# The workspace install if built, else the sources (development before a build).
if [ -f "$FLEXARM_ROOT/ros2_ws/install/setup.bash" ] && [ -n "${BASH_VERSION:-}" ]; then
    # colcon's setup scripts reference unset variables; callers may run `set -u`.
    case $- in *u*) _flexarm_nounset=1; set +u ;; *) _flexarm_nounset=0 ;; esac
    # shellcheck disable=SC1091
    . "$FLEXARM_ROOT/ros2_ws/install/setup.bash"
    [ "$_flexarm_nounset" = 1 ] && set -u
    unset _flexarm_nounset
else
    for _flexarm_pkg in "$FLEXARM_ROOT"/ros2_ws/src/*/; do
        _flexarm_prepend PYTHONPATH "${_flexarm_pkg%/}"
    done
    unset _flexarm_pkg
fi

# The pip ROS wheels live in the venv, which is an ament prefix nobody registers.
if [ -d "$FLEXARM_ROOT/.venv" ]; then
    case ":${AMENT_PREFIX_PATH:-}:" in
        *":$FLEXARM_ROOT/.venv:"*) ;;
        *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$FLEXARM_ROOT/.venv" ;;
    esac
fi
unset -f _flexarm_prepend

# DDS stays on this machine unless explicitly opened up.
if [ "${FLEXARM_DDS_NETWORK:-0}" != 1 ]; then
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    export FASTRTPS_DEFAULT_PROFILES_FILE="$FLEXARM_ROOT/config/fastdds_localhost.xml"
fi
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
    # A domain of this shell's own, so parallel runs on one machine do not cross-talk.
    ROS_DOMAIN_ID=$((100 + RANDOM % 101))
    export ROS_DOMAIN_ID
    case $- in
        *i*) echo "flexarm env: ROS_DOMAIN_ID=$ROS_DOMAIN_ID (export the same in other shells to see this graph)" >&2 ;;
    esac
fi
