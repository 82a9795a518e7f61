#!/usr/bin/env bash
# Runs CMD... with LCM traffic confined to a private network namespace: `unshare -n`, lo up with
# multicast, a 239.0.0.0/8 route on lo, and LCM_DEFAULT_URL with ttl=0. Nothing sent inside can reach a
# real network (e.g. a robot's), and several runs can proceed side by side, each in its own namespace.
#
#   deploy/isolated-bus.sh CMD [ARGS...]
#
# Inside, AQUATRACK_ISOLATED=1 is set; calling the script again from inside just runs CMD.
# Without the privilege for a network namespace (not root and no user namespaces) it refuses, unless
# AQUATRACK_ALLOW_TTL0=1 is set: then CMD runs in the host namespace with ttl=0 only (multicast stays on
# this host, but shares it with other runs).
set -euo pipefail
if [ $# -eq 0 ]; then
    sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
url="udpm://239.255.76.67:7667?ttl=0&recv_buf_size=8388608"
if [ "${AQUATRACK_ISOLATED:-0}" = 1 ]; then
    exec "$@"
fi
inner='set -e
ip link set lo up
ip link set lo multicast on
ip route add 239.0.0.0/8 dev lo
exec "$@"'
export LCM_DEFAULT_URL="$url"
export AQUATRACK_ISOLATED=1
if unshare -n true 2>/dev/null; then
    exec unshare -n -- bash -c "$inner" isolated-bus "$@"
elif unshare -rn true 2>/dev/null; then
    exec unshare -rn -- bash -c "$inner" isolated-bus "$@"
elif [ "${AQUATRACK_ALLOW_TTL0:-0}" = 1 ]; then
    echo "isolated-bus: no network namespace available; running with ttl=0 in the host namespace" >&2
    export AQUATRACK_ISOLATED=ttl0
    exec "$@"
else
    echo "isolated-bus: cannot create a network namespace (need root or user namespaces)." >&2
    echo "  Set AQUATRACK_ALLOW_TTL0=1 to run with ttl=0 on the host network instead." >&2
    exit 1
fi
