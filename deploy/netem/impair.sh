#!/usr/bin/env bash
# Impairs one interface of a namespace of up.sh PREFIX:
#   loss    nftables, `numgen random mod 100 < P drop`, on the interface's egress (output hook,
#           oifname) or ingress (input hook, iifname); table inet lfc_netem inside the namespace
#   delay   tc qdisc netem (delay MS [JITTER_MS] [distribution normal]) on the interface's egress,
#           where the kernel has netem (sch_netem); otherwise prints
#           "netem not available in this kernel: delay/jitter skipped" and goes on, unless
#           --require-delay was given (then exits 3)
#
# Usage: deploy/netem/impair.sh PREFIX co|pl|ct IFACE [--loss P] [--ingress] [--delay MS]
#                               [--jitter MS] [--require-delay]
#        deploy/netem/impair.sh PREFIX co|pl|ct IFACE --clear
#        deploy/netem/impair.sh --probe-netem     (exit 0 if netem works here, 1 if not)
# e.g. 10 % loss on controller -> plant:  impair.sh lfc1 pl pc0 --loss 10 --ingress
#
# Egress loss drops in the sender's output hook, and netfilter then fails the sender's send()
# with EPERM: TCP retransmits as on a lossy wire, but a UDP sender sees an error (zenoh's UDP
# link then stops transmitting: measured, docs/experiments.md). For a silent wire loss, drop at
# the receiving end with --ingress, as run.sh does.
# Several calls add up (rules per call and direction). Inspect with
#   ip netns exec PREFIX-ct nft list table inet lfc_netem      (counters "seen" and "dropped")
#   ip netns exec PREFIX-ct tc qdisc show dev pc0
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
. "$here/topology.sh"

# netem works if a netem qdisc can be put on a throwaway namespace's loopback.
probe_netem() {
  command -v tc >/dev/null 2>&1 || return 1
  local ns="lfcnetemprobe$$"
  ip netns add "$ns" || return 1
  local ok=1
  ip netns exec "$ns" tc qdisc add dev lo root netem delay 1ms >/dev/null 2>&1 && ok=0
  ip netns del "$ns" || true
  return $ok
}
if [ "${1:-}" = "--probe-netem" ]; then
  if probe_netem; then echo "netem available"; exit 0; fi
  echo "netem not available in this kernel"; exit 1
fi

prefix=${1:?usage: impair.sh PREFIX co|pl|ct IFACE [--loss P] [--ingress] [--delay MS] [--jitter MS] [--require-delay] | --clear}
host=${2:?namespace role: co, pl or ct}
iface=${3:?interface, e.g. pc0}
shift 3
netem_check_prefix "$prefix"
case "$host" in co|pl|ct) ;; *) echo "impair.sh: role must be co, pl or ct" >&2; exit 2 ;; esac
ns=$(netem_ns "$prefix" "$host")
[ -e "/run/netns/$ns" ] || { echo "impair.sh: no namespace $ns (deploy/netem/up.sh $prefix)" >&2; exit 2; }
ip -n "$ns" link show "$iface" >/dev/null 2>&1 || { echo "impair.sh: no interface $iface in $ns" >&2; exit 2; }

loss= delay= jitter= ingress=0 require_delay=0 clear=0
while [ $# -gt 0 ]; do
  case "$1" in
    --loss) loss=${2:?}; shift ;;
    --delay) delay=${2:?}; shift ;;
    --jitter) jitter=${2:?}; shift ;;
    --ingress) ingress=1 ;;
    --require-delay) require_delay=1 ;;
    --clear) clear=1 ;;
    *) echo "impair.sh: unknown option $1" >&2; exit 2 ;;
  esac
  shift
done
isnum() { [[ "$1" =~ ^[0-9]+([.][0-9]+)?$ ]]; }

if [ "$clear" = 1 ]; then
  ip netns exec "$ns" nft delete table inet lfc_netem 2>/dev/null || true
  ip netns exec "$ns" tc qdisc del dev "$iface" root 2>/dev/null || true
  echo "cleared impairments of $ns $iface"
  exit 0
fi

if [ -n "$loss" ]; then
  [[ "$loss" =~ ^[0-9]+$ ]] && [ "$loss" -le 100 ] || { echo "impair.sh: --loss takes an integer percentage 0..100" >&2; exit 2; }
  command -v nft >/dev/null 2>&1 || { echo "impair.sh: nft missing (apt-get install -y nftables)" >&2; exit 2; }
  if [ "$ingress" = 1 ]; then chain=ingress_loss hook=input match=iifname
  else chain=egress_loss hook=output match=oifname; fi
  ip netns exec "$ns" nft add table inet lfc_netem
  ip netns exec "$ns" nft "add chain inet lfc_netem $chain { type filter hook $hook priority 0; policy accept; }"
  # The first rule counts every packet that reaches the loss rule, the second drops P % of them:
  # `nft list table inet lfc_netem` then shows the loss the link really applied.
  ip netns exec "$ns" nft add rule inet lfc_netem "$chain" "$match" "\"$iface\"" counter comment "\"seen\""
  # (numgen's values are 0..99: 100 % is a plain drop)
  sample=(numgen random mod 100 "<" "$loss")
  [ "$loss" -eq 100 ] && sample=()
  ip netns exec "$ns" nft add rule inet lfc_netem "$chain" "$match" "\"$iface\"" "${sample[@]}" counter drop comment "\"dropped\""
  echo "loss $loss % on $ns $iface ($( [ "$ingress" = 1 ] && echo ingress || echo egress ))"
fi

if [ -n "$delay" ] || [ -n "$jitter" ]; then
  delay=${delay:-0}
  isnum "$delay" || { echo "impair.sh: --delay takes milliseconds" >&2; exit 2; }
  [ -z "$jitter" ] || isnum "$jitter" || { echo "impair.sh: --jitter takes milliseconds" >&2; exit 2; }
  if [ "$ingress" = 1 ]; then echo "impair.sh: delay/jitter apply to egress only (impair the other end for the other direction)" >&2; exit 2; fi
  args=(delay "${delay}ms")
  [ -n "$jitter" ] && args+=("${jitter}ms" distribution normal)
  if ip netns exec "$ns" tc qdisc replace dev "$iface" root netem "${args[@]}" 2>/dev/null; then
    echo "netem ${args[*]} on $ns $iface (egress)"
  elif probe_netem; then
    echo "impair.sh: tc qdisc replace dev $iface root netem ${args[*]} failed in $ns" >&2; exit 1
  else
    echo "netem not available in this kernel: delay/jitter skipped"
    [ "$require_delay" = 1 ] && exit 3
  fi
fi
exit 0
