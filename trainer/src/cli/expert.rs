//! `trainer expert`: the hand-engineered expert's success, optionally rendered.

use std::path::PathBuf;

use super::Common;
use crate::error::Result;
use crate::expert_eval::{evaluate_expert, render_expert};

/// Options of `trainer expert`.
#[derive(clap::Args, Debug)]
pub struct ExpertArgs {
    #[command(flatten)]
    pub common: Common,
    #[arg(long, default_value_t = 1000)]
    pub episodes: usize,
    /// Do not turn the gripper to the block's yaw.
    #[arg(long)]
    pub no_yaw: bool,
    /// Also render the first three episodes (same seeds) to this `.gif`, `.mp4` or new
    /// PNG directory, the overlay naming the expert's phase.
    #[arg(long)]
    pub render: Option<PathBuf>,
}

/// Runs `trainer expert`.
///
/// # Errors
/// A simulator error, or a file that cannot be written.
pub fn run(args: &ExpertArgs) -> Result<()> {
    let common = &args.common;
    let report = evaluate_expert(
        common.task,
        common.object,
        args.episodes,
        common.seed,
        super::threads(common.threads),
        !args.no_yaw,
    )?;
    let label = format!(
        "expert on {}/{} (yaw alignment {})",
        report.task,
        report.object,
        if report.yaw_alignment { "on" } else { "off" }
    );
    super::eval::print_report(&label, &report, common.out.as_deref())?;
    if let Some(out) = &args.render {
        let n = sim_harness::render::EVAL_RENDER_EPISODES.min(args.episodes.max(1));
        render_expert(
            (common.task, common.object),
            common.seed,
            !args.no_yaw,
            n,
            out,
        )?;
    }
    Ok(())
}
