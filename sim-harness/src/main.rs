//! `sim-harness`: command-line front end of the simulator.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use sim_harness::scenario::{self, Scenario};
use sim_harness::{FetchEnv, Object, RewardKind, SimError, Task};

#[derive(Parser)]
#[command(name = "sim-harness", about = "MuJoCo Fetch pick-and-place simulator tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replay a scenario's actions and write the trajectory as JSON lines.
    Replay {
        #[arg(long, default_value = "rotated")]
        task: String,
        #[arg(long, default_value = "cube")]
        object: String,
        #[arg(long)]
        scenario: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Use the dense reward (−distance) instead of the sparse one.
        #[arg(long)]
        dense: bool,
    },
}

fn run(cli: Cli) -> Result<(), SimError> {
    match cli.command {
        Command::Replay { task, object, scenario, out, dense } => {
            let task: Task = task.parse()?;
            let object: Object = object.parse()?;
            let scenario = Scenario::load(&scenario, task)?;
            let reward = if dense { RewardKind::Dense } else { RewardKind::Sparse };
            let mut env = FetchEnv::load(task, object, reward)?;
            let lines = scenario::replay(&mut env, &scenario)?;
            scenario::write_jsonl(&out, &lines)?;
            eprintln!("wrote {} lines to {}", lines.len(), out.display());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim-harness: error: {e}");
            ExitCode::FAILURE
        }
    }
}
