#!/usr/bin/env bash
# The ROS 2 check: launch/ros2.toml (ros2_bridge in place of sim_camera) and an rclpy robot
# (tests/python/ros2_robot.py: Fast DDS, a depth camera replaying an exploration, a base
# executing /cmd_vel) inside a network namespace of their own, so that DDS discovery
# (multicast) stays on this machine. Passes when the rclpy side sees the episode reach its
# goal and plans arrive, and the bridge counted the bad input it was sent and stayed up.
# usage: .ci/ros2_episode.sh VNT VENV WORKDIR
set -euo pipefail
VNT=$1; VENV=$2; WORK=$3
NS="vntros$$"
mkdir -p "$WORK"
"$VNT" sim tum --bags data/val_bags_v1.json --bag 0 --out "$WORK/seq" --nav-map "$WORK/seq/nav.yaml" > /dev/null
ip netns add "$NS"
trap 'ip netns pids "$NS" 2>/dev/null | xargs -r kill -9 2>/dev/null; ip netns del "$NS" 2>/dev/null || true' EXIT
ip netns exec "$NS" ip link set lo up
ip netns exec "$NS" ip link set lo multicast on
ip netns exec "$NS" ip route add 224.0.0.0/4 dev lo
# The shipped manifest, with this build's binary, a stack name of its own and a run directory here.
sed -e "s|^cmd = \"vnt\"|cmd = \"$VNT\"|" -e "s|^name = \"ros2\"|name = \"ros2ci$$\"|" -e "s|^run_dir = .*|run_dir = \"$WORK/run\"|" \
  launch/ros2.toml > "$WORK/ros2.toml"
ip netns exec "$NS" "$VNT" launch "$WORK/ros2.toml" > "$WORK/launch.log" 2>&1 &
LAUNCHER=$!
status=0
ip netns exec "$NS" "$VENV/bin/python" tests/python/ros2_robot.py --sequence "$WORK/seq" --nav-map "$WORK/seq/nav.yaml" --timeout 300 \
  > "$WORK/robot.json" || status=$?
kill -INT "$LAUNCHER" 2>/dev/null || true
wait "$LAUNCHER" || true
cat "$WORK/robot.json"
STATS="$WORK/run/latest/ros2_bridge.json"
if [ "$status" = 0 ]; then
  "$VENV/bin/python" - "$STATS" <<'PY' || status=$?
import json, sys
s = json.load(open(sys.argv[1]))
print("ros2_bridge:", json.dumps(s))
rej = s["rejected"]
assert rej.get("/camera/depth/image_raw", 0) >= 2, f"the two bad images were not counted: {rej}"
assert rej.get("/goal_pose", 0) >= 1, f"the goal in an unknown frame was not counted: {rej}"
assert s["frames"] >= 600, f"only {s['frames']} exploration frames bridged"
PY
fi
if [ "$status" != 0 ]; then
  echo "ROS 2 episode check failed; launcher log:" >&2
  grep -v '^\s*$' "$WORK/launch.log" | tail -80 >&2
fi
exit "$status"
