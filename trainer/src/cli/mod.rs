//! The `trainer` commands: each module holds one command's options (clap) and its `run`,
//! so `main.rs` only dispatches.

pub mod compare;
pub mod eval;
pub mod expert;
pub mod results;
pub mod sweep;
pub mod train;

use std::path::PathBuf;

use sim_harness::{Object, Task};

/// Threads a command runs on: those asked for, else every core (results never depend on
/// it, only speed).
pub fn threads(requested: Option<usize>) -> usize {
    sim_harness::threads(requested)
}

/// Options of the commands that evaluate on a task without training.
#[derive(clap::Args, Debug)]
pub struct Common {
    /// `gym-v4` or `rotated`.
    #[arg(long, default_value = "rotated")]
    pub task: Task,
    /// `cube` or `bar`.
    #[arg(long, default_value = "cube")]
    pub object: Object,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads [default: all cores; results do not depend on it].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the JSON report here as well as printing it.
    #[arg(long)]
    pub out: Option<PathBuf>,
}
