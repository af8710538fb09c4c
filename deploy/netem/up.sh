#!/usr/bin/env bash
# Creates the three namespaces of an impairment testbed joined by veth pairs (topology.sh).
# Root only. Usage: deploy/netem/up.sh PREFIX      (deploy/netem/down.sh PREFIX removes it)
# Fails, removing what it made, if any step fails or PREFIX-* already exists.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
. "$here/topology.sh"
prefix=${1:?usage: up.sh PREFIX}
netem_check_prefix "$prefix"
co=$(netem_ns "$prefix" co); pl=$(netem_ns "$prefix" pl); ct=$(netem_ns "$prefix" ct)
for ns in "$co" "$pl" "$ct"; do
  if [ -e "/run/netns/$ns" ]; then echo "up.sh: namespace $ns already exists" >&2; exit 1; fi
done
done_ok=0
cleanup() { [ "$done_ok" = 1 ] || "$here/down.sh" "$prefix"; }
trap cleanup EXIT
trap 'exit 130' INT TERM
for ns in "$co" "$pl" "$ct"; do
  ip netns add "$ns"
  ip -n "$ns" link set lo up
done
# link NAME NS_A IFACE_A ADDR_A NS_B IFACE_B ADDR_B
link() {
  ip -n "$2" link add "$3" type veth peer name "$6" netns "$5"
  ip -n "$2" addr add "$4/24" dev "$3"
  ip -n "$5" addr add "$7/24" dev "$6"
  ip -n "$2" link set "$3" up
  ip -n "$5" link set "$6" up
}
link pc "$pl" pc0 "$NETEM_PC_PLANT" "$ct" pc0 "$NETEM_PC_CTRL"
link kp "$co" kp0 "$NETEM_KP_CO" "$pl" kp0 "$NETEM_KP_PLANT"
link kc "$co" kc0 "$NETEM_KC_CO" "$ct" kc0 "$NETEM_KC_CTRL"
# Each veth end must be up (carrier) before anyone relies on it (bounded: 50 x 0.1 s per end).
carrier() {
  for _ in $(seq 50); do
    [ "$(ip netns exec "$1" cat "/sys/class/net/$2/operstate" 2>/dev/null)" = up ] && return 0
    sleep 0.1
  done
  echo "up.sh: $2 in $1 has no carrier" >&2; return 1
}
carrier "$pl" pc0; carrier "$ct" pc0; carrier "$co" kp0; carrier "$pl" kp0; carrier "$co" kc0; carrier "$ct" kc0
done_ok=1
echo "namespaces $co ($NETEM_KP_CO, $NETEM_KC_CO), $pl ($NETEM_KP_PLANT, $NETEM_PC_PLANT), $ct ($NETEM_KC_CTRL, $NETEM_PC_CTRL)"
