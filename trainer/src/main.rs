//! `trainer`: command-line front end of the learning pipeline.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::{Object, Task};
use trainer::a3c::{A3cConfig, PreconditionFrom, Reward, Schedule, StopRule};
use trainer::bc::{BcConfig, Strategy};
use trainer::error::{Result, TrainError};
use trainer::expert_eval::{ExpertReport, evaluate_expert};
use trainer::run::{RunConfig, run_all};

#[derive(Parser)]
#[command(
    name = "trainer",
    about = "subsume trainer: experts, behaviour cloning, choreographer"
)]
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

#[derive(Args)]
struct Train {
    #[command(flatten)]
    common: Common,
    #[arg(long, value_enum, default_value = "separate-freeze")]
    strategy: Strategy,
    #[arg(long, value_enum, default_value = "dense")]
    reward: Reward,
    /// When the arbiter decides.
    #[arg(long, value_enum, default_value = "every-step")]
    schedule: Schedule,
    /// Episode budget of each behaviour-cloning stage.
    #[arg(long, default_value_t = BcConfig::default().stage_budget)]
    stage_budget: usize,
    /// Episode budget of the pipeline stage after the heads (the learnt heads sequenced by
    /// the expert, DAgger on all of them; stops when a deterministic evaluation's lower
    /// bound clears 99 %); 0 turns it off.
    #[arg(long, default_value_t = BcConfig::default().pipeline_budget)]
    pipeline_budget: usize,
    /// How the choreographer's periodic evaluations end training.
    #[arg(long, value_enum, default_value = "confirmed")]
    stop_rule: StopRule,
    /// The conditions of every training episode and evaluation (ideal, realistic, harsh):
    /// the learner sees the profile's noisy, late sensor output, the expert labels from
    /// the true state.
    #[arg(long, default_value = "ideal", value_parser = parse_profile)]
    train_profile: Profile,
    /// none | knock: knock the block out of the gripper in every episode of behaviour
    /// cloning's pipeline stage (which then lasts 100 steps), taught by an expert that
    /// recovers from knocks; the per-head stages and the evaluations stay unperturbed (the
    /// choreographer's episodes: `--choreographer-knocks`).
    #[arg(long, default_value = "none")]
    train_perturb: Perturbation,
    /// The share of training episodes, in every stage, run under the ideal counterpart of
    /// the train profile (the estimator kept in front when it has one), so a policy
    /// trained under noise also meets an exact sensor; evaluations stay under the profile
    /// [default: 0].
    #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
    ideal_share: f64,
    /// Discount of the choreographer [default: 0.5 for dense rewards, which are immediate;
    /// 0.99 for sparse ones, which must reach back across the episode].
    #[arg(long, value_parser = parse_share)]
    gamma: Option<f64>,
    /// Weight of the choreographer's self-imitation loss, which replays its own successful
    /// episodes; 0 turns it off [default: 0 for dense rewards, 1 for sparse ones].
    #[arg(long, value_parser = parse_non_negative)]
    self_imitation: Option<f64>,
    /// Probability that the choreographer's exploration keeps its previous choice, falling
    /// to 0 at half its budget [default: 0 for dense rewards, 0.75 for sparse ones].
    #[arg(long, value_parser = parse_share)]
    persistence: Option<f64>,
    /// Episode budget of the choreographer [default: 1500 for dense rewards, 2800 for
    /// sparse ones].
    #[arg(long)]
    choreographer_budget: Option<usize>,
    /// Training episodes of the whole run, every stage counted: the choreographer's budget
    /// is cut to what behaviour cloning left [default: none for dense rewards, 3000 for
    /// sparse ones].
    #[arg(long)]
    run_budget: Option<usize>,
    /// The share of the choreographer's training episodes in which the block is knocked out
    /// of the gripper after the lift (spread evenly; its evaluations stay unperturbed), so
    /// the arbiter learns to re-select approach after a knock [default: 0].
    #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
    choreographer_knocks: f64,
    /// With `--choreographer-knocks`, a pass of the choreographer's stopping rule counts
    /// only once the lower confidence bound of its success on knocked stopping episodes
    /// reaches this (the knock gate).
    #[arg(long, default_value_t = A3cConfig::default().knock_threshold, value_parser = parse_share)]
    knock_threshold: f64,
    /// Dense reward: judge the penalty for a behaviour whose precondition does not hold on
    /// what the arbiter senses or on the true state (the same under `ideal`).
    #[arg(long, value_enum, default_value = "sensed")]
    precondition_from: PreconditionFrom,
    /// The choreographer's learning rate falls linearly to this fraction of its start at
    /// the end of its budget; 1 keeps it constant [default: 0.1 for dense rewards, 1 for
    /// sparse ones].
    #[arg(long, value_parser = parse_share)]
    final_lr_fraction: Option<f64>,
    /// Weight of the choreographer's entropy bonus [default: 0.01 for dense rewards, 0.001
    /// for sparse ones].
    #[arg(long, value_parser = parse_non_negative)]
    entropy_coef: Option<f64>,
    /// Normalise each choreographer episode's advantages to zero mean and unit deviation
    /// [default: true for dense rewards, false for sparse ones].
    #[arg(long)]
    normalize_advantages: Option<bool>,
    /// Dense reward: the penalty for choosing a behaviour whose precondition does not hold
    /// (the immediate cost of, say, leaving a carry) [default: 0.5].
    #[arg(long, value_parser = parse_non_negative)]
    wrong_choice_penalty: Option<f64>,
    /// Periodic deterministic evaluation every this many training episodes (0: off).
    #[arg(long, default_value_t = 100)]
    eval_every: usize,
    /// Episodes of each periodic evaluation of the choreographer (the most its stopping
    /// rule looks at: with no failure, 299 support 99 % at 95 % confidence).
    #[arg(long, default_value_t = 300)]
    periodic_eval_episodes: usize,
    /// First evaluation episode of the stopping rules' evaluations; at or beyond
    /// `--eval-episodes` they are independent of the final evaluation.
    #[arg(long, default_value_t = 10_000)]
    evidence_offset: usize,
    #[arg(long, default_value_t = 1000)]
    eval_episodes: usize,
    /// Run directory [default: runs/<object>-<reward>-seed<seed>; `runs/latest` points at
    /// the last run that succeeded].
    #[arg(long = "run-dir")]
    run_dir: Option<PathBuf>,
    /// Write a resume checkpoint every this many training episodes (and after every
    /// behaviour-cloning stage); 0 turns checkpoints off.
    #[arg(long, default_value_t = 100)]
    checkpoint_every: usize,
    /// Continue the run in `--run-dir` from its last checkpoint (same options required).
    #[arg(long)]
    resume: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Everything: behaviours, choreographer, export, final evaluation.
    All(Train),
    /// Behaviour cloning only; exports the behaviours (sequenced by the expert's phase logic
    /// when evaluated).
    Behaviours(Train),
    /// The choreographer on the behaviours of an earlier `trainer behaviours` run.
    Choreographer {
        #[command(flatten)]
        train: Train,
        /// Run directory holding checkpoints/behaviours.* and summary.json.
        #[arg(long)]
        from: PathBuf,
    },
    /// Compare the five behaviour-cloning strategies of the paper's Table I on the same seeds.
    Compare {
        #[command(flatten)]
        common: Common,
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        #[arg(long, default_value_t = BcConfig::default().stage_budget)]
        stage_budget: usize,
        #[arg(long, default_value_t = 25)]
        eval_every: usize,
        #[arg(long, default_value_t = 30)]
        periodic_eval_episodes: usize,
        #[arg(long, default_value_t = 200)]
        eval_episodes: usize,
        #[arg(long = "run-dir", default_value = "runs/compare")]
        run_dir: PathBuf,
    },
    /// Evaluate an exported policy blob (deterministic, evaluation seeds).
    Eval {
        #[command(flatten)]
        common: Common,
        /// A policy blob (int8 or f32).
        #[arg(
            long,
            conflicts_with = "checkpoint",
            required_unless_present = "checkpoint"
        )]
        blob: Option<PathBuf>,
        /// A float checkpoint (`*.safetensors`, with its `*.json` meta beside it); evaluated
        /// through an f32 blob, which is exactly the checkpoint's weights.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Who picks the active head: `arbiter` (deployed blobs), `expert` (the expert's
        /// phase logic over the learnt heads), or a head name (`end_to_end`, `approach`, ...).
        #[arg(long, default_value = "auto")]
        sequencing: String,
        /// Also render a few of the evaluated episodes, failures first, to this `.gif`,
        /// `.mp4` or new PNG directory.
        #[arg(long)]
        render: Option<PathBuf>,
        /// Also write every step of a few evaluated episodes, failures first, to this JSON
        /// lines file: the arbiter's choice beside the expert's phase on the true and the
        /// sensed state, true and sensed block positions.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Episodes `--trace` writes.
        #[arg(long, default_value_t = 10)]
        trace_episodes: usize,
        /// The conditions of the evaluation (ideal, realistic, harsh).
        #[arg(long, default_value = "ideal", value_parser = parse_profile)]
        profile: Profile,
        /// none | knock: after the lift the block is knocked to a random spot on the table
        /// (episodes then last 100 steps).
        #[arg(long, default_value = "none")]
        perturb: Perturbation,
    },
    /// `trainer all` on each seed of a range (one run directory each, resumable), then
    /// sweep.csv, sweep.md and sweep.svg of what each seed shipped.
    Sweep {
        /// Seeds, both ends included: `1..10`.
        #[arg(long)]
        seeds: trainer::sweep::SeedRange,
        /// Seeds trained at once (each with every core: learning does not depend on them).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Go on in a sweep directory started with other options or at another commit.
        #[arg(long)]
        allow_mixed: bool,
        /// Train the first this many seeds that shipped once more with `--threads 1` and
        /// compare their blobs byte for byte (learning must not depend on the cores).
        #[arg(long, default_value_t = 1)]
        thread_check: usize,
        #[arg(long, default_value = "runs/sweep")]
        out: PathBuf,
        /// Episodes of each run's expert-sequenced heads evaluation.
        #[arg(long, default_value_t = 1000)]
        heads_episodes: usize,
        /// Options for every `trainer all`, after `--` (not --seed, --threads, --run-dir,
        /// --resume: the sweep sets those).
        #[arg(last = true)]
        trainer_args: Vec<String>,
    },
    /// Success of blobs and the expert under the condition profiles and knocks, on the same
    /// seeds, and against sensor noise and latency; CSV, JSON, Markdown and SVG under --out.
    Robustness(trainer::robustness::cli::RobustnessArgs),
    /// Run the hand-engineered expert and report its success rate.
    Expert {
        #[command(flatten)]
        common: Common,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Do not turn the gripper to the block's yaw.
        #[arg(long)]
        no_yaw: bool,
        /// Also render the first three episodes (same seeds) to this `.gif`, `.mp4` or new
        /// PNG directory, the overlay naming the expert's phase.
        #[arg(long)]
        render: Option<PathBuf>,
    },
}

fn threads(requested: Option<usize>) -> usize {
    requested.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The choreographer's configuration: the reward's defaults, overridden by the options
/// given.
fn choreographer_config(train: &Train) -> A3cConfig {
    let defaults = A3cConfig::for_reward(train.reward);
    A3cConfig {
        gamma: train.gamma.unwrap_or(defaults.gamma),
        budget: train.choreographer_budget.unwrap_or(defaults.budget),
        run_budget: train.run_budget.or(defaults.run_budget),
        final_lr_fraction: train
            .final_lr_fraction
            .unwrap_or(defaults.final_lr_fraction),
        self_imitation: train.self_imitation.unwrap_or(defaults.self_imitation),
        entropy_coef: train.entropy_coef.unwrap_or(defaults.entropy_coef),
        normalize_advantages: train
            .normalize_advantages
            .unwrap_or(defaults.normalize_advantages),
        wrong_choice_penalty: train
            .wrong_choice_penalty
            .unwrap_or(defaults.wrong_choice_penalty),
        schedule: train.schedule,
        persistence: train.persistence.unwrap_or(defaults.persistence),
        stop_rule: train.stop_rule,
        knock_share: train.choreographer_knocks,
        knock_threshold: train.knock_threshold,
        precondition_from: train.precondition_from,
        ..defaults
    }
}

/// `trainer all`, `trainer behaviours` (no choreographer) and `trainer choreographer`
/// (no behaviour cloning: the behaviours come `from` an earlier run).
fn train_run(train: Train, choreographer: bool, from: Option<PathBuf>) -> Result<()> {
    let threads = threads(train.common.threads);
    let bc = BcConfig {
        stage_budget: train.stage_budget,
        pipeline_budget: train.pipeline_budget,
        ..BcConfig::default()
    };
    let a3c = choreographer_config(&train);
    let config = RunConfig {
        task: train.common.task,
        object: train.common.object,
        strategy: train.strategy,
        reward: train.reward,
        seed: train.common.seed,
        threads,
        bc,
        a3c,
        train_profile: train.train_profile,
        train_perturbation: train.train_perturb,
        ideal_share: train.ideal_share,
        eval_every: train.eval_every,
        periodic_eval_episodes: train.periodic_eval_episodes,
        evidence_offset: train.evidence_offset,
        final_eval_episodes: train.eval_episodes,
        choreographer,
        behaviours_from: from,
        checkpoint_every: train.checkpoint_every,
        out: train.run_dir.clone().unwrap_or_else(|| {
            PathBuf::from("runs").join(format!(
                "{}-{}-seed{}",
                train.common.object.name(),
                format!("{:?}", train.reward).to_lowercase(),
                train.common.seed
            ))
        }),
        resume: train.resume,
        halt_after: None,
    };
    let summary = run_all(&config)?;
    let json = serde_json::to_string_pretty(&summary).map_err(TrainError::json("summary.json"))?;
    println!("{json}");
    Ok(())
}

/// Prints an evaluation (success, interval, faults, success by misalignment bin) and
/// writes it as JSON to `out` when given.
fn print_report(label: &str, report: &ExpertReport, out: Option<&std::path::Path>) -> Result<()> {
    println!(
        "{label}: {:.1} % success over {} episodes (95 % CI {:.1}–{:.1} %), {} sim faults",
        100.0 * report.outcome.success_rate,
        report.outcome.episodes,
        100.0 * report.outcome.ci95[0],
        100.0 * report.outcome.ci95[1],
        report.outcome.sim_faults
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
    if let Some(path) = out {
        trainer::run::output::write_json(path, report)?;
    }
    Ok(())
}

/// `trainer compare`: the five strategies on seeds `1..=seeds`; prints compare.md.
fn compare_run(
    common: Common,
    seeds: u64,
    stage_budget: usize,
    (eval_every, periodic_eval_episodes, eval_episodes): (usize, usize, usize),
    run_dir: PathBuf,
) -> Result<()> {
    // The paper's strategies as it describes them: no pipeline stage after the heads
    // (the product's addition; `trainer all` has it).
    let bc = BcConfig {
        stage_budget,
        pipeline_budget: 0,
        ..BcConfig::default()
    };
    let config = trainer::compare::CompareConfig {
        task: common.task,
        object: common.object,
        seeds,
        bc,
        eval_every,
        eval_episodes: periodic_eval_episodes,
        final_episodes: eval_episodes,
        threads: threads(common.threads),
    };
    let rows = trainer::compare::compare(&config, &run_dir)?;
    let md = run_dir.join("compare.md");
    let table = std::fs::read_to_string(&md).map_err(TrainError::io(&md))?;
    println!("{table}");
    eprintln!(
        "{} runs; compare.csv, compare.md and plots/compare.svg in {}",
        rows.len(),
        run_dir.display()
    );
    Ok(())
}

/// The bytes of the blob to evaluate (a checkpoint is encoded as f32) and its name.
fn blob_bytes(blob: Option<PathBuf>, checkpoint: Option<PathBuf>) -> Result<(Vec<u8>, PathBuf)> {
    match (blob, checkpoint) {
        (Some(blob), _) => Ok((std::fs::read(&blob).map_err(TrainError::io(&blob))?, blob)),
        (None, Some(weights)) => {
            let meta = weights.with_extension("json");
            let checkpoint = export::Checkpoint::load(&weights, &meta)?;
            Ok((
                export::encode(&checkpoint, export::Precision::F32)?,
                weights,
            ))
        }
        (None, None) => Err(TrainError::Usage("give --blob or --checkpoint".into())),
    }
}

/// `trainer eval`: a blob (or checkpoint) on evaluation seeds, sequenced as asked.
fn eval_run(
    common: Common,
    (blob, checkpoint): (Option<PathBuf>, Option<PathBuf>),
    episodes: usize,
    sequencing: &str,
    (render, profile, perturbation): (Option<PathBuf>, Profile, Perturbation),
    trace: Option<(PathBuf, usize)>,
) -> Result<()> {
    use policy_core::arch::{Head, ModelKind};
    if render.is_some() && (!profile.is_ideal() || perturbation != Perturbation::None) {
        return Err(TrainError::Usage(
            "--render replays ideal, unperturbed episodes only; render a profile with \
             `sim-harness render --profile`"
                .into(),
        ));
    }
    use trainer::evaluate::Sequencing;
    let (bytes, blob) = blob_bytes(blob, checkpoint)?;
    let policy = policy_core::Policy::from_blob(&bytes).map_err(|e| TrainError::Blob {
        what: blob.display().to_string(),
        problem: format!("{e:?}"),
    })?;
    let scene = sim_harness::Scene::load(common.object)?;
    let expert = trainer::expert::Expert::new(
        common.object,
        scene.initial().height_offset,
        trainer::expert::ExpertConfig::default(),
    );
    let sequencing = match sequencing {
        "auto" => match policy.kind() {
            ModelKind::Deployed => Sequencing::Arbiter,
            ModelKind::EndToEnd => Sequencing::Head(Head::EndToEnd),
            ModelKind::Behaviours => Sequencing::Expert(expert),
        },
        "arbiter" => Sequencing::Arbiter,
        "expert" => Sequencing::Expert(expert),
        name => Sequencing::Head(Head::from_name(name).ok_or_else(|| {
            TrainError::Usage(format!(
                "unknown sequencing `{name}` (auto, arbiter, expert, or a head name)"
            ))
        })?),
    };
    let evaluation = trainer::evaluate::Evaluation {
        scene: &scene,
        task: common.task,
        sequencing,
        seed: common.seed,
        episodes,
        offset: 0,
        threads: threads(common.threads),
        profile,
        perturbation,
    };
    let results = evaluation.results(&bytes)?;
    let report = trainer::expert_eval::report(common.task, common.object, true, &results);
    print_report(&blob.display().to_string(), &report, common.out.as_deref())?;
    if let Some((path, n)) = trace {
        let (failed, succeeded): (Vec<_>, Vec<_>) = results.iter().partition(|r| !r.success);
        let seeds: Vec<u64> = failed
            .iter()
            .chain(&succeeded)
            .take(n)
            .map(|r| r.seed)
            .collect();
        let steps = trainer::trace::trace(&evaluation, &bytes, &seeds, &expert)?;
        trainer::trace::write_json_lines(&path, &steps)?;
        eprintln!(
            "trace: {} steps of {} episodes ({} failed) in {}",
            steps.len(),
            seeds.len(),
            failed.len().min(n),
            path.display()
        );
    }
    if let Some(out) = render {
        render_evaluation(&scene, common.task, &bytes, sequencing, &results, &out)?;
    }
    Ok(())
}

/// `trainer eval --render`: a few of the evaluated episodes, failures first, rendered by
/// sim-harness with the same sequencing.
fn render_evaluation(
    scene: &sim_harness::Scene,
    task: sim_harness::Task,
    bytes: &[u8],
    sequencing: trainer::evaluate::Sequencing,
    results: &[sim_harness::rollout::EpisodeResult],
    out: &std::path::Path,
) -> Result<()> {
    let options = sim_harness::render::RenderOptions::default();
    let rendered = sequencing
        .in_rollout(|sequencing| {
            sim_harness::render::render_evaluation(
                scene,
                task,
                bytes,
                sequencing,
                results,
                sim_harness::render::EVAL_RENDER_EPISODES,
                out,
                &options,
            )
        })
        .map_err(|e| TrainError::Render(e.to_string()))?;
    eprintln!("{}", rendered.summary(out, &options));
    Ok(())
}

/// `trainer expert`: the hand-engineered expert's success.
fn expert_run(
    common: Common,
    episodes: usize,
    no_yaw: bool,
    render: Option<PathBuf>,
) -> Result<()> {
    let report = evaluate_expert(
        common.task,
        common.object,
        episodes,
        common.seed,
        threads(common.threads),
        !no_yaw,
    )?;
    let label = format!(
        "expert on {}/{} (yaw alignment {})",
        report.task,
        report.object,
        if report.yaw_alignment { "on" } else { "off" }
    );
    print_report(&label, &report, common.out.as_deref())?;
    if let Some(out) = render {
        let n = sim_harness::render::EVAL_RENDER_EPISODES.min(episodes.max(1));
        trainer::expert_eval::render_expert(
            (common.task, common.object),
            common.seed,
            !no_yaw,
            n,
            &out,
        )?;
    }
    Ok(())
}

/// `trainer sweep`: prints the table; fails (after writing every report) when a seed did.
fn sweep_run(config: trainer::sweep::SweepConfig) -> Result<()> {
    let rows = trainer::sweep::sweep(&config)?;
    let table_path = config.out.join("sweep.md");
    let table = std::fs::read_to_string(&table_path).map_err(TrainError::io(&table_path))?;
    println!("{table}");
    let failed = rows
        .iter()
        .filter(|r| r.status != trainer::sweep::Status::Ok)
        .count();
    eprintln!(
        "{} seeds; sweep.csv, sweep.md and sweep.svg in {}",
        rows.len(),
        config.out.display()
    );
    let differing: Vec<u64> = rows
        .iter()
        .filter(|r| r.threads_identical == Some(false))
        .map(|r| r.seed)
        .collect();
    if !differing.is_empty() {
        return Err(TrainError::ThreadDependent(differing));
    }
    if failed > 0 {
        return Err(TrainError::SeedsFailed {
            failed,
            total: rows.len(),
        });
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::All(train) => train_run(train, true, None),
        Command::Behaviours(train) => train_run(train, false, None),
        Command::Choreographer { train, from } => train_run(train, true, Some(from)),
        Command::Compare {
            common,
            seeds,
            stage_budget,
            eval_every,
            periodic_eval_episodes,
            eval_episodes,
            run_dir,
        } => compare_run(
            common,
            seeds,
            stage_budget,
            (eval_every, periodic_eval_episodes, eval_episodes),
            run_dir,
        ),
        Command::Eval {
            common,
            blob,
            checkpoint,
            episodes,
            sequencing,
            render,
            trace,
            trace_episodes,
            profile,
            perturb,
        } => eval_run(
            common,
            (blob, checkpoint),
            episodes,
            &sequencing,
            (render, profile, perturb),
            trace.map(|path| (path, trace_episodes)),
        ),
        Command::Sweep {
            seeds,
            jobs,
            out,
            heads_episodes,
            trainer_args,
            allow_mixed,
            thread_check,
        } => sweep_run(trainer::sweep::SweepConfig {
            seeds,
            jobs,
            out,
            trainer_args,
            heads_episodes,
            exe: std::env::current_exe().map_err(TrainError::io("the trainer executable"))?,
            allow_mixed,
            thread_check,
        }),
        Command::Expert {
            common,
            episodes,
            no_yaw,
            render,
        } => expert_run(common, episodes, no_yaw, render),
        Command::Robustness(args) => trainer::robustness::cli::robustness(args),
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

/// A share between 0 and 1 (`--choreographer-knocks`, `--gamma`, `--final-lr-fraction`, …).
fn parse_share(text: &str) -> std::result::Result<f64, String> {
    match text.parse::<f64>() {
        Ok(share) if (0.0..=1.0).contains(&share) => Ok(share),
        _ => Err(format!("`{text}` is not a number between 0 and 1")),
    }
}

/// A finite number of at least 0 (weights and penalties: `--entropy-coef`,
/// `--self-imitation`, `--wrong-choice-penalty`).
fn parse_non_negative(text: &str) -> std::result::Result<f64, String> {
    match text.parse::<f64>() {
        Ok(value) if value.is_finite() && value >= 0.0 => Ok(value),
        _ => Err(format!("`{text}` is not a finite number of at least 0")),
    }
}

/// A `--profile` / `--train-profile` value.
fn parse_profile(name: &str) -> std::result::Result<Profile, String> {
    Profile::named(name).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn option_parsers_refuse_values_outside_their_range_by_name() {
        assert_eq!(parse_share("0.25"), Ok(0.25));
        for bad in ["1.5", "-0.1", "NaN", "a quarter"] {
            let err = parse_share(bad).expect_err(bad);
            assert!(err.contains(bad), "{err}");
        }
        assert_eq!(parse_non_negative("1"), Ok(1.0));
        assert_eq!(parse_non_negative("0"), Ok(0.0));
        for bad in ["-0.5", "inf", "NaN", "half"] {
            let err = parse_non_negative(bad).expect_err(bad);
            assert!(err.contains(bad), "{err}");
        }
    }

    /// The options of `trainer all OPTIONS`.
    fn all(options: &[&str]) -> Train {
        let args = ["trainer", "all"].iter().chain(options);
        match Cli::try_parse_from(args)
            .expect("a valid command line")
            .command
        {
            Command::All(train) => train,
            _ => panic!("parsed as another command"),
        }
    }

    #[test]
    fn the_wrong_choice_penalty_reaches_the_choreographer_config() {
        let train = all(&["--wrong-choice-penalty", "1.5"]);
        assert_eq!(choreographer_config(&train).wrong_choice_penalty, 1.5);
        assert_eq!(
            choreographer_config(&all(&[])).wrong_choice_penalty,
            A3cConfig::default().wrong_choice_penalty
        );
        for (option, bad) in [
            ("--wrong-choice-penalty", "-1"),
            ("--entropy-coef", "-0.01"),
            ("--self-imitation", "inf"),
            ("--gamma", "1.5"),
            ("--persistence", "-0.5"),
            ("--final-lr-fraction", "2"),
        ] {
            let refused = Cli::try_parse_from(["trainer", "all", option, bad]);
            assert!(refused.is_err(), "{option} {bad} was accepted");
        }
    }
}
