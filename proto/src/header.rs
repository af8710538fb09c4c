//! The header every message starts with, and the small enums it carries.

use core::fmt;

use serde::de::{self, Unexpected};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Version of the byte layout described in `docs/wire-format.md`.
///
/// A receiver accepts exactly this version and drops everything else: there
/// is no negotiation, so every node of a run must be built from the same
/// contract.
pub const FORMAT_VERSION: u16 = 3;

/// Which message type a payload holds.
///
/// Encoded as one raw byte right after the version, so a receiver can tell a
/// payload it was not meant to get before parsing the rest.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum MessageKind {
    Measurement = 1,
    FrequencyShare = 2,
    GovernorCommand = 3,
    DisturbanceBlock = 4,
    RunControl = 5,
    NodeStatus = 6,
    MeasurementBlock = 7,
}

impl MessageKind {
    /// Every kind, in wire-value order.
    pub const ALL: [MessageKind; 7] = [
        MessageKind::Measurement,
        MessageKind::FrequencyShare,
        MessageKind::GovernorCommand,
        MessageKind::DisturbanceBlock,
        MessageKind::RunControl,
        MessageKind::NodeStatus,
        MessageKind::MeasurementBlock,
    ];

    /// The type name, as used in logs and recorder channel metadata.
    pub const fn name(self) -> &'static str {
        match self {
            MessageKind::Measurement => "Measurement",
            MessageKind::FrequencyShare => "FrequencyShare",
            MessageKind::GovernorCommand => "GovernorCommand",
            MessageKind::DisturbanceBlock => "DisturbanceBlock",
            MessageKind::RunControl => "RunControl",
            MessageKind::NodeStatus => "NodeStatus",
            MessageKind::MeasurementBlock => "MeasurementBlock",
        }
    }
}

impl TryFrom<u8> for MessageKind {
    /// The unknown wire value.
    type Error = u8;

    fn try_from(value: u8) -> Result<Self, u8> {
        MessageKind::ALL
            .into_iter()
            .find(|kind| *kind as u8 == value)
            .ok_or(value)
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for MessageKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_u8(*self as u8)
    }
}

impl<'de> Deserialize<'de> for MessageKind {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let value = u8::deserialize(deserializer)?;
        MessageKind::try_from(value).map_err(|v| {
            de::Error::invalid_value(Unexpected::Unsigned(v.into()), &"a message kind 1..=6")
        })
    }
}

/// What kind of node sent a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Role {
    Plant = 0,
    Controller = 1,
    Coordinator = 2,
    /// Anything outside the testbed proper, e.g. a hardware-in-the-loop
    /// controller or a scripted injector.
    External = 3,
}

impl Role {
    /// Every role, in wire-value order.
    pub const ALL: [Role; 4] = [
        Role::Plant,
        Role::Controller,
        Role::Coordinator,
        Role::External,
    ];

    /// The chunk used for this role in `status/<role>/<i>` and
    /// `alive/<role>/<i>` key expressions.
    pub const fn key_segment(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Controller => "controller",
            Role::Coordinator => "coordinator",
            Role::External => "external",
        }
    }

    /// Inverse of [`Role::key_segment`].
    pub fn from_key_segment(segment: &str) -> Option<Role> {
        Role::ALL
            .into_iter()
            .find(|role| role.key_segment() == segment)
    }
}

impl TryFrom<u8> for Role {
    /// The unknown wire value.
    type Error = u8;

    fn try_from(value: u8) -> Result<Self, u8> {
        Role::ALL
            .into_iter()
            .find(|role| *role as u8 == value)
            .ok_or(value)
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key_segment())
    }
}

impl Serialize for Role {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_u8(*self as u8)
    }
}

impl<'de> Deserialize<'de> for Role {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let value = u8::deserialize(deserializer)?;
        Role::try_from(value)
            .map_err(|v| de::Error::invalid_value(Unexpected::Unsigned(v.into()), &"a role 0..=3"))
    }
}

/// First field of every message.
///
/// `version` and `kind` must stay the first two fields in every future
/// version: receivers read them before anything else to reject a payload they
/// cannot parse with a precise error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Always [`FORMAT_VERSION`] when built by this crate.
    pub version: u16,
    pub kind: MessageKind,
    pub role: Role,
    /// Area the message is about; for [`crate::NodeStatus`], the node index.
    pub area: u16,
    /// Per-sender, per-key counter, strictly increasing, so a receiver can
    /// drop duplicates and reordered samples without looking at `step`.
    pub seq: u64,
    /// Simulation step index the message refers to.
    pub step: u64,
    /// Simulation time of `step`, i.e. `step * step_s` for the run.
    pub sim_time_s: f64,
}

impl Header {
    /// A header of the current [`FORMAT_VERSION`].
    pub const fn new(
        kind: MessageKind,
        role: Role,
        area: u16,
        seq: u64,
        step: u64,
        sim_time_s: f64,
    ) -> Header {
        Header {
            version: FORMAT_VERSION,
            kind,
            role,
            area,
            seq,
            step,
            sim_time_s,
        }
    }
}
