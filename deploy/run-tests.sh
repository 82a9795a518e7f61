#!/usr/bin/env bash
# The test command: sets up .venv when missing, then runs the whole test suite inside the isolated bus
# (a private network namespace), after ruff. Extra arguments go to pytest, e.g. deploy/run-tests.sh -k sort -x
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/deploy/setup-env.sh"
# lint first (pyflakes, pycodestyle, import order, bugbear, complexity), then the import contract (who may
# import whom: [tool.importlinter] in pyproject.toml)
"$root/.venv/bin/ruff" check "$root"
"$root/.venv/bin/lint-imports" --config "$root/pyproject.toml" --no-cache
# AQUATRACK_TEST_WORKERS=2: two pytest workers, one per core (pytest-xdist), each test file whole on one worker so
# that a module's shared fixtures run once: about 16 min where one process takes about 23, but a bus test that
# compares a lockstep recording bit for bit can fail on a machine that loaded (README.md, Tests); CI runs one process
exec "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -m pytest -n "${AQUATRACK_TEST_WORKERS:-0}" --dist loadfile "$@"
