//! Property tests: decoders are total on arbitrary bytes, random valid
//! messages round trip, and mutated encodings never panic.

mod common;

use common::strategies::*;

use proptest::prelude::*;
use proptest::test_runner::Config;
use proto::{
    decode, decode_header, encode, keys, parse_key, DisturbanceBlock, FrequencyShare,
    GovernorCommand, Measurement, MessageKind, NodeStatus, RunControl, RunId, WireMessage,
    FORMAT_VERSION,
};

/// Decodes `bytes` as `T`; whatever is accepted must be valid and must
/// survive another round trip unchanged.
fn decode_checked<T: WireMessage + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    if let Ok(message) = decode::<T>(bytes) {
        assert_eq!(message.header().version, FORMAT_VERSION);
        assert_eq!(message.header().kind, T::KIND);
        assert_eq!(message.validate(), Ok(()));
        assert_eq!(decode::<T>(&encode(&message)).as_ref(), Ok(&message));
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
    let _ = decode_header(bytes);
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
        prop::collection::vec(any::<u8>(), 0..160),
    )
        .prop_map(|(kind, tail)| {
            let mut bytes = vec![FORMAT_VERSION as u8, kind as u8];
            bytes.extend(tail);
            bytes
        })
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
}
