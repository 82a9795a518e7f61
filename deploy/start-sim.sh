#!/usr/bin/env bash
# The main job: the whole stack against the PyBullet simulator, every service its own process on an
# isolated bus (a private network namespace; ttl=0 on the host network only when no namespace can be
# made), supervised, recorded with lcm-logger, with a report folder at the end.
#
#   deploy/start-sim.sh                     # embedded default: 3 min simulated (4500 frames) in lockstep,
#                                           # random diver, shipped DQN policy in shared control
#   deploy/start-sim.sh --mode pid_only --frames 9000 --seed 3
#   deploy/start-sim.sh --backend cnn --fog-region left --confidence-weight 1.0
#   deploy/start-sim.sh --faulty-flipper right_rear --clock realtime
#   deploy/start-sim.sh --foxglove          # watch it live in Foxglove: ws://127.0.0.1:8765
#   deploy/start-sim.sh --help              # every flag
#
# Creates .venv on first use. The report lands in runs/<date-time>/ (summary.md, summary.json,
# summary.png, run.lcmlog, one log file per service) unless --report-dir says otherwise.
set -euo pipefail
# a signal before the launcher runs (set-up, argument handling) ends the script at once, in one line, with 128 + its number,
# whatever the child it interrupted did with it; the launcher, exec'd below, handles its own from its first line
stopped() { echo "start-sim: stopped by $1 while starting; nothing had started" >&2; exit "$2"; }
trap 'stopped SIGINT 130' INT
trap 'stopped SIGTERM 143' TERM
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/deploy/setup-env.sh"
for arg in "$@"; do
    if [ "$arg" = "--help" ] || [ "$arg" = "-h" ]; then
        echo "usage: deploy/start-sim.sh [launcher flags]"
        echo
        echo "The main job: the whole stack against the simulator on an isolated bus. With no flags: 4500 frames"
        echo "(3 min at 25 Hz) in lockstep, the random diver on the coupled model, oracle detections, the shipped"
        echo "DQN policy (H = 20) in shared control, learning online; ROBOT_CMD, SIM_CONTROL and the rate proposals"
        echo "authenticated with a per-run key (--bus-auth; --no-bus-auth turns it off). Every launcher flag below:"
        echo
        exec "$root/.venv/bin/python" -m services.launcher --help
    fi
done
export AQUATRACK_ALLOW_TTL0=1
# --foxglove [PORT]: the live server runs inside the private namespace; a relay on this side listens on the
# host's 127.0.0.1:PORT and reaches it through a Unix socket (services/tools/relay.py), seen from both sides
fox_port=""
args=("$@")
for i in "${!args[@]}"; do
    if [ "${args[$i]}" = "--foxglove" ]; then
        next="${args[$((i + 1))]:-}"
        if [[ "$next" =~ ^[0-9]+$ ]]; then fox_port=$next; else fox_port=8765; fi
    elif [[ "${args[$i]}" == --foxglove=* ]]; then
        fox_port=${args[$i]#--foxglove=}
    fi
done
# a relay only where the run gets a namespace of its own (as deploy/isolated-bus.sh decides): already inside
# one, or on the host network (ttl=0), the server's port is this side's
if [ "${AQUATRACK_ISOLATED:-0}" = 1 ] || ! { unshare -n true 2>/dev/null || unshare -rn true 2>/dev/null; }; then
    [ -n "$fox_port" ] && echo "start-sim: live in Foxglove at ws://127.0.0.1:$fox_port (Open connection > Foxglove WebSocket)"
    fox_port=""
fi
# from here to the launcher's first line (the namespace's set-up, the interpreter's own start) the stop signals
# are blocked, not lost: they wait, pending, until the launcher's handler is in place and unblocks them
# (services/runtime/early_signals.py), so a signal in that window too ends the run in one line with 128 + its
# number. env --block-signal: GNU coreutils 8.31 or later; without it the window stays open, as before.
block=()
env --block-signal=INT true 2>/dev/null && block=(env --block-signal=INT,TERM,HUP)
if [ -z "$fox_port" ]; then
    exec ${block[@]+"${block[@]}"} "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -S -m services.launcher \
        --target sim --bus-auth "$@"
fi
sock_dir=$(mktemp -d -t aquatrack-foxglove-XXXXXX)
export AQUATRACK_FOXGLOVE_SOCKET="$sock_dir/live.sock"
"$root/.venv/bin/python" -m services.tools.relay --tcp "127.0.0.1:$fox_port" --unix "$AQUATRACK_FOXGLOVE_SOCKET" \
    --listen tcp &
relay=$!
launcher=""
trap 'kill "$relay" 2>/dev/null; wait "$relay" 2>/dev/null; rm -rf "$sock_dir"' EXIT
trap '[ -n "$launcher" ] && kill -INT "$launcher" 2>/dev/null; [ -n "$launcher" ] || stopped SIGINT 130' INT
trap '[ -n "$launcher" ] && kill -TERM "$launcher" 2>/dev/null; [ -n "$launcher" ] || stopped SIGTERM 143' TERM
echo "start-sim: live in Foxglove at ws://127.0.0.1:$fox_port (Open connection > Foxglove WebSocket)"
${block[@]+"${block[@]}"} "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -S -m services.launcher --target sim \
    --bus-auth "$@" &
launcher=$!
status=0
wait "$launcher" || status=$?
while kill -0 "$launcher" 2>/dev/null; do  # a trapped signal interrupted the wait: wait for the launcher's end
    wait "$launcher" || status=$?
done
exit "$status"
