//! `sim-harness`: command-line front end of the simulator.

use std::path::PathBuf;
use std::process::ExitCode;

use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use sim_harness::faults::{self, FaultKind};
use sim_harness::link::{ControllerSpec, LinkOptions};
use sim_harness::linked::{Faults, RunConfig, read_blob};
use sim_harness::parity::{self, ParityConfig, Thresholds};
use sim_harness::scenario::{self, Scenario};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{FetchEnv, Object, RewardKind, RunError, Scene, Task};

#[derive(Parser)]
#[command(
    name = "sim-harness",
    about = "MuJoCo Fetch pick-and-place simulator tools"
)]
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
    /// Closed-loop parity of a candidate blob against an f32 reference blob on the same
    /// seeds; writes parity.json and exits with status 2 when a threshold is missed.
    Parity(ParityArgs),
    /// Sweep fault levels (sensor noise, dropped frames, corrupted bytes, latency) on top of
    /// a condition profile; writes faults.csv, faults.json and faults.svg under --out.
    Faults(FaultsArgs),
    /// Render episodes of a policy headlessly to F.gif, F.mp4 (needs ffmpeg) or a directory
    /// of PNG frames: one frame per control step, with step, behaviour and success.
    #[cfg(feature = "render")]
    Render(sim_harness::render::cli::RenderArgs),
    /// Success of a blob, in-process, under condition profiles (sensor noise, latency,
    /// dynamics) and perturbations; writes conditions.json.
    Conditions(ConditionsArgs),
}

#[derive(Args)]
struct ConditionsArgs {
    #[arg(long)]
    blob: PathBuf,
    /// Profiles to run, comma-separated: ideal, realistic, harsh.
    #[arg(long, value_delimiter = ',', default_value = "ideal,realistic,harsh")]
    profile: Vec<String>,
    /// none | knock (after the lift, the block is knocked to a random spot on the table;
    /// episodes then last 100 steps).
    #[arg(long, default_value = "none")]
    perturb: String,
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    /// Seed of the episodes: the same as `trainer eval --seed` (the run's evaluation
    /// episodes).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "rotated")]
    task: String,
    #[arg(long, default_value = "cube")]
    object: String,
    /// Worker threads [default: every core; results do not depend on it].
    #[arg(long)]
    threads: Option<usize>,
}

/// One profile's line of conditions.json.
#[derive(serde::Serialize)]
struct ConditionsRow {
    profile: sim_harness::conditions::Profile,
    perturbation: sim_harness::conditions::Perturbation,
    episodes: usize,
    success_rate: f64,
    ci95: [f64; 2],
    sim_faults: usize,
    /// Median and 99th percentile of the first step at which the block was at the goal,
    /// over the successful episodes (how long the task takes; sets the knock length).
    first_success_step_p50: Option<usize>,
    first_success_step_p99: Option<usize>,
}

/// The `q` quantile (nearest rank) of `steps`.
fn quantile(steps: &mut [usize], q: f64) -> Option<usize> {
    steps.sort_unstable();
    let rank = ((q * steps.len() as f64).ceil() as usize).clamp(1, steps.len().max(1));
    steps.get(rank - 1).copied()
}

#[derive(Args)]
struct ParityArgs {
    /// Candidate blob (usually policy-int8.blob).
    #[arg(long)]
    blob: PathBuf,
    /// Reference blob; must be f32 (policy-f32.blob).
    #[arg(long)]
    reference: PathBuf,
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    /// Seed of the episodes: the same as `trainer eval --seed` (the run's evaluation
    /// episodes).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
    /// Largest allowed |candidate − reference| success, percentage points.
    #[arg(long, default_value_t = 1.0)]
    max_delta_pp: f64,
    /// Smallest allowed share of open-loop steps with the same behaviour.
    #[arg(long, default_value_t = 0.995)]
    min_agreement: f64,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Args)]
struct FaultsArgs {
    #[arg(long)]
    blob: PathBuf,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Seed of the episodes: the same as `trainer eval --seed` (the run's evaluation
    /// episodes).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Sensor noise levels, as multiples of the `realistic` profile's (object position 5 mm
    /// per step + 3 mm bias, yaw 3°, gripper 1 mm, fingers 0.5 mm; velocities by finite
    /// differences) [default: 0,0.5,1,1.5,2].
    #[arg(long, value_delimiter = ',')]
    noise: Option<Vec<f64>>,
    /// Dropped-frame probabilities.
    #[arg(long, value_delimiter = ',')]
    drop: Option<Vec<f64>>,
    /// Corrupted-frame probabilities.
    #[arg(long, value_delimiter = ',')]
    corrupt: Option<Vec<f64>>,
    /// Latency levels: the observation this many control steps old (the profile's
    /// `delay_steps`) [default: 0,1,2,3,5].
    #[arg(long, value_delimiter = ',')]
    latency: Option<Vec<f64>>,
    /// Seed of the link-fault draws (dropped and corrupted frames; default: --seed). Sensor
    /// noise is seeded by the episode seed, as in every other command.
    #[arg(long)]
    fault_seed: Option<u64>,
    #[command(flatten)]
    run: RunArgs,
}

/// Options shared by closed-loop commands.
#[derive(Args)]
struct RunArgs {
    #[arg(long, default_value = "rotated")]
    task: String,
    #[arg(long, default_value = "cube")]
    object: String,
    /// inproc | loopback | exec:<command> | serial:<path> | qemu:<board>[:<image>].
    /// Default: inproc for parity, loopback for faults.
    #[arg(long)]
    controller: Option<String>,
    /// Reply deadline per control step, milliseconds (wall clock).
    #[arg(long, default_value_t = 200)]
    deadline_ms: u64,
    /// Worker threads, each with its own link (serial uses one) [default: every core;
    /// results do not depend on it].
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    conditions: sim_harness::conditions::ConditionArgs,
}

/// The options of [`RunArgs`] as typed values.
struct Parsed {
    controller: ControllerSpec,
    task: Task,
    object: Object,
    conditions: sim_harness::rollout::Conditions,
}

impl RunArgs {
    /// The controller (`default` unless given), the task, the object and the conditions of
    /// `--profile` and `--perturb`: every option, parsed before a file is read or the scene
    /// loaded.
    fn parse(&self, default: &str) -> Result<Parsed, RunError> {
        let controller = self.controller.as_deref().unwrap_or(default).parse()?;
        let task: Task = self.task.parse()?;
        let object: Object = self.object.parse()?;
        let conditions = self.conditions.conditions(object)?;
        Ok(Parsed {
            controller,
            task,
            object,
            conditions,
        })
    }

    fn link(&self) -> LinkOptions {
        LinkOptions {
            deadline: Duration::from_millis(self.deadline_ms),
            ..LinkOptions::default()
        }
    }
}

fn parity_cmd(args: ParityArgs) -> Result<ExitCode, RunError> {
    let (run, seed, out) = (&args.run, args.seed, &args.out);
    let Parsed {
        controller,
        task,
        object,
        conditions,
    } = run.parse("inproc")?;
    let (candidate, reference) = (read_blob(&args.blob)?, read_blob(&args.reference)?);
    let scene = Scene::load(object)?;
    let cfg = ParityConfig {
        candidate: &candidate,
        reference: &reference,
        scene: &scene,
        task,
        controller: &controller,
        link: run.link(),
        conditions: &conditions,
        threads: sim_harness::threads(run.threads),
        thresholds: Thresholds {
            max_delta_pp: args.max_delta_pp,
            min_agreement: args.min_agreement,
        },
    };
    let report = parity::run(&cfg, seed, &harness_episode_seeds(seed, args.episodes))?;
    let json = serde_json::to_string_pretty(&report)?;
    atomic_file::write(out, (json + "\n").as_bytes())?;
    eprintln!(
        "parity: {} episodes ({}, {}), reference {:.1} %, candidate {:.1} % ({:+.2} pp), agreement {:.4}, \
         max |action err| {:.2e}, latency p50/p99 {:?}/{:?} us; wrote {}",
        report.episodes,
        report.profile.name,
        report.perturbation.name(),
        100.0 * report.reference_success,
        100.0 * report.candidate_success,
        report.success_delta_pp,
        report.behaviour_agreement,
        report.action_abs_err.max,
        report.latency.and_then(|l| l.p50_us),
        report.latency.and_then(|l| l.p99_us),
        out.display()
    );
    for f in &report.failures {
        eprintln!("parity: FAILED: {f}");
    }
    Ok(if report.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn faults_cmd(args: FaultsArgs) -> Result<ExitCode, RunError> {
    let run = &args.run;
    let Parsed {
        controller,
        task,
        object,
        conditions,
    } = run.parse("loopback")?;
    let blob = read_blob(&args.blob)?;
    let scene = Scene::load(object)?;
    let cfg = RunConfig {
        scene: &scene,
        task,
        blob: &blob,
        controller: &controller,
        link: run.link(),
        conditions: &conditions,
        faults: Faults::default(),
        fault_seed: args.fault_seed.unwrap_or(args.seed),
        threads: sim_harness::threads(run.threads),
    };
    let levels: Vec<(FaultKind, Vec<f64>)> = [
        (FaultKind::Noise, args.noise),
        (FaultKind::Drop, args.drop),
        (FaultKind::Corrupt, args.corrupt),
        (FaultKind::Latency, args.latency),
    ]
    .into_iter()
    .map(|(k, l)| (k, l.unwrap_or_else(|| k.default_levels())))
    .collect();
    let rows = faults::sweep(
        &cfg,
        &harness_episode_seeds(args.seed, args.episodes),
        &levels,
    )?;
    faults::report::write(&args.out, &rows)?;
    eprintln!(
        "faults: {} rows; wrote faults.csv, faults.json, faults.svg to {}",
        rows.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn conditions_cmd(args: ConditionsArgs) -> Result<ExitCode, RunError> {
    use sim_harness::conditions::{ConditionArgsError, Perturbation, Profile};
    use sim_harness::rollout::{Conditions, PolicyController, Sequencing, run_episodes_in};
    let perturbation: Perturbation = args.perturb.parse().map_err(ConditionArgsError::from)?;
    let profiles = args
        .profile
        .iter()
        .map(|name| Profile::named(name).map_err(ConditionArgsError::from))
        .collect::<Result<Vec<_>, _>>()?;
    let (task, object): (Task, Object) = (args.task.parse()?, args.object.parse()?);
    let blob = read_blob(&args.blob)?;
    let policy = policy_core::Policy::from_blob(&blob).map_err(|source| RunError::Blob {
        path: args.blob.clone(),
        source,
    })?;
    let scene = Scene::load(object)?;
    let seeds = harness_episode_seeds(args.seed, args.episodes);
    let mut rows = Vec::new();
    for profile in profiles {
        let conditions = Conditions::new(profile.clone(), perturbation, object);
        let make = || PolicyController::new(policy, Sequencing::Arbiter);
        let results = run_episodes_in(
            &scene,
            task,
            &seeds,
            sim_harness::threads(args.threads),
            make,
            &conditions,
        )?;
        let ok = results.iter().filter(|r| r.success).count();
        let mut first: Vec<usize> = results
            .iter()
            .filter(|r| r.success)
            .filter_map(|r| r.first_success_step)
            .collect();
        let row = ConditionsRow {
            profile,
            perturbation,
            episodes: results.len(),
            success_rate: ok as f64 / results.len().max(1) as f64,
            ci95: sim_harness::stats::wilson95(ok, results.len()),
            sim_faults: results.iter().filter(|r| r.sim_fault).count(),
            first_success_step_p50: quantile(&mut first.clone(), 0.5),
            first_success_step_p99: quantile(&mut first, 0.99),
        };
        eprintln!(
            "conditions: {:9} {:?}: {ok}/{} = {:.1} % (95 % CI {:.1}–{:.1} %), first success \
             at step p50 {:?} / p99 {:?}",
            row.profile.name,
            perturbation,
            row.episodes,
            100.0 * row.success_rate,
            100.0 * row.ci95[0],
            100.0 * row.ci95[1],
            row.first_success_step_p50,
            row.first_success_step_p99
        );
        rows.push(row);
    }
    let json = serde_json::to_string_pretty(&rows)?;
    atomic_file::write(&args.out, (json + "\n").as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

fn run(cli: Cli) -> Result<ExitCode, RunError> {
    match cli.command {
        Command::Parity(args) => parity_cmd(args),
        Command::Faults(args) => faults_cmd(args),
        Command::Conditions(args) => conditions_cmd(args),
        #[cfg(feature = "render")]
        Command::Render(args) => Ok(sim_harness::render::cli::run(&args)),
        Command::Replay {
            task,
            object,
            scenario,
            out,
            dense,
        } => {
            let task: Task = task.parse()?;
            let object: Object = object.parse()?;
            let scenario = Scenario::load(&scenario, task)?;
            let reward = if dense {
                RewardKind::Dense
            } else {
                RewardKind::Sparse
            };
            let mut env = FetchEnv::load(task, object, reward)?;
            let lines = scenario::replay(&mut env, &scenario)?;
            scenario::write_jsonl(&out, &lines)?;
            eprintln!("wrote {} lines to {}", lines.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("sim-harness: error: {e}");
            ExitCode::FAILURE
        }
    }
}
