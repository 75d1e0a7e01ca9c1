#!/usr/bin/env bash
# Container entry: ROS 2 Jazzy + the flexarm workspace + the project environment
# (loopback-only DDS unless FLEXARM_DDS_NETWORK=1; ROS_DOMAIN_ID kept if given).
set -eo pipefail
# shellcheck disable=SC1091
source /opt/ros/jazzy/setup.bash
# shellcheck disable=SC1091
source /ws/scripts/env.sh
exec "$@"
