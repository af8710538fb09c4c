#!/usr/bin/env python3
"""Peer baseline for issue 6: a bare Zenoh ping-pong written against eclipse-zenoh's Python API
from PyPI, beside the project's own `lfc-pingpong`.

It makes the same round trip: a Measurement (88 B), answered by a GovernorCommand (33 B), both
encoded by tests/python/lfc_wire.py, the reference implementation of the wire format. The keys
are lfc/pingpong/area/1/meas and .../cmd. The configuration is the project's: a peer with
multicast scouting off, on a Unix socket (as between the nodes a run starts; `--link tcp`: TCP
loopback), the ponger connecting to the pinger. Both ends answer
inside their subscriber callbacks, as `lfc-pingpong --in-callbacks` does.

What it is for: the RTT of an independent client of the same Zenoh (the Python binding drives
the same Rust core), so that the project's figure can be read against a second implementation
of the same exchange and not only against itself.

Usage:
  python3 scripts/peers/zenoh_pingpong.py --count 5000 [--json] [--link unix|tcp]

It spawns itself as the ponger (`--pong --connect ENDPOINT`) and always kills it.
Needs eclipse-zenoh 1.10 (the workspace's zenoh is 1.10.2). If `import zenoh` fails, it
creates a venv ($LFC_PEERS_VENV, default target/peers-venv), installs eclipse-zenoh there from
PyPI, and re-runs itself with that interpreter.
"""

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
ZENOH_REQUIREMENT = "eclipse-zenoh>=1.10,<1.11"


sys.path.insert(0, HERE)
import peer_venv  # noqa: E402

peer_venv.ensure(["zenoh"], [ZENOH_REQUIREMENT], "zenoh-pingpong")

import zenoh  # noqa: E402

sys.path.insert(0, os.path.join(REPO, "tests", "python"))
import lfc_wire as wire  # noqa: E402

RUN = "pingpong"
WARMUP = 1000
# Typical magnitudes, as lfc-pingpong uses, so the varints and floats have a real run's sizes.
STATE = (1.2e-3, -3.4e-4, 0.25, -1.1e-2, 0.31, 0.2, 0.7)


def measurement(seq: int) -> bytes:
    return wire.encode(
        wire.Measurement(
            header=wire.Header(wire.MessageKind.MEASUREMENT, wire.Role.PLANT, 1, seq, seq, seq * 0.01),
            state=STATE,
            sent_wall_ns=time.time_ns(),
            applied_command_pu=0.123,
            command_status=wire.CommandStatus(0),
        )
    )


def config(listen=None, connect=None) -> "zenoh.Config":
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen or []))
    c.insert_json5("connect/endpoints", json.dumps(connect or []))
    return c


def publisher(session, key):
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )


def pong(endpoint: str) -> None:
    session = zenoh.open(config(connect=[endpoint]))
    pub = publisher(session, wire.command_key(RUN, 1))
    seq = [0]

    def answer(sample):
        m = wire.decode(sample.payload.to_bytes(), wire.Measurement)
        seq[0] += 1
        pub.put(wire.encode(wire.GovernorCommand.reply_to(m, wire.Role.CONTROLLER, seq[0], 0.0)))

    _sub = session.declare_subscriber(wire.measurement_key(RUN, 1), answer)
    # Until the pinger kills us (or its session goes and stdin closes).
    sys.stdin.read()
    session.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(sorted_values, q):
    i = min(len(sorted_values) - 1, max(0, int(round(q * (len(sorted_values) - 1)))))
    return sorted_values[i]


def ping(count: int, timeout_s: float, link: str) -> dict:
    if link == "unix":
        socket_dir = tempfile.mkdtemp(prefix="lfc-pypingpong-")
        endpoint = f"unixsock-stream/{socket_dir}/pinger.sock"
    else:
        socket_dir = None
        endpoint = f"tcp/127.0.0.1:{free_port()}"
    try:
        return ping_on(endpoint, count, timeout_s)
    finally:
        if socket_dir is not None:
            shutil.rmtree(socket_dir, ignore_errors=True)


def ping_on(endpoint: str, count: int, timeout_s: float) -> dict:
    session = zenoh.open(config(listen=[endpoint]))
    pub = publisher(session, wire.measurement_key(RUN, 1))
    total = WARMUP + count
    rtts_ns = []
    state = {"sent_ns": 0, "seq": 0, "reply_bytes": 0}
    done = threading.Event()
    first_reply = threading.Event()
    lock = threading.Lock()

    def send_next():
        state["seq"] += 1
        state["sent_ns"] = time.perf_counter_ns()
        pub.put(measurement(state["seq"]))

    def on_reply(sample):
        now = time.perf_counter_ns()
        payload = sample.payload.to_bytes()
        reply = wire.decode(payload, wire.GovernorCommand)
        with lock:
            if not first_reply.is_set():
                # The first answer to a probe (seq 0) starts the one chain of pings.
                first_reply.set()
                state["reply_bytes"] = len(payload)
                send_next()
                return
            if reply.measurement_seq != state["seq"] or done.is_set():
                # A late answer to another probe: timing it would start a second chain.
                return
            rtts_ns.append(now - state["sent_ns"])
            if len(rtts_ns) >= total:
                done.set()
                return
            send_next()

    _sub = session.declare_subscriber(wire.command_key(RUN, 1), on_reply)
    ponger = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--pong", "--connect", endpoint],
        stdin=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + timeout_s
        # Probe until the ponger is connected and answers (a put before the route exists is
        # dropped by zenoh).
        while not first_reply.wait(0.05):
            if time.monotonic() > deadline:
                raise SystemExit("zenoh_pingpong: the ponger did not answer in time")
            if ponger.poll() is not None:
                raise SystemExit(f"zenoh_pingpong: the ponger exited ({ponger.returncode})")
            with lock:
                if not first_reply.is_set():
                    pub.put(measurement(0))
        started = time.monotonic()
        if not done.wait(max(1.0, deadline - time.monotonic())):
            raise SystemExit(f"zenoh_pingpong: {len(rtts_ns)} of {total} round trips in time")
        timed_s = time.monotonic() - started
    finally:
        ponger.kill()
        ponger.wait()
        session.close()
    timed = sorted(rtts_ns[WARMUP:])
    return {
        "implementation": "eclipse-zenoh (Python), answered in callbacks",
        "endpoint_kind": endpoint.split("/")[0],
        "zenoh_python": getattr(zenoh, "__version__", None) or package_version(),
        "round_trips": count,
        "warmup_round_trips": WARMUP,
        "payload_bytes": len(measurement(1)),
        "reply_bytes": state["reply_bytes"],
        "rtt_p50_s": percentile(timed, 0.5) / 1e9,
        "rtt_p99_s": percentile(timed, 0.99) / 1e9,
        "rtt_p999_s": percentile(timed, 0.999) / 1e9,
        "rtt_max_s": timed[-1] / 1e9,
        "wall_s_all_round_trips": timed_s,
    }


def package_version():
    try:
        from importlib.metadata import version

        return version("eclipse-zenoh")
    except Exception:  # noqa: BLE001 - only for the report
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=5000, help="timed round trips (after 1,000 warm-up)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--timeout-s", type=float, default=120.0)
    ap.add_argument("--pong", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--link", choices=["unix", "tcp"], default="unix",
                    help="the link between the two processes (default unix, as the nodes')")
    args = ap.parse_args()
    if args.count < 1:
        ap.error("--count must be at least 1")
    if args.pong:
        pong(args.connect)
        return
    result = ping(args.count, args.timeout_s, args.link)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{args.count} round trips, {result['payload_bytes']} B / {result['reply_bytes']} B "
            f"({result['implementation']}): RTT p50 {result['rtt_p50_s'] * 1e6:.1f} us "
            f"p99 {result['rtt_p99_s'] * 1e6:.1f} us p99.9 {result['rtt_p999_s'] * 1e6:.1f} us"
        )


if __name__ == "__main__":
    main()
