//! `trainer`: command-line front end of the learning pipeline.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use sim_harness::scenario::write_atomically;
use sim_harness::{Object, Task};
use trainer::expert_eval::evaluate_expert;

#[derive(Parser)]
#[command(name = "trainer", about = "subsume trainer: experts, behaviour cloning, choreographer")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args)]
struct Common {
    /// `gym-v4` or `rotated`.
    #[arg(long, default_value = "rotated")]
    task: Task,
    /// `cube` or `bar`.
    #[arg(long, default_value = "cube")]
    object: Object,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Write the JSON summary here as well as printing it.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Run the hand-engineered expert and report its success rate.
    Expert {
        #[command(flatten)]
        common: Common,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Do not turn the gripper to the block's yaw.
        #[arg(long)]
        no_yaw: bool,
    },
}

fn threads(requested: Option<usize>) -> usize {
    requested.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Expert { common, episodes, no_yaw } => {
            let report = evaluate_expert(
                common.task,
                common.object,
                episodes,
                common.seed,
                threads(common.threads),
                !no_yaw,
            )
            .map_err(|e| e.to_string())?;
            let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
            println!(
                "expert on {}/{} (yaw alignment {}): {:.1} % success over {} episodes \
                 (95 % CI {:.1}–{:.1} %), {} sim faults",
                report.task,
                report.object,
                if report.yaw_alignment { "on" } else { "off" },
                100.0 * report.success_rate,
                report.episodes,
                100.0 * report.ci95[0],
                100.0 * report.ci95[1],
                report.sim_faults
            );
            for bin in &report.by_yaw_bin {
                println!(
                    "  misalignment {:>4.1}–{:>4.1}°: {:>5.1} % of {}",
                    bin.misalignment_deg[0],
                    bin.misalignment_deg[1],
                    100.0 * bin.success_rate,
                    bin.episodes
                );
            }
            if let Some(path) = common.out {
                write_atomically(&path, format!("{json}\n").as_bytes()).map_err(|e| e.to_string())?;
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("trainer: error: {e}");
            ExitCode::FAILURE
        }
    }
}
