//! plant-node: the area physics of the multi-area load-frequency-control model and the
//! plant-emulator node that runs one area as its own process.
//!
//! The physics is pure and synchronous (no I/O, no async) and is the one code path used by the
//! in-process simulator and by the networked plant node:
//! - [`model`]: the paper's 7-state area model built from physical parameters and a symmetric
//!   tie-line topology; neighbours couple only through their frequency deviations.
//! - [`stepper`]: the stated discretisation (exact ZOH of the linear part, RK4 with nonlinearities).
//! - [`presets`]: `ieee39-4area` (default), `paper-appendix-b`, `two-area-textbook`.
//! - [`analysis`]: the interconnected linear system, its spectrum, a coupled exact reference.

pub mod analysis;
pub mod inputs;
pub mod model;
pub mod presets;
pub mod runtime;
pub mod stepper;

pub use model::{AreaModel, AreaParams, AreaState, SystemModel, TieLine, STATE_DIM};
pub use presets::{PlantSystem, Preset};
pub use stepper::{AreaStepper, Nonlinearities, StepInput};
