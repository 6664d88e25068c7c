//! `trainer`: command-line front end of the learning pipeline. Each command's options
//! and body live in `trainer::cli`; this file only dispatches.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use trainer::cli::{self, train::Stages};
use trainer::error::Result;

#[derive(Parser)]
#[command(
    name = "trainer",
    about = "subsume trainer: experts, behaviour cloning, choreographer"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Everything: behaviours, choreographer, export, final evaluation.
    All(cli::train::TrainArgs),
    /// Behaviour cloning only; exports the behaviours (sequenced by the expert's phase logic
    /// when evaluated).
    Behaviours(cli::train::TrainArgs),
    /// The choreographer on the behaviours of an earlier `trainer behaviours` run.
    Choreographer {
        #[command(flatten)]
        train: cli::train::TrainArgs,
        /// Run directory holding checkpoints/behaviours.* and summary.json.
        #[arg(long)]
        from: PathBuf,
    },
    /// Compare the five behaviour-cloning strategies of the paper's Table I on the same seeds.
    Compare(cli::compare::CompareArgs),
    /// Evaluate an exported policy blob (deterministic, evaluation seeds).
    Eval(cli::eval::EvalArgs),
    /// `trainer all` on each seed of a range (one run directory each, resumable), then
    /// sweep.csv, sweep.md and sweep.svg of what each seed shipped.
    Sweep(cli::sweep::SweepArgs),
    /// Success of blobs and the expert under the condition profiles and knocks, on the same
    /// seeds, and against sensor noise and latency; CSV, JSON, Markdown and SVG under --out.
    Robustness(trainer::robustness::cli::RobustnessArgs),
    /// Run the hand-engineered expert and report its success rate.
    Expert(cli::expert::ExpertArgs),
    /// Write docs/results.md from the committed sweep records.
    Results(cli::results::ResultsArgs),
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::All(train) => cli::train::run(&train, &Stages::All).map(drop),
        Command::Behaviours(train) => cli::train::run(&train, &Stages::Behaviours).map(drop),
        Command::Choreographer { train, from } => {
            cli::train::run(&train, &Stages::ChoreographerFrom(from)).map(drop)
        }
        Command::Compare(args) => cli::compare::run(&args),
        Command::Eval(args) => cli::eval::run(&args),
        Command::Sweep(args) => cli::sweep::run(args),
        Command::Robustness(args) => trainer::robustness::cli::robustness(args),
        Command::Expert(args) => cli::expert::run(&args),
        Command::Results(args) => cli::results::run(&args),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse().command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("trainer: error: {e}");
            ExitCode::FAILURE
        }
    }
}
