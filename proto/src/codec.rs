//! postcard encoding and the checked decoder.

use alloc::vec::Vec;
use core::fmt;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::header::{Header, MessageKind, FORMAT_VERSION};
use crate::messages::{
    DisturbanceBlock, FrequencyShare, GovernorCommand, Measurement, MeasurementBlock, NodeStatus,
    RunCommand, RunControl, CHANNEL_KINDS, MAX_BLOCK_MEASUREMENTS, MAX_DISTURBANCE_SAMPLES,
    STATE_LEN,
};

/// Why a payload was refused. Produced by [`decode`], never by a panic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Zero-length payload.
    Empty,
    /// The leading version is not [`FORMAT_VERSION`]; nothing after it was
    /// looked at.
    UnsupportedVersion { got: u16 },
    /// The kind byte is not the one the decoder was asked for (`got` may be
    /// a value no [`MessageKind`] has).
    WrongKind { expected: MessageKind, got: u8 },
    /// postcard could not parse the bytes as the expected type (truncated,
    /// bad varint, unknown enum variant, ...).
    Malformed,
    /// The message parsed but `count` bytes were left over.
    TrailingBytes { count: usize },
    /// A float field is NaN or infinite.
    NonFinite { field: &'static str },
    /// A [`DisturbanceBlock`] holds more than [`MAX_DISTURBANCE_SAMPLES`].
    TooManySamples { count: usize },
    /// A [`MeasurementBlock`] holds more than [`MAX_BLOCK_MEASUREMENTS`].
    TooManyMeasurements { count: usize },
    /// A [`MeasurementBlock`]'s measurement `index` is not a measurement of the block's area,
    /// or its step does not follow the previous one's.
    BlockMismatch { index: usize },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Empty => f.write_str("empty payload"),
            DecodeError::UnsupportedVersion { got } => write!(
                f,
                "unsupported wire format version {got} (this node speaks {FORMAT_VERSION})"
            ),
            DecodeError::WrongKind { expected, got } => match MessageKind::try_from(*got) {
                Ok(kind) => write!(f, "expected a {expected} message, got a {kind}"),
                Err(raw) => write!(f, "expected a {expected} message, got unknown kind {raw}"),
            },
            DecodeError::Malformed => f.write_str("malformed payload"),
            DecodeError::TrailingBytes { count } => {
                write!(f, "{count} trailing bytes after the message")
            }
            DecodeError::NonFinite { field } => write!(f, "field {field} is not finite"),
            DecodeError::TooManySamples { count } => write!(
                f,
                "{count} disturbance samples in one block (at most {MAX_DISTURBANCE_SAMPLES})"
            ),
            DecodeError::TooManyMeasurements { count } => write!(
                f,
                "{count} measurements in one block (at most {MAX_BLOCK_MEASUREMENTS})"
            ),
            DecodeError::BlockMismatch { index } => write!(
                f,
                "measurement {index} of the block is of another kind or area, or out of step order"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for DecodeError {}

mod sealed {
    pub trait Sealed {}
    impl Sealed for super::Measurement {}
    impl Sealed for super::FrequencyShare {}
    impl Sealed for super::GovernorCommand {}
    impl Sealed for super::DisturbanceBlock {}
    impl Sealed for super::RunControl {}
    impl Sealed for super::NodeStatus {}
    impl Sealed for super::MeasurementBlock {}
}

/// One of the seven message types. Sealed: the set of types is the contract.
pub trait WireMessage: Serialize + DeserializeOwned + sealed::Sealed {
    /// The value `header.kind` must have.
    const KIND: MessageKind;

    /// Longest possible encoding (every varint at its widest, and for a
    /// [`DisturbanceBlock`] a full block): enough for an
    /// [`encode_to_slice`] buffer.
    const MAX_ENCODED_LEN: usize;

    fn header(&self) -> &Header;

    /// The value checks [`decode`] applies after parsing: every float
    /// finite, sample count within bounds. Senders can call it to find out
    /// before publishing that a message would be refused.
    fn validate(&self) -> Result<(), DecodeError>;
}

/// Widest varint encodings, from the LEB128 rule of 7 payload bits a byte.
const U16_MAX_LEN: usize = 3;
const U64_MAX_LEN: usize = 10;
const F64_LEN: usize = 8;
/// The version varint of this format is a single byte.
const VERSION_LEN: usize = 1;
const _: () = assert!(FORMAT_VERSION < 0x80);
const HEADER_MAX_LEN: usize = VERSION_LEN + 1 + 1 + U16_MAX_LEN + 2 * U64_MAX_LEN + F64_LEN;
/// Fields of one [`crate::ChannelCounters`], all `u64`.
const CHANNEL_COUNTERS: usize = 8;
const _: () =
    assert!(core::mem::size_of::<crate::messages::ChannelCounters>() == CHANNEL_COUNTERS * 8);
/// Derived enums carry their variant index as a u32 varint; ours have fewer
/// than 128 variants, so it is one byte.
const VARIANT_LEN: usize = 1;

fn finite(value: f64, field: &'static str) -> Result<(), DecodeError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(DecodeError::NonFinite { field })
    }
}

fn validate_header(header: &Header) -> Result<(), DecodeError> {
    finite(header.sim_time_s, "header.sim_time_s")
}

impl WireMessage for Measurement {
    const KIND: MessageKind = MessageKind::Measurement;
    // state, sent_wall_ns, applied_command_pu, command_status.
    const MAX_ENCODED_LEN: usize =
        HEADER_MAX_LEN + STATE_LEN * F64_LEN + U64_MAX_LEN + F64_LEN + VARIANT_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    /// Every state and `applied_command_pu` finite, in wire order. Like `mu_pu` of a
    /// [`GovernorCommand`], `applied_command_pu` gets no range check here: the magnitude bound
    /// on commands is a receiver's plausibility check (`transport::plausible`), not a decode
    /// error. `command_status` needs none: an unknown variant does not parse (`Malformed`).
    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        for (value, field) in self.state.iter().zip(STATE_FIELDS) {
            finite(*value, field)?;
        }
        finite(self.applied_command_pu, "applied_command_pu")
    }
}

/// [`crate::state_index::NAMES`] with the field prefix, so `NonFinite` names the
/// exact state.
const STATE_FIELDS: [&str; STATE_LEN] = [
    "state.tie_line_pu",
    "state.frequency_pu",
    "state.mechanical_pu",
    "state.ace_integral_pu",
    "state.governor_pu",
    "state.pv_pu",
    "state.wind_pu",
];

impl WireMessage for FrequencyShare {
    const KIND: MessageKind = MessageKind::FrequencyShare;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + 2 * F64_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        finite(self.frequency_pu, "frequency_pu")?;
        finite(self.angle_pu_s, "angle_pu_s")
    }
}

impl WireMessage for GovernorCommand {
    const KIND: MessageKind = MessageKind::GovernorCommand;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + F64_LEN + 3 * U64_MAX_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        finite(self.mu_pu, "mu_pu")
    }
}

impl WireMessage for DisturbanceBlock {
    const KIND: MessageKind = MessageKind::DisturbanceBlock;
    // The length prefix of a full block (4096) takes 2 bytes.
    const MAX_ENCODED_LEN: usize =
        HEADER_MAX_LEN + U64_MAX_LEN + 2 + MAX_DISTURBANCE_SAMPLES * 3 * F64_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        for sample in &self.samples {
            finite(sample.load_pu, "samples.load_pu")?;
            finite(sample.pv_input_pu, "samples.pv_input_pu")?;
            finite(sample.wind_input_pu, "samples.wind_input_pu")?;
        }
        if self.samples.len() > MAX_DISTURBANCE_SAMPLES {
            return Err(DecodeError::TooManySamples {
                count: self.samples.len(),
            });
        }
        Ok(())
    }
}

impl WireMessage for RunControl {
    const KIND: MessageKind = MessageKind::RunControl;
    // Start is the longer variant: end_step, step_s, speed_factor.
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + VARIANT_LEN + U64_MAX_LEN + 2 * F64_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        match self.command {
            RunCommand::Start {
                step_s,
                speed_factor,
                ..
            } => {
                finite(step_s, "command.step_s")?;
                finite(speed_factor, "command.speed_factor")
            }
            RunCommand::Stop { .. } | RunCommand::Recorded { .. } => Ok(()),
        }
    }
}

impl WireMessage for NodeStatus {
    const KIND: MessageKind = MessageKind::NodeStatus;
    // state, 8 counters, 4 latencies, fallback_episodes, then 8 counters per channel; the
    // process: class, priority byte, peak RSS, two CPU times.
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN
        + VARIANT_LEN
        + 8 * U64_MAX_LEN
        + 4 * F64_LEN
        + U64_MAX_LEN
        + CHANNEL_KINDS * CHANNEL_COUNTERS * U64_MAX_LEN
        + VARIANT_LEN
        + 1
        + U64_MAX_LEN
        + 2 * F64_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    /// The four latency/jitter floats and the two CPU times finite. The integer counters
    /// (`fallback_episodes` and every [`crate::ChannelCounters`] field included) are
    /// cumulative counts for which any `u64` is a possible value, and they are read at
    /// different moments of a running node, so no relation between them (e.g. `delivered <=
    /// offered + duplicated`) is checked either; nor is the peak RSS or the priority.
    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        let c = &self.counters;
        finite(c.jitter_p99_s, "counters.jitter_p99_s")?;
        finite(c.latency_p50_s, "counters.latency_p50_s")?;
        finite(c.latency_p99_s, "counters.latency_p99_s")?;
        finite(c.latency_p999_s, "counters.latency_p999_s")?;
        finite(self.process.cpu_user_s, "process.cpu_user_s")?;
        finite(self.process.cpu_system_s, "process.cpu_system_s")
    }
}

impl WireMessage for MeasurementBlock {
    const KIND: MessageKind = MessageKind::MeasurementBlock;
    // The length prefix of a full block (256) takes 2 bytes.
    const MAX_ENCODED_LEN: usize =
        HEADER_MAX_LEN + 2 + MAX_BLOCK_MEASUREMENTS * Measurement::MAX_ENCODED_LEN;

    fn header(&self) -> &Header {
        &self.header
    }

    /// The block's header and every measurement as [`Measurement`]'s own check; each one of
    /// the block's area, steps strictly increasing (a recorder files them by step).
    fn validate(&self) -> Result<(), DecodeError> {
        validate_header(&self.header)?;
        if self.measurements.len() > MAX_BLOCK_MEASUREMENTS {
            return Err(DecodeError::TooManyMeasurements {
                count: self.measurements.len(),
            });
        }
        let mut previous: Option<u64> = None;
        for (index, m) in self.measurements.iter().enumerate() {
            m.validate()?;
            let in_order = previous.is_none_or(|p| m.header.step > p);
            if m.header.kind != MessageKind::Measurement
                || m.header.area != self.header.area
                || !in_order
            {
                return Err(DecodeError::BlockMismatch { index });
            }
            previous = Some(m.header.step);
        }
        Ok(())
    }
}

/// The postcard encoding of `message`, header written as given.
///
/// No check is applied, so tests can build payloads a receiver must refuse
/// (another version, NaN); build headers with [`Header::new`] and call
/// [`WireMessage::validate`] if a bad value is possible.
pub fn encode<T: WireMessage>(message: &T) -> Vec<u8> {
    // postcard only fails for unknown-length sequences, maps and full
    // buffers; none of these types has the former and a Vec never fills.
    postcard::to_allocvec(message).expect("wire messages always serialize into a Vec")
}

/// The buffer passed to [`encode_to_slice`] was too short.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferTooSmall;

impl fmt::Display for BufferTooSmall {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("buffer too small for the encoded message")
    }
}

#[cfg(feature = "std")]
impl std::error::Error for BufferTooSmall {}

/// Allocation-free [`encode`]: writes into `buf` and returns the used prefix.
/// A buffer of [`WireMessage::MAX_ENCODED_LEN`] bytes always suffices.
pub fn encode_to_slice<'a, T: WireMessage>(
    message: &T,
    buf: &'a mut [u8],
) -> Result<&'a mut [u8], BufferTooSmall> {
    postcard::to_slice(message, buf).map_err(|_| BufferTooSmall)
}

/// Reads the version and kind without parsing further, in the order the
/// contract promises: emptiness, then version, then the kind byte.
fn check_preamble(bytes: &[u8]) -> Result<u8, DecodeError> {
    if bytes.is_empty() {
        return Err(DecodeError::Empty);
    }
    let (version, rest) =
        postcard::take_from_bytes::<u16>(bytes).map_err(|_| DecodeError::Malformed)?;
    if version != FORMAT_VERSION {
        return Err(DecodeError::UnsupportedVersion { got: version });
    }
    rest.first().copied().ok_or(DecodeError::Malformed)
}

/// Decodes a `T`, checking in order: non-empty, version, kind, postcard
/// parse, no trailing bytes, then [`WireMessage::validate`].
///
/// Total: returns `Err` for every input it does not accept, never panics,
/// and allocates no more than the input's size warrants.
pub fn decode<T: WireMessage>(bytes: &[u8]) -> Result<T, DecodeError> {
    let kind = check_preamble(bytes)?;
    if kind != T::KIND as u8 {
        return Err(DecodeError::WrongKind {
            expected: T::KIND,
            got: kind,
        });
    }
    let (message, rest) =
        postcard::take_from_bytes::<T>(bytes).map_err(|_| DecodeError::Malformed)?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes { count: rest.len() });
    }
    message.validate()?;
    Ok(message)
}

/// Decodes only the header of a payload of any kind, e.g. for a recorder
/// that files messages by header before (or without) decoding them fully.
/// Checks emptiness, version, that the kind is known, and the header's
/// float; says nothing about the bytes after the header.
pub fn decode_header(bytes: &[u8]) -> Result<Header, DecodeError> {
    check_preamble(bytes)?;
    let (header, _) =
        postcard::take_from_bytes::<Header>(bytes).map_err(|_| DecodeError::Malformed)?;
    validate_header(&header)?;
    Ok(header)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::state_index;

    #[test]
    fn state_fields_follow_state_names() {
        for (field, name) in STATE_FIELDS.into_iter().zip(state_index::NAMES) {
            assert_eq!(field.strip_prefix("state."), Some(name));
        }
    }
}
