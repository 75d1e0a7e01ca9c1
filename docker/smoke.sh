#!/usr/bin/env bash
# Smoke test of the docker image, meant to run inside it (it needs the full ROS 2 install):
#
#   docker build -f docker/Dockerfile -t flexarm . && docker run --rm flexarm /ws/docker/smoke.sh
#
# 1. `ros2 launch flexarm_bringup sim_rig.launch.py` (plant + drivers, loopback DDS);
# 2. `ros2 topic echo /tip_deflection --once`, `flexarm topic echo ... --once`, `flexarm topic hz`,
#    `flexarm param get`;
# 3. `ros2 bag record` (mcap) and the project's recorder (`flexarm record`, zstd chunks) for a
#    few seconds each, then `ros2 bag info` on both bags: rosbag2 reads what flexarm writes;
# 4. stops the launch. Exit 0 only if every step passed.
set -euo pipefail

if [ -z "${FLEXARM_ROOT:-}" ]; then
    # shellcheck disable=SC1091
    source /opt/ros/jazzy/setup.bash
    # shellcheck disable=SC1091
    source /ws/scripts/env.sh
fi
OUT="$(mktemp -d /tmp/flexarm-smoke.XXXXXX)"
SECONDS_RECORD="${SMOKE_RECORD_SECONDS:-5}"
log() { echo "[smoke] $*"; }
fail() { echo "[smoke] FAILED: $*" >&2; exit 1; }

# Run "$@" until it succeeds, at most $1 seconds.
retry() {
    local limit="$1" t0
    shift
    t0=$(date +%s)
    until "$@"; do
        [ $(( $(date +%s) - t0 )) -lt "$limit" ] || return 1
        sleep 2
    done
}

log "ROS_DOMAIN_ID=$ROS_DOMAIN_ID, output in $OUT"
setsid ros2 launch flexarm_bringup sim_rig.launch.py >"$OUT/launch.log" 2>&1 &
LAUNCH=$!
cleanup() {
    kill -INT -- "-$LAUNCH" 2>/dev/null || true
    sleep 3
    kill -KILL -- "-$LAUNCH" 2>/dev/null || true
    ros2 daemon stop >/dev/null 2>&1 || true
}
trap cleanup EXIT

log "1. sim_rig launched (pid $LAUNCH); waiting for /tip_deflection"
retry 90 timeout 20 ros2 topic echo /tip_deflection --once >"$OUT/echo_ros2.txt" \
    || { tail -n 40 "$OUT/launch.log" >&2; fail "ros2 topic echo /tip_deflection --once"; }
grep -q "tip_deflection" "$OUT/echo_ros2.txt" || fail "no tip_deflection message"
log "2. ros2 topic echo /tip_deflection --once: ok"
flexarm() { python3 -m flexarm_tools.cli "$@"; }
flexarm topic echo /tip_deflection --once --wait 30 >"$OUT/echo_flexarm.txt" || fail "flexarm topic echo"
flexarm topic hz /joint_states --duration 3 --wait 30 | tail -n 2 || fail "flexarm topic hz"
flexarm param get plant rate_hz --wait 30 || fail "flexarm param get"

log "3. bags"
ros2 bag record -s mcap -o "$OUT/ros2_bag" /joint_states /tip_deflection >"$OUT/ros2_record.log" 2>&1 &
REC=$!
sleep "$SECONDS_RECORD"
kill -INT "$REC"
wait "$REC" || true
ros2 bag info "$OUT/ros2_bag" | tee "$OUT/ros2_bag_info.txt"
grep -q "/joint_states" "$OUT/ros2_bag_info.txt" || fail "ros2 bag info on the ros2 bag"

flexarm record -o "$OUT/flexarm_bag" --duration "$SECONDS_RECORD" || fail "flexarm record"
ros2 bag info "$OUT/flexarm_bag" | tee "$OUT/flexarm_bag_info.txt"
grep -Eq "Messages: +[1-9]" "$OUT/flexarm_bag_info.txt" || fail "ros2 bag info on flexarm's zstd bag"
python3 -m flexarm_tools.bag_cli info "$OUT/flexarm_bag" | head -n 3

log "all steps passed"
