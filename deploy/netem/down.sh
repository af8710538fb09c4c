#!/usr/bin/env bash
# Removes the namespaces of up.sh PREFIX with their veths, nftables tables and qdiscs (all live
# inside the namespaces); kills whatever still runs in them first. Safe to call twice.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
. "$here/topology.sh"
prefix=${1:?usage: down.sh PREFIX}
netem_check_prefix "$prefix"
for h in co pl ct; do
  ns=$(netem_ns "$prefix" "$h")
  [ -e "/run/netns/$ns" ] || continue
  pids=$(ip netns pids "$ns" 2>/dev/null || true)
  if [ -n "$pids" ]; then
    # shellcheck disable=SC2086
    kill -KILL $pids 2>/dev/null || true
  fi
  if command -v nft >/dev/null 2>&1; then
    ip netns exec "$ns" nft delete table inet lfc_netem 2>/dev/null || true
  fi
  ip netns del "$ns" 2>/dev/null || true
done
for h in co pl ct; do
  if [ -e "/run/netns/$(netem_ns "$prefix" "$h")" ]; then
    echo "down.sh: could not remove $(netem_ns "$prefix" "$h")" >&2; exit 1
  fi
done
exit 0
