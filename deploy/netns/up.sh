#!/usr/bin/env bash
# Creates the namespaces of a multi-host run on one machine (root only):
#
#   PREFIX-rt  router host       SUBNET.1  (owns bridge br0; every other namespace hangs on it)
#   PREFIX-co  coordinator host  SUBNET.2
#   PREFIX-h1  first node host   SUBNET.3
#   PREFIX-h2  second node host  SUBNET.4
#
# Usage: deploy/netns/up.sh PREFIX SUBNET        e.g. up.sh lfc42 10.213.42
# SUBNET is the first three octets of a private /24 that exists only inside these namespaces;
# nothing is added to the calling namespace. deploy/netns/down.sh PREFIX removes it all.
set -euo pipefail
prefix=${1:?usage: up.sh PREFIX SUBNET}
subnet=${2:?usage: up.sh PREFIX SUBNET}
case "$subnet" in
  10.*|192.168.*) ;;
  *) echo "up.sh: SUBNET must be a private 10.x.y or 192.168.y prefix" >&2; exit 2 ;;
esac
hosts=(co h1 h2)
ip netns add "$prefix-rt"
for h in "${hosts[@]}"; do ip netns add "$prefix-$h"; done
ip -n "$prefix-rt" link set lo up
ip -n "$prefix-rt" link add br0 type bridge
ip -n "$prefix-rt" addr add "$subnet.1/24" dev br0
ip -n "$prefix-rt" link set br0 up
n=2
for h in "${hosts[@]}"; do
  ns="$prefix-$h"
  ip -n "$prefix-rt" link add "v$h" type veth peer name eth0 netns "$ns"
  ip -n "$prefix-rt" link set "v$h" master br0
  ip -n "$prefix-rt" link set "v$h" up
  ip -n "$ns" link set lo up
  ip -n "$ns" addr add "$subnet.$n/24" dev eth0
  ip -n "$ns" link set eth0 up
  n=$((n + 1))
done
echo "namespaces $prefix-{rt,co,h1,h2} on $subnet.0/24 (router $subnet.1)"
