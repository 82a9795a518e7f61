#!/usr/bin/env bash
# The stack on the real robot: the same services as in simulation, without the simulator. The camera
# service reads the robot's camera; the mux publishes ROBOT_CMD for the robot's driver; the driver
# publishes DEPTH. Conservative defaults: PID only (--mode shared or rl_only to let the DQN drive),
# the CNN detector (--backend yolo --extra detector:--yolo-model=PATH for your own YOLO), recording on.
#
#   deploy/start-robot.sh --camera-source 0                       # V4L2 device 0
#   deploy/start-robot.sh --camera-source "rtsp://camera/stream" --mode shared
#   deploy/start-robot.sh --dry-run runs/some-run/run.lcmlog      # no hardware: replay a recorded log
#                                                                 # (CAMERA_IMAGE/ORACLE_DETECTIONS, DEPTH)
#
# Driver contract (what the robot's driver must do; see README "Robot driver contract"):
#   subscribe ROBOT_CMD (aquatrack.robot_cmd_t, 25 Hz, from the mux only): speed_m_s forward [m/s],
#   roll/pitch/yaw rates [rad/s] (positive: right side down, nose down, turn right), heave_m_s [m/s]
#   (positive up); stop the gait when no ROBOT_CMD came for 200 ms; publish DEPTH (depth_t) at >= 10 Hz.
#
# The real run uses the robot's own LCM network (LCM_DEFAULT_URL, default udpm ttl=0: this host only);
# a dry run happens in a private network namespace, like the simulator.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/deploy/setup-env.sh"
args=(--target robot --mode pid_only --backend cnn)
if [ "${1:-}" = "--dry-run" ]; then
    [ $# -ge 2 ] || { echo "usage: $0 --dry-run LOG [launcher flags]" >&2; exit 2; }
    log=$2
    shift 2
    export AQUATRACK_ALLOW_TTL0=1
    exec "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -m services.launcher "${args[@]}" --replay "$log" "$@"
fi
exec "$root/.venv/bin/python" -m services.launcher "${args[@]}" "$@"
