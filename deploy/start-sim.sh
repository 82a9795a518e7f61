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
#   deploy/start-sim.sh --help              # every flag
#
# Creates .venv on first use. The report lands in runs/<date-time>/ (summary.md, summary.json,
# summary.png, run.lcmlog, one log file per service) unless --report-dir says otherwise.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/deploy/setup-env.sh"
export AQUATRACK_ALLOW_TTL0=1
exec "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -m services.launcher --target sim "$@"
