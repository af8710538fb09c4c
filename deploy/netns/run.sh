#!/usr/bin/env bash
# A multi-host run on one machine: four network namespaces (up.sh), a Zenoh router in one, the
# coordinator in another, plants and controllers split over two more, every link mutual TLS with
# the deployment's access control (coordinator deploy-config). The router's address is the only
# configuration the hosts share. Root only. docs/deploy.md.
#
# Usage: deploy/netns/run.sh [SCENARIO] [-- extra coordinator options, e.g. --set time.duration_s=60]
# Environment: BIN_DIR (default target/release), OUT (default results/multihost),
#              PREFIX (default lfc$$), SUBNET (default 10.213.<pid mod 200 + 20>),
#              MODE (lockstep|realtime, default lockstep).
# Leaves OUT/deploy (configs, certificates), OUT/run (the coordinator's results, summary JSON)
# and OUT/logs; always removes the namespaces and everything running in them.
set -euo pipefail
cd "$(dirname "$0")/../.."
scenario=${1:-deploy/scenarios/paper.toml}
[ $# -gt 0 ] && shift
[ "${1:-}" = "--" ] && shift
bin=${BIN_DIR:-target/release}
out=${OUT:-results/multihost}
prefix=${PREFIX:-lfc$$}
subnet=${SUBNET:-10.213.$(( $$ % 200 + 20 ))}
mode=${MODE:-lockstep}
router="$subnet.1"
run_id="mh${prefix//[^A-Za-z0-9]/}"
for b in coordinator plant-node controller-node lfc-router; do
  [ -x "$bin/$b" ] || { echo "run.sh: $bin/$b missing (scripts/build.sh)" >&2; exit 2; }
done
bin=$(cd "$bin" && pwd)
rm -rf "$out"; mkdir -p "$out/logs"
out=$(cd "$out" && pwd)
# One zenoh I/O thread per process, as the coordinator gives the nodes it spawns
# (coordinator/src/launch.rs); required with TLS in zenoh 1.10 (docs/deploy.md).
export ZENOH_RUNTIME='(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))'

router_pid=
cleanup() {
  status=$?
  trap - EXIT INT TERM
  # Nodes end on their own after the Stop; give them a moment, then stop the router.
  for _ in $(seq 50); do [ "$(jobs -rp | grep -vc "^${router_pid:-x}$")" -eq 0 ] && break; sleep 0.1; done
  [ -n "$router_pid" ] && kill -TERM "$router_pid" 2>/dev/null && wait "$router_pid" 2>/dev/null
  deploy/netns/down.sh "$prefix"
  exit $status
}
trap cleanup EXIT INT TERM
deploy/netns/up.sh "$prefix" "$subnet"

"$bin/coordinator" deploy-config "$scenario" --out "$out/deploy" --router "tls/$router:7447" \
  > "$out/logs/deploy-config.log"

ip netns exec "$prefix-rt" "$bin/lfc-router" --zenoh-config "$out/deploy/router.json5" \
  > "$out/logs/router.log" 2>&1 &
router_pid=$!
for _ in $(seq 100); do grep -q "lfc-router ready" "$out/logs/router.log" && break; sleep 0.1; done
grep -q "lfc-router ready" "$out/logs/router.log" || { echo "run.sh: router did not start" >&2; cat "$out/logs/router.log" >&2; exit 1; }

ip netns exec "$prefix-co" "$bin/coordinator" run "$scenario" --mode "$mode" --attach --json --no-plots \
  --zenoh-config "$out/deploy/coordinator.json5" --listen "tls/$subnet.2:0" --run-id "$run_id" --out "$out/run" "$@" \
  > "$out/summary.json" 2> "$out/logs/coordinator.log" &
coord=$!

# The coordinator writes every node config, then says so (attach mode) and waits for the nodes.
for _ in $(seq 600); do
  grep -q "attach mode" "$out/logs/coordinator.log" 2>/dev/null && break
  kill -0 "$coord" 2>/dev/null || break
  sleep 0.1
done
grep -q "attach mode" "$out/logs/coordinator.log" || { echo "run.sh: the coordinator did not get to attach mode" >&2; cat "$out/logs/coordinator.log" >&2; exit 1; }
areas=$(ls "$out/run/nodes/" | sed -n 's/^plant-\([0-9]*\)\.json$/\1/p' | sort -n)
count=$(echo "$areas" | wc -w)
[ "$count" -gt 0 ] || { echo "run.sh: no node configs in $out/run/nodes" >&2; exit 1; }
half=$(( (count + 1) / 2 ))
for a in $areas; do
  if [ "$a" -le "$half" ]; then host=h1; ip=$subnet.3; else host=h2; ip=$subnet.4; fi
  for role in plant controller; do
    ip netns exec "$prefix-$host" "$bin/$role-node" --area "$a" --config "$out/run/nodes/$role-$a.json" \
      --zenoh-config "$out/deploy/$role-$a.json5" --listen "tls/$ip:0" > "$out/logs/$role-$a.log" 2>&1 &
  done
  echo "area $a: plant and controller on $prefix-$host" >> "$out/logs/layout.log"
done

set +e
wait "$coord"
rc=$?
set -e
echo "coordinator exit $rc; summary in $out/summary.json, results in $out/run"
exit $rc
