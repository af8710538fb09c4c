//! Keeps docs/wire-format.md and tests/python/lfc_wire.py in step with the
//! encoder: the documented hex must be what `encode` produces, and the
//! Python module must decode what Rust decodes, refuse what Rust refuses
//! (with the same error), and re-encode to the same bytes.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::*;
use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::TestRunner;
use proto::{
    decode, encode, CommandStatus, DecodeError, DisturbanceBlock, FrequencyShare, GovernorCommand,
    Measurement, MeasurementBlock, MessageKind, NodeStatus, RunControl, WireMessage,
    FORMAT_VERSION,
};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("proto sits in the workspace root")
        .to_path_buf()
}

fn read(relative: &str) -> String {
    let path = workspace_root().join(relative);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The leading hex-byte tokens of each line of the code block that follows
/// `<!-- example: NAME -->`; the rest of each line is annotation.
fn documented_example(doc: &str, name: &str) -> Vec<u8> {
    let marker = format!("<!-- example: {name} -->");
    let after = &doc[doc.find(&marker).unwrap_or_else(|| panic!("no {marker}"))..];
    let block = after.split("```").nth(1).expect("a code block follows");
    let mut bytes = Vec::new();
    for line in block.lines().skip(1) {
        for token in line.split_whitespace() {
            match u8::from_str_radix(token, 16) {
                Ok(byte) if token.len() == 2 => bytes.push(byte),
                _ => break,
            }
        }
    }
    bytes
}

#[test]
fn documented_examples_are_what_the_encoder_writes() {
    let doc = read("docs/wire-format.md");
    for (name, bytes) in [
        ("measurement", encode(&doc_measurement())),
        ("governor-command", encode(&doc_command())),
        ("frequency-share", encode(&doc_frequency_share())),
        ("node-status", encode(&doc_node_status())),
    ] {
        assert_eq!(
            hex(&documented_example(&doc, name)),
            hex(&bytes),
            "annotated dump of {name} in docs/wire-format.md"
        );
        assert!(
            doc.contains(&format!("`{}`", hex(&bytes))),
            "one-piece hex of {name} in docs/wire-format.md should be {}",
            hex(&bytes)
        );
    }
    assert!(doc.contains(&format!("version {FORMAT_VERSION}")));
    // The section on the previous version keeps its example, which must be what a version-1
    // peer sends, and which this version refuses.
    let v1 = documented_example(&doc, "measurement-v1");
    assert_eq!(
        hex(&v1),
        V1_MEASUREMENT_HEX.replace(char::is_whitespace, "")
    );
    assert_eq!(
        decode::<Measurement>(&v1),
        Err(DecodeError::UnsupportedVersion { got: 1 })
    );
    // Likewise the version-2 NodeStatus of the section on version 2.
    let v2 = documented_example(&doc, "node-status-v2");
    assert_eq!(
        hex(&v2),
        V2_NODE_STATUS_HEX.replace(char::is_whitespace, "")
    );
    assert_eq!(
        decode::<NodeStatus>(&v2),
        Err(DecodeError::UnsupportedVersion { got: 2 })
    );
}

/// The string literal pieces of `NAME = ( "..." "..." )` in the Python file.
fn python_constant(source: &str, name: &str) -> String {
    let start = source
        .find(&format!("{name} = ("))
        .unwrap_or_else(|| panic!("no {name} in lfc_wire.py"));
    let body = &source[start..];
    let body = &body[..body.find(')').expect("closing parenthesis")];
    body.split('"').skip(1).step_by(2).collect()
}

#[test]
fn python_examples_are_what_the_encoder_writes() {
    let source = read("tests/python/lfc_wire.py");
    assert_eq!(
        python_constant(&source, "EXAMPLE_MEASUREMENT_HEX"),
        hex(&encode(&doc_measurement()))
    );
    assert_eq!(
        python_constant(&source, "EXAMPLE_GOVERNOR_COMMAND_HEX"),
        hex(&encode(&doc_command()))
    );
    assert_eq!(
        python_constant(&source, "EXAMPLE_FREQUENCY_SHARE_HEX"),
        hex(&encode(&doc_frequency_share()))
    );
    assert_eq!(
        python_constant(&source, "EXAMPLE_NODE_STATUS_HEX"),
        hex(&encode(&doc_node_status()))
    );
    assert_eq!(
        python_constant(&source, "V1_MEASUREMENT_HEX"),
        hex(&unhex(V1_MEASUREMENT_HEX))
    );
}

/// What `lfc_wire.py --roundtrip` must print for `bytes` decoded as `T`.
fn rust_verdict<T: WireMessage>(bytes: &[u8]) -> String {
    match decode::<T>(bytes) {
        Ok(message) => format!("ok {}", hex(&encode(&message))),
        Err(DecodeError::NonFinite { field }) => format!("error NonFinite {field}"),
        Err(error) => {
            let debug = format!("{error:?}");
            let variant = debug.split([' ', '{']).next().unwrap_or_default();
            format!("error {variant}")
        }
    }
}

struct Case {
    kind: MessageKind,
    bytes: Vec<u8>,
    expected: String,
}

fn case<T: WireMessage>(bytes: Vec<u8>) -> Case {
    Case {
        kind: T::KIND,
        expected: rust_verdict::<T>(&bytes),
        bytes,
    }
}

/// Valid encodings, all their truncations and single-byte corruptions.
fn cases_from<T: WireMessage>(cases: &mut Vec<Case>, valid: Vec<u8>) {
    for len in 0..valid.len() {
        cases.push(case::<T>(valid[..len].to_vec()));
    }
    for at in 0..valid.len() {
        for value in (0..8).map(|bit| valid[at] ^ (1 << bit)).chain([0x00, 0xff]) {
            let mut bytes = valid.clone();
            bytes[at] = value;
            cases.push(case::<T>(bytes));
        }
    }
    let mut trailing = valid.clone();
    trailing.push(0);
    cases.push(case::<T>(trailing));
    cases.push(case::<T>(valid));
}

fn random<T: WireMessage>(
    cases: &mut Vec<Case>,
    runner: &mut TestRunner,
    strategy: impl Strategy<Value = T>,
) {
    for _ in 0..200 {
        let message = strategy.new_tree(runner).expect("strategy").current();
        cases.push(case::<T>(encode(&message)));
    }
}

fn all_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    cases_from::<Measurement>(&mut cases, encode(&doc_measurement()));
    cases_from::<GovernorCommand>(&mut cases, encode(&doc_command()));
    cases_from::<FrequencyShare>(&mut cases, encode(&frequency_share()));
    cases_from::<FrequencyShare>(&mut cases, encode(&doc_frequency_share()));
    cases_from::<DisturbanceBlock>(&mut cases, encode(&disturbance_block()));
    cases_from::<RunControl>(&mut cases, encode(&run_start()));
    cases_from::<RunControl>(&mut cases, encode(&run_stop()));
    cases_from::<RunControl>(&mut cases, encode(&run_recorded()));
    cases_from::<NodeStatus>(&mut cases, encode(&node_status()));
    cases_from::<NodeStatus>(&mut cases, encode(&doc_node_status()));
    cases_from::<MeasurementBlock>(&mut cases, encode(&measurement_block()));
    for command_status in [CommandStatus::Fresh, CommandStatus::Fallback] {
        let meas = Measurement {
            command_status,
            ..doc_measurement()
        };
        cases_from::<Measurement>(&mut cases, encode(&meas));
    }
    // Version-1 peers: refused by version, whatever key they arrive on.
    cases.push(case::<Measurement>(unhex(V1_MEASUREMENT_HEX)));
    cases.push(case::<GovernorCommand>(unhex(V1_MEASUREMENT_HEX)));
    cases.push(case::<NodeStatus>(unhex(V1_NODE_STATUS_HEX)));
    // A version-2 peer's status (the last version before the process report).
    cases.push(case::<NodeStatus>(unhex(V2_NODE_STATUS_HEX)));
    // The old bytes relabelled as the current version: too short, not misread.
    for (v1, decoder) in [
        (V1_MEASUREMENT_HEX, MessageKind::Measurement),
        (V1_NODE_STATUS_HEX, MessageKind::NodeStatus),
        (V2_NODE_STATUS_HEX, MessageKind::NodeStatus),
    ] {
        let mut bytes = unhex(v1);
        bytes[0] = FORMAT_VERSION as u8;
        cases.push(match decoder {
            MessageKind::Measurement => case::<Measurement>(bytes),
            _ => case::<NodeStatus>(bytes),
        });
    }

    // Payloads of one type offered to another decoder.
    cases.push(case::<GovernorCommand>(encode(&doc_measurement())));
    cases.push(case::<NodeStatus>(encode(&run_stop())));
    cases.push(case::<Measurement>(encode(&doc_frequency_share())));
    // A version-1 FrequencyShare without the angle (the layout before
    // angle_pu_s was added) is refused, not misread.
    let mut short_share = encode(&doc_frequency_share());
    short_share.truncate(short_share.len() - 8);
    cases.push(case::<FrequencyShare>(short_share));

    let mut too_many = disturbance_block();
    too_many.samples = vec![Default::default(); proto::MAX_DISTURBANCE_SAMPLES + 1];
    cases.push(case::<DisturbanceBlock>(encode(&too_many)));
    // Blocks: too many, another area inside, a step out of order, a measurement in a block
    // offered to the measurement decoder.
    let block = measurement_block();
    let mut too_many = block.clone();
    too_many.measurements = (0..=proto::MAX_BLOCK_MEASUREMENTS as u64)
        .map(|k| {
            let mut m = block.measurements[0];
            m.header.step = k;
            m
        })
        .collect();
    cases.push(case::<MeasurementBlock>(encode(&too_many)));
    let mut other_area = block.clone();
    other_area.measurements[1].header.area = 9;
    cases.push(case::<MeasurementBlock>(encode(&other_area)));
    let mut out_of_order = block.clone();
    out_of_order.measurements.swap(2, 3);
    cases.push(case::<MeasurementBlock>(encode(&out_of_order)));
    cases.push(case::<Measurement>(encode(&block)));

    let mut runner = TestRunner::deterministic();
    random(&mut cases, &mut runner, strategies::measurement());
    random(&mut cases, &mut runner, strategies::frequency_share());
    random(&mut cases, &mut runner, strategies::governor_command());
    random(&mut cases, &mut runner, strategies::disturbance_block());
    random(&mut cases, &mut runner, strategies::run_control());
    random(&mut cases, &mut runner, strategies::node_status());
    cases
}

/// Long payloads (a full DisturbanceBlock is 200 kB of hex) cut for
/// failure messages.
fn abbreviated(text: &str) -> String {
    const KEEP: usize = 160;
    match text.get(..KEEP) {
        Some(head) if text.len() > KEEP => format!("{head}... ({} chars)", text.len()),
        _ => text.to_string(),
    }
}

/// `python3` if it exists and is new enough for the module (3.10: `match`).
fn python() -> Option<&'static str> {
    let probe = Command::new("python3")
        .args(["-c", "import sys; sys.exit(sys.version_info < (3, 10))"])
        .status();
    match probe {
        Ok(status) if status.success() => Some("python3"),
        Ok(_) => {
            eprintln!("skipped: python3 is older than 3.10");
            None
        }
        Err(e) => {
            eprintln!("skipped: no python3 ({e})");
            None
        }
    }
}

#[test]
fn python_module_agrees_with_rust() {
    let Some(python) = python() else { return };
    let root = workspace_root();

    let self_check = Command::new(python)
        .arg("tests/python/lfc_wire.py")
        .current_dir(&root)
        .output()
        .expect("run lfc_wire.py");
    assert!(
        self_check.status.success(),
        "lfc_wire.py self-check failed:\n{}{}",
        String::from_utf8_lossy(&self_check.stdout),
        String::from_utf8_lossy(&self_check.stderr)
    );

    let cases = all_cases();
    let input: String = cases
        .iter()
        .map(|c| format!("{} {}\n", c.kind.name(), hex(&c.bytes)))
        .collect();
    let mut child = Command::new(python)
        .args(["tests/python/lfc_wire.py", "--roundtrip"])
        .current_dir(&root)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start lfc_wire.py --roundtrip");
    // Written from a thread: the child's stdout could fill while we write.
    let mut stdin = child.stdin.take().expect("piped stdin");
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let output = child.wait_with_output().expect("lfc_wire.py --roundtrip");
    writer.join().unwrap().expect("write to python");
    assert!(
        output.status.success(),
        "lfc_wire.py --roundtrip failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );

    let stdout = String::from_utf8(output.stdout).expect("utf-8");
    let verdicts: Vec<&str> = stdout.lines().collect();
    assert_eq!(verdicts.len(), cases.len(), "one verdict per case");
    for (case, python) in cases.iter().zip(verdicts) {
        assert!(
            python == case.expected,
            "{} {}: python says {:?}, rust {:?}",
            case.kind.name(),
            abbreviated(&hex(&case.bytes)),
            abbreviated(python),
            abbreviated(&case.expected),
        );
    }
    println!("python agrees with rust on {} payloads", cases.len());
}
