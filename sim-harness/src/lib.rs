//! sim-harness: the MuJoCo Fetch pick-and-place simulator, scenario replay, and (later)
//! closed-loop runs of exported policies.
//!
//! One [`Scene`] per object holds the shared model; one [`FetchEnv`] per thread holds a
//! `MjData`. [`layout`] is the single definition of the observation and action vectors.

pub mod conditions;
pub mod env;
pub mod error;
pub mod faults;
pub mod layout;
pub mod link;
pub mod parity;
pub mod rollout;
pub mod scenario;
pub mod scene;
pub mod seeds;

pub use env::{FetchEnv, InitialConditions, Observation, RewardKind, SimFault, Step, Task};
pub use error::SimError;
pub use scene::{Object, Scene};
