//! Key expressions: where each message type is published.
//!
//! Every key of a run lives under `lfc/<run>/`, so one `lfc/<run>/**`
//! subscription records a whole run and two runs on one Zenoh network never
//! see each other's traffic. A key carries exactly one message type, listed
//! by [`KeyKind::message_kind`].
//!
//! | key | payload | sender |
//! | --- | --- | --- |
//! | `lfc/<run>/area/<i>/meas` | [`Measurement`](crate::Measurement) | plant `i` |
//! | `lfc/<run>/area/<i>/cmd` | [`GovernorCommand`](crate::GovernorCommand) | controller `i` |
//! | `lfc/<run>/area/<i>/freq` | [`FrequencyShare`](crate::FrequencyShare) | plant `i` |
//! | `lfc/<run>/area/<i>/record` | [`MeasurementBlock`](crate::MeasurementBlock) | plant `i` (with `runtime.record = "blocks"`, the lockstep default) |
//! | `lfc/<run>/disturbance/<i>` | [`DisturbanceBlock`](crate::DisturbanceBlock) | coordinator |
//! | `lfc/<run>/clock` | [`RunControl`](crate::RunControl) | coordinator |
//! | `lfc/<run>/status/<role>/<i>` | [`NodeStatus`](crate::NodeStatus) | that node |
//! | `lfc/<run>/alive/<role>/<i>` | none: liveliness token | that node |

use alloc::format;
use alloc::string::String;
use core::fmt;
use core::str::FromStr;

use crate::header::{Header, MessageKind, Role};

/// First chunk of every key.
pub const ROOT: &str = "lfc";

/// Longest accepted run id, in bytes.
pub const MAX_RUN_ID_LEN: usize = 64;

/// Why a run id was refused by [`validate_run_id`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InvalidRunId {
    Empty,
    TooLong {
        len: usize,
    },
    /// A character outside `[A-Za-z0-9_-]` at byte offset `index`; those
    /// would change the meaning of the key (`/`, `*`, `$`, ...) or make it
    /// awkward in file names and shells.
    BadChar {
        ch: char,
        index: usize,
    },
}

impl fmt::Display for InvalidRunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InvalidRunId::Empty => f.write_str("run id is empty"),
            InvalidRunId::TooLong { len } => {
                write!(f, "run id is {len} bytes long (at most {MAX_RUN_ID_LEN})")
            }
            InvalidRunId::BadChar { ch, index } => write!(
                f,
                "run id has {ch:?} at byte {index}; only A-Z, a-z, 0-9, '_' and '-' are allowed"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for InvalidRunId {}

/// Checks `run` against `[A-Za-z0-9_-]{1,64}`.
pub fn validate_run_id(run: &str) -> Result<(), InvalidRunId> {
    if run.is_empty() {
        return Err(InvalidRunId::Empty);
    }
    if let Some((index, ch)) = run
        .char_indices()
        .find(|(_, ch)| !(ch.is_ascii_alphanumeric() || *ch == '_' || *ch == '-'))
    {
        return Err(InvalidRunId::BadChar { ch, index });
    }
    if run.len() > MAX_RUN_ID_LEN {
        return Err(InvalidRunId::TooLong { len: run.len() });
    }
    Ok(())
}

/// A run id that passed [`validate_run_id`]; key builders take this so an
/// invalid key cannot be built.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunId(String);

impl RunId {
    pub fn new(run: impl Into<String>) -> Result<RunId, InvalidRunId> {
        let run = run.into();
        validate_run_id(&run)?;
        Ok(RunId(run))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl FromStr for RunId {
    type Err = InvalidRunId;

    fn from_str(run: &str) -> Result<RunId, InvalidRunId> {
        RunId::new(run)
    }
}

impl TryFrom<String> for RunId {
    type Error = InvalidRunId;

    fn try_from(run: String) -> Result<RunId, InvalidRunId> {
        RunId::new(run)
    }
}

impl TryFrom<&str> for RunId {
    type Error = InvalidRunId;

    fn try_from(run: &str) -> Result<RunId, InvalidRunId> {
        RunId::new(run)
    }
}

impl AsRef<str> for RunId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A concrete key of a run, without the `lfc/<run>/` prefix.
///
/// `Display` writes that run-relative part (`area/3/meas`), which is a
/// stable channel name for recorders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum KeyKind {
    Measurement { area: u16 },
    Command { area: u16 },
    Frequency { area: u16 },
    Record { area: u16 },
    Disturbance { area: u16 },
    Clock,
    Status { role: Role, index: u16 },
    Alive { role: Role, index: u16 },
}

impl KeyKind {
    /// The full key expression in `run`.
    pub fn key(&self, run: &RunId) -> String {
        format!("{ROOT}/{run}/{self}")
    }

    /// The payload type published on this key; `None` for liveliness
    /// tokens, which carry none.
    pub const fn message_kind(&self) -> Option<MessageKind> {
        match self {
            KeyKind::Measurement { .. } => Some(MessageKind::Measurement),
            KeyKind::Command { .. } => Some(MessageKind::GovernorCommand),
            KeyKind::Frequency { .. } => Some(MessageKind::FrequencyShare),
            KeyKind::Record { .. } => Some(MessageKind::MeasurementBlock),
            KeyKind::Disturbance { .. } => Some(MessageKind::DisturbanceBlock),
            KeyKind::Clock => Some(MessageKind::RunControl),
            KeyKind::Status { .. } => Some(MessageKind::NodeStatus),
            KeyKind::Alive { .. } => None,
        }
    }

    /// The area (or, for status and liveliness, the node index) in the key.
    pub const fn area(&self) -> Option<u16> {
        match *self {
            KeyKind::Measurement { area }
            | KeyKind::Command { area }
            | KeyKind::Frequency { area }
            | KeyKind::Record { area }
            | KeyKind::Disturbance { area } => Some(area),
            KeyKind::Status { index, .. } | KeyKind::Alive { index, .. } => Some(index),
            KeyKind::Clock => None,
        }
    }

    /// Whether a decoded header belongs on this key: its kind is the key's
    /// payload type, its area is the key's area, and for status keys its
    /// role is the key's role. A receiver counts a mismatch as rejected:
    /// it means a misconfigured or confused sender.
    pub fn accepts(&self, header: &Header) -> bool {
        if self.message_kind() != Some(header.kind) {
            return false;
        }
        match *self {
            KeyKind::Status { role, index } => header.role == role && header.area == index,
            KeyKind::Clock => true,
            _ => self.area() == Some(header.area),
        }
    }
}

impl fmt::Display for KeyKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyKind::Measurement { area } => write!(f, "area/{area}/meas"),
            KeyKind::Command { area } => write!(f, "area/{area}/cmd"),
            KeyKind::Frequency { area } => write!(f, "area/{area}/freq"),
            KeyKind::Record { area } => write!(f, "area/{area}/record"),
            KeyKind::Disturbance { area } => write!(f, "disturbance/{area}"),
            KeyKind::Clock => f.write_str("clock"),
            KeyKind::Status { role, index } => write!(f, "status/{role}/{index}"),
            KeyKind::Alive { role, index } => write!(f, "alive/{role}/{index}"),
        }
    }
}

/// `lfc/<run>/area/<area>/meas`
pub fn measurement(run: &RunId, area: u16) -> String {
    KeyKind::Measurement { area }.key(run)
}

/// `lfc/<run>/area/<area>/cmd`
pub fn command(run: &RunId, area: u16) -> String {
    KeyKind::Command { area }.key(run)
}

/// `lfc/<run>/area/<area>/freq`
pub fn frequency(run: &RunId, area: u16) -> String {
    KeyKind::Frequency { area }.key(run)
}

/// `lfc/<run>/area/<area>/record`
pub fn record(run: &RunId, area: u16) -> String {
    KeyKind::Record { area }.key(run)
}

/// `lfc/<run>/disturbance/<area>`
pub fn disturbance(run: &RunId, area: u16) -> String {
    KeyKind::Disturbance { area }.key(run)
}

/// `lfc/<run>/clock`
pub fn clock(run: &RunId) -> String {
    KeyKind::Clock.key(run)
}

/// `lfc/<run>/status/<role>/<index>`
pub fn status(run: &RunId, role: Role, index: u16) -> String {
    KeyKind::Status { role, index }.key(run)
}

/// `lfc/<run>/alive/<role>/<index>`, for liveliness tokens.
pub fn alive(run: &RunId, role: Role, index: u16) -> String {
    KeyKind::Alive { role, index }.key(run)
}

/// `lfc/<run>/**`: everything of a run.
pub fn all(run: &RunId) -> String {
    format!("{ROOT}/{run}/**")
}

/// `lfc/<run>/status/**`: every node's status.
pub fn all_status(run: &RunId) -> String {
    format!("{ROOT}/{run}/status/**")
}

/// `lfc/<run>/alive/**`: every liveliness token.
pub fn all_alive(run: &RunId) -> String {
    format!("{ROOT}/{run}/alive/**")
}

/// Which channel a concrete key is, or `None` if it is not a key of this
/// scheme (wrong root, invalid run id, unknown channel, non-canonical or
/// out-of-range index, wildcards).
pub fn parse_key(key: &str) -> Option<KeyKind> {
    parse_key_with_run(key).map(|(_, kind)| kind)
}

/// [`parse_key`], also returning the run id.
pub fn parse_key_with_run(key: &str) -> Option<(&str, KeyKind)> {
    let mut chunks = key.split('/');
    if chunks.next()? != ROOT {
        return None;
    }
    let run = chunks.next()?;
    validate_run_id(run).ok()?;
    let kind = match (chunks.next()?, chunks.next(), chunks.next()) {
        ("area", Some(area), Some(channel)) => {
            let area = parse_index(area)?;
            match channel {
                "meas" => KeyKind::Measurement { area },
                "cmd" => KeyKind::Command { area },
                "freq" => KeyKind::Frequency { area },
                "record" => KeyKind::Record { area },
                _ => return None,
            }
        }
        ("disturbance", Some(area), None) => KeyKind::Disturbance {
            area: parse_index(area)?,
        },
        ("clock", None, None) => KeyKind::Clock,
        ("status", Some(role), Some(index)) => KeyKind::Status {
            role: Role::from_key_segment(role)?,
            index: parse_index(index)?,
        },
        ("alive", Some(role), Some(index)) => KeyKind::Alive {
            role: Role::from_key_segment(role)?,
            index: parse_index(index)?,
        },
        _ => return None,
    };
    if chunks.next().is_some() {
        return None;
    }
    Some((run, kind))
}

/// Canonical decimal only (no sign, no leading zeros), so each index has
/// exactly one key and a key round-trips through [`KeyKind`] unchanged.
fn parse_index(chunk: &str) -> Option<u16> {
    let canonical = !chunk.is_empty()
        && chunk.bytes().all(|b| b.is_ascii_digit())
        && (chunk == "0" || !chunk.starts_with('0'));
    if canonical {
        chunk.parse().ok()
    } else {
        None
    }
}
