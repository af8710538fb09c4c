//! Messages shared by the integration tests: the documented examples and
//! one ordinary instance of every type.

#![allow(dead_code)] // each test binary uses a different subset

pub mod strategies;

use proto::{
    ChannelCounters, ChannelKind, CommandStatus, DisturbanceBlock, DisturbanceSample,
    FrequencyShare, GovernorCommand, Header, Measurement, MeasurementBlock, MessageKind,
    NodeCounters, NodeState, NodeStatus, ProcessReport, Role, RunCommand, RunControl,
    SchedulingClass, StopReason, CHANNEL_KINDS,
};

/// The Measurement of docs/wire-format.md. Values are powers of two (or
/// small multiples) so the f64 bytes are easy to read in the hex dump.
pub fn doc_measurement() -> Measurement {
    Measurement {
        header: Header::new(MessageKind::Measurement, Role::Plant, 2, 300, 250, 2.5),
        state: [
            -0.0078125,
            -0.0009765625,
            0.015625,
            -0.001953125,
            0.0234375,
            0.125,
            -0.0625,
        ],
        sent_wall_ns: 1_700_000_000_123_456_789,
        // The previous command, held: none arrived for step 250 in time.
        applied_command_pu: -0.0390625,
        command_status: CommandStatus::Held,
    }
}

/// The GovernorCommand of docs/wire-format.md: the controller's answer to
/// [`doc_measurement`].
pub fn doc_command() -> GovernorCommand {
    GovernorCommand::reply_to(&doc_measurement(), Role::Controller, 299, -0.046875)
}

pub fn frequency_share() -> FrequencyShare {
    FrequencyShare {
        header: Header::new(MessageKind::FrequencyShare, Role::Plant, 1, 7, 6, 0.06),
        frequency_pu: -1.5e-3,
        angle_pu_s: -4.2e-5,
    }
}

/// The FrequencyShare of docs/wire-format.md: area 2's df and angle after
/// step 250 (powers of two, like [`doc_measurement`]).
pub fn doc_frequency_share() -> FrequencyShare {
    FrequencyShare {
        header: Header::new(MessageKind::FrequencyShare, Role::Plant, 2, 250, 250, 2.5),
        frequency_pu: -0.0009765625,
        angle_pu_s: -0.00048828125,
    }
}

pub fn disturbance_block() -> DisturbanceBlock {
    DisturbanceBlock {
        header: Header::new(
            MessageKind::DisturbanceBlock,
            Role::Coordinator,
            3,
            0,
            0,
            0.0,
        ),
        first_step: 1000,
        samples: (0..10)
            .map(|k| DisturbanceSample {
                load_pu: 0.01 * f64::from(k),
                pv_input_pu: 0.5,
                wind_input_pu: -0.25 * f64::from(k),
            })
            .collect(),
    }
}

/// Area 2's measurements of steps 250..254 as one recording block.
pub fn measurement_block() -> MeasurementBlock {
    let first = doc_measurement();
    MeasurementBlock {
        header: Header::new(MessageKind::MeasurementBlock, Role::Plant, 2, 3, 250, 2.5),
        measurements: (0..4u64)
            .map(|k| {
                let mut m = first;
                m.header.step += k;
                m.header.seq += k;
                m.state[1] *= (k + 1) as f64;
                m
            })
            .collect(),
    }
}

pub fn run_start() -> RunControl {
    RunControl {
        header: Header::new(MessageKind::RunControl, Role::Coordinator, 0, 1, 0, 0.0),
        command: RunCommand::Start {
            end_step: 60_000,
            step_s: 0.01,
            speed_factor: 0.0,
        },
    }
}

pub fn run_stop() -> RunControl {
    RunControl {
        header: Header::new(
            MessageKind::RunControl,
            Role::Coordinator,
            0,
            2,
            60_000,
            600.0,
        ),
        command: RunCommand::Stop {
            reason: StopReason::NodeFailed,
        },
    }
}

pub fn run_recorded() -> RunControl {
    RunControl {
        header: Header::new(
            MessageKind::RunControl,
            Role::Coordinator,
            0,
            3,
            40_000,
            400.0,
        ),
        command: RunCommand::Recorded { step: 40_000 },
    }
}

pub fn node_status() -> NodeStatus {
    NodeStatus {
        header: Header::new(MessageKind::NodeStatus, Role::Controller, 2, 12, 5000, 50.0),
        state: NodeState::Running,
        counters: NodeCounters {
            messages_sent: 5000,
            messages_received: 5001,
            decode_errors: 1,
            rejected: 2,
            stale: 3,
            deadline_overruns: 4,
            fallbacks: 5,
            last_step: 4999,
            jitter_p99_s: 1.2e-4,
            latency_p50_s: 3.0e-4,
            latency_p99_s: 9.0e-4,
            latency_p999_s: 2.5e-3,
            fallback_episodes: 2,
            channels: node_status_channels(),
        },
        process: ProcessReport {
            scheduling: SchedulingClass::Fifo,
            priority: 10,
            peak_rss_kib: 15_104,
            cpu_user_s: 2.75,
            cpu_system_s: 1.5,
        },
    }
}

/// Channel counters with a different value in every field of every channel, so a field or
/// channel out of place shows in a comparison. Index with [`ChannelKind::index`].
pub fn node_status_channels() -> [ChannelCounters; CHANNEL_KINDS] {
    let mut channels = [ChannelCounters::default(); CHANNEL_KINDS];
    for kind in ChannelKind::ALL {
        let base = 1000 * (kind.index() as u64 + 1);
        channels[kind.index()] = ChannelCounters {
            offered: base + 1,
            dropped: base + 2,
            duplicated: base + 3,
            delayed: base + 4,
            delivered: base + 5,
            discarded_duplicate: base + 6,
            discarded_out_of_order: base + 7,
            applied_late: base + 8,
        };
    }
    channels
}

/// The NodeStatus of docs/wire-format.md: a plant's final status of a short impaired run
/// (small counters, so every varint is one or two bytes and the dump stays readable).
pub fn doc_node_status() -> NodeStatus {
    NodeStatus {
        header: Header::new(MessageKind::NodeStatus, Role::Plant, 2, 41, 400, 4.0),
        state: NodeState::Finished,
        counters: NodeCounters {
            messages_sent: 1203,
            messages_received: 1580,
            decode_errors: 0,
            rejected: 1,
            stale: 3,
            deadline_overruns: 0,
            fallbacks: 6,
            last_step: 400,
            jitter_p99_s: 0.0,
            latency_p50_s: 0.0078125,
            latency_p99_s: 0.015625,
            latency_p999_s: 0.03125,
            fallback_episodes: 2,
            channels: [
                ChannelCounters::default(), // a plant receives no measurements
                ChannelCounters {
                    offered: 400,
                    dropped: 12,
                    duplicated: 4,
                    delayed: 20,
                    delivered: 392,
                    discarded_duplicate: 4,
                    discarded_out_of_order: 1,
                    applied_late: 19,
                },
                ChannelCounters {
                    offered: 800,
                    delivered: 800,
                    ..ChannelCounters::default()
                },
            ],
        },
        // Time-sharing, 14.5 MiB at its peak, CPU times that are exact binary fractions.
        process: ProcessReport {
            scheduling: SchedulingClass::TimeSharing,
            priority: 0,
            peak_rss_kib: 14_848,
            cpu_user_s: 0.375,
            cpu_system_s: 0.25,
        },
    }
}

/// Lowercase hex without separators.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The Measurement example of version 1 of docs/wire-format.md (before `applied_command_pu`
/// and `command_status`), as a version-1 plant sends it.
pub const V1_MEASUREMENT_HEX: &str = "01010002ac02fa01000000000000044000000000000080bf\
    00000000000050bf000000000000903f00000000000060bf000000000000983f000000000000c03f\
    000000000000b0bf959a97ece39fe7cb17";

/// [`node_status`] as a version-1 node sends it (12 counters, no `fallback_episodes`, no
/// channels), encoded by the version-1 `lfc_wire.py`.
pub const V1_NODE_STATUS_HEX: &str = "010601020c88270000000000004940028827892701020304058727\
    691d554d10751f3f613255302aa9333f92cb7f48bf7d4d3f7b14ae47e17a643f";

/// Bytes of a hex string (whitespace allowed).
pub fn unhex(text: &str) -> Vec<u8> {
    let digits: Vec<u8> = text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
    digits
        .chunks(2)
        .map(|pair| u8::from_str_radix(std::str::from_utf8(pair).unwrap(), 16).unwrap())
        .collect()
}

/// [`doc_node_status`] as a version-2 node sends it (no process report): the NodeStatus
/// example of docs/wire-format.md before version 3.
pub const V2_NODE_STATUS_HEX: &str = "02060002299003000000000000104003b309ac0c0001030006900300\
    00000000000000000000000000803f000000000000903f000000000000a03f02000000000000000090030c\
    04148803040113a006000000a006000000";
