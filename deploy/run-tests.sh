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
# two pytest workers, one per core (pytest-xdist; AQUATRACK_TEST_WORKERS=0: one process), each test file whole on
# one worker so that a module's shared fixtures run once
exec "$root/deploy/isolated-bus.sh" "$root/.venv/bin/python" -m pytest -n "${AQUATRACK_TEST_WORKERS:-2}" --dist loadfile "$@"
