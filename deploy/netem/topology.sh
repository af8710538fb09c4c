# Sourced by the deploy/netem scripts: the namespaces and addresses of one impairment testbed.
#
#   PREFIX-co  coordinator   10.77.2.1 (link kp, to the plants)    10.77.3.1 (link kc, to the controllers)
#   PREFIX-pl  plants        10.77.2.2 (kp, iface kp0)             10.77.1.1 (link pc, iface pc0)
#   PREFIX-ct  controllers   10.77.3.2 (kc, iface kc0)             10.77.1.2 (link pc, iface pc0)
#
# Three namespaces, three veth pairs, no forwarding: plant <-> controller traffic (measurements,
# commands) crosses only the pc link, so impairing pc0 in PREFIX-ct's egress hits exactly the
# controller -> plant direction while the coordinator's links (run control, status, recording)
# stay clean. The 10.77.0.0/16 addresses exist only inside these namespaces; nothing is added to
# the calling namespace, and the namespaces have no route out of it.
NETEM_PC_PLANT=10.77.1.1
NETEM_PC_CTRL=10.77.1.2
NETEM_KP_CO=10.77.2.1
NETEM_KP_PLANT=10.77.2.2
NETEM_KC_CO=10.77.3.1
NETEM_KC_CTRL=10.77.3.2
netem_ns() { echo "$1-$2"; }   # netem_ns PREFIX co|pl|ct
netem_check_prefix() {
  # Namespace names are PREFIX-xx; keep PREFIX short and plain (interface names are fixed).
  case "$1" in
    ''|*[!A-Za-z0-9_]*) echo "netem: PREFIX must be [A-Za-z0-9_]+ (got '$1')" >&2; return 2 ;;
  esac
  [ ${#1} -le 40 ] || { echo "netem: PREFIX too long" >&2; return 2; }
}
