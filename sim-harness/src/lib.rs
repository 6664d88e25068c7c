//! sim-harness: the MuJoCo Fetch pick-and-place simulator, scenario replay, and
//! closed-loop runs of exported policies.
//!
//! One [`Scene`] per object holds the shared model; one [`FetchEnv`] per thread holds a
//! `MjData`. [`layout`] is the single definition of the observation and action vectors.
//! Episodes run in [`rollout`]; over a controller link ([`link`]) they run in [`linked`],
//! which [`parity`] and the fault sweeps ([`faults`]) build on.

pub mod conditions;
pub mod controller;
pub mod env;
pub mod error;
pub mod estimator;
pub mod faults;
pub mod geometry;
pub mod layout;
pub mod link;
pub mod linked;
pub mod parity;
pub mod qemu;
#[cfg(feature = "render")]
pub mod render;
pub mod rollout;
pub mod scenario;
pub mod scene;
pub mod seeds;
pub mod stats;

/// Threads a command runs on: those asked for, else every core (results never depend on
/// the number, only speed).
pub fn threads(requested: Option<usize>) -> usize {
    requested
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1)
}

pub use env::{FetchEnv, InitialConditions, Observation, RewardKind, SimFault, Step, Task};
pub use error::{BlobRole, RunError, SimError};
pub use scene::{Object, Scene};
