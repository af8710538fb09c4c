//! Round trips of fixed messages, encoded sizes, and the key scheme.

mod common;

use common::*;
use proto::keys::{self, InvalidRunId, MAX_RUN_ID_LEN};
use proto::{
    decode, decode_header, encode, encode_to_slice, parse_key, state_index, AreaState,
    BufferTooSmall, ChannelCounters, ChannelKind, CommandStatus, DecodeError, DisturbanceBlock,
    DisturbanceSample, FrequencyShare, GovernorCommand, Header, KeyKind, Measurement,
    MeasurementBlock, MessageKind, NodeCounters, NodeState, NodeStatus, ProcessReport, Role,
    RunCommand, RunControl, RunId, SchedulingClass, WireMessage, CHANNEL_KINDS, FORMAT_VERSION,
    MAX_BLOCK_MEASUREMENTS, MAX_DISTURBANCE_SAMPLES,
};

fn assert_round_trip<T: WireMessage + PartialEq + std::fmt::Debug>(message: &T) {
    assert_eq!(
        message.header().kind,
        T::KIND,
        "test message has a wrong kind"
    );
    let bytes = encode(message);
    assert!(bytes.len() <= T::MAX_ENCODED_LEN);
    assert_eq!(decode::<T>(&bytes).as_ref(), Ok(message));
    assert_eq!(decode_header(&bytes), Ok(*message.header()));

    let mut buf = vec![0u8; T::MAX_ENCODED_LEN];
    let used = encode_to_slice(message, &mut buf).expect("MAX_ENCODED_LEN suffices");
    assert_eq!(used, bytes.as_slice());
}

#[test]
fn every_message_round_trips() {
    assert_round_trip(&doc_measurement());
    assert_round_trip(&doc_command());
    assert_round_trip(&frequency_share());
    assert_round_trip(&doc_frequency_share());
    assert_round_trip(&disturbance_block());
    assert_round_trip(&run_start());
    assert_round_trip(&run_stop());
    assert_round_trip(&node_status());
    assert_round_trip(&doc_node_status());
}

#[test]
fn every_enum_value_round_trips() {
    for state in [
        NodeState::Starting,
        NodeState::Ready,
        NodeState::Running,
        NodeState::Finished,
        NodeState::Failed,
    ] {
        for role in Role::ALL {
            let mut status = node_status();
            status.state = state;
            status.header.role = role;
            assert_round_trip(&status);
        }
    }
    for reason in [
        proto::StopReason::Completed,
        proto::StopReason::Interrupted,
        proto::StopReason::NodeFailed,
        proto::StopReason::Error,
    ] {
        let mut stop = run_stop();
        stop.command = RunCommand::Stop { reason };
        assert_round_trip(&stop);
    }
    // CommandStatus is the last byte of a Measurement: its variant index.
    for (status, index) in [
        (CommandStatus::Fresh, 0),
        (CommandStatus::Held, 1),
        (CommandStatus::Fallback, 2),
    ] {
        let mut meas = doc_measurement();
        meas.command_status = status;
        assert_round_trip(&meas);
        assert_eq!(encode(&meas).last(), Some(&index), "{status:?}");
    }
    assert_eq!(CommandStatus::default(), CommandStatus::Fresh);
}

/// `NodeCounters::channels` is indexed by `ChannelKind` in declaration order, and the wire
/// carries the channels in that order, each as its 8 counters in declaration order, after
/// `fallback_episodes`.
#[test]
fn channel_counters_sit_at_the_end_in_channel_kind_order() {
    assert_eq!(ChannelKind::ALL.len(), CHANNEL_KINDS);
    let names: Vec<&str> = ChannelKind::ALL.iter().map(|k| k.name()).collect();
    assert_eq!(names, ["measurement", "command", "frequency"]);
    for (i, kind) in ChannelKind::ALL.into_iter().enumerate() {
        assert_eq!(kind.index(), i);
    }

    // All-zero counters but one: its varint is the only non-zero byte after the latencies.
    let mut status = node_status();
    status.counters = NodeCounters::default();
    status.process = ProcessReport::default();
    let zero = encode(&status);
    // header 15 bytes, state 1, 8 counters, 4 f64, fallback_episodes 1, 3 * 8 counters, then
    // the process: class 1, priority 1, peak RSS 1, 2 f64.
    assert_eq!(zero.len(), 15 + 1 + 8 + 32 + 1 + 24 + 3 + 16);
    let tail = 15 + 1 + 8 + 32;
    assert!(zero[tail..].iter().all(|b| *b == 0));

    status.counters.fallback_episodes = 5;
    let bytes = encode(&status);
    assert_eq!(bytes[tail], 5, "fallback_episodes follows latency_p999_s");

    type SetOneCounter = fn(&mut ChannelCounters);
    let set: [(SetOneCounter, usize); 8] = [
        (|c| c.offered = 9, 0),
        (|c| c.dropped = 9, 1),
        (|c| c.duplicated = 9, 2),
        (|c| c.delayed = 9, 3),
        (|c| c.delivered = 9, 4),
        (|c| c.discarded_duplicate = 9, 5),
        (|c| c.discarded_out_of_order = 9, 6),
        (|c| c.applied_late = 9, 7),
    ];
    for kind in ChannelKind::ALL {
        for (setter, field) in set {
            let mut status = node_status();
            status.counters = NodeCounters::default();
            status.process = ProcessReport::default();
            setter(&mut status.counters.channels[kind.index()]);
            let bytes = encode(&status);
            let at = tail + 1 + 8 * kind.index() + field;
            assert_eq!(bytes[at], 9, "{} field {field}", kind.name());
            assert_eq!(
                bytes.iter().filter(|b| **b != 0).count(),
                zero.iter().filter(|b| **b != 0).count() + 1
            );
            assert_round_trip(&status);
        }
    }
}

#[test]
fn empty_and_full_disturbance_blocks_round_trip() {
    let mut block = disturbance_block();
    block.samples.clear();
    assert_round_trip(&block);
    block.samples = vec![DisturbanceSample::default(); MAX_DISTURBANCE_SAMPLES];
    assert_round_trip(&block);
}

// Measurement: 90 bytes, GovernorCommand: 37 bytes for the documented
// examples (realistic seq/step/timestamps); worst cases 109 and 72 bytes.
#[test]
fn hot_path_messages_are_small() {
    let meas = encode(&doc_measurement()).len();
    let cmd = encode(&doc_command()).len();
    println!("encoded sizes: Measurement {meas} B, GovernorCommand {cmd} B");
    assert_eq!(meas, 90);
    assert_eq!(cmd, 37);
    assert!(meas < 110 && cmd < 110);
    assert_eq!(Measurement::MAX_ENCODED_LEN, 109);
    assert_eq!(GovernorCommand::MAX_ENCODED_LEN, 72);
    let mut smallest = doc_measurement();
    smallest.header = Header::new(MessageKind::Measurement, Role::Plant, 0, 0, 0, 0.0);
    smallest.sent_wall_ns = 0;
    assert_eq!(encode(&smallest).len(), 80);
}

// NodeStatus: 99 to 425 bytes (docs/wire-format.md); the documented example is 108.
#[test]
fn node_status_sizes() {
    let smallest = NodeStatus {
        header: Header::new(MessageKind::NodeStatus, Role::Plant, 0, 0, 0, 0.0),
        state: NodeState::Starting,
        counters: NodeCounters::default(),
        process: ProcessReport::default(),
    };
    assert_eq!(encode(&smallest).len(), 99);
    assert_eq!(NodeStatus::MAX_ENCODED_LEN, 425);
    assert_eq!(encode(&doc_node_status()).len(), 108);
}

/// The process report closes a NodeStatus: the class (a variant index in declaration order),
/// the priority as one raw byte, the peak RSS varint, user then system CPU seconds.
#[test]
fn the_process_report_follows_the_channels() {
    let mut status = node_status();
    status.counters = NodeCounters::default();
    let classes = [
        SchedulingClass::Unknown,
        SchedulingClass::TimeSharing,
        SchedulingClass::Fifo,
        SchedulingClass::RoundRobin,
        SchedulingClass::Deadline,
    ];
    for (index, scheduling) in classes.into_iter().enumerate() {
        status.process = ProcessReport {
            scheduling,
            priority: 99,
            peak_rss_kib: 300,
            cpu_user_s: 2.0,
            cpu_system_s: -0.0,
        };
        let bytes = encode(&status);
        let process = &bytes[bytes.len() - 20..];
        assert_eq!(process[0] as usize, index, "{scheduling:?}");
        assert_eq!(process[1], 99, "priority, one raw byte");
        assert_eq!(&process[2..4], &[0xac, 0x02], "300 as a varint");
        assert_eq!(process[4..12], 2.0f64.to_le_bytes());
        assert_eq!(process[12..20], (-0.0f64).to_le_bytes());
        assert_round_trip(&status);
    }
    let names: Vec<&str> = classes.iter().map(|c| c.name()).collect();
    assert_eq!(
        names,
        ["unknown", "normal", "fifo", "round-robin", "deadline"]
    );
}

// FrequencyShare: header + df + angle; 32 bytes for the documented example,
// 30 to 50 bytes in general.
#[test]
fn frequency_share_sizes() {
    assert_eq!(encode(&doc_frequency_share()).len(), 32);
    let mut smallest = doc_frequency_share();
    smallest.header = Header::new(MessageKind::FrequencyShare, Role::Plant, 0, 0, 0, 0.0);
    assert_eq!(encode(&smallest).len(), 30);
    assert_eq!(FrequencyShare::MAX_ENCODED_LEN, 50);
}

fn widest_header(kind: MessageKind) -> Header {
    Header {
        version: FORMAT_VERSION,
        kind,
        role: Role::External,
        area: u16::MAX,
        seq: u64::MAX,
        step: u64::MAX,
        sim_time_s: f64::MAX,
    }
}

/// MAX_ENCODED_LEN is exact: messages with every varint at its widest hit it.
#[test]
fn max_encoded_len_is_reached_by_widest_messages() {
    fn check<T: WireMessage>(message: T) {
        assert_eq!(encode(&message).len(), T::MAX_ENCODED_LEN, "{}", T::KIND);
        let mut short = vec![0u8; T::MAX_ENCODED_LEN - 1];
        assert_eq!(encode_to_slice(&message, &mut short), Err(BufferTooSmall));
    }
    check(Measurement {
        header: widest_header(MessageKind::Measurement),
        state: [f64::MIN; 7],
        sent_wall_ns: u64::MAX,
        applied_command_pu: f64::MIN,
        command_status: CommandStatus::Fallback,
    });
    check(FrequencyShare {
        header: widest_header(MessageKind::FrequencyShare),
        frequency_pu: 1.0,
        angle_pu_s: f64::MIN,
    });
    check(GovernorCommand {
        header: widest_header(MessageKind::GovernorCommand),
        mu_pu: 1.0,
        measurement_step: u64::MAX,
        measurement_seq: u64::MAX,
        measurement_sent_wall_ns: u64::MAX,
    });
    check(DisturbanceBlock {
        header: widest_header(MessageKind::DisturbanceBlock),
        first_step: u64::MAX,
        samples: vec![DisturbanceSample::default(); MAX_DISTURBANCE_SAMPLES],
    });
    let mut widest_measurement = Measurement {
        header: widest_header(MessageKind::Measurement),
        state: [f64::MIN; 7],
        sent_wall_ns: u64::MAX,
        applied_command_pu: f64::MIN,
        command_status: CommandStatus::Fallback,
    };
    // docs/wire-format.md: "at most 27 940".
    assert_eq!(MeasurementBlock::MAX_ENCODED_LEN, 27_940);
    check(MeasurementBlock {
        header: widest_header(MessageKind::MeasurementBlock),
        measurements: (0..MAX_BLOCK_MEASUREMENTS as u64)
            .map(|k| {
                // Steps must increase; the widest varints are the last 256 u64 values.
                widest_measurement.header.step = u64::MAX - (MAX_BLOCK_MEASUREMENTS as u64 - 1) + k;
                widest_measurement
            })
            .collect(),
    });
    check(RunControl {
        header: widest_header(MessageKind::RunControl),
        command: RunCommand::Start {
            end_step: u64::MAX,
            step_s: 1.0,
            speed_factor: 1.0,
        },
    });
    check(NodeStatus {
        header: widest_header(MessageKind::NodeStatus),
        state: NodeState::Failed,
        counters: NodeCounters {
            messages_sent: u64::MAX,
            messages_received: u64::MAX,
            decode_errors: u64::MAX,
            rejected: u64::MAX,
            stale: u64::MAX,
            deadline_overruns: u64::MAX,
            fallbacks: u64::MAX,
            last_step: u64::MAX,
            fallback_episodes: u64::MAX,
            channels: [ChannelCounters {
                offered: u64::MAX,
                dropped: u64::MAX,
                duplicated: u64::MAX,
                delayed: u64::MAX,
                delivered: u64::MAX,
                discarded_duplicate: u64::MAX,
                discarded_out_of_order: u64::MAX,
                applied_late: u64::MAX,
            }; CHANNEL_KINDS],
            ..NodeCounters::default()
        },
        process: ProcessReport {
            scheduling: SchedulingClass::Deadline,
            priority: u8::MAX,
            peak_rss_kib: u64::MAX,
            cpu_user_s: 0.0,
            cpu_system_s: 0.0,
        },
    });
}

#[test]
fn message_kinds_are_one_to_seven() {
    let wire: Vec<u8> = MessageKind::ALL.iter().map(|k| *k as u8).collect();
    assert_eq!(wire, [1, 2, 3, 4, 5, 6, 7]);
    for kind in MessageKind::ALL {
        assert_eq!(MessageKind::try_from(kind as u8), Ok(kind));
    }
    assert_eq!(MessageKind::try_from(0), Err(0));
    assert_eq!(MessageKind::try_from(8), Err(8));
    assert_eq!(Measurement::KIND, MessageKind::Measurement);
    assert_eq!(FrequencyShare::KIND, MessageKind::FrequencyShare);
    assert_eq!(GovernorCommand::KIND, MessageKind::GovernorCommand);
    assert_eq!(DisturbanceBlock::KIND, MessageKind::DisturbanceBlock);
    assert_eq!(RunControl::KIND, MessageKind::RunControl);
    assert_eq!(NodeStatus::KIND, MessageKind::NodeStatus);
    assert_eq!(MeasurementBlock::KIND, MessageKind::MeasurementBlock);
}

#[test]
fn roles_are_zero_to_three() {
    let wire: Vec<u8> = Role::ALL.iter().map(|r| *r as u8).collect();
    assert_eq!(wire, [0, 1, 2, 3]);
    assert_eq!(Role::try_from(4), Err(4));
    for role in Role::ALL {
        assert_eq!(Role::try_from(role as u8), Ok(role));
        assert_eq!(Role::from_key_segment(role.key_segment()), Some(role));
    }
}

#[test]
fn area_state_matches_state_indices() {
    let meas = doc_measurement();
    let state = meas.area_state();
    assert_eq!(state.tie_line_pu, meas.state[state_index::TIE_LINE]);
    assert_eq!(state.frequency_pu, meas.state[state_index::FREQUENCY]);
    assert_eq!(state.mechanical_pu, meas.state[state_index::MECHANICAL]);
    assert_eq!(state.ace_integral_pu, meas.state[state_index::ACE_INTEGRAL]);
    assert_eq!(state.governor_pu, meas.state[state_index::GOVERNOR]);
    assert_eq!(state.pv_pu, meas.state[state_index::PV]);
    assert_eq!(state.wind_pu, meas.state[state_index::WIND]);
    assert_eq!(meas.tie_line_pu(), state.tie_line_pu);
    assert_eq!(meas.frequency_pu(), state.frequency_pu);
    assert_eq!(meas.mechanical_pu(), state.mechanical_pu);
    assert_eq!(meas.ace_integral_pu(), state.ace_integral_pu);
    assert_eq!(meas.governor_pu(), state.governor_pu);
    assert_eq!(meas.pv_pu(), state.pv_pu);
    assert_eq!(meas.wind_pu(), state.wind_pu);
    assert_eq!(<[f64; 7]>::from(state), meas.state);
    assert_eq!(AreaState::from(meas.state), state);
    assert_eq!(state_index::NAMES[state_index::WIND], "wind_pu");
}

#[test]
fn command_reply_echoes_the_measurement() {
    let meas = doc_measurement();
    let cmd = doc_command();
    assert_eq!(cmd.header.kind, MessageKind::GovernorCommand);
    assert_eq!(cmd.header.version, FORMAT_VERSION);
    assert_eq!(cmd.header.area, meas.header.area);
    assert_eq!(cmd.header.step, meas.header.step);
    assert_eq!(cmd.measurement_step, meas.header.step);
    assert_eq!(cmd.measurement_seq, meas.header.seq);
    assert_eq!(cmd.measurement_sent_wall_ns, meas.sent_wall_ns);
}

#[test]
fn disturbance_sample_lookup() {
    let block = disturbance_block();
    assert_eq!(block.sample_for_step(999), None);
    assert_eq!(block.sample_for_step(1000), Some(&block.samples[0]));
    assert_eq!(block.sample_for_step(1009), Some(&block.samples[9]));
    assert_eq!(block.sample_for_step(1010), None);
    assert_eq!(block.sample_for_step(u64::MAX), None);
}

#[test]
fn decode_header_reads_any_kind() {
    assert_eq!(
        decode_header(&encode(&node_status())),
        Ok(node_status().header)
    );
    assert_eq!(decode_header(&[]), Err(DecodeError::Empty));
    for old_or_new in [1, 2, 4] {
        assert_eq!(
            decode_header(&[old_or_new]),
            Err(DecodeError::UnsupportedVersion {
                got: old_or_new.into()
            })
        );
    }
    // A version-1 peer's payloads, whatever their kind.
    assert_eq!(
        decode_header(&unhex(V1_MEASUREMENT_HEX)),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    assert_eq!(
        decode_header(&unhex(V1_NODE_STATUS_HEX)),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    // Kind 9 is no MessageKind.
    assert_eq!(
        decode_header(&[FORMAT_VERSION as u8, 9, 0, 0, 0, 0]),
        Err(DecodeError::Malformed)
    );
    // The header of every kind, including the new fields' messages.
    assert_eq!(
        decode_header(&encode(&doc_measurement())),
        Ok(doc_measurement().header)
    );
    assert_eq!(FORMAT_VERSION, 3);
}

fn run() -> RunId {
    RunId::new("run-42_a").unwrap()
}

#[test]
fn keys_follow_the_scheme() {
    let run = run();
    assert_eq!(keys::measurement(&run, 3), "lfc/run-42_a/area/3/meas");
    assert_eq!(keys::command(&run, 3), "lfc/run-42_a/area/3/cmd");
    assert_eq!(keys::frequency(&run, 0), "lfc/run-42_a/area/0/freq");
    assert_eq!(
        keys::disturbance(&run, 65535),
        "lfc/run-42_a/disturbance/65535"
    );
    assert_eq!(keys::clock(&run), "lfc/run-42_a/clock");
    assert_eq!(
        keys::status(&run, Role::Controller, 1),
        "lfc/run-42_a/status/controller/1"
    );
    assert_eq!(
        keys::alive(&run, Role::Coordinator, 0),
        "lfc/run-42_a/alive/coordinator/0"
    );
    assert_eq!(
        keys::status(&run, Role::Plant, 2),
        "lfc/run-42_a/status/plant/2"
    );
    assert_eq!(keys::all(&run), "lfc/run-42_a/**");
    assert_eq!(keys::all_status(&run), "lfc/run-42_a/status/**");
    assert_eq!(keys::all_alive(&run), "lfc/run-42_a/alive/**");
    assert_eq!(KeyKind::Measurement { area: 3 }.to_string(), "area/3/meas");
    assert_eq!(keys::record(&run, 3), "lfc/run-42_a/area/3/record");
}

#[test]
fn parse_key_inverts_the_builders() {
    let run = run();
    let kinds = [
        KeyKind::Measurement { area: 0 },
        KeyKind::Command { area: 7 },
        KeyKind::Frequency { area: 65535 },
        KeyKind::Record { area: 4 },
        KeyKind::Disturbance { area: 10 },
        KeyKind::Clock,
        KeyKind::Status {
            role: Role::External,
            index: 3,
        },
        KeyKind::Alive {
            role: Role::Plant,
            index: 1,
        },
    ];
    for kind in kinds {
        let key = kind.key(&run);
        assert_eq!(parse_key(&key), Some(kind), "{key}");
        assert_eq!(
            keys::parse_key_with_run(&key),
            Some(("run-42_a", kind)),
            "{key}"
        );
    }
}

#[test]
fn parse_key_rejects_foreign_keys() {
    for key in [
        "",
        "lfc",
        "lfc/run",
        "lfc/run/",
        "other/run/clock",
        "lfc/bad.run/clock",
        "lfc//clock",
        "lfc/run/clock/extra",
        "lfc/run/area/1",
        "lfc/run/area/1/meas/x",
        "lfc/run/area/1/power",
        "lfc/run/area/01/meas",
        "lfc/run/area/+1/meas",
        "lfc/run/area/-1/meas",
        "lfc/run/area/65536/meas",
        "lfc/run/area/*/meas",
        "lfc/run/area//meas",
        "lfc/run/disturbance",
        "lfc/run/disturbance/1/2",
        "lfc/run/status/plant",
        "lfc/run/status/robot/1",
        "lfc/run/alive/Plant/1",
        "lfc/run/**",
    ] {
        assert_eq!(parse_key(key), None, "{key:?}");
    }
    assert_eq!(
        parse_key("lfc/run/area/0/meas"),
        Some(KeyKind::Measurement { area: 0 })
    );
}

#[test]
fn run_ids_are_validated() {
    assert_eq!(proto::validate_run_id("A-z_09"), Ok(()));
    assert_eq!(proto::validate_run_id(""), Err(InvalidRunId::Empty));
    let longest = "x".repeat(MAX_RUN_ID_LEN);
    assert_eq!(proto::validate_run_id(&longest), Ok(()));
    assert_eq!(
        proto::validate_run_id(&format!("{longest}x")),
        Err(InvalidRunId::TooLong { len: 65 })
    );
    for (run, ch, index) in [
        ("a/b", '/', 1),
        ("*", '*', 0),
        ("a b", ' ', 1),
        ("run$", '$', 3),
        ("é", 'é', 0),
        ("ab.c", '.', 2),
    ] {
        assert_eq!(
            proto::validate_run_id(run),
            Err(InvalidRunId::BadChar { ch, index }),
            "{run:?}"
        );
    }
    assert!(RunId::new("a/b").is_err());
    assert_eq!("abc".parse::<RunId>().unwrap().as_str(), "abc");
    assert_eq!(RunId::try_from("abc").unwrap().to_string(), "abc");
    assert!(!InvalidRunId::Empty.to_string().is_empty());
}

#[test]
fn key_accepts_matching_headers_only() {
    let meas = doc_measurement().header;
    assert!(KeyKind::Measurement { area: 2 }.accepts(&meas));
    assert!(!KeyKind::Measurement { area: 1 }.accepts(&meas));
    assert!(!KeyKind::Command { area: 2 }.accepts(&meas));
    assert!(!KeyKind::Alive {
        role: Role::Plant,
        index: 2
    }
    .accepts(&meas));

    let status = node_status().header;
    assert!(KeyKind::Status {
        role: Role::Controller,
        index: 2
    }
    .accepts(&status));
    assert!(!KeyKind::Status {
        role: Role::Plant,
        index: 2
    }
    .accepts(&status));
    assert!(KeyKind::Clock.accepts(&run_start().header));
    for kind in [
        KeyKind::Command { area: 2 },
        KeyKind::Frequency { area: 1 },
        KeyKind::Record { area: 4 },
        KeyKind::Disturbance { area: 3 },
    ] {
        let header = Header::new(
            kind.message_kind().unwrap(),
            Role::Coordinator,
            kind.area().unwrap(),
            0,
            0,
            0.0,
        );
        assert!(kind.accepts(&header), "{kind}");
    }
}
