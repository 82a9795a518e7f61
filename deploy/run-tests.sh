#!/usr/bin/env bash
# The test command: sets up .venv when missing, then runs the whole test suite inside the isolated bus
# (a private network namespace). Extra arguments go to pytest, e.g. deploy/run-tests.sh -k sort -x
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/deploy/setup-env.sh"
exec "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -m pytest "$@"
