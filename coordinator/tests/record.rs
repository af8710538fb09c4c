//! The MCAP recorder, read back with mcap's official readers.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use coordinator::record::{read_recording, Recorder, RecorderOptions, RunMetadata};
use lfc_test_support::output_within;
use proto::{
    encode, ChannelCounters, ChannelKind, CommandStatus, DisturbanceBlock, DisturbanceSample,
    FrequencyShare, GovernorCommand, Header, Measurement, MessageKind, NodeCounters, NodeState,
    NodeStatus, Role, RunCommand, RunControl, RunId, StopReason, FORMAT_VERSION,
};

fn temp_path(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("record-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{name}-{}.mcap", std::process::id()))
}

fn metadata() -> RunMetadata {
    RunMetadata {
        run_id: "rec-test".into(),
        scenario_name: "two-area".into(),
        scenario_toml: "[run]\nname = \"two-area\"\nsteps = 100\n".into(),
        software_version: "0.1.0-test".into(),
        mode: "distributed".into(),
        extra: BTreeMap::from([("host".to_string(), "ci".to_string())]),
    }
}

fn key(run: &RunId, kind: proto::KeyKind) -> String {
    kind.key(run)
}

/// `(key, payload, log_time_ns)` for `steps` steps of a two-area run, every message kind.
fn traffic(steps: u64) -> Vec<(String, Vec<u8>, u64)> {
    use proto::KeyKind as K;
    let run = RunId::new("rec-test").unwrap();
    let mut out = Vec::new();
    let t0 = 1_700_000_000_000_000_000u64;
    let start = RunControl {
        header: Header::new(MessageKind::RunControl, Role::Coordinator, 0, 0, 0, 0.0),
        command: RunCommand::Start {
            end_step: steps,
            step_s: 0.01,
            speed_factor: 0.0,
        },
    };
    out.push((key(&run, K::Clock), encode(&start), t0));
    for area in 0..2u16 {
        let block = DisturbanceBlock {
            header: Header::new(
                MessageKind::DisturbanceBlock,
                Role::Coordinator,
                area,
                0,
                0,
                0.0,
            ),
            first_step: 0,
            samples: (0..steps)
                .map(|k| DisturbanceSample {
                    load_pu: if k >= 10 { 0.01 } else { 0.0 },
                    pv_input_pu: 0.001 * k as f64,
                    wind_input_pu: -0.002,
                })
                .collect(),
        };
        out.push((key(&run, K::Disturbance { area }), encode(&block), t0 + 1));
    }
    for step in 0..steps {
        let t = t0 + 1_000 + step * 10_000_000;
        let sim = step as f64 * 0.01;
        for area in 0..2u16 {
            let meas = Measurement {
                header: Header::new(MessageKind::Measurement, Role::Plant, area, step, step, sim),
                state: [
                    0.001 * step as f64,
                    -0.0001 * step as f64 - area as f64,
                    0.0,
                    0.5,
                    0.25,
                    0.125,
                    0.0625,
                ],
                sent_wall_ns: t,
                // What the plant applied over step `step`: nothing before the first command,
                // then the last command, held every 7th step and a timeout every 13th.
                applied_command_pu: if step == 0 { 0.0 } else { -0.5 },
                command_status: match step {
                    s if s % 13 == 12 => CommandStatus::Fallback,
                    s if s % 7 == 6 => CommandStatus::Held,
                    _ => CommandStatus::Fresh,
                },
            };
            out.push((key(&run, K::Measurement { area }), encode(&meas), t));
            let share = FrequencyShare {
                header: Header::new(
                    MessageKind::FrequencyShare,
                    Role::Plant,
                    area,
                    step,
                    step,
                    sim,
                ),
                frequency_pu: meas.state[1],
                angle_pu_s: 0.0,
            };
            out.push((key(&run, K::Frequency { area }), encode(&share), t + 1));
            let cmd = GovernorCommand::reply_to(&meas, Role::Controller, step, -0.5);
            out.push((key(&run, K::Command { area }), encode(&cmd), t + 2));
        }
        if step % 10 == 0 {
            for (role, index) in [(Role::Plant, 0u16), (Role::Controller, 1)] {
                let status = NodeStatus {
                    header: Header::new(MessageKind::NodeStatus, role, index, step / 10, step, sim),
                    state: NodeState::Running,
                    counters: NodeCounters {
                        messages_sent: step,
                        last_step: step,
                        latency_p99_s: 0.002,
                        fallback_episodes: step / 13,
                        channels: channels(role, step),
                        ..NodeCounters::default()
                    },
                    process: proto::ProcessReport {
                        scheduling: proto::SchedulingClass::TimeSharing,
                        peak_rss_kib: 10_000 + step,
                        cpu_user_s: step as f64 * 1e-3,
                        ..Default::default()
                    },
                };
                out.push((key(&run, K::Status { role, index }), encode(&status), t + 3));
            }
        }
    }
    let stop = RunControl {
        header: Header::new(MessageKind::RunControl, Role::Coordinator, 0, 1, steps, 0.0),
        command: RunCommand::Stop {
            reason: StopReason::Completed,
        },
    };
    out.push((
        key(&run, K::Clock),
        encode(&stop),
        t0 + steps * 10_000_000 + 5_000,
    ));
    out
}

/// Channel counters of a node at `step`: a plant receives commands and frequencies, a
/// controller measurements.
fn channels(role: Role, step: u64) -> [ChannelCounters; proto::CHANNEL_KINDS] {
    let mut c = [ChannelCounters::default(); proto::CHANNEL_KINDS];
    let receiving: &[ChannelKind] = match role {
        Role::Plant => &[ChannelKind::Command, ChannelKind::Frequency],
        _ => &[ChannelKind::Measurement],
    };
    for kind in receiving {
        c[kind.index()] = ChannelCounters {
            offered: step + 1,
            dropped: step / 13,
            duplicated: kind.index() as u64,
            delivered: step + 1 - step / 13,
            applied_late: step / 7,
            ..ChannelCounters::default()
        };
    }
    c
}

#[test]
fn records_every_kind_and_reads_back_with_the_official_reader() {
    let path = temp_path("full");
    let messages = traffic(50);
    let meas_key = "lfc/rec-test/area/0/meas";
    let mut expected: BTreeMap<String, u64> = BTreeMap::new();
    for (key, _, _) in &messages {
        *expected.entry(key.clone()).or_insert(0) += 1;
    }
    // Garbage: wrong kind for the key (a FrequencyShare), truncated, empty, random bytes, a
    // key outside the scheme.
    let share = &messages[4];
    assert!(share.0.ends_with("/area/0/freq"));
    let garbage: Vec<(&str, Vec<u8>)> = vec![
        (meas_key, share.1.clone()),
        (meas_key, messages[3].1[..10].to_vec()),
        ("lfc/rec-test/clock", Vec::new()),
        ("lfc/rec-test/area/1/cmd", vec![0xde, 0xad, 0xbe, 0xef]),
        ("some/other/key", vec![1, 2, 3]),
    ];

    let mut recorder = Recorder::create(&path, metadata()).unwrap();
    for (key, payload, t) in &messages {
        recorder.record(key, payload, *t).unwrap();
    }
    for (i, (key, payload)) in garbage.iter().enumerate() {
        recorder
            .record(key, payload, 2_000_000_000_000_000_000 + i as u64)
            .unwrap();
        *expected.entry(format!("{key}/_undecodable")).or_insert(0) += 1;
    }
    let stats = recorder.finish().unwrap();
    assert!(messages.len() > 300, "{} messages", messages.len());
    assert_eq!(stats.messages, (messages.len() + garbage.len()) as u64);
    assert_eq!(stats.undecodable, garbage.len() as u64);
    assert_eq!(stats.channels, expected);
    let payload_bytes: usize = messages.iter().map(|m| m.1.len()).sum::<usize>()
        + garbage.iter().map(|g| g.1.len()).sum::<usize>();
    assert_eq!(stats.bytes, payload_bytes as u64);

    let buf = std::fs::read(&path).unwrap();

    // The official streaming reader: every message, no error.
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut first_meas = None;
    let mut meas_statuses = Vec::new();
    let mut last_plant_status = None;
    let mut undecodable_meas = Vec::new();
    for message in mcap::MessageStream::new(&buf).unwrap() {
        let message = message.unwrap();
        assert_eq!(message.channel.message_encoding, "json");
        let schema = message
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        serde_json::from_slice::<serde_json::Value>(&schema.data).unwrap();
        assert_eq!(message.publish_time, message.log_time);
        *counts.entry(message.channel.topic.clone()).or_insert(0) += 1;
        let json: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
        if message.channel.topic == meas_key {
            meas_statuses.push((
                json["header"]["step"].as_u64().unwrap(),
                json["applied_command_pu"].clone(),
                json["command_status"].clone(),
                json["command_status_id"].clone(),
            ));
            if first_meas.is_none() {
                first_meas = Some((message.sequence, message.log_time, json));
            }
        } else if message.channel.topic == "lfc/rec-test/status/plant/0" {
            last_plant_status = Some(json);
        } else if message.channel.topic == format!("{meas_key}/_undecodable") {
            undecodable_meas.push(json);
        }
    }
    assert_eq!(counts, expected);

    // The first Measurement of area 0, as JSON.
    let (sequence, log_time, json) = first_meas.unwrap();
    assert_eq!(sequence, 0);
    assert_eq!(log_time, 1_700_000_000_000_001_000);
    assert_eq!(json["header"]["kind"], "Measurement");
    assert_eq!(json["header"]["kind_id"], 1);
    assert_eq!(json["header"]["role"], "plant");
    assert_eq!(json["header"]["area"], 0);
    assert_eq!(json["header"]["seq"], 0);
    assert_eq!(json["header"]["step"], 0);
    assert_eq!(json["header"]["version"], FORMAT_VERSION);
    assert_eq!(json["header"]["version"], 3);
    assert_eq!(json["header_matches_key"], true);
    assert_eq!(json["state"].as_array().unwrap().len(), 7);
    assert_eq!(json["states"]["mechanical_pu"], 0.0);
    assert_eq!(json["states"]["ace_integral_pu"], 0.5);
    assert_eq!(json["states"]["wind_pu"], 0.0625);
    assert_eq!(json["sent_wall_ns"], 1_700_000_000_000_001_000u64);
    assert_eq!(json["applied_command_pu"], 0.0);
    assert_eq!(json["command_status"], "Fresh");
    assert_eq!(json["command_status_id"], 0);

    // Every measurement's applied command and its status, by name and id.
    assert_eq!(meas_statuses.len(), 50);
    for (step, applied, status, id) in &meas_statuses {
        let expected = if *step == 0 { 0.0 } else { -0.5 };
        assert_eq!(applied.as_f64(), Some(expected), "step {step}");
        let (name, index) = match step {
            s if s % 13 == 12 => ("Fallback", 2),
            s if s % 7 == 6 => ("Held", 1),
            _ => ("Fresh", 0),
        };
        assert_eq!(status, name, "step {step}");
        assert_eq!(id, index, "step {step}");
    }

    // The plant's last NodeStatus (step 40): its channels by name, zero where it receives
    // nothing.
    let status = last_plant_status.expect("plant statuses recorded");
    assert_eq!(status["header"]["step"], 40);
    let counters = &status["counters"];
    assert_eq!(counters["fallback_episodes"], 40 / 13);
    assert_eq!(counters["last_step"], 40);
    // The process report, the class by its summary name.
    assert_eq!(status["process"]["scheduling"], "normal");
    assert_eq!(status["process"]["peak_rss_kib"], 10_040);
    assert_eq!(status["process"]["cpu_user_s"], 0.04);
    let channels = counters["channels"].as_object().unwrap();
    let mut names: Vec<&str> = channels.keys().map(String::as_str).collect();
    names.sort_unstable();
    assert_eq!(names, ["command", "frequency", "measurement"]);
    assert_eq!(channels["command"]["offered"], 41);
    assert_eq!(channels["command"]["dropped"], 3);
    assert_eq!(channels["command"]["delivered"], 38);
    assert_eq!(channels["command"]["applied_late"], 5);
    assert_eq!(channels["command"]["duplicated"], 1);
    assert_eq!(channels["frequency"]["duplicated"], 2);
    assert_eq!(channels["frequency"]["discarded_out_of_order"], 0);
    for field in [
        "offered",
        "dropped",
        "duplicated",
        "delayed",
        "delivered",
        "discarded_duplicate",
        "discarded_out_of_order",
        "applied_late",
    ] {
        assert_eq!(channels["measurement"][field], 0, "measurement.{field}");
    }

    // Garbage on the meas key: the error is explained and the bytes kept.
    assert_eq!(undecodable_meas.len(), 2);
    for json in &undecodable_meas {
        assert!(!json["error"].as_str().unwrap().is_empty());
        assert!(json["bytes_hex"].as_str().unwrap().len() >= 20);
    }
    assert!(
        undecodable_meas[0]["error"]
            .as_str()
            .unwrap()
            .contains("expected a Measurement"),
        "{}",
        undecodable_meas[0]
    );
    // The mismatched payload's header still decoded.
    assert!(undecodable_meas[0]["header"].is_object());

    // The summary section: statistics, channels, metadata indexes.
    let summary = mcap::Summary::read(&buf)
        .unwrap()
        .expect("finished file has a summary");
    let stats_record = summary.stats.as_ref().unwrap();
    assert_eq!(stats_record.message_count, stats.messages);
    assert_eq!(stats_record.metadata_count, 2);
    assert!(stats_record.chunk_count >= 1);
    let mut by_topic = BTreeMap::new();
    for (id, count) in &stats_record.channel_message_counts {
        by_topic.insert(summary.channels[id].topic.clone(), *count);
    }
    assert_eq!(by_topic, expected);
    let mut metadata = BTreeMap::new();
    for index in &summary.metadata_indexes {
        let record = mcap::read::metadata(&buf, index).unwrap();
        metadata.insert(record.name, record.metadata);
    }
    assert_eq!(metadata["lfc.run"]["run_id"], "rec-test");
    assert_eq!(metadata["lfc.run"]["mode"], "distributed");
    assert_eq!(metadata["lfc.run"]["software_version"], "0.1.0-test");
    assert_eq!(metadata["lfc.run"]["scenario_name"], "two-area");
    assert_eq!(metadata["lfc.run"]["host"], "ci");
    assert_eq!(metadata["lfc.scenario"]["toml"], metadata_toml());

    // Our reader agrees.
    let read = read_recording(&path).unwrap();
    assert!(read.finished);
    assert_eq!(read.read_error, None);
    assert_eq!(read.topics, expected);
    assert_eq!(read.messages, stats.messages);
    assert_eq!(read.metadata, metadata);
    assert_eq!(read.wire_format_version, Some(FORMAT_VERSION));

    python_reads(&path, stats.messages);
    std::fs::remove_file(&path).ok();
}

fn metadata_toml() -> String {
    metadata().scenario_toml
}

/// Reads the file with the `mcap` PyPI package, if python3 has it.
fn python_reads(path: &std::path::Path, messages: u64) {
    let probe = output_within(
        Command::new("python3").args(["-c", "import mcap.reader"]),
        Duration::from_secs(120),
    );
    match probe {
        Ok(out) if out.status.success() => {}
        _ => {
            eprintln!(
                "skipping the Python check: python3 with the `mcap` package is not available"
            );
            return;
        }
    }
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    n = 0
    for schema, channel, message in reader.iter_messages():
        json.loads(message.data)
        n += 1
    names = sorted(m.name for m in reader.iter_metadata())
print(n, ",".join(names))
"#;
    let out = output_within(
        Command::new("python3").arg("-c").arg(script).arg(path),
        Duration::from_secs(120),
    )
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        // zstd chunks need the `zstandard` module, which the mcap package declares but an
        // incomplete install may lack.
        if stderr.contains("zstandard") {
            eprintln!("skipping the Python check: {stderr}");
            return;
        }
        panic!("python mcap reader failed: {stderr}");
    }
    assert_eq!(stdout.trim(), format!("{messages} lfc.run,lfc.scenario"));
}

#[test]
fn an_unfinished_recording_still_yields_what_was_flushed() {
    let path = temp_path("crash");
    let copy = temp_path("crash-copy");
    let messages = traffic(40);
    assert!(messages.len() > 200);
    let (flushed, pending) = messages.split_at(messages.len() - 20);

    // Never flush on our own, so what reaches the file is exactly what `flush` pushed.
    let options = RecorderOptions {
        flush_interval: Duration::from_secs(3600),
        flush_every_messages: u64::MAX,
        ..RecorderOptions::default()
    };
    let mut recorder = Recorder::create_with_options(&path, metadata(), options).unwrap();
    for (key, payload, t) in flushed {
        recorder.record(key, payload, *t).unwrap();
    }
    recorder.flush().unwrap();
    // A copy taken mid-run, like a reader looking at a live file.
    std::fs::copy(&path, &copy).unwrap();
    for (key, payload, t) in pending {
        recorder.record(key, payload, *t).unwrap();
    }
    // A crash: no finish, no Drop, the pending chunk and the BufWriter are lost.
    std::mem::forget(recorder);

    let mut expected: BTreeMap<String, u64> = BTreeMap::new();
    for (key, _, _) in flushed {
        *expected.entry(key.clone()).or_insert(0) += 1;
    }
    for file in [&path, &copy] {
        let read = read_recording(file).unwrap();
        assert!(!read.finished);
        assert_eq!(read.messages, flushed.len() as u64);
        assert_eq!(read.topics, expected);
        assert_eq!(read.metadata["lfc.run"]["run_id"], "rec-test");
        assert!(read.metadata["lfc.scenario"]["toml"].contains("two-area"));

        // mcap's own streaming reader returns the same messages, then reports the missing end.
        let buf = std::fs::read(file).unwrap();
        let mut ok = 0;
        let mut errors = Vec::new();
        for message in mcap::MessageStream::new(&buf).unwrap() {
            match message {
                Ok(_) => ok += 1,
                Err(err) => errors.push(err.to_string()),
            }
        }
        assert_eq!(ok, flushed.len());
        assert_eq!(errors.len(), 1, "{errors:?}");
        eprintln!(
            "unfinished file: MessageStream ended with {errors:?}, read_recording: {:?}",
            read.read_error
        );
        assert!(
            mcap::Summary::read(&buf).is_err() || matches!(mcap::Summary::read(&buf), Ok(None))
        );
    }

    // Truncated in the middle of the last chunk (killed mid-write): the complete chunks still read.
    let buf = std::fs::read(&path).unwrap();
    let cut = temp_path("crash-cut");
    std::fs::write(&cut, &buf[..buf.len() - 100]).unwrap();
    let read = read_recording(&cut).unwrap();
    assert!(!read.finished);
    eprintln!(
        "cut file: {} messages, {:?}",
        read.messages, read.read_error
    );
    assert!(read.read_error.is_some());
    assert!(read.messages > 0 && read.messages <= flushed.len() as u64);
    assert_eq!(read.metadata["lfc.run"]["mode"], "distributed");

    for file in [&path, &copy, &cut] {
        std::fs::remove_file(file).ok();
    }
}

#[test]
fn drop_finishes_the_file() {
    let path = temp_path("drop");
    {
        let mut recorder = Recorder::create(&path, metadata()).unwrap();
        for (key, payload, t) in traffic(5) {
            recorder.record(&key, &payload, t).unwrap();
        }
    }
    let read = read_recording(&path).unwrap();
    assert!(read.finished);
    assert_eq!(read.messages, traffic(5).len() as u64);
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_non_mcap_file_is_an_error() {
    let path = temp_path("not-mcap");
    std::fs::write(&path, b"hello").unwrap();
    assert!(read_recording(&path).is_err());
    assert!(read_recording(temp_path("does-not-exist")).is_err());
    std::fs::remove_file(&path).ok();
}
