//! controller-node: the decentralized load-frequency control laws (GITSMC, PI, none) and the
//! controller node that runs one area's law as its own process.
//!
//! The laws ([`laws`]) are pure and synchronous: functions of the area's own seven measured
//! states and the controller's own memory, the same code in the simulator and in the node.
//! [`design`] chooses the GITSMC surface and checks the closed loop's spectrum.

pub mod design;
pub mod impairment;
pub mod input;
pub mod laws;
pub mod runtime;

pub use laws::{build_law, ControlLaw, ControllerConfig, ControllerKind};
