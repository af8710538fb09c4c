"""LFC testbed wire format, version 3, in plain Python 3.11 (no dependencies).

Encodes and decodes the messages exactly as docs/wire-format.md describes
them (postcard as produced by the Rust `proto` crate), with the same checks
in the same order, so a Python node (e.g. a hardware-in-the-loop controller)
refuses exactly what a Rust node refuses.

    python3 tests/python/lfc_wire.py              # self-check on the doc examples
    python3 tests/python/lfc_wire.py --roundtrip  # stdin "<Type> <hex>" lines,
                                                  # stdout re-encoding or error
"""

from __future__ import annotations

import math
import re
import struct
import sys
from dataclasses import dataclass, field
from enum import IntEnum

FORMAT_VERSION = 3
STATE_LEN = 7
MAX_DISTURBANCE_SAMPLES = 4096
MAX_BLOCK_MEASUREMENTS = 256

STATE_NAMES = (
    "tie_line_pu",
    "frequency_pu",
    "mechanical_pu",
    "ace_integral_pu",
    "governor_pu",
    "pv_pu",
    "wind_pu",
)


class MessageKind(IntEnum):
    MEASUREMENT = 1
    FREQUENCY_SHARE = 2
    GOVERNOR_COMMAND = 3
    DISTURBANCE_BLOCK = 4
    RUN_CONTROL = 5
    NODE_STATUS = 6
    # Plant -> recorder only (runtime.record = "blocks").
    MEASUREMENT_BLOCK = 7


class Role(IntEnum):
    PLANT = 0
    CONTROLLER = 1
    COORDINATOR = 2
    EXTERNAL = 3


class StopReason(IntEnum):
    COMPLETED = 0
    INTERRUPTED = 1
    NODE_FAILED = 2
    ERROR = 3


class NodeState(IntEnum):
    STARTING = 0
    READY = 1
    RUNNING = 2
    FINISHED = 3
    FAILED = 4


class CommandStatus(IntEnum):
    """How the plant obtained the command it applied over a step (Measurement)."""

    FRESH = 0  # a command that arrived for this step (or the newest one delivered)
    HELD = 1  # no new command: the last one held, within the command timeout
    FALLBACK = 2  # command timeout: mu = 0


class ChannelKind(IntEnum):
    """Index into NodeCounters.channels."""

    MEASUREMENT = 0  # plant i -> controller i (area/<i>/meas)
    COMMAND = 1  # controller i -> plant i (area/<i>/cmd)
    FREQUENCY = 2  # plant j -> plant i (area/<j>/freq)

    @property
    def channel_name(self) -> str:
        """proto::ChannelKind::name: "measurement", "command", "frequency"."""
        return self.name.lower()


CHANNEL_KINDS = len(ChannelKind)


class SchedulingClass(IntEnum):
    """ProcessReport.scheduling: the kernel's class of the node's main thread."""

    UNKNOWN = 0
    TIME_SHARING = 1  # SCHED_OTHER, SCHED_BATCH, SCHED_IDLE
    FIFO = 2
    ROUND_ROBIN = 3
    DEADLINE = 4


# --- errors: one class per Rust DecodeError variant -------------------------


class DecodeError(ValueError):
    """A payload was refused; the subclass says why."""


class Empty(DecodeError):
    def __init__(self) -> None:
        super().__init__("empty payload")


class UnsupportedVersion(DecodeError):
    def __init__(self, got: int) -> None:
        super().__init__(f"unsupported wire format version {got}")
        self.got = got


class WrongKind(DecodeError):
    def __init__(self, expected: MessageKind, got: int) -> None:
        super().__init__(f"expected kind {int(expected)}, got {got}")
        self.expected = expected
        self.got = got


class Malformed(DecodeError):
    def __init__(self, why: str = "malformed payload") -> None:
        super().__init__(why)


class TrailingBytes(DecodeError):
    def __init__(self, count: int) -> None:
        super().__init__(f"{count} trailing bytes after the message")
        self.count = count


class NonFinite(DecodeError):
    def __init__(self, field_name: str) -> None:
        super().__init__(f"field {field_name} is not finite")
        self.field = field_name


class TooManySamples(DecodeError):
    def __init__(self, count: int) -> None:
        super().__init__(f"{count} disturbance samples in one block")
        self.count = count


class TooManyMeasurements(DecodeError):
    def __init__(self, count: int) -> None:
        super().__init__(f"{count} measurements in one block")
        self.count = count


class BlockMismatch(DecodeError):
    def __init__(self, index: int) -> None:
        super().__init__(f"measurement {index} of the block is of another kind, area or step")
        self.index = index


# --- messages ----------------------------------------------------------------


@dataclass
class Header:
    kind: MessageKind
    role: Role
    area: int
    seq: int
    step: int
    sim_time_s: float
    version: int = FORMAT_VERSION


@dataclass
class Measurement:
    header: Header
    state: tuple[float, ...]  # STATE_LEN values, order of STATE_NAMES
    sent_wall_ns: int
    # The mu the plant applied over the step that ended in `state` (0 for the first
    # measurement of a run), and where it came from.
    applied_command_pu: float
    command_status: CommandStatus

    KIND = MessageKind.MEASUREMENT

    def __getattr__(self, name: str) -> float:
        # m.frequency_pu etc., by the state's wire name.
        if name in STATE_NAMES:
            return self.state[STATE_NAMES.index(name)]
        raise AttributeError(name)


@dataclass
class FrequencyShare:
    header: Header
    frequency_pu: float
    angle_pu_s: float  # int df dt, pu*s

    KIND = MessageKind.FREQUENCY_SHARE


@dataclass
class GovernorCommand:
    header: Header
    mu_pu: float
    measurement_step: int
    measurement_seq: int
    measurement_sent_wall_ns: int

    KIND = MessageKind.GOVERNOR_COMMAND

    @classmethod
    def reply_to(
        cls, measurement: Measurement, role: Role, seq: int, mu_pu: float
    ) -> GovernorCommand:
        m = measurement.header
        return cls(
            header=Header(
                MessageKind.GOVERNOR_COMMAND, role, m.area, seq, m.step, m.sim_time_s
            ),
            mu_pu=mu_pu,
            measurement_step=m.step,
            measurement_seq=m.seq,
            measurement_sent_wall_ns=measurement.sent_wall_ns,
        )


@dataclass
class DisturbanceSample:
    load_pu: float
    pv_input_pu: float
    wind_input_pu: float


@dataclass
class DisturbanceBlock:
    header: Header
    first_step: int
    samples: list[DisturbanceSample] = field(default_factory=list)

    KIND = MessageKind.DISTURBANCE_BLOCK


@dataclass
class Start:
    """RunCommand variant 0."""

    end_step: int
    step_s: float
    speed_factor: float  # 0 = lockstep


@dataclass
class Stop:
    """RunCommand variant 1."""

    reason: StopReason


@dataclass
class Recorded:
    """RunCommand variant 2: every measurement up to `step` has been recorded."""

    step: int


@dataclass
class RunControl:
    header: Header
    command: Start | Stop | Recorded

    KIND = MessageKind.RUN_CONTROL


COUNTER_NAMES = (
    "messages_sent",
    "messages_received",
    "decode_errors",
    "rejected",
    "stale",
    "deadline_overruns",
    "fallbacks",
    "last_step",
)
LATENCY_NAMES = ("jitter_p99_s", "latency_p50_s", "latency_p99_s", "latency_p999_s")
CHANNEL_COUNTER_NAMES = (
    "offered",
    "dropped",
    "duplicated",
    "delayed",
    "delivered",
    "discarded_duplicate",
    "discarded_out_of_order",
    "applied_late",
)


@dataclass
class ChannelCounters:
    """One receiving channel: the emulated impairment and the sequence rules."""

    offered: int = 0
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0
    delivered: int = 0
    discarded_duplicate: int = 0
    discarded_out_of_order: int = 0
    applied_late: int = 0


def _no_channels() -> list[ChannelCounters]:
    return [ChannelCounters() for _ in ChannelKind]


@dataclass
class NodeCounters:
    messages_sent: int = 0
    messages_received: int = 0
    decode_errors: int = 0
    rejected: int = 0
    stale: int = 0
    deadline_overruns: int = 0
    fallbacks: int = 0
    last_step: int = 0
    jitter_p99_s: float = 0.0
    latency_p50_s: float = 0.0
    latency_p99_s: float = 0.0
    latency_p999_s: float = 0.0
    fallback_episodes: int = 0
    # CHANNEL_KINDS entries, indexed by ChannelKind.
    channels: list[ChannelCounters] = field(default_factory=_no_channels)


@dataclass
class ProcessReport:
    """The sending process as its kernel reports it (version 3); zeros where unknown."""

    scheduling: SchedulingClass = SchedulingClass.UNKNOWN
    priority: int = 0  # u8: real-time priority, 0 for time-sharing
    peak_rss_kib: int = 0
    cpu_user_s: float = 0.0
    cpu_system_s: float = 0.0

    @classmethod
    def of_this_process(cls) -> ProcessReport:
        """This Python process's report (Linux: ru_maxrss is in KiB)."""
        import os
        import resource

        usage = resource.getrusage(resource.RUSAGE_SELF)
        scheduling, priority = SchedulingClass.UNKNOWN, 0
        try:
            policy = os.sched_getscheduler(0)
            scheduling = {
                os.SCHED_OTHER: SchedulingClass.TIME_SHARING,
                os.SCHED_BATCH: SchedulingClass.TIME_SHARING,
                os.SCHED_IDLE: SchedulingClass.TIME_SHARING,
                os.SCHED_FIFO: SchedulingClass.FIFO,
                os.SCHED_RR: SchedulingClass.ROUND_ROBIN,
            }.get(policy, SchedulingClass.UNKNOWN)
            priority = os.sched_getparam(0).sched_priority
        except (AttributeError, OSError):
            pass
        return cls(scheduling, priority, usage.ru_maxrss, usage.ru_utime, usage.ru_stime)


@dataclass
class NodeStatus:
    header: Header
    state: NodeState
    counters: NodeCounters = field(default_factory=NodeCounters)
    process: ProcessReport = field(default_factory=ProcessReport)

    KIND = MessageKind.NODE_STATUS


@dataclass
class MeasurementBlock:
    """Plant -> recorder: consecutive measurements of one area (header.step = the first's)."""

    header: Header
    measurements: list[Measurement] = field(default_factory=list)

    KIND = MessageKind.MEASUREMENT_BLOCK


MESSAGE_TYPES = (
    Measurement,
    FrequencyShare,
    GovernorCommand,
    DisturbanceBlock,
    RunControl,
    NodeStatus,
    MeasurementBlock,
)

# --- primitives (postcard 1.x) -----------------------------------------------

_F64 = struct.Struct("<d")


def _varint_max_len(bits: int) -> int:
    return (bits + 6) // 7


class _Writer:
    def __init__(self) -> None:
        self.out = bytearray()

    def u8(self, value: int) -> None:
        if not 0 <= value <= 0xFF:
            raise ValueError(f"{value} does not fit a u8")
        self.out.append(value)

    def varint(self, value: int, bits: int) -> None:
        """Unsigned LEB128, shortest form."""
        if not 0 <= value < (1 << bits):
            raise ValueError(f"{value} does not fit a u{bits}")
        while value >= 0x80:
            self.out.append((value & 0x7F) | 0x80)
            value >>= 7
        self.out.append(value)

    def f64(self, value: float) -> None:
        self.out += _F64.pack(value)


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def remaining(self) -> int:
        return len(self.data) - self.pos

    def u8(self) -> int:
        if self.pos >= len(self.data):
            raise Malformed("unexpected end")
        value = self.data[self.pos]
        self.pos += 1
        return value

    def varint(self, bits: int) -> int:
        # Same acceptance as postcard: at most ceil(bits/7) bytes, and the
        # last possible byte may only carry the bits that are left.
        max_len = _varint_max_len(bits)
        max_last = (1 << (bits % 7)) - 1
        out = 0
        for i in range(max_len):
            byte = self.u8()
            out |= (byte & 0x7F) << (7 * i)
            if byte & 0x80 == 0:
                if i == max_len - 1 and byte > max_last:
                    raise Malformed("varint overflows")
                return out
        raise Malformed("varint too long")

    def f64(self) -> float:
        if self.remaining() < 8:
            raise Malformed("unexpected end")
        (value,) = _F64.unpack_from(self.data, self.pos)
        self.pos += 8
        return value

    def variant(self, count: int) -> int:
        index = self.varint(32)
        if index >= count:
            raise Malformed(f"enum variant {index} out of range")
        return index


# --- encoding ----------------------------------------------------------------


def _check_finite(value: float, name: str) -> None:
    if not math.isfinite(value):
        raise NonFinite(name)


def _write_header(w: _Writer, h: Header) -> None:
    w.varint(h.version, 16)
    w.u8(int(h.kind))
    w.u8(int(h.role))
    w.varint(h.area, 16)
    w.varint(h.seq, 64)
    w.varint(h.step, 64)
    w.f64(h.sim_time_s)


def _write_measurement_body(w: _Writer, m: Measurement) -> None:
    if len(m.state) != STATE_LEN:
        raise ValueError(f"state needs {STATE_LEN} values")
    for value in m.state:
        w.f64(value)
    w.varint(m.sent_wall_ns, 64)
    w.f64(m.applied_command_pu)
    w.varint(int(CommandStatus(m.command_status)), 32)


def encode(message: object) -> bytes:
    """The wire bytes of `message`, header written as given.

    Raises ValueError for out-of-range integers and NonFinite for NaN or
    infinite floats (which every receiver would refuse).
    """
    if not isinstance(message, MESSAGE_TYPES):
        raise TypeError(f"not a wire message: {message!r}")
    problem = _validate(message)
    if problem is not None:
        raise problem
    w = _Writer()
    _write_header(w, message.header)
    match message:
        case Measurement():
            _write_measurement_body(w, message)
        case MeasurementBlock():
            w.varint(len(message.measurements), 64)
            for m in message.measurements:
                _write_header(w, m.header)
                _write_measurement_body(w, m)
        case FrequencyShare():
            w.f64(message.frequency_pu)
            w.f64(message.angle_pu_s)
        case GovernorCommand():
            w.f64(message.mu_pu)
            w.varint(message.measurement_step, 64)
            w.varint(message.measurement_seq, 64)
            w.varint(message.measurement_sent_wall_ns, 64)
        case DisturbanceBlock():
            w.varint(message.first_step, 64)
            w.varint(len(message.samples), 64)
            for s in message.samples:
                w.f64(s.load_pu)
                w.f64(s.pv_input_pu)
                w.f64(s.wind_input_pu)
        case RunControl(command=Start() as start):
            w.varint(0, 32)
            w.varint(start.end_step, 64)
            w.f64(start.step_s)
            w.f64(start.speed_factor)
        case RunControl(command=Stop() as stop):
            w.varint(1, 32)
            w.varint(int(stop.reason), 32)
        case RunControl(command=Recorded() as recorded):
            w.varint(2, 32)
            w.varint(recorded.step, 64)
        case NodeStatus():
            w.varint(int(message.state), 32)
            for name in COUNTER_NAMES:
                w.varint(getattr(message.counters, name), 64)
            for name in LATENCY_NAMES:
                w.f64(getattr(message.counters, name))
            w.varint(message.counters.fallback_episodes, 64)
            if len(message.counters.channels) != CHANNEL_KINDS:
                raise ValueError(f"counters.channels needs {CHANNEL_KINDS} entries")
            for channel in message.counters.channels:
                for name in CHANNEL_COUNTER_NAMES:
                    w.varint(getattr(channel, name), 64)
            w.varint(int(SchedulingClass(message.process.scheduling)), 32)
            w.u8(message.process.priority)
            w.varint(message.process.peak_rss_kib, 64)
            w.f64(message.process.cpu_user_s)
            w.f64(message.process.cpu_system_s)
        case _:
            raise TypeError(f"cannot encode {message!r}")
    return bytes(w.out)


# --- decoding ----------------------------------------------------------------


def _check_preamble(data: bytes) -> int:
    if not data:
        raise Empty()
    r = _Reader(data)
    version = r.varint(16)
    if version != FORMAT_VERSION:
        raise UnsupportedVersion(version)
    return r.u8()


def _read_header(r: _Reader) -> Header:
    version = r.varint(16)
    kind = r.u8()
    role = r.u8()
    if kind not in MessageKind._value2member_map_:
        raise Malformed(f"unknown kind {kind}")
    if role not in Role._value2member_map_:
        raise Malformed(f"unknown role {role}")
    return Header(
        version=version,
        kind=MessageKind(kind),
        role=Role(role),
        area=r.varint(16),
        seq=r.varint(64),
        step=r.varint(64),
        sim_time_s=r.f64(),
    )


def _read_body(r: _Reader, cls: type, header: Header) -> object:
    if cls is Measurement:
        state = tuple(r.f64() for _ in range(STATE_LEN))
        sent_wall_ns = r.varint(64)
        applied_command_pu = r.f64()
        command_status = CommandStatus(r.variant(len(CommandStatus)))
        return Measurement(header, state, sent_wall_ns, applied_command_pu, command_status)
    if cls is MeasurementBlock:
        count = r.varint(64)
        # Element by element: a count the bytes cannot hold ends at their end (Malformed).
        measurements = []
        for _ in range(count):
            measurements.append(_read_body(r, Measurement, _read_header(r)))
        return MeasurementBlock(header, measurements)
    if cls is FrequencyShare:
        return FrequencyShare(header, r.f64(), r.f64())
    if cls is GovernorCommand:
        return GovernorCommand(header, r.f64(), r.varint(64), r.varint(64), r.varint(64))
    if cls is DisturbanceBlock:
        first_step = r.varint(64)
        count = r.varint(64)
        # Refuse a count the bytes cannot hold before allocating for it.
        if count * 24 > r.remaining():
            raise Malformed("sample count exceeds the payload")
        samples = [DisturbanceSample(r.f64(), r.f64(), r.f64()) for _ in range(count)]
        return DisturbanceBlock(header, first_step, samples)
    if cls is RunControl:
        variant = r.variant(3)
        command: Start | Stop | Recorded
        if variant == 0:
            command = Start(r.varint(64), r.f64(), r.f64())
        elif variant == 1:
            command = Stop(StopReason(r.variant(len(StopReason))))
        else:
            command = Recorded(r.varint(64))
        return RunControl(header, command)
    if cls is NodeStatus:
        state = NodeState(r.variant(len(NodeState)))
        counts = [r.varint(64) for _ in COUNTER_NAMES]
        latencies = [r.f64() for _ in LATENCY_NAMES]
        fallback_episodes = r.varint(64)
        channels = [
            ChannelCounters(*(r.varint(64) for _ in CHANNEL_COUNTER_NAMES)) for _ in ChannelKind
        ]
        counters = NodeCounters(*counts, *latencies, fallback_episodes, channels)
        process = ProcessReport(
            SchedulingClass(r.variant(len(SchedulingClass))), r.u8(), r.varint(64), r.f64(), r.f64()
        )
        return NodeStatus(header, state, counters, process)
    raise TypeError(f"not a wire message type: {cls!r}")


def _validate(message: object) -> DecodeError | None:
    """The value checks, in the order the Rust decoder applies them."""
    if isinstance(message, MeasurementBlock):
        if not math.isfinite(message.header.sim_time_s):
            return NonFinite("header.sim_time_s")
        if len(message.measurements) > MAX_BLOCK_MEASUREMENTS:
            return TooManyMeasurements(len(message.measurements))
        previous = None
        for index, m in enumerate(message.measurements):
            problem = _validate(m)
            if problem is not None:
                return problem
            if (
                m.header.kind != MessageKind.MEASUREMENT
                or m.header.area != message.header.area
                or (previous is not None and m.header.step <= previous)
            ):
                return BlockMismatch(index)
            previous = m.header.step
        return None
    fields: list[tuple[float, str]] = [(message.header.sim_time_s, "header.sim_time_s")]
    match message:
        case Measurement():
            fields += [(v, f"state.{n}") for v, n in zip(message.state, STATE_NAMES)]
            fields.append((message.applied_command_pu, "applied_command_pu"))
        case FrequencyShare():
            fields += [
                (message.frequency_pu, "frequency_pu"),
                (message.angle_pu_s, "angle_pu_s"),
            ]
        case GovernorCommand():
            fields.append((message.mu_pu, "mu_pu"))
        case DisturbanceBlock():
            for s in message.samples:
                fields += [
                    (s.load_pu, "samples.load_pu"),
                    (s.pv_input_pu, "samples.pv_input_pu"),
                    (s.wind_input_pu, "samples.wind_input_pu"),
                ]
        case RunControl(command=Start() as start):
            fields += [
                (start.step_s, "command.step_s"),
                (start.speed_factor, "command.speed_factor"),
            ]
        case NodeStatus():
            fields += [(getattr(message.counters, n), f"counters.{n}") for n in LATENCY_NAMES]
            fields += [
                (message.process.cpu_user_s, "process.cpu_user_s"),
                (message.process.cpu_system_s, "process.cpu_system_s"),
            ]
    for value, name in fields:
        if not math.isfinite(value):
            return NonFinite(name)
    if isinstance(message, DisturbanceBlock) and len(message.samples) > MAX_DISTURBANCE_SAMPLES:
        return TooManySamples(len(message.samples))
    return None


def decode(data: bytes, cls: type) -> object:
    """Decodes a `cls` (one of MESSAGE_TYPES) or raises a DecodeError subclass.

    Checks, in order: non-empty, version, kind, parse, no trailing bytes,
    finite floats, sample bound.
    """
    kind = _check_preamble(data)
    if kind != cls.KIND:
        raise WrongKind(cls.KIND, kind)
    r = _Reader(data)
    message = _read_body(r, cls, _read_header(r))
    if r.remaining():
        raise TrailingBytes(r.remaining())
    problem = _validate(message)
    if problem is not None:
        raise problem
    return message


def decode_header(data: bytes) -> Header:
    """Only the header, of a payload of any kind."""
    _check_preamble(data)
    header = _read_header(_Reader(data))
    _check_finite(header.sim_time_s, "header.sim_time_s")
    return header


# --- key expressions ---------------------------------------------------------

_RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


def validate_run_id(run: str) -> str:
    if not _RUN_ID.fullmatch(run):
        raise ValueError(f"invalid run id {run!r}: need [A-Za-z0-9_-]{{1,64}}")
    return run


def measurement_key(run: str, area: int) -> str:
    return f"lfc/{validate_run_id(run)}/area/{area}/meas"


def command_key(run: str, area: int) -> str:
    return f"lfc/{validate_run_id(run)}/area/{area}/cmd"


def frequency_key(run: str, area: int) -> str:
    return f"lfc/{validate_run_id(run)}/area/{area}/freq"


def disturbance_key(run: str, area: int) -> str:
    return f"lfc/{validate_run_id(run)}/disturbance/{area}"


def clock_key(run: str) -> str:
    return f"lfc/{validate_run_id(run)}/clock"


def status_key(run: str, role: Role, index: int) -> str:
    return f"lfc/{validate_run_id(run)}/status/{role.name.lower()}/{index}"


def alive_key(run: str, role: Role, index: int) -> str:
    return f"lfc/{validate_run_id(run)}/alive/{role.name.lower()}/{index}"


# --- self-check --------------------------------------------------------------

# The worked examples of docs/wire-format.md; a Rust test checks that these
# strings are what the Rust encoder produces.
EXAMPLE_MEASUREMENT_HEX = (
    "03010002ac02fa01000000000000044000000000000080bf00000000000050bf"
    "000000000000903f00000000000060bf000000000000983f000000000000c03f"
    "000000000000b0bf959a97ece39fe7cb17000000000000a4bf01"
)
EXAMPLE_GOVERNOR_COMMAND_HEX = (
    "03030102ab02fa010000000000000440000000000000a8bffa01ac02959a97ece39fe7cb17"
)
EXAMPLE_FREQUENCY_SHARE_HEX = (
    "03020002fa01fa01000000000000044000000000000050bf00000000000040bf"
)
EXAMPLE_NODE_STATUS_HEX = (
    "03060002299003000000000000104003b309ac0c000103000690030000000000"
    "000000000000000000803f000000000000903f000000000000a03f0200000000"
    "0000000090030c04148803040113a006000000a006000000"
    "01008074000000000000d83f000000000000d03f"
)
# The Measurement example of version 1, as a version-1 plant sends it: refused by version.
V1_MEASUREMENT_HEX = (
    "01010002ac02fa01000000000000044000000000000080bf00000000000050bf"
    "000000000000903f00000000000060bf000000000000983f000000000000c03f"
    "000000000000b0bf959a97ece39fe7cb17"
)

EXAMPLE_MEASUREMENT = Measurement(
    header=Header(MessageKind.MEASUREMENT, Role.PLANT, 2, 300, 250, 2.5),
    state=(-0.0078125, -0.0009765625, 0.015625, -0.001953125, 0.0234375, 0.125, -0.0625),
    sent_wall_ns=1_700_000_000_123_456_789,
    applied_command_pu=-0.0390625,
    command_status=CommandStatus.HELD,
)
EXAMPLE_GOVERNOR_COMMAND = GovernorCommand.reply_to(
    EXAMPLE_MEASUREMENT, Role.CONTROLLER, 299, -0.046875
)
EXAMPLE_FREQUENCY_SHARE = FrequencyShare(
    header=Header(MessageKind.FREQUENCY_SHARE, Role.PLANT, 2, 250, 250, 2.5),
    frequency_pu=-0.0009765625,
    angle_pu_s=-0.00048828125,
)
EXAMPLE_NODE_STATUS = NodeStatus(
    header=Header(MessageKind.NODE_STATUS, Role.PLANT, 2, 41, 400, 4.0),
    state=NodeState.FINISHED,
    counters=NodeCounters(
        messages_sent=1203,
        messages_received=1580,
        rejected=1,
        stale=3,
        fallbacks=6,
        last_step=400,
        latency_p50_s=0.0078125,
        latency_p99_s=0.015625,
        latency_p999_s=0.03125,
        fallback_episodes=2,
        channels=[
            ChannelCounters(),  # a plant receives no measurements
            ChannelCounters(400, 12, 4, 20, 392, 4, 1, 19),
            ChannelCounters(offered=800, delivered=800),
        ],
    ),
    process=ProcessReport(SchedulingClass.TIME_SHARING, 0, 14848, 0.375, 0.25),
)


def _self_check() -> int:
    checks = 0

    def check(condition: bool, what: str) -> None:
        nonlocal checks
        if not condition:
            raise AssertionError(what)
        checks += 1

    def refuses(data: bytes, cls: type, error: type) -> None:
        try:
            decode(data, cls)
        except error:
            check(True, "")
        except DecodeError as other:
            raise AssertionError(f"{data.hex()}: {type(other).__name__}, not {error.__name__}")
        else:
            raise AssertionError(f"{data.hex()}: accepted, expected {error.__name__}")

    meas_bytes = bytes.fromhex(EXAMPLE_MEASUREMENT_HEX)
    cmd_bytes = bytes.fromhex(EXAMPLE_GOVERNOR_COMMAND_HEX)
    check(len(meas_bytes) == 90, "Measurement example is 90 bytes")
    check(len(cmd_bytes) == 37, "GovernorCommand example is 37 bytes")
    meas = decode(meas_bytes, Measurement)
    check(meas == EXAMPLE_MEASUREMENT, f"Measurement decodes to {meas}")
    check(meas.frequency_pu == -0.0009765625, "state accessor")
    check(meas.command_status is CommandStatus.HELD, "command_status is a CommandStatus")
    cmd = decode(cmd_bytes, GovernorCommand)
    check(cmd == EXAMPLE_GOVERNOR_COMMAND, f"GovernorCommand decodes to {cmd}")
    check(encode(meas) == meas_bytes, "Measurement re-encodes")
    check(encode(cmd) == cmd_bytes, "GovernorCommand re-encodes")
    check(decode_header(cmd_bytes) == cmd.header, "decode_header")
    share_bytes = bytes.fromhex(EXAMPLE_FREQUENCY_SHARE_HEX)
    check(len(share_bytes) == 32, "FrequencyShare example is 32 bytes")
    share = decode(share_bytes, FrequencyShare)
    check(share == EXAMPLE_FREQUENCY_SHARE, f"FrequencyShare decodes to {share}")
    check(encode(share) == share_bytes, "FrequencyShare re-encodes")
    status_bytes = bytes.fromhex(EXAMPLE_NODE_STATUS_HEX)
    check(len(status_bytes) == 108, "NodeStatus example is 108 bytes")
    status = decode(status_bytes, NodeStatus)
    check(status == EXAMPLE_NODE_STATUS, f"NodeStatus decodes to {status}")
    check(encode(status) == status_bytes, "NodeStatus re-encodes")
    check(
        status.counters.channels[ChannelKind.COMMAND].dropped == 12
        and ChannelKind.FREQUENCY.channel_name == "frequency",
        "channels indexed by ChannelKind",
    )
    mine = ProcessReport.of_this_process()
    check(mine.peak_rss_kib > 0 and mine.cpu_user_s > 0, f"this process's report {mine}")

    refuses(b"", Measurement, Empty)
    refuses(b"\x04" + meas_bytes[1:], Measurement, UnsupportedVersion)
    refuses(b"\x02" + meas_bytes[1:], Measurement, UnsupportedVersion)  # a version-2 plant
    refuses(b"\x02" + status_bytes[1:-20], NodeStatus, UnsupportedVersion)  # its status
    refuses(b"\x03" + status_bytes[1:-20], NodeStatus, Malformed)  # v2 layout, relabelled
    refuses(status_bytes[:-16] + _F64.pack(math.nan) + status_bytes[-8:], NodeStatus, NonFinite)
    v1_bytes = bytes.fromhex(V1_MEASUREMENT_HEX)
    refuses(v1_bytes, Measurement, UnsupportedVersion)  # a version-1 plant
    refuses(b"\x03" + v1_bytes[1:], Measurement, Malformed)  # v1 layout, relabelled
    refuses(meas_bytes[:-1] + b"\x03", Measurement, Malformed)  # no CommandStatus 3
    refuses(meas_bytes[:-9] + _F64.pack(math.nan) + meas_bytes[-1:], Measurement, NonFinite)
    refuses(status_bytes[:-1], NodeStatus, Malformed)
    refuses(meas_bytes, GovernorCommand, WrongKind)
    refuses(meas_bytes[:-1], Measurement, Malformed)
    refuses(meas_bytes + b"\x00", Measurement, TrailingBytes)
    refuses(cmd_bytes[:16] + _F64.pack(math.nan) + cmd_bytes[24:], GovernorCommand, NonFinite)
    refuses(share_bytes[:-8], FrequencyShare, Malformed)
    refuses(share_bytes[:-8] + _F64.pack(math.inf), FrequencyShare, NonFinite)

    check(
        measurement_key("run-1", 2) == "lfc/run-1/area/2/meas"
        and status_key("run-1", Role.CONTROLLER, 0) == "lfc/run-1/status/controller/0",
        "keys",
    )
    return checks


def _roundtrip_stdin() -> None:
    """For each "<Type> <hex>" line: "ok <hex of the re-encoding>" or
    "error <DecodeError subclass>[ <field>]"."""
    types = {cls.__name__: cls for cls in MESSAGE_TYPES}
    for line in sys.stdin:
        if not line.strip():
            continue
        name, _, hex_payload = line.strip().partition(" ")
        try:
            message = decode(bytes.fromhex(hex_payload), types[name])
        except NonFinite as e:
            print(f"error NonFinite {e.field}")
        except DecodeError as e:
            print(f"error {type(e).__name__}")
        else:
            print(f"ok {encode(message).hex()}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--roundtrip"]:
        _roundtrip_stdin()
    else:
        n = _self_check()
        print(f"lfc_wire self-check: {n} passed, 0 failed")
