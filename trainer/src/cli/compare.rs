//! `trainer compare`: the five behaviour-cloning strategies of the paper's Table I on the
//! same seeds.

use std::path::PathBuf;

use sim_harness::{Object, Task};

use crate::bc::BcConfig;
use crate::compare::{CompareConfig, compare};
use crate::error::{Result, TrainError};
use crate::sweep::SeedRange;

/// Options of `trainer compare`.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// `gym-v4` or `rotated`.
    #[arg(long, default_value = "rotated")]
    pub task: Task,
    /// `cube` or `bar`.
    #[arg(long, default_value = "cube")]
    pub object: Object,
    /// Seeds, both ends included: `1..3`.
    #[arg(long, default_value = "1..3")]
    pub seeds: SeedRange,
    #[arg(long, default_value_t = BcConfig::default().stage_budget)]
    pub stage_budget: usize,
    #[arg(long, default_value_t = 25)]
    pub eval_every: usize,
    #[arg(long, default_value_t = 30)]
    pub periodic_eval_episodes: usize,
    #[arg(long, default_value_t = 200)]
    pub eval_episodes: usize,
    /// Worker threads [default: all cores; results do not depend on it].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Directory of the comparison's runs and reports.
    #[arg(long = "run-dir", default_value = "runs/compare")]
    pub run_dir: PathBuf,
}

/// Runs `trainer compare` and prints compare.md.
///
/// # Errors
/// A simulator, tensor or write error.
pub fn run(args: &CompareArgs) -> Result<()> {
    // The paper's strategies as it describes them: no pipeline stage after the heads
    // (the product's addition; `trainer all` has it).
    let bc = BcConfig {
        stage_budget: args.stage_budget,
        pipeline_budget: 0,
        ..BcConfig::default()
    };
    let config = CompareConfig {
        task: args.task,
        object: args.object,
        seeds: args.seeds,
        bc,
        eval_every: args.eval_every,
        eval_episodes: args.periodic_eval_episodes,
        final_episodes: args.eval_episodes,
        threads: super::threads(args.threads),
    };
    let rows = compare(&config, &args.run_dir)?;
    let md = args.run_dir.join("compare.md");
    let table = std::fs::read_to_string(&md).map_err(TrainError::io(&md))?;
    println!("{table}");
    eprintln!(
        "{} runs; compare.csv, compare.md and plots/compare.svg in {}",
        rows.len(),
        args.run_dir.display()
    );
    Ok(())
}
