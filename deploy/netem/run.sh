#!/usr/bin/env bash
# A realtime run across network namespaces with a real, impaired link (deploy/netem/topology.sh):
# the coordinator in PREFIX-co, the four plants in PREFIX-pl, the four controllers in PREFIX-ct,
# every Zenoh link over TRANSPORT (tcp or udp); plants and controllers find each other by gossip
# through the coordinator and talk directly over the pc link, which is impaired:
#   LOSS      % of packets dropped controller -> plant (nftables, PREFIX-pl pc0 ingress)
#   LOSS_BACK % of packets dropped plant -> controller (nftables, PREFIX-ct pc0 ingress)
#   DELAY_MS, JITTER_MS   netem delay / normal jitter controller -> plant, where the kernel has
#             netem (otherwise skipped with a message; REQUIRE_DELAY=1 makes that an error)
# Root only. Uses the project's binaries (BIN_DIR, default target/release).
#
# Usage: deploy/netem/run.sh [SCENARIO] [-- extra coordinator options]
#   e.g. TRANSPORT=udp LOSS=10 deploy/netem/run.sh deploy/scenarios/paper.toml -- --speed 4 --set time.duration_s=30
# Environment: TRANSPORT (tcp|udp, default tcp), IMPAIR_AT (start|setup, below), OUT (default results/netem), PREFIX (default
#   lfcnetem$$), PORT (coordinator's port inside the namespaces, default 7447), RUN_ID.
# Leaves OUT/summary.json (the coordinator's --json summary), OUT/run (its results),
# OUT/logs (node and coordinator logs; impairments.txt and nft-pl.json (controller -> plant),
# nft-ct.json (plant -> controller): the nft rules with their counters "seen" and "dropped");
# always removes the namespaces and everything running in them.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
. "$here/topology.sh"
cd "$here/../.."
scenario=${1:-deploy/scenarios/paper.toml}
[ $# -gt 0 ] && shift
[ "${1:-}" = "--" ] && shift
bin=${BIN_DIR:-target/release}
out=${OUT:-results/netem}
prefix=${PREFIX:-lfcnetem$$}
transport=${TRANSPORT:-tcp}
port=${PORT:-7447}
run_id=${RUN_ID:-netem$prefix}
case "$transport" in tcp|udp) ;; *) echo "run.sh: TRANSPORT must be tcp or udp" >&2; exit 2 ;; esac
netem_check_prefix "$prefix"
for b in coordinator plant-node controller-node; do
  [ -x "$bin/$b" ] || { echo "run.sh: $bin/$b missing (scripts/build.sh)" >&2; exit 2; }
done
bin=$(cd "$bin" && pwd)
rm -rf "$out"; mkdir -p "$out/logs"
out=$(cd "$out" && pwd)
# As the coordinator gives the nodes it spawns (coordinator/src/launch.rs).
export ZENOH_RUNTIME=${ZENOH_RUNTIME:-'(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))'}
co=$(netem_ns "$prefix" co); pl=$(netem_ns "$prefix" pl); ct=$(netem_ns "$prefix" ct)

cleanup() {
  status=$?
  trap - EXIT INT TERM
  # The nodes end on their own after the coordinator's Stop; give them a bounded moment.
  for _ in $(seq 100); do [ -z "$(jobs -rp)" ] && break; sleep 0.1; done
  # What the links really did: the nft rules with their counters (text, and JSON per namespace).
  {
    for ns in "$pl" "$ct"; do echo "# $ns"; ip netns exec "$ns" nft list ruleset 2>/dev/null || true; done
  } > "$out/logs/impairments.txt" 2>&1 || true
  for h in pl ct; do
    ip netns exec "$(netem_ns "$prefix" "$h")" nft -j list ruleset > "$out/logs/nft-$h.json" 2>/dev/null || true
  done
  "$here/down.sh" "$prefix"
  exit "$status"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
"$here/up.sh" "$prefix" > "$out/logs/layout.log"

impair() {
  # Loss is applied where the packets arrive (input hook): a drop in the sender's output hook
  # makes its send() fail with EPERM, which is not what a lossy wire does (impair.sh).
  if [ -n "${LOSS:-}" ]; then "$here/impair.sh" "$prefix" pl pc0 --loss "$LOSS" --ingress | tee -a "$out/logs/layout.log"; fi
  if [ -n "${LOSS_BACK:-}" ]; then "$here/impair.sh" "$prefix" ct pc0 --loss "$LOSS_BACK" --ingress | tee -a "$out/logs/layout.log"; fi
  if [ -n "${DELAY_MS:-}" ] || [ -n "${JITTER_MS:-}" ]; then
    dargs=(--delay "${DELAY_MS:-0}")
    [ -n "${JITTER_MS:-}" ] && dargs+=(--jitter "$JITTER_MS")
    [ "${REQUIRE_DELAY:-0}" = 1 ] && dargs+=(--require-delay)
    "$here/impair.sh" "$prefix" ct pc0 "${dargs[@]}" | tee -a "$out/logs/layout.log"
  fi
  return 0
}
# IMPAIR_AT=setup impairs the link before the nodes start; IMPAIR_AT=start (the default) once
# every plant has logged its Start, i.e. after Zenoh's session handshakes: over udp a lost
# InitSyn/OpenSyn is not retransmitted and a 10 % loss during setup usually leaves some
# plant-controller pair without a session (the run then never starts).
impair_at=${IMPAIR_AT:-start}
case "$impair_at" in setup|start) ;; *) echo "run.sh: IMPAIR_AT must be setup or start" >&2; exit 2 ;; esac
[ "$impair_at" = setup ] && impair

t=$transport
ip netns exec "$co" "$bin/coordinator" run "$scenario" --mode realtime --attach --json --no-plots \
  --run-id "$run_id" --listen "$t/$NETEM_KP_CO:$port" --listen "$t/$NETEM_KC_CO:$port" \
  --out "$out/run" "$@" > "$out/summary.json" 2> "$out/logs/coordinator.log" &
coord=$!

# The coordinator writes the node configs, then says so (attach mode) and waits for the nodes.
for _ in $(seq 600); do
  grep -q "attach mode" "$out/logs/coordinator.log" 2>/dev/null && break
  kill -0 "$coord" 2>/dev/null || break
  sleep 0.1
done
grep -q "attach mode" "$out/logs/coordinator.log" || { echo "run.sh: the coordinator did not get to attach mode" >&2; cat "$out/logs/coordinator.log" >&2; exit 1; }
areas=$(ls "$out/run/nodes/" | sed -n 's/^plant-\([0-9]*\)\.json$/\1/p' | sort -n)
[ -n "$areas" ] || { echo "run.sh: no node configs in $out/run/nodes" >&2; exit 1; }
for a in $areas; do
  ip netns exec "$pl" "$bin/plant-node" --area "$a" --config "$out/run/nodes/plant-$a.json" \
    --connect "$t/$NETEM_KP_CO:$port" --listen "$t/$NETEM_KP_PLANT:0" --listen "$t/$NETEM_PC_PLANT:0" \
    > "$out/logs/plant-$a.log" 2>&1 &
  ip netns exec "$ct" "$bin/controller-node" --area "$a" --config "$out/run/nodes/controller-$a.json" \
    --connect "$t/$NETEM_KC_CO:$port" --listen "$t/$NETEM_KC_CTRL:0" --listen "$t/$NETEM_PC_CTRL:0" \
    > "$out/logs/controller-$a.log" 2>&1 &
done
echo "transport $t; coordinator in $co, plants in $pl, controllers in $ct" >> "$out/logs/layout.log"
if [ "$impair_at" = start ]; then
  started=0
  for _ in $(seq 1200); do
    n=0
    for a in $areas; do grep -q "Start steps" "$out/logs/plant-$a.log" 2>/dev/null && n=$((n + 1)); done
    [ "$n" -eq "$(echo "$areas" | wc -w)" ] && { started=1; break; }
    kill -0 "$coord" 2>/dev/null || break
    sleep 0.05
  done
  if [ "$started" = 1 ]; then
    impair
    echo "impairments applied after every plant's Start" >> "$out/logs/layout.log"
  else
    echo "run.sh: the plants never started; impairments not applied" >&2
  fi
fi

set +e
wait "$coord"
rc=$?
set -e
echo "coordinator exit $rc; summary in $out/summary.json, results in $out/run, logs in $out/logs"
exit $rc
