//! `trainer sweep`: `trainer all` on each seed of a range, then its reports.

use std::path::PathBuf;

use crate::error::{Result, TrainError};
use crate::sweep::slurm::SlurmOptions;
use crate::sweep::{Row, SeedRange, Status, SweepConfig, sweep};

/// Where the seeds run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// Child processes on this machine, `--jobs` at once.
    Local,
    /// One Slurm job array, one task per seed (run the same command again to collect
    /// and to resubmit what is missing or failed).
    Slurm,
}

/// Options of `trainer sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Seeds, both ends included: `1..10`.
    #[arg(long)]
    pub seeds: SeedRange,
    /// Seeds trained at once (each with every core: learning does not depend on them).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Go on in a sweep directory started with other options or at another commit.
    #[arg(long)]
    pub allow_mixed: bool,
    /// Train the first this many seeds that shipped once more with `--threads 1` and
    /// compare their blobs byte for byte (learning must not depend on the cores).
    #[arg(long, default_value_t = 1)]
    pub thread_check: usize,
    /// The sweep directory (seed-N run directories, logs, reports).
    #[arg(long = "run-dir", default_value = "runs/sweep")]
    pub run_dir: PathBuf,
    /// Episodes of each run's expert-sequenced heads evaluation.
    #[arg(long, default_value_t = 1000)]
    pub heads_episodes: usize,
    /// Where the seeds run.
    #[arg(long, value_enum, default_value = "local")]
    pub backend: Backend,
    /// Slurm: the partition of every task [default: the cluster's].
    #[arg(long)]
    pub partition: Option<String>,
    /// Slurm: the time limit of every task (`HH:MM:SS`) [default: the partition's].
    #[arg(long)]
    pub time: Option<String>,
    /// Slurm: CPUs of every task; its `trainer all` runs that many threads.
    #[arg(long, default_value_t = 2)]
    pub cpus_per_task: usize,
    /// Slurm: memory of every task (`4G`) [default: the cluster's].
    #[arg(long)]
    pub mem: Option<String>,
    /// Slurm: further `sbatch` arguments, as one string split at spaces
    /// (`--sbatch-args "--account=lab --qos=short"`).
    #[arg(long, allow_hyphen_values = true)]
    pub sbatch_args: Option<String>,
    /// Slurm: print the batch script and submit nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Slurm: collect what finished and report every task's state; submit nothing.
    #[arg(long)]
    pub collect: bool,
    /// Options for every `trainer all`, after `--` (`--config FILE`, `--set KEY=VALUE`,
    /// …; not --seed, --threads, --run-dir, --resume or --force: the sweep sets those).
    #[arg(last = true)]
    pub trainer_args: Vec<String>,
}

/// Runs the sweep and prints its table; fails (after writing every report) when a seed
/// did, or when a thread check found blobs that depend on the thread count.
///
/// # Errors
/// A sweep error, [`TrainError::ThreadDependent`] or [`TrainError::SeedsFailed`].
pub fn run(args: SweepArgs) -> Result<()> {
    let config = SweepConfig {
        seeds: args.seeds,
        jobs: args.jobs,
        out: args.run_dir,
        trainer_args: args.trainer_args,
        heads_episodes: args.heads_episodes,
        exe: std::env::current_exe().map_err(TrainError::io("the trainer executable"))?,
        allow_mixed: args.allow_mixed,
        thread_check: args.thread_check,
    };
    let slurm_only = [
        ("--partition", args.partition.is_some()),
        ("--time", args.time.is_some()),
        ("--mem", args.mem.is_some()),
        ("--sbatch-args", args.sbatch_args.is_some()),
        ("--dry-run", args.dry_run),
        ("--collect", args.collect),
    ];
    if let Some((option, _)) = slurm_only
        .iter()
        .find(|(_, given)| *given && args.backend == Backend::Local)
    {
        return Err(TrainError::Usage(format!(
            "{option} is an option of `--backend slurm`"
        )));
    }
    if args.backend == Backend::Slurm {
        let slurm = SlurmOptions {
            partition: args.partition,
            time: args.time,
            cpus_per_task: args.cpus_per_task,
            mem: args.mem,
            sbatch_args: args
                .sbatch_args
                .map(|a| a.split_whitespace().map(str::to_owned).collect())
                .unwrap_or_default(),
            dry_run: args.dry_run,
            collect_only: args.collect,
        };
        return slurm_run(&config, &slurm);
    }
    let rows = sweep(&config)?;
    print_table(&config)?;
    let differing: Vec<u64> = rows
        .iter()
        .filter(|r| r.threads_identical == Some(false))
        .map(|r| r.seed)
        .collect();
    if !differing.is_empty() {
        return Err(TrainError::ThreadDependent(differing));
    }
    failures(&rows)
}

/// Prints sweep.md and where the reports are.
fn print_table(config: &SweepConfig) -> Result<()> {
    let table_path = config.out.join("sweep.md");
    let table = std::fs::read_to_string(&table_path).map_err(TrainError::io(&table_path))?;
    println!("{table}");
    eprintln!(
        "sweep.csv, sweep.md and sweep.svg in {}",
        config.out.display()
    );
    Ok(())
}

/// [`TrainError::SeedsFailed`] when any finished seed failed.
fn failures(rows: &[Row]) -> Result<()> {
    let failed = rows.iter().filter(|r| r.status == Status::Failed).count();
    match failed {
        0 => Ok(()),
        _ => Err(TrainError::SeedsFailed {
            failed,
            total: rows.len(),
        }),
    }
}

/// One Slurm pass: collect, report, submit what is left; fails only once every seed has
/// finished and some failed.
fn slurm_run(config: &SweepConfig, slurm: &SlurmOptions) -> Result<()> {
    let (rows, submitted) = crate::sweep::slurm::sweep(config, slurm)?;
    if slurm.dry_run {
        return Ok(());
    }
    print_table(config)?;
    let count = |s: Status| rows.iter().filter(|r| r.status == s).count();
    eprintln!(
        "slurm: {} finished ({} failed), {} running, {} pending{}",
        count(Status::Ok) + count(Status::Failed),
        count(Status::Failed),
        count(Status::Running),
        count(Status::Pending),
        match &submitted {
            Some(job) => format!("; submitted job {job} (run this command again to collect)"),
            None => String::new(),
        }
    );
    match submitted.is_some() || count(Status::Running) + count(Status::Pending) > 0 {
        true => Ok(()),
        false => failures(&rows),
    }
}
