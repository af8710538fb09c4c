//! The counter-based random numbers of the project (disturbance noise, channel impairments),
//! re-exported from [`transport::channel`] where the channel emulation lives.

pub use transport::channel::{splitmix64, unit_interval, unit_open};
