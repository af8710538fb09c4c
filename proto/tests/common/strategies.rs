//! proptest strategies for random valid messages.

use proptest::prelude::*;
use proto::{
    ChannelCounters, CommandStatus, DisturbanceBlock, DisturbanceSample, FrequencyShare,
    GovernorCommand, Header, KeyKind, Measurement, MessageKind, NodeCounters, NodeState,
    NodeStatus, ProcessReport, Role, RunCommand, RunControl, SchedulingClass, StopReason,
};

pub fn finite() -> impl Strategy<Value = f64> {
    use proptest::num::f64::{NEGATIVE, NORMAL, POSITIVE, SUBNORMAL, ZERO};
    POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO
}

pub fn role() -> impl Strategy<Value = Role> {
    prop::sample::select(Role::ALL.to_vec())
}

pub fn header(kind: MessageKind) -> impl Strategy<Value = Header> {
    (role(), any::<u16>(), any::<u64>(), any::<u64>(), finite()).prop_map(
        move |(role, area, seq, step, sim_time_s)| {
            Header::new(kind, role, area, seq, step, sim_time_s)
        },
    )
}

pub fn command_status() -> impl Strategy<Value = CommandStatus> {
    prop::sample::select(vec![
        CommandStatus::Fresh,
        CommandStatus::Held,
        CommandStatus::Fallback,
    ])
}

pub fn measurement() -> impl Strategy<Value = Measurement> {
    (
        header(MessageKind::Measurement),
        prop::array::uniform7(finite()),
        any::<u64>(),
        finite(),
        command_status(),
    )
        .prop_map(
            |(header, state, sent_wall_ns, applied_command_pu, command_status)| Measurement {
                header,
                state,
                sent_wall_ns,
                applied_command_pu,
                command_status,
            },
        )
}

pub fn frequency_share() -> impl Strategy<Value = FrequencyShare> {
    (header(MessageKind::FrequencyShare), finite(), finite()).prop_map(
        |(header, frequency_pu, angle_pu_s)| FrequencyShare {
            header,
            frequency_pu,
            angle_pu_s,
        },
    )
}

pub fn governor_command() -> impl Strategy<Value = GovernorCommand> {
    (
        header(MessageKind::GovernorCommand),
        finite(),
        any::<u64>(),
        any::<u64>(),
        any::<u64>(),
    )
        .prop_map(
            |(header, mu_pu, measurement_step, measurement_seq, measurement_sent_wall_ns)| {
                GovernorCommand {
                    header,
                    mu_pu,
                    measurement_step,
                    measurement_seq,
                    measurement_sent_wall_ns,
                }
            },
        )
}

pub fn disturbance_block() -> impl Strategy<Value = DisturbanceBlock> {
    let sample =
        (finite(), finite(), finite()).prop_map(|(load_pu, pv_input_pu, wind_input_pu)| {
            DisturbanceSample {
                load_pu,
                pv_input_pu,
                wind_input_pu,
            }
        });
    (
        header(MessageKind::DisturbanceBlock),
        any::<u64>(),
        prop::collection::vec(sample, 0..64),
    )
        .prop_map(|(header, first_step, samples)| DisturbanceBlock {
            header,
            first_step,
            samples,
        })
}

pub fn run_control() -> impl Strategy<Value = RunControl> {
    let start = (any::<u64>(), finite(), finite()).prop_map(|(end_step, step_s, speed_factor)| {
        RunCommand::Start {
            end_step,
            step_s,
            speed_factor,
        }
    });
    let stop = prop::sample::select(vec![
        StopReason::Completed,
        StopReason::Interrupted,
        StopReason::NodeFailed,
        StopReason::Error,
    ])
    .prop_map(|reason| RunCommand::Stop { reason });
    (
        header(MessageKind::RunControl),
        start.boxed().prop_union(stop.boxed()),
    )
        .prop_map(|(header, command)| RunControl { header, command })
}

pub fn node_status() -> impl Strategy<Value = NodeStatus> {
    let state = prop::sample::select(vec![
        NodeState::Starting,
        NodeState::Ready,
        NodeState::Running,
        NodeState::Finished,
        NodeState::Failed,
    ]);
    let counters = (
        prop::array::uniform8(any::<u64>()),
        prop::array::uniform4(finite()),
        any::<u64>(),
        prop::array::uniform3(channel_counters()),
    )
        .prop_map(|(c, f, fallback_episodes, channels)| NodeCounters {
            messages_sent: c[0],
            messages_received: c[1],
            decode_errors: c[2],
            rejected: c[3],
            stale: c[4],
            deadline_overruns: c[5],
            fallbacks: c[6],
            last_step: c[7],
            jitter_p99_s: f[0],
            latency_p50_s: f[1],
            latency_p99_s: f[2],
            latency_p999_s: f[3],
            fallback_episodes,
            channels,
        });
    let class = prop::sample::select(vec![
        SchedulingClass::Unknown,
        SchedulingClass::TimeSharing,
        SchedulingClass::Fifo,
        SchedulingClass::RoundRobin,
        SchedulingClass::Deadline,
    ]);
    let process = (class, any::<u8>(), counter(), finite(), finite()).prop_map(
        |(scheduling, priority, peak_rss_kib, cpu_user_s, cpu_system_s)| ProcessReport {
            scheduling,
            priority,
            peak_rss_kib,
            cpu_user_s,
            cpu_system_s,
        },
    );
    (header(MessageKind::NodeStatus), state, counters, process).prop_map(
        |(header, state, counters, process)| NodeStatus {
            header,
            state,
            counters,
            process,
        },
    )
}

/// Mostly small counts (one- and two-byte varints, as in a real run), sometimes any `u64`.
fn counter() -> impl Strategy<Value = u64> {
    prop_oneof![3 => 0u64..20_000, 1 => any::<u64>()]
}

pub fn channel_counters() -> impl Strategy<Value = ChannelCounters> {
    prop::array::uniform8(counter()).prop_map(|c| ChannelCounters {
        offered: c[0],
        dropped: c[1],
        duplicated: c[2],
        delayed: c[3],
        delivered: c[4],
        discarded_duplicate: c[5],
        discarded_out_of_order: c[6],
        applied_late: c[7],
    })
}

pub fn key_kind() -> impl Strategy<Value = KeyKind> {
    prop_oneof![
        any::<u16>().prop_map(|area| KeyKind::Measurement { area }),
        any::<u16>().prop_map(|area| KeyKind::Command { area }),
        any::<u16>().prop_map(|area| KeyKind::Frequency { area }),
        any::<u16>().prop_map(|area| KeyKind::Disturbance { area }),
        Just(KeyKind::Clock),
        (role(), any::<u16>()).prop_map(|(role, index)| KeyKind::Status { role, index }),
        (role(), any::<u16>()).prop_map(|(role, index)| KeyKind::Alive { role, index }),
    ]
}
