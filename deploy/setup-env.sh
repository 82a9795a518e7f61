#!/usr/bin/env bash
# Creates the project environment .venv at the repo root when missing (or incomplete) and installs the
# project into it. torch==2.13.0 goes first: the CPU build lies on these machines' disk, and asking for
# torch any other way would pull a multi-GB CUDA build.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.venv"
stamp="$venv/.aquatrack-installed"
if [ -f "$stamp" ] && [ "$stamp" -nt "$root/pyproject.toml" ]; then
    exit 0
fi
say() { echo "setup-env: $*" >&2; }
say "setting up $venv (first run or pyproject.toml changed; about 3 minutes on a fresh machine)"
python3 -m venv "$venv"
say "1/2 torch==2.13.0 (the CPU build on this disk)"
"$venv/bin/python" -m pip install -q --disable-pip-version-check "torch==2.13.0"
say "2/2 the project and its dependencies (pip install -e '.[dev]')"
"$venv/bin/python" -m pip install -q --disable-pip-version-check -e "$root[dev]"
touch "$stamp"
say "done"
