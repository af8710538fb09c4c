//! coordinator: the scenario, time, disturbance injection, recording, indices, reports and
//! process launching of the LFC testbed.
//!
//! Layout:
//! - [`scenario`]: TOML scenario files, `--set` overrides, validation with file/line/field/range.
//! - [`disturbance`]: piecewise-constant steps and seeded noise, computable per step anywhere.
//! - [`sim`]: the in-process simulator (the same plant and law code the nodes run).
//! - [`indices`]: ITAE/IAE/ITSE/ISE and per-area figures; [`report`]: summary JSON, CSV, tables.
//! - [`compare`]: GITSMC vs paper-style PI vs an ISE-optimal PI found by search, delay margin.
//! - [`experiments`]: `sweep`, `margin` (delay and loss) and `montecarlo`.
//! - [`plots`]: PNG figures in the spirit of the paper's Figures 3-5.
//! - [`distributed`]: `run`, the scenario as node processes over Zenoh (lockstep or realtime);
//!   [`departures`] judges a node that left only once everything it sent is read;
//!   [`launch`] starts and always stops the children; [`record`] writes the MCAP recording;
//!   [`replay`] rebuilds a run's results from it (`coordinator report`);
//!   [`clock_skew`] says how far a realtime run's areas drifted apart in simulated time.
//! - [`bench`]: `coordinator bench`, every speed figure beside its baseline;
//!   [`bench_compare`] sets two of its reports side by side.
//! - [`output`]: result files whose errors name them, stdout that tolerates a closed pipe;
//!   [`provenance`]: the build, command line and `--set` every result file names.
//! - [`machine`]: which CPU, caches, memory and kernel a benchmark ran on.
//! - [`deploy`]: `deploy-config`, per-node Zenoh configs, certificates and access control.

pub mod bench;
pub mod bench_compare;
pub mod clock_skew;
pub mod compare;
pub mod departures;
pub mod deploy;
pub mod distributed;
pub mod disturbance;
pub mod experiments;
pub mod indices;
pub mod launch;
pub mod machine;
pub mod output;
pub mod plots;
pub mod provenance;
pub mod record;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod sim;
pub mod trace;
