#!/usr/bin/env bash
# Removes the namespaces made by up.sh PREFIX (and with them their veths and bridge); kills
# whatever still runs inside them first. Safe to call twice.
set -uo pipefail
prefix=${1:?usage: down.sh PREFIX}
for h in rt co h1 h2; do
  ns="$prefix-$h"
  [ -e "/run/netns/$ns" ] || continue
  pids=$(ip netns pids "$ns" 2>/dev/null || true)
  [ -n "$pids" ] && kill -KILL $pids 2>/dev/null
  ip netns del "$ns" 2>/dev/null || true
done
exit 0
