//! The wire contract: messages, key expressions, versioning; free of tokio
//! and zenoh, no_std so a microcontroller could speak it.
//!
//! Everything two nodes of the testbed must agree on lives here and nowhere
//! else: the message structs ([`Measurement`], [`FrequencyShare`],
//! [`GovernorCommand`], [`DisturbanceBlock`], [`RunControl`],
//! [`NodeStatus`], [`MeasurementBlock`]), their postcard encoding ([`encode`], [`decode`]), the
//! checks a receiver applies ([`DecodeError`]) and the key expressions they
//! travel on ([`keys`]). `docs/wire-format.md` describes the same bytes for
//! implementations in other languages; tests keep the two in step.
//!
//! The crate needs only `alloc`. The default `std` feature adds
//! `std::error::Error` impls and nothing else.
//!
//! ```
//! use proto::{decode, encode, CommandStatus, Header, Measurement, MessageKind, Role};
//!
//! let header = Header::new(MessageKind::Measurement, Role::Plant, 2, 300, 250, 2.5);
//! let meas = Measurement {
//!     header,
//!     state: [0.0; 7],
//!     sent_wall_ns: 42,
//!     applied_command_pu: -0.05,
//!     command_status: CommandStatus::Held,
//! };
//! let bytes = encode(&meas);
//! assert_eq!(decode::<Measurement>(&bytes), Ok(meas));
//! ```

#![no_std]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod codec;
mod header;
pub mod keys;
mod messages;

pub use codec::{
    decode, decode_header, encode, encode_to_slice, BufferTooSmall, DecodeError, WireMessage,
};
pub use header::{Header, MessageKind, Role, FORMAT_VERSION};
pub use keys::{parse_key, validate_run_id, InvalidRunId, KeyKind, RunId};
pub use messages::{
    state_index, AreaState, ChannelCounters, ChannelKind, CommandStatus, DisturbanceBlock,
    DisturbanceSample, FrequencyShare, GovernorCommand, Measurement, MeasurementBlock,
    NodeCounters, NodeState, NodeStatus, ProcessReport, RunCommand, RunControl, SchedulingClass,
    StopReason, CHANNEL_KINDS, MAX_BLOCK_MEASUREMENTS, MAX_DISTURBANCE_SAMPLES, MAX_RUN_STEPS,
    SPEED_FACTOR_MAX, SPEED_FACTOR_MIN, STATE_LEN,
};
