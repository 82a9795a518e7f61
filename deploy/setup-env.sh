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
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --disable-pip-version-check "torch==2.13.0"
"$venv/bin/python" -m pip install -q --disable-pip-version-check -e "$root[dev]"
touch "$stamp"
