//! Every DecodeError variant from a crafted input, and the order in which
//! the checks apply.

mod common;

use common::*;
use proto::{
    decode, encode, CommandStatus, DecodeError, DisturbanceBlock, DisturbanceSample,
    FrequencyShare, GovernorCommand, Measurement, MeasurementBlock, MessageKind, NodeStatus,
    RunCommand, RunControl, FORMAT_VERSION, MAX_BLOCK_MEASUREMENTS, MAX_DISTURBANCE_SAMPLES,
};

#[test]
fn empty() {
    assert_eq!(decode::<Measurement>(&[]), Err(DecodeError::Empty));
    assert_eq!(decode::<DisturbanceBlock>(&[]), Err(DecodeError::Empty));
}

#[test]
fn unsupported_version_even_if_the_rest_does_not_parse() {
    assert_eq!(FORMAT_VERSION, 3);
    assert_eq!(
        decode::<Measurement>(&[1]),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    assert_eq!(
        decode::<Measurement>(&[2]),
        Err(DecodeError::UnsupportedVersion { got: 2 })
    );
    assert_eq!(
        decode::<Measurement>(&[4]),
        Err(DecodeError::UnsupportedVersion { got: 4 })
    );
    assert_eq!(
        decode::<Measurement>(&[0, 0xff, 0xff]),
        Err(DecodeError::UnsupportedVersion { got: 0 })
    );
    // 300 as a two-byte varint.
    assert_eq!(
        decode::<NodeStatus>(&[0xac, 0x02]),
        Err(DecodeError::UnsupportedVersion { got: 300 })
    );
    let mut v4 = doc_measurement();
    v4.header.version = 4;
    assert_eq!(
        decode::<Measurement>(&encode(&v4)),
        Err(DecodeError::UnsupportedVersion { got: 4 })
    );
}

/// What a version-1 peer sends is refused with the version error, never misread or reported
/// as malformed (a v1 Measurement is 9 bytes shorter, a v1 NodeStatus 25 or more).
#[test]
fn version_1_peers_are_refused_with_the_version_error() {
    let v1_meas = unhex(V1_MEASUREMENT_HEX);
    assert_eq!(v1_meas.len(), 81);
    assert_eq!(
        decode::<Measurement>(&v1_meas),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    // Even on a key of another type: the version is checked before the kind.
    assert_eq!(
        decode::<GovernorCommand>(&v1_meas),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    let v1_status = unhex(V1_NODE_STATUS_HEX);
    assert_eq!(
        decode::<NodeStatus>(&v1_status),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    // The same bytes relabelled as this version do not parse: the layouts differ.
    for (bytes, what) in [(v1_meas, "Measurement"), (v1_status, "NodeStatus")] {
        let mut relabelled = bytes.clone();
        relabelled[0] = FORMAT_VERSION as u8;
        let result = match what {
            "Measurement" => decode::<Measurement>(&relabelled).map(|_| ()),
            _ => decode::<NodeStatus>(&relabelled).map(|_| ()),
        };
        assert_eq!(result, Err(DecodeError::Malformed), "{what}");
    }
}

/// A version-2 node (the last before the process report) is refused with the version error on
/// every key; its NodeStatus relabelled as version 3 is 20 bytes short and does not parse, while
/// its other messages kept their layout (only the version byte changed).
#[test]
fn version_2_peers_are_refused_with_the_version_error() {
    let v2_status = unhex(V2_NODE_STATUS_HEX);
    assert_eq!(v2_status.len(), encode(&doc_node_status()).len() - 20);
    assert_eq!(
        decode::<NodeStatus>(&v2_status),
        Err(DecodeError::UnsupportedVersion { got: 2 })
    );
    let mut relabelled = v2_status.clone();
    relabelled[0] = FORMAT_VERSION as u8;
    assert_eq!(
        decode::<NodeStatus>(&relabelled),
        Err(DecodeError::Malformed)
    );
    let v3 = encode(&doc_node_status());
    assert_eq!(
        &relabelled[1..],
        &v3[1..v3.len() - 20],
        "v2 = v3 without the process"
    );

    let mut v2_meas = encode(&doc_measurement());
    v2_meas[0] = 2;
    assert_eq!(
        decode::<Measurement>(&v2_meas),
        Err(DecodeError::UnsupportedVersion { got: 2 })
    );
}

#[test]
fn wrong_kind() {
    let meas = encode(&doc_measurement());
    assert_eq!(
        decode::<GovernorCommand>(&meas),
        Err(DecodeError::WrongKind {
            expected: MessageKind::GovernorCommand,
            got: 1
        })
    );
    assert_eq!(
        decode::<Measurement>(&encode(&doc_command())),
        Err(DecodeError::WrongKind {
            expected: MessageKind::Measurement,
            got: 3
        })
    );
    // An unknown kind, with nothing parseable after it.
    assert_eq!(
        decode::<RunControl>(&[FORMAT_VERSION as u8, 99]),
        Err(DecodeError::WrongKind {
            expected: MessageKind::RunControl,
            got: 99
        })
    );
}

#[test]
fn malformed() {
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("truncated version varint", vec![0x80]),
        (
            "version varint wider than u16",
            vec![0xff, 0xff, 0xff, 0x01],
        ),
        ("version alone", vec![FORMAT_VERSION as u8]),
        (
            "header only, no body",
            encode(&doc_measurement())[..21].to_vec(),
        ),
        ("one byte short", {
            let bytes = encode(&doc_measurement());
            bytes[..bytes.len() - 1].to_vec()
        }),
        ("unknown role", {
            let mut bytes = encode(&doc_measurement());
            bytes[2] = 4;
            bytes
        }),
        ("seq varint of 11 bytes", {
            let mut bytes = vec![FORMAT_VERSION as u8, 1, 0, 2];
            bytes.extend([0xff; 10]);
            bytes.push(0x01);
            bytes.extend(&encode(&doc_measurement())[6..]);
            bytes
        }),
        ("command_status 3 (CommandStatus has three variants)", {
            let mut bytes = encode(&doc_measurement());
            assert_eq!(bytes.last(), Some(&1), "Held is variant 1");
            *bytes.last_mut().unwrap() = 3;
            bytes
        }),
        ("no command_status", {
            let bytes = encode(&doc_measurement());
            bytes[..bytes.len() - 1].to_vec()
        }),
        ("applied_command_pu cut short", {
            let bytes = encode(&doc_measurement());
            bytes[..bytes.len() - 5].to_vec()
        }),
    ];
    for (what, bytes) in cases {
        assert_eq!(
            decode::<Measurement>(&bytes),
            Err(DecodeError::Malformed),
            "{what}"
        );
    }

    // A NodeStatus cut inside its channel counters.
    let status = encode(&node_status());
    for cut in [1, 2, 10, 40] {
        assert_eq!(
            decode::<NodeStatus>(&status[..status.len() - cut]),
            Err(DecodeError::Malformed),
            "NodeStatus without its last {cut} bytes"
        );
    }

    // RunCommand has three variants, index 3 is none of them.
    let mut run = encode(&run_stop());
    let variant_at = run.len() - 2;
    assert_eq!(run[variant_at], 1, "Stop is variant 1");
    run[variant_at] = 3;
    assert_eq!(decode::<RunControl>(&run), Err(DecodeError::Malformed));

    // StopReason has four variants.
    let mut run = encode(&run_stop());
    *run.last_mut().unwrap() = 4;
    assert_eq!(decode::<RunControl>(&run), Err(DecodeError::Malformed));

    // NodeState has five; it is the byte right after the 15-byte header.
    let mut status = encode(&node_status());
    assert_eq!(status[15], 2, "Running is variant 2");
    status[15] = 5;
    assert_eq!(decode::<NodeStatus>(&status), Err(DecodeError::Malformed));

    // A sample count far beyond the bytes present.
    let mut block = encode(&DisturbanceBlock {
        samples: Vec::new(),
        ..disturbance_block()
    });
    assert_eq!(block.pop(), Some(0), "empty Vec is length 0");
    block.extend([0xff, 0xff, 0xff, 0xff, 0x0f]);
    assert_eq!(
        decode::<DisturbanceBlock>(&block),
        Err(DecodeError::Malformed)
    );
}

#[test]
fn trailing_bytes() {
    let mut bytes = encode(&frequency_share());
    bytes.extend([0, 0, 0]);
    assert_eq!(
        decode::<FrequencyShare>(&bytes),
        Err(DecodeError::TrailingBytes { count: 3 })
    );
}

#[test]
fn non_finite_names_the_field() {
    fn check<T: proto::WireMessage + PartialEq + std::fmt::Debug>(message: T, field: &'static str) {
        assert_eq!(
            decode::<T>(&encode(&message)),
            Err(DecodeError::NonFinite { field }),
            "{field}"
        );
        assert_eq!(message.validate(), Err(DecodeError::NonFinite { field }));
    }

    for (index, name) in proto::state_index::NAMES.iter().enumerate() {
        let mut meas = doc_measurement();
        meas.state[index] = f64::NAN;
        let field = format!("state.{name}");
        let decoded = decode::<Measurement>(&encode(&meas));
        assert!(
            matches!(decoded, Err(DecodeError::NonFinite { field: got }) if got == field),
            "{field}: {decoded:?}"
        );
    }

    let mut meas = doc_measurement();
    meas.header.sim_time_s = f64::INFINITY;
    check(meas, "header.sim_time_s");

    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut meas = doc_measurement();
        meas.applied_command_pu = bad;
        check(meas, "applied_command_pu");
        // Whatever the status says.
        meas.command_status = CommandStatus::Fallback;
        check(meas, "applied_command_pu");
    }
    // A bad state comes first in wire order.
    let mut meas = doc_measurement();
    meas.applied_command_pu = f64::NAN;
    meas.state[6] = f64::NAN;
    check(meas, "state.wind_pu");
    // Finite values of any size are the decoder's business no further (the magnitude bound on
    // commands is a receiver's plausibility check, as for mu_pu).
    for big in [f64::MAX, -f64::MAX, 1e3, -1e300, f64::MIN_POSITIVE, -0.0] {
        let mut meas = doc_measurement();
        meas.applied_command_pu = big;
        assert_eq!(decode::<Measurement>(&encode(&meas)), Ok(meas));
    }

    let mut cmd = doc_command();
    cmd.mu_pu = f64::NEG_INFINITY;
    check(cmd, "mu_pu");

    let mut share = frequency_share();
    share.frequency_pu = f64::NAN;
    check(share, "frequency_pu");

    let mut share = frequency_share();
    share.angle_pu_s = f64::INFINITY;
    check(share, "angle_pu_s");

    // Both bad: the first field in wire order is named.
    let mut share = frequency_share();
    share.frequency_pu = f64::NAN;
    share.angle_pu_s = f64::NAN;
    check(share, "frequency_pu");

    for (sample, field) in [
        (
            DisturbanceSample {
                load_pu: f64::NAN,
                ..Default::default()
            },
            "samples.load_pu",
        ),
        (
            DisturbanceSample {
                pv_input_pu: f64::NAN,
                ..Default::default()
            },
            "samples.pv_input_pu",
        ),
        (
            DisturbanceSample {
                wind_input_pu: f64::NAN,
                ..Default::default()
            },
            "samples.wind_input_pu",
        ),
    ] {
        let mut block = disturbance_block();
        block.samples[4] = sample;
        check(block, field);
    }

    let start = |step_s, speed_factor| RunControl {
        command: RunCommand::Start {
            end_step: 10,
            step_s,
            speed_factor,
        },
        ..run_start()
    };
    check(start(f64::NAN, 0.0), "command.step_s");
    check(start(0.01, f64::INFINITY), "command.speed_factor");

    let mut status = node_status();
    status.counters.jitter_p99_s = f64::NAN;
    check(status, "counters.jitter_p99_s");
    let mut status = node_status();
    status.counters.latency_p50_s = f64::NAN;
    check(status, "counters.latency_p50_s");
    let mut status = node_status();
    status.counters.latency_p99_s = f64::NAN;
    check(status, "counters.latency_p99_s");
    let mut status = node_status();
    status.counters.latency_p999_s = f64::NAN;
    check(status, "counters.latency_p999_s");
    let mut status = node_status();
    status.process.cpu_user_s = f64::INFINITY;
    check(status, "process.cpu_user_s");
    let mut status = node_status();
    status.process.cpu_system_s = f64::NAN;
    check(status, "process.cpu_system_s");
}

#[test]
fn too_many_samples() {
    let mut block = disturbance_block();
    block.samples = vec![DisturbanceSample::default(); MAX_DISTURBANCE_SAMPLES + 1];
    assert_eq!(
        decode::<DisturbanceBlock>(&encode(&block)),
        Err(DecodeError::TooManySamples {
            count: MAX_DISTURBANCE_SAMPLES + 1
        })
    );
}

#[test]
fn measurement_blocks_are_bounded_and_of_one_area_in_step_order() {
    let block = measurement_block();
    assert_eq!(
        decode::<MeasurementBlock>(&encode(&block)),
        Ok(block.clone())
    );
    let mut too_many = block.clone();
    let m = too_many.measurements[0];
    too_many.measurements = (0..=MAX_BLOCK_MEASUREMENTS as u64)
        .map(|k| {
            let mut m = m;
            m.header.step = k;
            m
        })
        .collect();
    assert_eq!(
        decode::<MeasurementBlock>(&encode(&too_many)),
        Err(DecodeError::TooManyMeasurements {
            count: MAX_BLOCK_MEASUREMENTS + 1
        })
    );
    let mut other_area = block.clone();
    other_area.measurements[2].header.area = 3;
    assert_eq!(
        decode::<MeasurementBlock>(&encode(&other_area)),
        Err(DecodeError::BlockMismatch { index: 2 })
    );
    let mut repeated_step = block.clone();
    repeated_step.measurements[1].header.step = repeated_step.measurements[0].header.step;
    assert_eq!(
        decode::<MeasurementBlock>(&encode(&repeated_step)),
        Err(DecodeError::BlockMismatch { index: 1 })
    );
    let mut other_kind = block.clone();
    other_kind.measurements[3].header.kind = MessageKind::FrequencyShare;
    assert_eq!(
        decode::<MeasurementBlock>(&encode(&other_kind)),
        Err(DecodeError::BlockMismatch { index: 3 })
    );
    // A non-finite state inside is the measurement's own error, named by its field.
    let mut nan = block;
    nan.measurements[1].state[0] = f64::NAN;
    assert_eq!(
        decode::<MeasurementBlock>(&encode(&nan)),
        Err(DecodeError::NonFinite {
            field: "state.tie_line_pu"
        })
    );
}

#[test]
fn checks_apply_in_the_documented_order() {
    // Trailing bytes are reported before a non-finite value.
    let mut cmd = doc_command();
    cmd.mu_pu = f64::NAN;
    let mut bytes = encode(&cmd);
    bytes.push(0);
    assert_eq!(
        decode::<GovernorCommand>(&bytes),
        Err(DecodeError::TrailingBytes { count: 1 })
    );

    // A non-finite sample is reported before the sample bound.
    let mut block = disturbance_block();
    block.samples = vec![DisturbanceSample::default(); MAX_DISTURBANCE_SAMPLES + 1];
    block.samples[0].load_pu = f64::NAN;
    assert_eq!(
        decode::<DisturbanceBlock>(&encode(&block)),
        Err(DecodeError::NonFinite {
            field: "samples.load_pu"
        })
    );

    // Wrong kind is reported before a truncated body.
    assert_eq!(
        decode::<NodeStatus>(&encode(&doc_measurement())[..5]),
        Err(DecodeError::WrongKind {
            expected: MessageKind::NodeStatus,
            got: 1
        })
    );
}

#[test]
fn errors_display_their_details() {
    let cases = [
        (DecodeError::Empty, "empty"),
        (DecodeError::UnsupportedVersion { got: 7 }, "version 7"),
        (
            DecodeError::WrongKind {
                expected: MessageKind::Measurement,
                got: 3,
            },
            "GovernorCommand",
        ),
        (
            DecodeError::WrongKind {
                expected: MessageKind::Measurement,
                got: 200,
            },
            "unknown kind 200",
        ),
        (DecodeError::Malformed, "malformed"),
        (DecodeError::TrailingBytes { count: 3 }, "3 trailing"),
        (DecodeError::NonFinite { field: "mu_pu" }, "mu_pu"),
        (DecodeError::TooManySamples { count: 5000 }, "5000"),
    ];
    for (error, needle) in cases {
        let text = error.to_string();
        assert!(text.contains(needle), "{text:?} lacks {needle:?}");
        // std feature: usable as a boxed error.
        let _: Box<dyn std::error::Error> = Box::new(error);
    }
}

/// A `Start` that decodes (every float finite) can still be unusable: `start_problem` says why,
/// and receivers drop it.
#[test]
fn a_decodable_start_with_an_unusable_speed_step_or_length_has_a_problem() {
    let start = |first_step: u64, end_step: u64, step_s: f64, speed_factor: f64| {
        let mut rc = RunControl {
            command: RunCommand::Start {
                end_step,
                step_s,
                speed_factor,
            },
            ..run_start()
        };
        rc.header.step = first_step;
        rc
    };
    assert_eq!(run_start().start_problem(), None);
    assert_eq!(run_stop().start_problem(), None);
    for usable in [
        start(0, 40_000, 0.01, 0.0),
        start(0, 40_000, 0.01, proto::SPEED_FACTOR_MIN),
        start(0, 40_000, 0.01, proto::SPEED_FACTOR_MAX),
        start(5, 6, 0.01, 1.0),
        start(0, proto::MAX_RUN_STEPS, 0.01, 1.0),
    ] {
        assert_eq!(usable.start_problem(), None, "{usable:?}");
    }
    for (unusable, why) in [
        (start(0, 10, 0.0, 0.0), "step_s"),
        (start(0, 10, -0.01, 0.0), "step_s"),
        (start(0, 10, 0.01, -1.0), "speed_factor"),
        (start(0, 10, 0.01, 1e-300), "speed_factor"),
        (start(0, 10, 0.01, 1e6), "speed_factor"),
        (start(11, 10, 0.01, 1.0), "not after the first step"),
        (start(10, 10, 0.01, 1.0), "not after the first step"),
        (
            start(0, proto::MAX_RUN_STEPS + 1, 0.01, 1.0),
            "MAX_RUN_STEPS",
        ),
        (start(0, u64::MAX, 0.01, 1.0), "MAX_RUN_STEPS"),
    ] {
        let problem = unusable.start_problem();
        assert!(
            problem.is_some_and(|p| p.contains(why)),
            "{unusable:?}: {problem:?}"
        );
    }
}
