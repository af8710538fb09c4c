//! Messages shared by the integration tests: the documented examples and
//! one ordinary instance of every type.

#![allow(dead_code)] // each test binary uses a different subset

pub mod strategies;

use proto::{
    DisturbanceBlock, DisturbanceSample, FrequencyShare, GovernorCommand, Header, Measurement,
    MessageKind, NodeCounters, NodeState, NodeStatus, Role, RunCommand, RunControl, StopReason,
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
        },
    }
}

/// Lowercase hex without separators.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
