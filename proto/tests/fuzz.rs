//! Property tests: decoders are total on arbitrary bytes, random valid
//! messages round trip, and mutated encodings (of fixed and of random valid
//! messages) never panic; every decoder (the six `decode::<T>` and
//! `decode_header`) runs on every input, and a tally shows the inputs reach
//! each of their checks.

mod common;

use common::strategies::*;

use proptest::prelude::*;
use proptest::test_runner::Config;
use std::collections::BTreeSet;

use proto::{
    decode, decode_header, encode, keys, parse_key, CommandStatus, DecodeError, DisturbanceBlock,
    FrequencyShare, GovernorCommand, Measurement, MeasurementBlock, MessageKind, NodeStatus,
    RunControl, RunId, WireMessage, FORMAT_VERSION,
};

/// Decodes `bytes` as `T`; whatever is accepted must be valid and must
/// survive another round trip unchanged.
fn decode_checked<T: WireMessage + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    if let Ok(message) = decode::<T>(bytes) {
        assert_eq!(message.header().version, FORMAT_VERSION);
        assert_eq!(message.header().kind, T::KIND);
        assert_eq!(message.validate(), Ok(()));
        assert_eq!(decode::<T>(&encode(&message)).as_ref(), Ok(&message));
        // decode_header agrees with the full decoder on what it accepts.
        assert_eq!(decode_header(bytes), Ok(*message.header()));
    }
}

/// decode_header is total, and a header it accepts is of this version, of a
/// known kind and with a finite time; it never accepts what fails earlier
/// checks of a full decode (emptiness, version).
fn decode_header_checked(bytes: &[u8]) {
    match decode_header(bytes) {
        Ok(header) => {
            assert_eq!(header.version, FORMAT_VERSION);
            assert!(header.sim_time_s.is_finite());
            assert_eq!(bytes[1], header.kind as u8);
        }
        Err(DecodeError::Empty) => assert!(bytes.is_empty()),
        Err(DecodeError::UnsupportedVersion { got }) => assert_ne!(got, FORMAT_VERSION),
        Err(DecodeError::Malformed) | Err(DecodeError::NonFinite { .. }) => {}
        Err(other) => panic!("decode_header never reports {other:?}"),
    }
}

/// Every decoder of the crate on the same input.
fn decode_everything(bytes: &[u8]) {
    decode_checked::<Measurement>(bytes);
    decode_checked::<FrequencyShare>(bytes);
    decode_checked::<GovernorCommand>(bytes);
    decode_checked::<DisturbanceBlock>(bytes);
    decode_checked::<RunControl>(bytes);
    decode_checked::<NodeStatus>(bytes);
    decode_checked::<MeasurementBlock>(bytes);
    decode_header_checked(bytes);
}

/// Applies `(position, byte)` writes to `bytes` (positions taken modulo the length).
fn mutate(mut bytes: Vec<u8>, edits: &[(prop::sample::Index, u8)]) -> Vec<u8> {
    if bytes.is_empty() {
        return bytes;
    }
    for (at, value) in edits {
        let at = at.index(bytes.len());
        bytes[at] = *value;
    }
    bytes
}

/// One to four byte writes, biased to values that matter to postcard and
/// IEEE 754 (varint continuation, NaN/inf exponents, enum indices).
fn edits() -> impl Strategy<Value = Vec<(prop::sample::Index, u8)>> {
    let value = prop_oneof![
        any::<u8>(),
        prop::sample::select(vec![0x00, 0x01, 0x02, 0x03, 0x7f, 0x80, 0xf0, 0xff]),
    ];
    prop::collection::vec((any::<prop::sample::Index>(), value), 1..5)
}

/// A random valid encoding of `T`, then `edits`, a cut, or extra bytes.
fn mutated<T: WireMessage + std::fmt::Debug>(
    message: impl Strategy<Value = T>,
) -> impl Strategy<Value = Vec<u8>> {
    (
        message,
        edits(),
        any::<prop::sample::Index>(),
        0u8..4,
        any::<u8>(),
    )
        .prop_map(|(message, edits, cut, how, extra)| {
            let bytes = encode(&message);
            match how {
                0 | 1 => mutate(bytes, &edits),
                2 => bytes[..cut.index(bytes.len())].to_vec(),
                _ => {
                    let mut bytes = mutate(bytes, &edits);
                    bytes.push(extra);
                    bytes
                }
            }
        })
}

fn round_trips<T: WireMessage + PartialEq + std::fmt::Debug>(message: &T) {
    let bytes = encode(message);
    assert!(bytes.len() <= T::MAX_ENCODED_LEN);
    assert_eq!(decode::<T>(&bytes).as_ref(), Ok(message));
}

proptest! {
    #![proptest_config(Config::with_cases(500))]

    #[test]
    fn random_measurements_round_trip(m in measurement()) { round_trips(&m) }

    #[test]
    fn random_frequency_shares_round_trip(m in frequency_share()) { round_trips(&m) }

    #[test]
    fn random_governor_commands_round_trip(m in governor_command()) { round_trips(&m) }

    #[test]
    fn random_disturbance_blocks_round_trip(m in disturbance_block()) { round_trips(&m) }

    #[test]
    fn random_run_controls_round_trip(m in run_control()) { round_trips(&m) }

    #[test]
    fn random_node_statuses_round_trip(m in node_status()) { round_trips(&m) }
}

/// A valid version and a valid kind byte in front of random bytes, so the
/// random input gets past the cheap checks into postcard.
fn plausible_payload() -> impl Strategy<Value = Vec<u8>> {
    (
        prop::sample::select(MessageKind::ALL.to_vec()),
        // Up to past the longest NodeStatus (397 bytes).
        prop::collection::vec(any::<u8>(), 0..420),
    )
        .prop_map(|(kind, tail)| {
            let mut bytes = vec![FORMAT_VERSION as u8, kind as u8];
            bytes.extend(tail);
            bytes
        })
}

// Random valid messages of every type, mutated, through every decoder:
// 6 x 1000 cases x 7 decoders.
proptest! {
    #![proptest_config(Config::with_cases(1000))]

    #[test]
    fn decoders_are_total_on_mutated_measurements(bytes in mutated(measurement())) {
        decode_everything(&bytes);
    }

    #[test]
    fn decoders_are_total_on_mutated_frequency_shares(bytes in mutated(frequency_share())) {
        decode_everything(&bytes);
    }

    #[test]
    fn decoders_are_total_on_mutated_governor_commands(bytes in mutated(governor_command())) {
        decode_everything(&bytes);
    }

    #[test]
    fn decoders_are_total_on_mutated_disturbance_blocks(bytes in mutated(disturbance_block())) {
        decode_everything(&bytes);
    }

    #[test]
    fn decoders_are_total_on_mutated_run_controls(bytes in mutated(run_control())) {
        decode_everything(&bytes);
    }

    #[test]
    fn decoders_are_total_on_mutated_node_statuses(bytes in mutated(node_status())) {
        decode_everything(&bytes);
    }
}

// Each case runs all seven decoders: 3000 + 3000 cases = 42 000 decodes.
proptest! {
    #![proptest_config(Config::with_cases(3000))]

    #[test]
    fn decoders_are_total_on_random_bytes(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
        decode_everything(&bytes);
    }

    #[test]
    fn decoders_are_total_on_plausible_payloads(bytes in plausible_payload()) {
        decode_everything(&bytes);
    }

    #[test]
    fn parse_key_is_total(key in "[a-z0-9/*_.-]{0,40}") {
        let _ = parse_key(&key);
        let _ = keys::parse_key_with_run(&key);
    }
}

proptest! {
    #[test]
    fn keys_round_trip(run in "[A-Za-z0-9_-]{1,64}", kind in key_kind()) {
        let run = RunId::new(run).unwrap();
        let key = kind.key(&run);
        prop_assert_eq!(keys::parse_key_with_run(&key), Some((run.as_str(), kind)));
    }
}

/// Every single-byte corruption and every truncation of a valid encoding.
fn mutate_and_decode(valid: &[u8]) {
    for len in 0..valid.len() {
        decode_everything(&valid[..len]);
    }
    let mut bytes = valid.to_vec();
    for at in 0..valid.len() {
        let original = bytes[at];
        let flips = (0..8).map(|bit| original ^ (1 << bit));
        for value in flips.chain([0x00, 0x7f, 0x80, 0xff]) {
            bytes[at] = value;
            decode_everything(&bytes);
        }
        bytes[at] = original;

        // Two 0xff bytes make the top of an f64 a NaN wherever they land on one.
        if at + 1 < valid.len() {
            let mut nan = valid.to_vec();
            nan[at] = 0xff;
            nan[at + 1] = 0xff;
            decode_everything(&nan);
        }

        let mut inserted = valid.to_vec();
        inserted.insert(at, 0x80);
        decode_everything(&inserted);
        let mut removed = valid.to_vec();
        removed.remove(at);
        decode_everything(&removed);
    }
}

#[test]
fn mutated_encodings_never_panic() {
    mutate_and_decode(&encode(&common::doc_measurement()));
    mutate_and_decode(&encode(&common::doc_command()));
    mutate_and_decode(&encode(&common::frequency_share()));
    mutate_and_decode(&encode(&common::doc_frequency_share()));
    mutate_and_decode(&encode(&common::disturbance_block()));
    mutate_and_decode(&encode(&common::run_start()));
    mutate_and_decode(&encode(&common::run_stop()));
    mutate_and_decode(&encode(&common::node_status()));
    mutate_and_decode(&encode(&common::doc_node_status()));
}

/// The short name of a verdict: `Ok`, or the error variant (with the field
/// for `NonFinite`).
fn verdict<T>(result: Result<T, DecodeError>) -> String {
    match result {
        Ok(_) => "Ok".into(),
        Err(DecodeError::NonFinite { field }) => format!("NonFinite {field}"),
        Err(error) => format!("{error:?}")
            .split([' ', '{'])
            .next()
            .unwrap_or_default()
            .to_string(),
    }
}

/// The same corruptions as [`mutate_and_decode`], collected.
fn corruptions(valid: &[u8]) -> Vec<Vec<u8>> {
    let mut out = vec![valid.to_vec(), Vec::new()];
    for len in 0..valid.len() {
        out.push(valid[..len].to_vec());
    }
    for at in 0..valid.len() {
        for value in (0..8)
            .map(|bit| valid[at] ^ (1 << bit))
            .chain([0x00, 0x7f, 0x80, 0xff])
        {
            let mut bytes = valid.to_vec();
            bytes[at] = value;
            out.push(bytes);
        }
        if at + 1 < valid.len() {
            let mut nan = valid.to_vec();
            nan[at] = 0xff;
            nan[at + 1] = 0xff;
            out.push(nan);
        }
    }
    let mut trailing = valid.to_vec();
    trailing.push(0);
    out.push(trailing);
    out
}

/// What `decode::<T>` says about the corruptions of `valid`.
fn verdicts<T: WireMessage + PartialEq>(valid: &T) -> BTreeSet<String> {
    let bytes = encode(valid);
    let mut seen = BTreeSet::new();
    let mut changed_but_accepted = false;
    for input in corruptions(&bytes) {
        let result = decode::<T>(&input);
        if matches!(&result, Ok(m) if m != valid) {
            changed_but_accepted = true;
        }
        seen.insert(verdict(result));
    }
    // Some corruption turns it into another valid message: the fuzzing reaches
    // the values, not only the framing.
    assert!(changed_but_accepted, "{}: no corruption decoded", T::KIND);
    seen
}

/// The corruptions the fuzz tests feed every decoder do reach every check of
/// every decoder (a tally, so a strategy or fixture that stops reaching a
/// check, e.g. after a layout change, fails here rather than silently).
#[test]
fn corruptions_reach_every_check_of_every_decoder() {
    fn has(seen: &BTreeSet<String>, what: &str, kind: MessageKind) {
        assert!(seen.contains(what), "{kind}: no {what:?} among {seen:?}");
    }
    let framing = [
        "Ok",
        "Empty",
        "UnsupportedVersion",
        "WrongKind",
        "Malformed",
        "TrailingBytes",
        "NonFinite header.sim_time_s",
    ];
    let cases: Vec<(MessageKind, BTreeSet<String>, Vec<&str>)> = vec![
        (
            MessageKind::Measurement,
            verdicts(&common::doc_measurement()),
            vec![
                "NonFinite state.tie_line_pu",
                "NonFinite state.wind_pu",
                "NonFinite applied_command_pu",
            ],
        ),
        (
            MessageKind::FrequencyShare,
            verdicts(&common::doc_frequency_share()),
            vec!["NonFinite frequency_pu", "NonFinite angle_pu_s"],
        ),
        (
            MessageKind::GovernorCommand,
            verdicts(&common::doc_command()),
            vec!["NonFinite mu_pu"],
        ),
        (
            MessageKind::DisturbanceBlock,
            verdicts(&common::disturbance_block()),
            vec![
                "NonFinite samples.load_pu",
                "NonFinite samples.wind_input_pu",
            ],
        ),
        (
            MessageKind::RunControl,
            verdicts(&common::run_start()),
            vec!["NonFinite command.step_s", "NonFinite command.speed_factor"],
        ),
        (
            MessageKind::NodeStatus,
            verdicts(&common::node_status()),
            vec![
                "NonFinite counters.jitter_p99_s",
                "NonFinite counters.latency_p999_s",
                "NonFinite process.cpu_user_s",
                "NonFinite process.cpu_system_s",
            ],
        ),
    ];
    for (kind, seen, own) in cases {
        for what in framing.iter().chain(&own) {
            has(&seen, what, kind);
        }
    }

    // The new fields of version 2 in particular: command_status out of range
    // and channel counters changed by a corruption.
    let mut statuses = BTreeSet::new();
    for command_status in [CommandStatus::Fresh, CommandStatus::Held] {
        let bytes = encode(&Measurement {
            command_status,
            ..common::doc_measurement()
        });
        let body = &bytes[..bytes.len() - 1];
        for input in corruptions(&bytes) {
            if input.len() == bytes.len() && &input[..body.len()] == body {
                statuses.insert(match decode::<Measurement>(&input) {
                    Ok(m) => format!("{:?}", m.command_status),
                    Err(e) => verdict::<()>(Err(e)),
                });
            }
        }
    }
    for what in ["Fresh", "Held", "Fallback", "Malformed"] {
        assert!(statuses.contains(what), "command_status: {statuses:?}");
    }
    let status = common::node_status();
    let channels_changed = corruptions(&encode(&status))
        .into_iter()
        .filter_map(|b| decode::<NodeStatus>(&b).ok())
        .filter(|s| s.counters.channels != status.counters.channels)
        .count();
    assert!(channels_changed > 0);
    let episodes_changed = corruptions(&encode(&status))
        .into_iter()
        .filter_map(|b| decode::<NodeStatus>(&b).ok())
        .any(|s| s.counters.fallback_episodes != status.counters.fallback_episodes);
    assert!(episodes_changed);

    // decode_header, on the corruptions of every kind.
    let mut seen = BTreeSet::new();
    for bytes in [
        encode(&common::doc_measurement()),
        encode(&common::doc_command()),
        encode(&common::doc_frequency_share()),
        encode(&common::disturbance_block()),
        encode(&common::run_stop()),
        encode(&common::node_status()),
    ] {
        for input in corruptions(&bytes) {
            seen.insert(verdict(decode_header(&input)));
        }
    }
    let expected: BTreeSet<String> = [
        "Ok",
        "Empty",
        "UnsupportedVersion",
        "Malformed",
        "NonFinite header.sim_time_s",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    assert_eq!(seen, expected, "decode_header verdicts");
}
