#!/usr/bin/env python3
"""Hardware-in-the-loop stand-in: one area's PI controller as a Python process.

Takes the place of `controller-node` for one area of a `coordinator run ...
--external controller-I` run and follows the same node protocol as the Rust
controller (controller-node/src/runtime.rs):

- subscribes to its area's measurement key and the clock, watches the
  liveliness tokens of the coordinator and of its own plant, declares the
  token `lfc/<run>/alive/controller/<I>`;
- publishes `NodeStatus` every 100 ms until `Start`: `Starting` until the
  plant's token is visible (so the direct peer link to the plant exists,
  which is also what the plant waits for before it reports `Ready`), then
  `Ready`;
- after `Start`, answers every `Measurement` of step k < end_step with
  `GovernorCommand.reply_to(...)` (a repeated step from its cache, without
  advancing the law; an older step is stale), reports `Finished` after the
  last step and exits on `Stop`, when the coordinator goes away, or 5 s later.

The law is exactly `Pi::command` of controller-node/src/laws.rs, with the
same floating-point operations in the same order, so its commands are
bit-identical to the Rust controller's:

    ace = beta * df + tie
    mu = -(kp * ace + ki * integral)
    integral += period * ace

Needs `pip install eclipse-zenoh` (1.x, same minor version as the Rust
zenoh of the workspace) and lfc_wire.py next to this file.

    python3 tests/python/hil_pi_controller.py --area 1 \
        --config OUT/nodes/controller-1.json --connect tcp/127.0.0.1:7447

Exit codes as the Rust nodes: 0 completed or stopped, 1 error, 2 no Start
within startup_timeout_s, 3 the coordinator went away during the run,
130 SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import lfc_wire as wire  # noqa: E402

try:
    import zenoh  # noqa: E402
except ImportError:  # pragma: no cover - reported to the user
    sys.stderr.write("hil_pi_controller: needs the zenoh module: pip install eclipse-zenoh\n")
    sys.exit(1)

STATUS_PERIOD_S = 0.1  # plant_node::runtime::STATUS_PERIOD
RUNNING_STATUS_PERIOD_S = 1.0
FINISH_GRACE_S = 5.0  # plant_node::runtime::FINISH_GRACE
PENDING_BEFORE_START = 64
POLL_S = 0.05

TIE_LINE = wire.STATE_NAMES.index("tie_line_pu")
FREQUENCY = wire.STATE_NAMES.index("frequency_pu")

EXIT_COMPLETED = 0
EXIT_ERROR = 1
EXIT_STARTUP_TIMEOUT = 2
EXIT_ORPHANED = 3
EXIT_INTERRUPTED = 130


def log(message: str) -> None:
    sys.stderr.write(f"hil_pi_controller: {message}\n")
    sys.stderr.flush()


class Pi:
    """controller-node/src/laws.rs `Pi` without an output limit."""

    def __init__(self, kp: float, ki: float, beta: float, period_s: float) -> None:
        self.kp = kp
        self.ki = ki
        self.beta = beta
        self.period_s = period_s
        self.integral = 0.0

    def command(self, state: tuple[float, ...]) -> float:
        # Same operations, same order as the Rust law (no FMA there either).
        ace = self.beta * state[FREQUENCY] + state[TIE_LINE]
        raw = -(self.kp * ace + self.ki * self.integral)
        self.integral += self.period_s * ace
        return raw


@dataclass
class NodeConfig:
    run_id: str
    area: int  # 0-based
    beta: float
    kp: float
    ki: float
    step_s: float
    startup_timeout_s: float

    @property
    def wire_area(self) -> int:
        return self.area + 1

    @classmethod
    def load(cls, path: str) -> NodeConfig:
        with open(path, encoding="utf-8") as f:
            raw = json.load(f)
        controller = raw["controller"]
        kind = controller.get("kind", "gitsmc")
        if kind != "pi":
            raise ValueError(f"{path}: controller.kind is {kind!r}; this node implements only 'pi'")
        # The Rust law has these options; this stand-in does not, and refuses
        # rather than silently computing something else.
        for option in ("sample_period_s", "command_limit_pu"):
            if controller.get(option) is not None:
                raise ValueError(f"{path}: controller.{option} is not supported by the Python PI")
        pi = controller.get("pi", {})
        cfg = cls(
            run_id=wire.validate_run_id(raw["run_id"]),
            area=int(raw["area_index"]),
            beta=float(raw["nominal"]["bias_beta_pu"]),
            kp=float(pi.get("kp", 0.1)),
            ki=float(pi.get("ki", 0.05)),
            step_s=float(raw["step_s"]),
            startup_timeout_s=float(raw.get("startup_timeout_s", 60.0)),
        )
        for name in ("beta", "kp", "ki", "step_s", "startup_timeout_s"):
            if not math.isfinite(getattr(cfg, name)):
                raise ValueError(f"{path}: {name} is not finite")
        if not cfg.step_s > 0:
            raise ValueError(f"{path}: step_s must be > 0")
        if not 0 <= cfg.wire_area <= 0xFFFF:
            raise ValueError(f"{path}: area {cfg.area} does not fit the wire's u16")
        return cfg


class Counters:
    """The receive-side counters of transport::RxCounters plus the node's own."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sent = 0
        self.received = 0
        self.decode_errors = 0
        self.rejected = 0
        self.stale = 0


def zenoh_config(connect: list[str], listen: list[str]) -> zenoh.Config:
    """What transport::build_config makes without --zenoh-config."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    # Gossip: peers that connect to a common node (the coordinator) learn each
    # other's locators and connect directly, as the Rust nodes do.
    config.insert_json5("scouting/gossip/enabled", "true")
    config.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/127.0.0.1:0"]))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    return config


def typed_subscriber(session, key, cls, check, counters: Counters, events: queue.Queue, tag):
    """transport::subscribe: decode, check against the key, seq monotonic, count refusals."""
    last_seq: list[int | None] = [None]

    def callback(sample) -> None:
        with counters.lock:
            counters.received += 1
            try:
                message = wire.decode(sample.payload.to_bytes(), cls)
            except wire.UnsupportedVersion as e:
                counters.rejected += 1
                log(f"{key}: dropping wire format version {e.got}")
                return
            except wire.DecodeError:
                counters.decode_errors += 1
                return
            if not check(message):
                counters.rejected += 1
                return
            seq = message.header.seq
            if last_seq[0] is not None and seq <= last_seq[0]:
                counters.stale += 1
                return
            last_seq[0] = seq
        events.put((tag, message))

    return session.declare_subscriber(key, callback)


def liveliness_watch(session, key, events: queue.Queue, role: wire.Role):
    def callback(sample) -> None:
        events.put(("alive", role, sample.kind == zenoh.SampleKind.PUT))

    return session.liveliness().declare_subscriber(key, callback, history=True)


def plausible_start(rc: wire.RunControl) -> bool:
    match rc.command:
        case wire.Start(end_step=end, step_s=step_s, speed_factor=speed):
            return step_s > 0 and speed >= 0 and end > rc.header.step
    return True


def quantile(sorted_values: list[float], q: float) -> float:
    """transport::Samples::quantile: nearest rank, 0 when empty."""
    if not sorted_values:
        return 0.0
    rank = min(max(math.ceil(q * len(sorted_values)), 1), len(sorted_values))
    return sorted_values[rank - 1]


class Stop(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


class Controller:
    def __init__(self, cfg: NodeConfig, session) -> None:
        self.cfg = cfg
        self.wire = cfg.wire_area
        self.session = session
        self.law = Pi(cfg.kp, cfg.ki, cfg.beta, cfg.step_s)
        self.events: queue.Queue = queue.Queue()
        self.counters = Counters()
        self.local_rejected = 0
        self.local_stale = 0
        # The measurement channel as transport::channel::Channel counts it, for a channel
        # without emulated impairment (this controller emulates none): every measurement is
        # delivered at once, repeats and older steps are discarded, none is applied late.
        self.meas_channel = wire.ChannelCounters()
        self.compute_s: list[float] = []
        self.last: tuple[int, float] | None = None  # (step, mu) last answered
        self.window: tuple[int, int] | None = None  # [first_step, end_step)
        self.plant_alive = False
        self.run_started = False
        self.shutdown = False

        run = cfg.run_id
        w = self.wire
        self.keepalive = [
            typed_subscriber(
                session,
                wire.measurement_key(run, w),
                wire.Measurement,
                lambda m: m.header.area == w,
                self.counters,
                self.events,
                "meas",
            ),
            typed_subscriber(
                session,
                wire.clock_key(run),
                wire.RunControl,
                plausible_start,
                self.counters,
                self.events,
                "clock",
            ),
            liveliness_watch(
                session, wire.alive_key(run, wire.Role.COORDINATOR, 0), self.events, wire.Role.COORDINATOR
            ),
            liveliness_watch(session, wire.alive_key(run, wire.Role.PLANT, w), self.events, wire.Role.PLANT),
        ]
        self.cmd_pub = session.declare_publisher(
            wire.command_key(run, w),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        self.cmd_seq = 0
        self.status_pub = session.declare_publisher(
            wire.status_key(run, wire.Role.CONTROLLER, w),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        self.status_seq = 0
        self.token = session.liveliness().declare_token(wire.alive_key(run, wire.Role.CONTROLLER, w))

    # --- publishing ----------------------------------------------------------

    def node_counters(self) -> wire.NodeCounters:
        ordered = sorted(self.compute_s)
        with self.counters.lock:
            return wire.NodeCounters(
                messages_sent=self.counters.sent,
                messages_received=self.counters.received,
                decode_errors=self.counters.decode_errors,
                rejected=self.counters.rejected + self.local_rejected,
                stale=self.counters.stale + self.local_stale,
                deadline_overruns=0,
                fallbacks=0,
                last_step=self.last[0] if self.last else 0,
                jitter_p99_s=0.0,
                latency_p50_s=quantile(ordered, 0.5),
                latency_p99_s=quantile(ordered, 0.99),
                latency_p999_s=quantile(ordered, 0.999),
                fallback_episodes=0,  # no stale-measurement handling, so no fallback spells
                channels=[
                    dataclasses.replace(self.meas_channel)
                    if kind == wire.ChannelKind.MEASUREMENT
                    else wire.ChannelCounters()
                    for kind in wire.ChannelKind
                ],
            )

    def publish_status(self, state: wire.NodeState) -> None:
        step = self.last[0] if self.last else 0
        message = wire.NodeStatus(
            header=wire.Header(
                wire.MessageKind.NODE_STATUS,
                wire.Role.CONTROLLER,
                self.wire,
                self.status_seq,
                step,
                step * self.cfg.step_s,
            ),
            state=state,
            counters=self.node_counters(),
            process=wire.ProcessReport.of_this_process(),
        )
        try:
            self.status_pub.put(wire.encode(message))
        except Exception as e:  # noqa: BLE001 - a lost status is only logged, as in Rust
            log(f"status: {e}")
            return
        self.status_seq += 1
        with self.counters.lock:
            self.counters.sent += 1

    def publish_command(self, reply: wire.GovernorCommand) -> None:
        self.cmd_pub.put(wire.encode(reply))
        self.cmd_seq += 1
        with self.counters.lock:
            self.counters.sent += 1

    # --- the protocol ----------------------------------------------------------

    def answer(self, meas: wire.Measurement) -> bool:
        """Answers one measurement; True once the last step of the run is answered."""
        assert self.window is not None, "measurements are answered only after Start"
        first_step, end_step = self.window
        step = meas.header.step
        if meas.header.role != wire.Role.PLANT or step < first_step:
            self.local_rejected += 1
            return False
        if step >= end_step:
            return True  # x(end_step) is published for the record only
        self.meas_channel.offered += 1
        self.meas_channel.delivered += 1
        if self.last is not None and self.last[0] == step:
            self.meas_channel.discarded_duplicate += 1
            mu = self.last[1]  # re-published measurement: same answer, law not advanced
        elif self.last is not None and step < self.last[0]:
            self.meas_channel.discarded_out_of_order += 1
            self.local_stale += 1
            return False
        else:
            t = time.perf_counter()
            mu = self.law.command(meas.state)
            self.compute_s.append(time.perf_counter() - t)
        self.last = (step, mu)
        if not math.isfinite(mu):
            raise RuntimeError(f"area {self.wire}: the law produced a non-finite command at step {step}")
        self.publish_command(
            wire.GovernorCommand.reply_to(meas, wire.Role.CONTROLLER, self.cmd_seq, mu)
        )
        return step + 1 >= end_step

    def next_event(self, timeout: float):
        if self.shutdown:
            raise Stop(EXIT_INTERRUPTED)
        try:
            return self.events.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def handle_common(self, event) -> None:
        """Clock and liveliness events outside the startup handshake."""
        match event:
            case ("clock", wire.RunControl(command=wire.Stop(reason=reason))):
                log(f"area {self.wire}: Stop ({reason.name})")
                raise Stop(EXIT_COMPLETED)
            case ("clock", wire.RunControl(command=wire.Start())):
                self.local_rejected += 1  # a second Start
            case ("alive", wire.Role.COORDINATOR, alive):
                if not alive and self.run_started:
                    log(f"area {self.wire}: the coordinator went away")
                    raise Stop(EXIT_ORPHANED)
            case ("alive", _, alive):
                self.plant_alive = alive

    def run(self) -> int:
        # 1. Starting / Ready every 100 ms until Start.
        deadline = time.monotonic() + max(self.cfg.startup_timeout_s, 0.0)
        next_status = time.monotonic()
        pending: list[wire.Measurement] = []
        while True:
            now = time.monotonic()
            if now >= deadline:
                log(f"area {self.wire}: no Start within {self.cfg.startup_timeout_s} s")
                raise Stop(EXIT_STARTUP_TIMEOUT)
            if now >= next_status:
                self.publish_status(wire.NodeState.READY if self.plant_alive else wire.NodeState.STARTING)
                next_status = now + STATUS_PERIOD_S
            event = self.next_event(POLL_S)
            match event:
                case None:
                    pass
                case ("clock", wire.RunControl(header=h, command=wire.Start() as start)):
                    if start.step_s != self.cfg.step_s:
                        raise RuntimeError(
                            f"Start has step_s {start.step_s} but this controller was "
                            f"configured with {self.cfg.step_s}"
                        )
                    self.window = (h.step, start.end_step)
                    self.run_started = True
                    try:
                        peers = len(self.session.info.peers_zid())
                    except Exception:  # noqa: BLE001 - diagnostics only
                        peers = "?"
                    log(
                        f"area {self.wire}: Start steps {h.step}..{start.end_step} "
                        f"({peers} zenoh peers connected)"
                    )
                    break
                case ("meas", m):
                    # Start may arrive after the plant's first measurement.
                    if len(pending) < PENDING_BEFORE_START:
                        pending.append(m)
                    else:
                        self.local_rejected += 1
                case _:
                    self.handle_common(event)

        # 2. Running: answer every measurement up to the last step.
        self.publish_status(wire.NodeState.RUNNING)
        done = False
        for m in pending:
            done = self.answer(m) or done
        next_status = time.monotonic() + RUNNING_STATUS_PERIOD_S
        while not done:
            event = self.next_event(POLL_S)
            match event:
                case None:
                    pass
                case ("meas", m):
                    done = self.answer(m)
                case _:
                    self.handle_common(event)
            now = time.monotonic()
            if now >= next_status:
                self.publish_status(wire.NodeState.RUNNING)
                next_status = now + RUNNING_STATUS_PERIOD_S

        c = self.node_counters()
        log(
            f"area {self.wire}: answered up to step {c.last_step}; sent {c.messages_sent} "
            f"received {c.messages_received} decode_errors {c.decode_errors} rejected {c.rejected} "
            f"stale {c.stale} compute p50 {c.latency_p50_s * 1e6:.2f} us "
            f"p99 {c.latency_p99_s * 1e6:.2f} us"
        )
        self.publish_status(wire.NodeState.FINISHED)

        # 3. Keep answering re-published measurements until Stop, the
        # coordinator leaving, or the grace period.
        grace_end = time.monotonic() + FINISH_GRACE_S
        while True:
            left = grace_end - time.monotonic()
            if left <= 0:
                return EXIT_COMPLETED
            try:
                event = self.next_event(min(left, POLL_S))
            except Stop:
                return EXIT_COMPLETED
            match event:
                case ("clock", wire.RunControl(command=wire.Stop())):
                    return EXIT_COMPLETED
                case ("alive", wire.Role.COORDINATOR, False):
                    return EXIT_COMPLETED
                case ("meas", m):
                    self.answer(m)
                case _:
                    pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--area", type=int, required=True, help="1-based area number")
    parser.add_argument("--config", required=True, help="OUT/nodes/controller-I.json of the coordinator")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="default tcp/127.0.0.1:0")
    args = parser.parse_args(argv)

    try:
        cfg = NodeConfig.load(args.config)
    except (OSError, KeyError, TypeError, ValueError) as e:
        log(f"config {args.config}: {e}")
        return EXIT_ERROR
    if cfg.wire_area != args.area:
        log(f"--area {args.area} but {args.config} is for area {cfg.wire_area}")
        return EXIT_ERROR

    zenoh.init_log_from_env_or("error")
    session = zenoh.open(zenoh_config(args.connect, args.listen))
    node = Controller(cfg, session)

    def on_signal(_signum, _frame) -> None:
        node.shutdown = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    code = EXIT_ERROR
    try:
        code = node.run()
    except Stop as stop:
        code = stop.code
    except Exception as e:  # noqa: BLE001 - reported as Failed, exit 1
        log(f"error: {e}")
        code = EXIT_ERROR
    finally:
        final = wire.NodeState.FINISHED if code == EXIT_COMPLETED else wire.NodeState.FAILED
        node.publish_status(final)
        time.sleep(0.05)  # let the last status leave before the session closes
        session.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
