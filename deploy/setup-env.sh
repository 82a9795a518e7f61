#!/usr/bin/env bash
# Creates the project environment .venv at the repo root when missing (or incomplete) and installs the
# project into it. torch==2.13.0 goes first, with pip: the CPU build lies on these machines' disk (where
# pip looks, uv does not), and asking for torch any other way would pull a multi-GB CUDA build. The rest
# goes in with uv (held to that torch: uv knows no cap and would fetch a newer CUDA build), about 30 s
# where pip takes about 2 minutes, with --compile-bytecode as pip does: these machines set
# PYTHONDONTWRITEBYTECODE, so without it every process compiles its imports again (tests 40% slower).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.venv"
stamp="$venv/.aquatrack-installed"
# The lcm wheel puts Python wrappers in .venv/bin that run its native tools with subprocess.call: a
# SIGTERM to the wrapper leaves the real lcm-logplayer orphaned and still publishing. Each wrapper whose
# native tool the wheel ships is replaced by a link to that tool, so the signal reaches the tool itself.
link_native_lcm_tools() {
    local native tool
    for native in "$venv"/lib/python3*/site-packages/bin/lcm-*; do
        tool=$(basename "$native")
        if [ -f "$venv/bin/$tool" ] && head -c 4 "$native" | grep -q ELF; then
            ln -sfn "$native" "$venv/bin/$tool"
        fi
    done
}
if [ -f "$stamp" ] && [ "$stamp" -nt "$root/pyproject.toml" ]; then
    link_native_lcm_tools
    exit 0
fi
say() { echo "setup-env: $*" >&2; }
say "setting up $venv (first run or pyproject.toml changed; about 1 minute on a fresh machine)"
python3 -m venv "$venv"
torch_pin="torch==2.13.0"
say "1/2 $torch_pin (the CPU build on this disk) and uv"
"$venv/bin/python" -m pip install -q --disable-pip-version-check "$torch_pin" "uv==0.13.15"
say "2/2 the project and its dependencies (uv pip install -e '.[dev]', torch held at the installed build)"
"$venv/bin/uv" pip install -q --compile-bytecode --constraint <(echo "$torch_pin") --python "$venv/bin/python" \
    -e "$root[dev]"
link_native_lcm_tools
say "compiling the DQN's gradient step into numba's cache (services/dqn/learner.py; once, about 10 s)"
(cd "$root" && "$venv/bin/python" -c "from services.dqn.learner import FusedLearner; FusedLearner(2, (2,)).compile()")
touch "$stamp"
say "done"
