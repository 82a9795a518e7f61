#!/usr/bin/env bash
# The stack on the real robot: the same services as in simulation, without the simulator. The camera
# service reads the robot's camera; the mux publishes ROBOT_CMD for the robot's driver; the driver
# publishes DEPTH.
#
#   deploy/start-robot.sh --camera-source 0                       # V4L2 device 0
#   deploy/start-robot.sh --camera-source "rtsp://camera/stream" --mode shared
#   deploy/start-robot.sh --dry-run runs/some-run/run.lcmlog      # no hardware: replay a recorded log
#   deploy/start-robot.sh --help                                  # this wrapper's defaults, then every flag
#
# Driver contract (what the robot's driver must do; see README "Robot driver contract"):
#   subscribe ROBOT_CMD (aquatrack.robot_cmd_t, 25 Hz, from the mux only): speed_m_s forward [m/s],
#   roll/pitch/yaw rates [rad/s] (positive: right side down, nose down, turn right), heave_m_s [m/s]
#   (positive up); stop the gait when no ROBOT_CMD came for 200 ms; publish DEPTH (depth_t) at >= 10 Hz.
#
# The real run uses the robot's own LCM network (LCM_DEFAULT_URL, default udpm ttl=0: this host only);
# a dry run happens in a private network namespace, like the simulator, wherever --dry-run stands.
set -euo pipefail
# a signal before the launcher runs (set-up, argument handling) ends the script at once, in one line, with 128 + its number,
# whatever the child it interrupted did with it; the launcher, exec'd below, handles its own from its first line
stopped() { echo "start-robot: stopped by $1 while starting; nothing had started" >&2; exit "$2"; }
trap 'stopped SIGINT 130' INT
trap 'stopped SIGTERM 143' TERM
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

# Safe defaults on a robot, each printed at start and overridable by a later flag: the PIDs alone, no
# online learning, no exploration by the DQN or the shield, the CNN detector, recording on, the command
# channels authenticated with a per-run key (the robot's driver gets the key file's path; README).
safe=(--target robot --mode pid_only --training false --bus-auth --extra "mux:--random-action-prob=0.0"
      --extra "dqn:--epsilon-start=0.0" --extra "dqn:--epsilon-end=0.0")

usage() {
    cat <<'TEXT'
usage: deploy/start-robot.sh [--dry-run LOG] [launcher flags]

Runs camera, detector, PID, DQN, spiral search and mux for the robot (no simulator).

This wrapper's defaults (a later flag overrides each):
  --mode pid_only                  the PIDs drive; --mode shared or rl_only lets the DQN drive
  --training false                 the DQN does not learn online; --training true to learn
  DQN exploration off              (--extra dqn:--epsilon-start=0.0 --extra dqn:--epsilon-end=0.0)
  shield exploration off           (--extra mux:--random-action-prob=0.0; 0.3 in simulation)
  --backend cnn                    detector on the camera images (a dry run picks the log's own)
  --camera-source 0                the OpenCV camera source (device index, URL or file)
  recording on                     runs/<date-time>/run.lcmlog
  --bus-auth                       ROBOT_CMD, SIM_CONTROL and the rate proposals carry an HMAC-SHA256 tag
                                   with a key made for the run (mode 0600); --no-bus-auth turns it off

  --dry-run LOG   anywhere among the flags: no hardware, replay LOG's frames (CAMERA_IMAGE, or
                  ORACLE_DETECTIONS from a simulator run with the oracle backend) and DEPTH on a
                  private bus, paced by the messages' own time (--replay-speed 1; 0: as fast as
                  possible). Open loop: the report gives the ROBOT_CMD rate, latency and mux reasons.

The launcher's flags follow (sim-only flags have no effect here).
TEXT
}

dry_log=""
rest=()
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run)
            [ $# -ge 2 ] || { echo "start-robot: --dry-run needs a LOG: --dry-run runs/<run>/run.lcmlog" >&2; exit 2; }
            dry_log=$2
            shift 2
            ;;
        --dry-run=*)
            dry_log=${1#--dry-run=}
            shift
            ;;
        -h|--help)
            usage
            "$root/deploy/setup-env.sh"
            "$root/.venv/bin/python" -m services.launcher --help | sed -n '/^options:/,$p'
            exit 0
            ;;
        *)
            rest+=("$1")
            shift
            ;;
    esac
done
"$root/deploy/setup-env.sh"
echo "start-robot: mode pid_only, DQN learning off, DQN and shield exploration off unless the flags below say otherwise: ${rest[*]:-(none)}"
# from here to the launcher's first line (the namespace's set-up, the interpreter's own start) the stop signals
# are blocked, not lost: they wait, pending, until the launcher's handler is in place and unblocks them
# (services/runtime/early_signals.py), so a signal in that window too ends the run in one line with 128 + its
# number. env --block-signal: GNU coreutils 8.31 or later; without it the window stays open, as before.
block=()
env --block-signal=INT true 2>/dev/null && block=(env --block-signal=INT,TERM,HUP)
if [ -n "$dry_log" ]; then
    export AQUATRACK_ALLOW_TTL0=1
    exec ${block[@]+"${block[@]}"} "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -S -m services.launcher \
        "${safe[@]}" \
        --replay "$dry_log" ${rest[@]+"${rest[@]}"}
fi
exec ${block[@]+"${block[@]}"} "$root/.venv/bin/python" -S -m services.launcher "${safe[@]}" --backend cnn \
    ${rest[@]+"${rest[@]}"}
