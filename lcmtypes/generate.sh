#!/usr/bin/env bash
# Regenerates the Python bindings in lcmtypes/aquatrack/ from lcmtypes/*.lcm with the lcm-gen of the
# installed lcm wheel. Usage: lcmtypes/generate.sh [OUT_DIR]   (default: lcmtypes)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$here}
gen=${LCM_GEN:-lcm-gen}
rm -rf "$out/aquatrack"
"$gen" --python --ppath "$out" "$here"/*.lcm
