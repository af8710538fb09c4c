//! MCAP recording of a run: one file per run, readable by the official MCAP readers and by
//! Foxglove.
//!
//! # Layout of a recording
//!
//! - Two Metadata records written by [`Recorder::create`]: `lfc.run` (run id, scenario name,
//!   mode, software version, wire format version, plus [`RunMetadata::extra`]) and
//!   `lfc.scenario` (scenario name and the full scenario TOML), so a file explains itself.
//! - One channel per key expression (topic = the key expression, e.g. `lfc/run1/area/0/meas`),
//!   created on first use, `message_encoding` `json`, with a permissive `jsonschema` schema per
//!   message type (`lfc.Measurement`, ...). Each message is the postcard payload decoded with
//!   [`proto::parse_key`] and the typed [`proto::decode`], written as JSON: a `header` object
//!   (kind and role as names, plus `kind_id`/`role_id`), `header_matches_key`, and the message's
//!   own fields (a [`proto::Measurement`] also gets its states by name under `states`, its
//!   `command_status` as a name, `Fresh`/`Held`/`Fallback`, plus `command_status_id`; a
//!   [`proto::NodeStatus`] gets `counters.channels` as an object keyed by channel name,
//!   `measurement`/`command`/`frequency` ([`proto::ChannelKind::name`]), instead of an array).
//! - Payloads that do not decode (or keys outside the `lfc/<run>/...` scheme) go to
//!   `<key>/_undecodable` as `{"error", "bytes_hex", "len"}` (plus `header` when at least the
//!   header decoded). They are counted in [`RecordStats::undecodable`]; nothing panics.
//! - A [`proto::MeasurementBlock`] (`area/<i>/record`, sent with `runtime.record = "blocks"`)
//!   passed to [`Recorder::record_block`] is unpacked: each of its measurements goes to the
//!   area's `area/<i>/meas` channel exactly as if it had been received there, so a recording
//!   looks the same whichever way the measurements travelled (`log_time` is then the block's
//!   arrival). A block that does not decode goes to `area/<i>/record/_undecodable`.
//! - `log_time` is what the caller passes, `publish_time = log_time`, and `sequence` is
//!   `header.seq` truncated to the 32 bits MCAP has (0 when no header decoded); the full `seq`
//!   is in the JSON.
//!
//! # Crash safety
//!
//! Chunks are small ([`RecorderOptions::chunk_size`], 64 KiB by default) and are built in
//! memory (`disable_seeking`), so a chunk only reaches the file complete, with its real
//! lengths. The recorder finishes the open chunk and flushes the `BufWriter` every
//! [`RecorderOptions::flush_interval`] (250 ms) of wall time or every
//! [`RecorderOptions::flush_every_messages`] messages, whichever comes first, checked on each
//! [`Recorder::record`]; a caller with idle periods should also call [`Recorder::flush`] from a
//! timer. What a killed process leaves is a file without summary, footer and end magic whose
//! data section ends at (or, if killed mid-write, inside) the last chunk. On such a file
//! [`mcap::MessageStream`] (default options) yields every message of every complete chunk (and
//! of a chunk cut mid-write, as far as it decompresses) and then exactly one
//! `Err(McapError::UnexpectedEof)` ("MCAP file ended in the middle of a record") instead of
//! ending cleanly, so a reader must treat that error as the end of the data rather than abort.
//! With `mcap::read::Options::IgnoreEndMagic` a file cut at a record boundary (the usual case
//! after a flush) ends without error; one cut inside a record still ends with `UnexpectedEof`.
//! [`read_recording`] reads unfinished files that way and reports any such error in
//! [`RecordingSummary::read_error`]. At most the last flush interval of messages is lost.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mcap::read::Options as ReadOptions;
use mcap::records::{MessageHeader, Metadata, Record};
use mcap::{Compression, WriteOptions};
use proto::{
    decode, decode_header, parse_key, state_index, ChannelKind, DecodeError, DisturbanceBlock,
    FrequencyShare, GovernorCommand, Header, KeyKind, Measurement, MeasurementBlock, MessageKind,
    NodeStatus, RunCommand, RunControl, WireMessage, FORMAT_VERSION,
};
use serde_json::{json, Map, Value};

/// Name of the Metadata record describing the run.
pub const RUN_METADATA_NAME: &str = "lfc.run";
/// Name of the Metadata record holding the scenario TOML.
pub const SCENARIO_METADATA_NAME: &str = "lfc.scenario";
/// Suffix of the channel that holds payloads of a key that failed to decode.
pub const UNDECODABLE_SUFFIX: &str = "/_undecodable";
/// Schema name of the undecodable channels.
pub const UNDECODABLE_SCHEMA_NAME: &str = "lfc.Undecodable";

/// What the recording says about its run, written as Metadata records.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunMetadata {
    pub run_id: String,
    pub scenario_name: String,
    /// The full scenario file, written to the `lfc.scenario` record.
    pub scenario_toml: String,
    pub software_version: String,
    /// e.g. `distributed` or `simulate`.
    pub mode: String,
    /// Further `lfc.run` entries; the fixed entries win on a name clash.
    pub extra: BTreeMap<String, String>,
}

/// Tuning of the crash-safety trade-off; [`Default`] is what [`Recorder::create`] uses.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Write every message through a `serde_json::Value` tree, the reference the direct
    /// writers are tested against (same bytes, about 2x the CPU): for benchmarks.
    pub generic_json: bool,
    /// Target uncompressed chunk size in bytes.
    pub chunk_size: u64,
    /// Longest wall time between flushes while messages arrive.
    pub flush_interval: Duration,
    /// Most messages between flushes.
    pub flush_every_messages: u64,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            generic_json: false,
            chunk_size: 64 * 1024,
            flush_interval: Duration::from_millis(250),
            flush_every_messages: 2000,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create recording {path}: {source}")]
    Create { path: PathBuf, source: io::Error },
    #[error("cannot read recording {path}: {source}")]
    Read { path: PathBuf, source: io::Error },
    #[error("{path} is not a readable MCAP file: {source}")]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("MCAP write failed: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("I/O error while recording: {0}")]
    Io(#[from] io::Error),
    #[error("JSON encoding failed: {0}")]
    Json(#[from] serde_json::Error),
    /// Unreachable through the public API (`finish` consumes the recorder).
    #[error("the recording is already finished")]
    Finished,
}

/// Counters of a recording so far.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordStats {
    /// Messages written, decoded or not.
    pub messages: u64,
    /// Of those, payloads written to a `<key>/_undecodable` channel.
    pub undecodable: u64,
    /// Messages per MCAP topic (undecodable channels included).
    pub channels: BTreeMap<String, u64>,
    /// Sum of the raw (postcard) payload sizes passed to [`Recorder::record`].
    pub bytes: u64,
}

/// Writes one MCAP file for one run. See the module documentation.
pub struct Recorder {
    /// `None` once finished.
    writer: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    options: RecorderOptions,
    /// Key expression -> decoded channel id.
    channels: HashMap<String, u16>,
    /// Key expression -> undecodable channel id.
    undecodable_channels: HashMap<String, u16>,
    /// Message kind (or `None` for undecodable) -> schema id.
    schemas: HashMap<Option<MessageKind>, u16>,
    stats: RecordStats,
    last_flush: Instant,
    since_flush: u64,
    /// The JSON of the message being written, reused so a message costs no allocation.
    json: Vec<u8>,
}

impl Recorder {
    /// Creates (truncating) `path` and writes the run's Metadata records, flushed to disk.
    pub fn create(path: &Path, metadata: RunMetadata) -> Result<Recorder, RecordError> {
        Recorder::create_with_options(path, metadata, RecorderOptions::default())
    }

    pub fn create_with_options(
        path: &Path,
        metadata: RunMetadata,
        options: RecorderOptions,
    ) -> Result<Recorder, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_owned(),
            source,
        })?;
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size.max(1)))
            .disable_seeking(true)
            .library(format!(
                "lfc-coordinator/{} {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            .create(BufWriter::new(file))?;

        let mut run = metadata.extra.clone();
        run.insert("run_id".into(), metadata.run_id.clone());
        run.insert("scenario_name".into(), metadata.scenario_name.clone());
        run.insert("mode".into(), metadata.mode.clone());
        run.insert("software_version".into(), metadata.software_version.clone());
        run.insert("wire_format_version".into(), FORMAT_VERSION.to_string());
        writer.write_metadata(&Metadata {
            name: RUN_METADATA_NAME.into(),
            metadata: run,
        })?;
        writer.write_metadata(&Metadata {
            name: SCENARIO_METADATA_NAME.into(),
            metadata: BTreeMap::from([
                ("name".to_string(), metadata.scenario_name),
                ("toml".to_string(), metadata.scenario_toml),
            ]),
        })?;
        writer.flush()?;

        Ok(Recorder {
            writer: Some(writer),
            path: path.to_owned(),
            options,
            channels: HashMap::new(),
            undecodable_channels: HashMap::new(),
            schemas: HashMap::new(),
            stats: RecordStats::default(),
            last_flush: Instant::now(),
            since_flush: 0,
            json: Vec::with_capacity(1024),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn stats(&self) -> &RecordStats {
        &self.stats
    }

    /// Records one payload received on `key_expr` at `log_time_ns` (Unix epoch ns, or whatever
    /// clock the caller uses consistently). Decode failures are recorded, not returned; `Err`
    /// means the file could not be written.
    pub fn record(
        &mut self,
        key_expr: &str,
        payload: &[u8],
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        let key_kind = parse_key(key_expr);
        self.json.clear();
        let decoded = match key_kind {
            None => Err(format!(
                "{key_expr:?} is not a key of the lfc/<run>/... scheme"
            )),
            Some(kind) => match kind.message_kind() {
                None => Err(format!("{kind} carries no payload (liveliness token)")),
                Some(message_kind) => {
                    let write = if self.options.generic_json {
                        generic_json
                    } else {
                        write_json
                    };
                    write(message_kind, kind, payload, &mut self.json)
                }
                .map(|header| (message_kind, header, kind))
                .map_err(|err| err.to_string()),
            },
        };

        match decoded {
            Ok((message_kind, header, kind)) => {
                let channel_id = self.channel(key_expr, Some(message_kind), Some(kind))?;
                self.write_json_message(
                    key_expr,
                    channel_id,
                    header.seq,
                    log_time_ns,
                    payload.len(),
                )
            }
            Err(error) => {
                let header = decode_header(payload).ok();
                let mut body = Map::new();
                body.insert("error".into(), error.into());
                body.insert("bytes_hex".into(), hex(payload).into());
                body.insert("len".into(), payload.len().into());
                if let Some(header) = &header {
                    body.insert("header".into(), header_json(header));
                }
                let channel_id = self.channel(key_expr, None, key_kind)?;
                self.json.clear();
                serde_json::to_writer(&mut self.json, &Value::Object(body))?;
                self.stats.undecodable += 1;
                let topic = format!("{key_expr}{UNDECODABLE_SUFFIX}");
                self.write_json_message(
                    &topic,
                    channel_id,
                    header.map_or(0, |h| h.seq),
                    log_time_ns,
                    payload.len(),
                )
            }
        }
    }

    /// Records a [`MeasurementBlock`] received on `key_expr` (`lfc/<run>/area/<i>/record`) as
    /// its measurements on `lfc/<run>/area/<i>/meas`; returns them (empty when the block does
    /// not decode, in which case it is recorded as undecodable on its own key).
    pub fn record_block(
        &mut self,
        key_expr: &str,
        payload: &[u8],
        log_time_ns: u64,
    ) -> Result<Vec<Measurement>, RecordError> {
        let block = match (parse_key(key_expr), decode::<MeasurementBlock>(payload)) {
            (Some(KeyKind::Record { area }), Ok(block)) if block.header.area == area => block,
            _ => {
                self.record(key_expr, payload, log_time_ns)?;
                return Ok(Vec::new());
            }
        };
        // parse_key accepted it, so it ends in "/record".
        let meas_key = format!("{}/meas", key_expr.trim_end_matches("/record"));
        let Some(meas_kind) = parse_key(&meas_key) else {
            // Cannot happen (the record key parsed); kept as undecodable rather than a panic.
            self.record(key_expr, payload, log_time_ns)?;
            return Ok(Vec::new());
        };
        let channel_id =
            self.channel(&meas_key, Some(MessageKind::Measurement), Some(meas_kind))?;
        // The block decoded, so each measurement passed the check a measurement received on
        // its own would pass: write it as `record` would have, without encoding and decoding
        // it again. `bytes` counts what the measurement would have taken on the wire.
        let mut wire = [0u8; Measurement::MAX_ENCODED_LEN];
        for m in &block.measurements {
            let wire_len = proto::encode_to_slice(m, &mut wire).map_or(0, |b| b.len());
            self.json.clear();
            measurement_json(m, meas_kind.accepts(&m.header), &mut self.json)?;
            self.write_json_message(&meas_key, channel_id, m.header.seq, log_time_ns, wire_len)?;
        }
        Ok(block.measurements)
    }

    /// Writes `self.json` as one message on `channel_id` (topic `topic`, for the counts).
    fn write_json_message(
        &mut self,
        topic: &str,
        channel_id: u16,
        seq: u64,
        log_time_ns: u64,
        payload_len: usize,
    ) -> Result<(), RecordError> {
        let writer = self.writer.as_mut().ok_or(RecordError::Finished)?;
        writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: seq as u32,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &self.json,
        )?;
        self.stats.messages += 1;
        self.stats.bytes += payload_len as u64;
        match self.stats.channels.get_mut(topic) {
            Some(count) => *count += 1,
            None => {
                self.stats.channels.insert(topic.to_owned(), 1);
            }
        }

        self.since_flush += 1;
        if self.since_flush >= self.options.flush_every_messages
            || self.last_flush.elapsed() >= self.options.flush_interval
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk and flushes it to the OS, so a reader of the unfinished file sees
    /// every message recorded so far. Cheap when nothing is pending; call it from a timer if
    /// messages may stop arriving for long.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        self.since_flush = 0;
        self.writer_mut()?.flush()?;
        Ok(())
    }

    /// Writes the summary, footer and end magic, flushes and syncs the file.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.finish_inner()?;
        Ok(std::mem::take(&mut self.stats))
    }

    fn finish_inner(&mut self) -> Result<(), RecordError> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(());
        };
        writer.finish()?;
        let mut out = writer.into_inner();
        out.flush()?;
        out.get_ref().sync_all()?;
        Ok(())
    }

    fn writer_mut(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, RecordError> {
        // Only `finish` (which consumes self) and Drop take the writer.
        self.writer.as_mut().ok_or(RecordError::Finished)
    }

    /// The channel for `key_expr`: the decoded one for `Some(kind)`, the undecodable one for
    /// `None`; added (with its schema) on first use.
    fn channel(
        &mut self,
        key_expr: &str,
        message_kind: Option<MessageKind>,
        key_kind: Option<KeyKind>,
    ) -> Result<u16, RecordError> {
        let known = match message_kind {
            Some(_) => self.channels.get(key_expr),
            None => self.undecodable_channels.get(key_expr),
        };
        if let Some(&id) = known {
            return Ok(id);
        }
        let schema_id = match self.schemas.get(&message_kind) {
            Some(&id) => id,
            None => {
                let (name, schema) = match message_kind {
                    Some(kind) => (format!("lfc.{}", kind.name()), schema_for(kind)),
                    None => (UNDECODABLE_SCHEMA_NAME.to_string(), undecodable_schema()),
                };
                let data = serde_json::to_vec(&schema)?;
                let id = self.writer_mut()?.add_schema(&name, "jsonschema", &data)?;
                self.schemas.insert(message_kind, id);
                id
            }
        };
        let mut metadata = BTreeMap::new();
        metadata.insert(
            "message_type".to_string(),
            message_kind
                .map_or("undecodable", MessageKind::name)
                .to_string(),
        );
        if let Some(kind) = key_kind {
            metadata.insert("channel".to_string(), kind.to_string());
        }
        metadata.insert(
            "wire_format_version".to_string(),
            FORMAT_VERSION.to_string(),
        );
        let topic = match message_kind {
            Some(_) => key_expr.to_owned(),
            None => format!("{key_expr}{UNDECODABLE_SUFFIX}"),
        };
        let id = self
            .writer_mut()?
            .add_channel(schema_id, &topic, "json", &metadata)?;
        match message_kind {
            Some(_) => self.channels.insert(key_expr.to_owned(), id),
            None => self.undecodable_channels.insert(key_expr.to_owned(), id),
        };
        Ok(id)
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(err) = self.finish_inner() {
                tracing::warn!(
                    path = %self.path.display(),
                    "finishing the recording failed: {err}"
                );
            }
        }
    }
}

/// What [`read_recording`] found in a file.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordingSummary {
    /// The file has a valid footer and end magic, i.e. [`Recorder::finish`] ran.
    pub finished: bool,
    /// Messages read per topic.
    pub topics: BTreeMap<String, u64>,
    /// Total messages read.
    pub messages: u64,
    /// Metadata records by name (a later record of the same name replaces an earlier one).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Smallest and largest log time of the messages read.
    pub log_time_range_ns: Option<(u64, u64)>,
    /// The error that ended the streaming read early, if any: for an unfinished file, usually
    /// `UnexpectedEof` where the writer was cut off. Everything before it was counted.
    pub read_error: Option<String>,
    /// `wire_format_version` of the `lfc.run` metadata: the layout of the recorded payloads and
    /// so which fields their JSON has (version 1 recordings have no `applied_command_pu`,
    /// `command_status`, `fallback_episodes` or `channels`). `None` when the record is missing
    /// or the value is not a number.
    pub wire_format_version: Option<u16>,
}

/// Reads a recording back with mcap's streaming readers (whole file in memory). Works on
/// finished files and on unfinished ones (killed writer): counts every message up to where the
/// file was cut and reports `finished = false`.
pub fn read_recording(path: impl AsRef<Path>) -> Result<RecordingSummary, RecordError> {
    let path = path.as_ref();
    let buf = std::fs::read(path).map_err(|source| RecordError::Read {
        path: path.to_owned(),
        source,
    })?;
    if !buf.starts_with(mcap::MAGIC) {
        return Err(RecordError::NotMcap {
            path: path.to_owned(),
            source: mcap::McapError::BadMagic,
        });
    }
    let finished = mcap::read::footer(&buf).is_ok() && mcap::Summary::read(&buf).is_ok();
    let options = if finished {
        Default::default()
    } else {
        ReadOptions::IgnoreEndMagic.into()
    };

    let mut summary = RecordingSummary {
        finished,
        ..RecordingSummary::default()
    };

    // Metadata records sit outside chunks; the linear reader yields chunks without
    // decompressing them.
    let records = mcap::read::LinearReader::new_with_options(&buf, options).map_err(|source| {
        RecordError::NotMcap {
            path: path.to_owned(),
            source,
        }
    })?;
    for record in records {
        match record {
            Ok(Record::Metadata(metadata)) => {
                summary.metadata.insert(metadata.name, metadata.metadata);
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    summary.wire_format_version = summary
        .metadata
        .get(RUN_METADATA_NAME)
        .and_then(|run| run.get("wire_format_version"))
        .and_then(|v| v.parse().ok());

    let messages = mcap::MessageStream::new_with_options(&buf, options).map_err(|source| {
        RecordError::NotMcap {
            path: path.to_owned(),
            source,
        }
    })?;
    for message in messages {
        match message {
            Ok(message) => {
                summary.messages += 1;
                *summary
                    .topics
                    .entry(message.channel.topic.clone())
                    .or_insert(0) += 1;
                let t = message.log_time;
                summary.log_time_range_ns = Some(match summary.log_time_range_ns {
                    None => (t, t),
                    Some((lo, hi)) => (lo.min(t), hi.max(t)),
                });
            }
            Err(err) => {
                summary.read_error = Some(err.to_string());
                break;
            }
        }
    }
    Ok(summary)
}

fn hex(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        let _ = write!(out, "{b:02x}");
    }
    out
}

fn header_json(header: &Header) -> Value {
    json!({
        "version": header.version,
        "kind": header.kind.name(),
        "kind_id": header.kind as u8,
        "role": header.role.key_segment(),
        "role_id": header.role as u8,
        "area": header.area,
        "seq": header.seq,
        "step": header.step,
        "sim_time_s": header.sim_time_s,
    })
}

/// The JSON [`Recorder::record`] writes for a payload of `kind` on a key of `key_kind`,
/// appended to `out`; the payload's header.
///
/// The per-step kinds (measurement, command, frequency share: nearly every message of a run)
/// are written field by field, straight from the decoded struct; the others go through a
/// `serde_json::Value`. Both give the same bytes (keys sorted, as `serde_json::Map` sorts
/// them; numbers formatted by serde_json; tested against the generic path for each kind): the
/// generic path built and dropped a tree of maps per message, about half of the recorder's
/// cost (docs/benchmarks.md).
fn write_json(
    kind: MessageKind,
    key_kind: KeyKind,
    payload: &[u8],
    out: &mut Vec<u8>,
) -> Result<Header, JsonError> {
    match kind {
        MessageKind::Measurement => {
            let m = decode::<Measurement>(payload).map_err(JsonError::Decode)?;
            measurement_json(&m, key_kind.accepts(&m.header), out).map_err(JsonError::Json)?;
            Ok(m.header)
        }
        MessageKind::GovernorCommand => {
            let c = decode::<GovernorCommand>(payload).map_err(JsonError::Decode)?;
            command_json(&c, key_kind.accepts(&c.header), out).map_err(JsonError::Json)?;
            Ok(c.header)
        }
        MessageKind::FrequencyShare => {
            let f = decode::<FrequencyShare>(payload).map_err(JsonError::Decode)?;
            frequency_share_json(&f, key_kind.accepts(&f.header), out).map_err(JsonError::Json)?;
            Ok(f.header)
        }
        _ => generic_json(kind, key_kind, payload, out),
    }
}

/// The `serde_json::Value` path, for every kind (the reference the direct writers are tested
/// against).
fn generic_json(
    kind: MessageKind,
    key_kind: KeyKind,
    payload: &[u8],
    out: &mut Vec<u8>,
) -> Result<Header, JsonError> {
    let (header, mut body) = decode_json(kind, payload)?;
    body.insert("header".into(), header_json(&header));
    body.insert(
        "header_matches_key".into(),
        key_kind.accepts(&header).into(),
    );
    serde_json::to_writer(out, &Value::Object(body)).map_err(JsonError::Json)?;
    Ok(header)
}

/// Direct JSON writing. serde_json formats each number (so a float reads back bit-exactly and
/// a non-finite one becomes `null`, as in a `Value`); keys are written in sorted order.
mod direct {
    use std::io::Write;

    pub type Result = std::result::Result<(), serde_json::Error>;

    pub fn raw(out: &mut Vec<u8>, text: &str) {
        out.extend_from_slice(text.as_bytes());
    }

    pub fn f64(out: &mut Vec<u8>, value: f64) -> Result {
        serde_json::to_writer(out, &value)
    }

    pub fn u64(out: &mut Vec<u8>, value: u64) -> Result {
        serde_json::to_writer(out, &value)
    }

    pub fn str(out: &mut Vec<u8>, value: &str) -> Result {
        serde_json::to_writer(out, value)
    }

    pub fn bool(out: &mut Vec<u8>, value: bool) {
        raw(out, if value { "true" } else { "false" });
    }

    /// `"Name"` of a unit enum variant: its Debug form, serde's name of it (an identifier, so
    /// nothing to escape).
    pub fn variant(out: &mut Vec<u8>, value: impl std::fmt::Debug) {
        write_fmt(out, format_args!("\"{value:?}\""));
    }

    pub fn write_fmt(out: &mut Vec<u8>, args: std::fmt::Arguments<'_>) {
        // Writing to a Vec cannot fail.
        let _ = out.write_fmt(args);
    }
}

fn header_json_direct(header: &Header, out: &mut Vec<u8>) -> direct::Result {
    direct::raw(out, "{\"area\":");
    direct::u64(out, header.area.into())?;
    direct::raw(out, ",\"kind\":");
    direct::str(out, header.kind.name())?;
    direct::raw(out, ",\"kind_id\":");
    direct::u64(out, header.kind as u64)?;
    direct::raw(out, ",\"role\":");
    direct::str(out, header.role.key_segment())?;
    direct::raw(out, ",\"role_id\":");
    direct::u64(out, header.role as u64)?;
    direct::raw(out, ",\"seq\":");
    direct::u64(out, header.seq)?;
    direct::raw(out, ",\"sim_time_s\":");
    direct::f64(out, header.sim_time_s)?;
    direct::raw(out, ",\"step\":");
    direct::u64(out, header.step)?;
    direct::raw(out, ",\"version\":");
    direct::u64(out, header.version.into())?;
    direct::raw(out, "}");
    Ok(())
}

/// Indices of [`state_index::NAMES`] in the names' sorted order (the order of `states`).
fn sorted_state_names() -> &'static [usize; proto::STATE_LEN] {
    static ORDER: std::sync::OnceLock<[usize; proto::STATE_LEN]> = std::sync::OnceLock::new();
    ORDER.get_or_init(|| {
        let mut order = std::array::from_fn(|i| i);
        order.sort_by_key(|&i| state_index::NAMES[i]);
        order
    })
}

fn measurement_json(m: &Measurement, matches_key: bool, out: &mut Vec<u8>) -> direct::Result {
    direct::raw(out, "{\"applied_command_pu\":");
    direct::f64(out, m.applied_command_pu)?;
    direct::raw(out, ",\"command_status\":");
    direct::variant(out, m.command_status);
    direct::raw(out, ",\"command_status_id\":");
    direct::u64(out, m.command_status as u64)?;
    direct::raw(out, ",\"header\":");
    header_json_direct(&m.header, out)?;
    direct::raw(out, ",\"header_matches_key\":");
    direct::bool(out, matches_key);
    direct::raw(out, ",\"sent_wall_ns\":");
    direct::u64(out, m.sent_wall_ns)?;
    direct::raw(out, ",\"state\":[");
    // `states` repeats `state` by name: format each number once, copy it the second time.
    let mut formatted = [(0usize, 0usize); proto::STATE_LEN];
    for (i, value) in m.state.iter().enumerate() {
        if i > 0 {
            direct::raw(out, ",");
        }
        let start = out.len();
        direct::f64(out, *value)?;
        formatted[i] = (start, out.len());
    }
    direct::raw(out, "],\"states\":{");
    for (n, &i) in sorted_state_names().iter().enumerate() {
        if n > 0 {
            direct::raw(out, ",");
        }
        direct::raw(out, "\"");
        direct::raw(out, state_index::NAMES[i]);
        direct::raw(out, "\":");
        let (start, end) = formatted[i];
        out.extend_from_within(start..end);
    }
    direct::raw(out, "}}");
    Ok(())
}

fn command_json(c: &GovernorCommand, matches_key: bool, out: &mut Vec<u8>) -> direct::Result {
    direct::raw(out, "{\"header\":");
    header_json_direct(&c.header, out)?;
    direct::raw(out, ",\"header_matches_key\":");
    direct::bool(out, matches_key);
    direct::raw(out, ",\"measurement_sent_wall_ns\":");
    direct::u64(out, c.measurement_sent_wall_ns)?;
    direct::raw(out, ",\"measurement_seq\":");
    direct::u64(out, c.measurement_seq)?;
    direct::raw(out, ",\"measurement_step\":");
    direct::u64(out, c.measurement_step)?;
    direct::raw(out, ",\"mu_pu\":");
    direct::f64(out, c.mu_pu)?;
    direct::raw(out, "}");
    Ok(())
}

fn frequency_share_json(
    f: &FrequencyShare,
    matches_key: bool,
    out: &mut Vec<u8>,
) -> direct::Result {
    direct::raw(out, "{\"angle_pu_s\":");
    direct::f64(out, f.angle_pu_s)?;
    direct::raw(out, ",\"frequency_pu\":");
    direct::f64(out, f.frequency_pu)?;
    direct::raw(out, ",\"header\":");
    header_json_direct(&f.header, out)?;
    direct::raw(out, ",\"header_matches_key\":");
    direct::bool(out, matches_key);
    direct::raw(out, "}");
    Ok(())
}

/// Why a payload could not be turned into JSON.
enum JsonError {
    Decode(DecodeError),
    Json(serde_json::Error),
}

impl std::fmt::Display for JsonError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            JsonError::Decode(err) => write!(f, "{err}"),
            JsonError::Json(err) => write!(f, "cannot convert to JSON: {err}"),
        }
    }
}

/// The message's fields except the header, as a JSON object.
fn typed<T: WireMessage>(payload: &[u8]) -> Result<(Header, T, Map<String, Value>), JsonError> {
    let message = decode::<T>(payload).map_err(JsonError::Decode)?;
    let header = *message.header();
    let mut body = match serde_json::to_value(&message).map_err(JsonError::Json)? {
        Value::Object(map) => map,
        other => Map::from_iter([("value".to_string(), other)]),
    };
    body.remove("header");
    Ok((header, message, body))
}

fn decode_json(
    kind: MessageKind,
    payload: &[u8],
) -> Result<(Header, Map<String, Value>), JsonError> {
    Ok(match kind {
        MessageKind::Measurement => {
            let (header, message, mut body) = typed::<Measurement>(payload)?;
            let states: Map<String, Value> = state_index::NAMES
                .iter()
                .zip(message.state)
                .map(|(name, value)| (name.to_string(), value.into()))
                .collect();
            body.insert("states".into(), Value::Object(states));
            body.insert(
                "command_status".into(),
                format!("{:?}", message.command_status).into(),
            );
            body.insert(
                "command_status_id".into(),
                (message.command_status as u8).into(),
            );
            (header, body)
        }
        MessageKind::FrequencyShare => {
            let (header, _, body) = typed::<FrequencyShare>(payload)?;
            (header, body)
        }
        MessageKind::GovernorCommand => {
            let (header, _, body) = typed::<GovernorCommand>(payload)?;
            (header, body)
        }
        MessageKind::DisturbanceBlock => {
            let (header, _, body) = typed::<DisturbanceBlock>(payload)?;
            (header, body)
        }
        MessageKind::MeasurementBlock => {
            let (header, _, body) = typed::<MeasurementBlock>(payload)?;
            (header, body)
        }
        MessageKind::RunControl => {
            let (header, message, mut body) = typed::<RunControl>(payload)?;
            // serde's externally tagged enum is awkward to plot; flatten it.
            let command = match message.command {
                RunCommand::Start {
                    end_step,
                    step_s,
                    speed_factor,
                } => json!({
                    "type": "start",
                    "end_step": end_step,
                    "step_s": step_s,
                    "speed_factor": speed_factor,
                }),
                RunCommand::Stop { reason } => json!({
                    "type": "stop",
                    "reason": format!("{reason:?}"),
                }),
                RunCommand::Recorded { step } => json!({
                    "type": "recorded",
                    "step": step,
                }),
            };
            body.insert("command".into(), command);
            (header, body)
        }
        MessageKind::NodeStatus => {
            let (header, message, mut body) = typed::<NodeStatus>(payload)?;
            // By name rather than by position, so a plot can address
            // counters.channels.command.dropped.
            let mut channels = Map::new();
            for kind in ChannelKind::ALL {
                let counters = serde_json::to_value(message.counters.channels[kind.index()])
                    .map_err(JsonError::Json)?;
                channels.insert(kind.name().to_string(), counters);
            }
            if let Some(Value::Object(counters)) = body.get_mut("counters") {
                counters.insert("channels".into(), Value::Object(channels));
            }
            // The class by the name the run summary uses ("normal", "fifo", ...).
            if let Some(Value::Object(process)) = body.get_mut("process") {
                process.insert(
                    "scheduling".into(),
                    Value::String(message.process.scheduling.name().into()),
                );
            }
            (header, body)
        }
    })
}

fn object_schema(title: &str, properties: Value) -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "additionalProperties": true,
    })
}

fn header_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "version": {"type": "integer"},
            "kind": {"type": "string"},
            "kind_id": {"type": "integer"},
            "role": {"type": "string"},
            "role_id": {"type": "integer"},
            "area": {"type": "integer"},
            "seq": {"type": "integer"},
            "step": {"type": "integer"},
            "sim_time_s": {"type": "number"},
        },
        "additionalProperties": true,
    })
}

fn numbers(names: &[&str]) -> Value {
    Value::Object(
        names
            .iter()
            .map(|name| (name.to_string(), json!({"type": "number"})))
            .collect(),
    )
}

fn integers(names: &[&str]) -> Value {
    Value::Object(
        names
            .iter()
            .map(|name| (name.to_string(), json!({"type": "integer"})))
            .collect(),
    )
}

fn merge(a: Value, b: Value) -> Value {
    match (a, b) {
        (Value::Object(mut a), Value::Object(b)) => {
            a.extend(b);
            Value::Object(a)
        }
        (a, _) => a,
    }
}

/// A permissive JSON Schema describing the JSON [`Recorder::record`] writes for `kind`.
fn schema_for(kind: MessageKind) -> Value {
    let common = json!({
        "header": header_schema(),
        "header_matches_key": {"type": "boolean"},
    });
    let own = match kind {
        MessageKind::Measurement => json!({
            "state": {"type": "array", "items": {"type": "number"}},
            "states": {
                "type": "object",
                "properties": numbers(&state_index::NAMES),
                "additionalProperties": true,
            },
            "sent_wall_ns": {"type": "integer"},
            "applied_command_pu": {"type": "number"},
            "command_status": {"type": "string", "enum": ["Fresh", "Held", "Fallback"]},
            "command_status_id": {"type": "integer"},
        }),
        MessageKind::FrequencyShare => numbers(&["frequency_pu"]),
        MessageKind::GovernorCommand => merge(
            numbers(&["mu_pu"]),
            integers(&[
                "measurement_step",
                "measurement_seq",
                "measurement_sent_wall_ns",
            ]),
        ),
        MessageKind::DisturbanceBlock => json!({
            "first_step": {"type": "integer"},
            "samples": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": numbers(&["load_pu", "pv_input_pu", "wind_input_pu"]),
                },
            },
        }),
        MessageKind::MeasurementBlock => json!({
            "measurements": {"type": "array", "items": {"type": "object"}},
        }),
        MessageKind::RunControl => json!({
            "command": {
                "type": "object",
                "properties": merge(
                    json!({"type": {"type": "string"}, "reason": {"type": "string"}}),
                    merge(
                        integers(&["end_step", "step"]),
                        numbers(&["step_s", "speed_factor"]),
                    ),
                ),
                "additionalProperties": true,
            },
        }),
        MessageKind::NodeStatus => json!({
            "state": {"type": "string"},
            "counters": {
                "type": "object",
                "properties": merge(
                    integers(&[
                        "messages_sent",
                        "messages_received",
                        "decode_errors",
                        "rejected",
                        "stale",
                        "deadline_overruns",
                        "fallbacks",
                        "last_step",
                    ]),
                    merge(
                        numbers(&[
                            "jitter_p99_s",
                            "latency_p50_s",
                            "latency_p99_s",
                            "latency_p999_s",
                        ]),
                        json!({
                            "fallback_episodes": {"type": "integer"},
                            "channels": channels_schema(),
                        }),
                    ),
                ),
                "additionalProperties": true,
            },
            "process": {
                "type": "object",
                "properties": merge(
                    json!({"scheduling": {"type": "string"}}),
                    merge(
                        integers(&["priority", "peak_rss_kib"]),
                        numbers(&["cpu_user_s", "cpu_system_s"]),
                    ),
                ),
                "additionalProperties": true,
            },
        }),
    };
    object_schema(&format!("lfc.{}", kind.name()), merge(common, own))
}

/// `counters.channels` of a NodeStatus: one object of [`CHANNEL_COUNTER_NAMES`] per channel.
fn channels_schema() -> Value {
    let one = json!({
        "type": "object",
        "properties": integers(&CHANNEL_COUNTER_NAMES),
        "additionalProperties": true,
    });
    json!({
        "type": "object",
        "properties": Value::Object(
            ChannelKind::ALL
                .iter()
                .map(|kind| (kind.name().to_string(), one.clone()))
                .collect(),
        ),
        "additionalProperties": true,
    })
}

/// The fields of [`proto::ChannelCounters`], as serde names them.
const CHANNEL_COUNTER_NAMES: [&str; 8] = [
    "offered",
    "dropped",
    "duplicated",
    "delayed",
    "delivered",
    "discarded_duplicate",
    "discarded_out_of_order",
    "applied_late",
];

fn undecodable_schema() -> Value {
    object_schema(
        UNDECODABLE_SCHEMA_NAME,
        json!({
            "error": {"type": "string"},
            "bytes_hex": {"type": "string"},
            "len": {"type": "integer"},
            "header": header_schema(),
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{
        encode, ChannelCounters, CommandStatus, NodeCounters, NodeState, ProcessReport, Role,
        SchedulingClass,
    };

    /// Values that stress number formatting: both zeros, tiny, huge, subnormal, negative.
    fn awkward_f64(i: u64) -> f64 {
        const VALUES: [f64; 12] = [
            0.0,
            -0.0,
            1.0,
            -0.25,
            0.1,
            1.0 / 3.0,
            1e-300,
            -1e300,
            f64::MIN_POSITIVE / 4.0,
            123_456_789.125,
            -7.5e-7,
            f64::EPSILON,
        ];
        // A cheap, deterministic scramble so each field gets a different value per case.
        VALUES[(i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 60) as usize % VALUES.len()]
    }

    fn awkward_u64(i: u64) -> u64 {
        [0, 1, 9, 10, 99_999, u32::MAX as u64 + 1, u64::MAX][(i % 7) as usize]
    }

    fn both_paths(kind: MessageKind, key: &str, payload: &[u8]) -> (String, String) {
        let key_kind = parse_key(key).unwrap();
        let mut direct = Vec::new();
        let mut generic = Vec::new();
        let hd = write_json(kind, key_kind, payload, &mut direct).unwrap_or_else(|e| panic!("{e}"));
        let hg =
            generic_json(kind, key_kind, payload, &mut generic).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(hd, hg);
        (
            String::from_utf8(direct).unwrap(),
            String::from_utf8(generic).unwrap(),
        )
    }

    #[test]
    fn direct_json_is_byte_identical_to_the_generic_path() {
        let statuses = [
            CommandStatus::Fresh,
            CommandStatus::Held,
            CommandStatus::Fallback,
        ];
        for case in 0..200u64 {
            let v = |field: u64| awkward_f64(case * 31 + field);
            let u = |field: u64| awkward_u64(case * 7 + field);
            let area = (case % 3 + 1) as u16;
            // Every third case is on another area's key: header_matches_key false.
            let key_area = if case % 3 == 0 { area + 1 } else { area };
            let header = |kind, role| Header::new(kind, role, area, u(1), u(2), v(3).abs());
            let meas = Measurement {
                header: header(MessageKind::Measurement, Role::Plant),
                state: std::array::from_fn(|i| v(10 + i as u64)),
                sent_wall_ns: u(4),
                applied_command_pu: v(5),
                command_status: statuses[(case % 3) as usize],
            };
            let cmd = GovernorCommand {
                header: header(MessageKind::GovernorCommand, Role::Controller),
                mu_pu: v(6),
                measurement_step: u(5),
                measurement_seq: u(6),
                measurement_sent_wall_ns: u(7),
            };
            let share = FrequencyShare {
                header: header(MessageKind::FrequencyShare, Role::Plant),
                frequency_pu: v(7),
                angle_pu_s: v(8),
            };
            for (kind, key, payload) in [
                (MessageKind::Measurement, "meas", encode(&meas)),
                (MessageKind::GovernorCommand, "cmd", encode(&cmd)),
                (MessageKind::FrequencyShare, "freq", encode(&share)),
            ] {
                let key = format!("lfc/run1/area/{key_area}/{key}");
                let (direct, generic) = both_paths(kind, &key, &payload);
                assert_eq!(direct, generic, "{kind:?} case {case}");
                // And it is JSON that reads back to the same numbers.
                let parsed: Value = serde_json::from_str(&direct).unwrap();
                assert_eq!(parsed["header_matches_key"], json!(key_area == area));
            }
        }
    }

    #[test]
    fn a_block_is_recorded_as_its_measurements_would_be() {
        let dir = std::env::temp_dir().join(format!("lfc-record-block-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let measurements: Vec<Measurement> = (0..5u64)
            .map(|k| Measurement {
                header: Header::new(
                    MessageKind::Measurement,
                    Role::Plant,
                    2,
                    k,
                    k,
                    k as f64 * 0.01,
                ),
                state: std::array::from_fn(|i| awkward_f64(k * 7 + i as u64)),
                sent_wall_ns: 1000 + k,
                applied_command_pu: awkward_f64(k + 3),
                command_status: CommandStatus::Held,
            })
            .collect();
        let block = MeasurementBlock {
            header: Header::new(MessageKind::MeasurementBlock, Role::Plant, 2, 0, 4, 0.04),
            measurements: measurements.clone(),
        };
        let messages_of = |path: &Path| -> Vec<(String, u32, Vec<u8>)> {
            let buf = std::fs::read(path).unwrap();
            mcap::MessageStream::new(&buf)
                .unwrap()
                .map(|m| {
                    let m = m.unwrap();
                    (m.channel.topic.clone(), m.sequence, m.data.into_owned())
                })
                .collect()
        };
        let one_by_one = dir.join("one-by-one.mcap");
        let mut r = Recorder::create(&one_by_one, RunMetadata::default()).unwrap();
        for m in &measurements {
            r.record("lfc/run1/area/2/meas", &encode(m), 5).unwrap();
        }
        let stats_one = r.finish().unwrap();
        let blocked = dir.join("blocked.mcap");
        let mut r = Recorder::create(&blocked, RunMetadata::default()).unwrap();
        let got = r
            .record_block("lfc/run1/area/2/record", &encode(&block), 5)
            .unwrap();
        let stats_block = r.finish().unwrap();
        assert_eq!(got, measurements);
        assert_eq!(stats_block, stats_one);
        let (a, b) = (messages_of(&one_by_one), messages_of(&blocked));
        assert_eq!(a.len(), 5);
        assert_eq!(a, b);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn hex_is_lowercase_pairs() {
        assert_eq!(hex(&[0x00, 0xab, 0x7f]), "00ab7f");
    }

    #[test]
    fn measurement_json_has_header_and_named_states() {
        let header = Header::new(MessageKind::Measurement, Role::Plant, 1, 7, 9, 0.09);
        let meas = Measurement {
            header,
            state: [0.0, -0.25, 0.0, 0.0, 0.0, 0.0, 0.5],
            sent_wall_ns: 11,
            applied_command_pu: -0.125,
            command_status: CommandStatus::Fallback,
        };
        let (h, body) =
            decode_json(MessageKind::Measurement, &encode(&meas)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(h, header);
        assert_eq!(body["states"]["frequency_pu"], json!(-0.25));
        assert_eq!(body["states"]["wind_pu"], json!(0.5));
        assert_eq!(body["sent_wall_ns"], json!(11));
        assert_eq!(body["applied_command_pu"], json!(-0.125));
        assert_eq!(body["command_status"], json!("Fallback"));
        assert_eq!(body["command_status_id"], json!(2));
        assert!(body.get("header").is_none());
        assert_eq!(header_json(&h)["kind"], json!("Measurement"));
        assert_eq!(header_json(&h)["role"], json!("plant"));
    }

    #[test]
    fn wrong_kind_is_an_error_not_a_panic() {
        let header = Header::new(MessageKind::FrequencyShare, Role::Plant, 0, 0, 0, 0.0);
        let share = FrequencyShare {
            header,
            frequency_pu: 0.1,
            angle_pu_s: 0.0,
        };
        assert!(decode_json(MessageKind::Measurement, &encode(&share)).is_err());
        assert!(decode_json(MessageKind::NodeStatus, &[]).is_err());
    }

    #[test]
    fn node_status_json_names_the_channels() {
        let mut counters = NodeCounters {
            fallback_episodes: 4,
            ..NodeCounters::default()
        };
        for kind in ChannelKind::ALL {
            let i = kind.index() as u64;
            counters.channels[kind.index()] = ChannelCounters {
                offered: 100 + i,
                dropped: 10 + i,
                applied_late: 1 + i,
                ..ChannelCounters::default()
            };
        }
        let status = NodeStatus {
            header: Header::new(MessageKind::NodeStatus, Role::Plant, 1, 3, 50, 0.5),
            state: NodeState::Running,
            counters,
            process: ProcessReport {
                scheduling: SchedulingClass::Fifo,
                priority: 10,
                peak_rss_kib: 14_336,
                cpu_user_s: 1.25,
                cpu_system_s: 0.5,
            },
        };
        let (_, body) = decode_json(MessageKind::NodeStatus, &encode(&status))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            body["process"],
            json!({"scheduling": "fifo", "priority": 10, "peak_rss_kib": 14_336,
                   "cpu_user_s": 1.25, "cpu_system_s": 0.5})
        );
        let c = &body["counters"];
        assert_eq!(c["fallback_episodes"], json!(4));
        let channels = c["channels"].as_object().unwrap();
        let names: Vec<&str> = channels.keys().map(String::as_str).collect();
        assert_eq!(names.len(), 3);
        for (name, i) in [("measurement", 0), ("command", 1), ("frequency", 2)] {
            assert_eq!(channels[name]["offered"], json!(100 + i), "{name}");
            assert_eq!(channels[name]["dropped"], json!(10 + i), "{name}");
            assert_eq!(channels[name]["applied_late"], json!(1 + i), "{name}");
            for field in CHANNEL_COUNTER_NAMES {
                assert!(channels[name][field].is_u64(), "{name}.{field}");
            }
            assert_eq!(channels[name].as_object().unwrap().len(), 8);
        }
        // The schema describes the same names.
        let schema = schema_for(MessageKind::NodeStatus);
        let props = &schema["properties"]["counters"]["properties"];
        assert_eq!(props["fallback_episodes"]["type"], json!("integer"));
        for name in ["measurement", "command", "frequency"] {
            for field in CHANNEL_COUNTER_NAMES {
                assert_eq!(
                    props["channels"]["properties"][name]["properties"][field]["type"],
                    json!("integer"),
                    "{name}.{field}"
                );
            }
        }
    }

    #[test]
    fn every_schema_is_an_object_schema() {
        for kind in MessageKind::ALL {
            let schema = schema_for(kind);
            assert_eq!(schema["type"], json!("object"));
            assert!(schema["properties"]["header"].is_object(), "{kind}");
        }
    }
}
