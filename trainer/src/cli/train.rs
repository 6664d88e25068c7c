//! `trainer all`, `trainer behaviours` and `trainer choreographer`: a run from one typed
//! configuration ([`crate::config`]), the file's and the flags' layers over the defaults.

use std::path::{Path, PathBuf};

use serde_json::Value;
use sim_harness::{Object, Task};

use crate::a3c::Reward;
use crate::bc::Strategy;
use crate::config::{Layer, resolve};
use crate::error::{Result, TrainError};
use crate::run::{RunConfig, Summary, run_all};

/// Options of a training run. Everything else is configuration: a TOML file
/// (`--config`, e.g. `recipes/robust.toml`) or `--set KEY=VALUE`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// A TOML configuration: a recipe under `recipes/`, or a run's own `config.toml` to
    /// train it again. The options below and `--set` override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Set one configuration key (repeatable): `--set a3c.gamma=0.9`. The keys, their
    /// meaning and defaults: docs/configuration.md.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The run's seed [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// `rotated` or `gym-v4` [default: rotated].
    #[arg(long)]
    pub task: Option<Task>,
    /// `cube` or `bar` [default: cube].
    #[arg(long)]
    pub object: Option<Object>,
    /// Behaviour-cloning strategy [default: separate-freeze].
    #[arg(long, value_enum)]
    pub strategy: Option<Strategy>,
    /// The choreographer's reward; each has its own defaults [default: dense].
    #[arg(long, value_enum)]
    pub reward: Option<Reward>,
    /// Conditions of every training episode and evaluation: ideal, realistic or harsh,
    /// `+estimator` to put the estimator in front [default: ideal].
    #[arg(long, value_name = "PROFILE")]
    pub train_profile: Option<String>,
    /// Episode budget of each behaviour-cloning stage [default: 400].
    #[arg(long)]
    pub stage_budget: Option<usize>,
    /// Episode budget of the pipeline stage (0: none) [default: 400].
    #[arg(long)]
    pub pipeline_budget: Option<usize>,
    /// Episode budget of the choreographer [default: 1500 dense, 2800 sparse].
    #[arg(long)]
    pub choreographer_budget: Option<usize>,
    /// Episodes of the final evaluation of each blob [default: 1000].
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Worker threads [default: all cores; results do not depend on it].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run directory [default: runs/<object>-<reward>-seed<seed>; `runs/latest` points at
    /// the last run that succeeded].
    // The help text's brackets and placeholders are clap's, not links or HTML.
    #[allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]
    #[arg(long = "run-dir")]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in the run directory from its last checkpoint.
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Replace a run directory that already holds a run.
    #[arg(long)]
    pub force: bool,
}

/// Which stages a command runs.
#[derive(Clone, Debug)]
pub enum Stages {
    /// Behaviours, then the choreographer (`trainer all`).
    All,
    /// Behaviour cloning only (`trainer behaviours`).
    Behaviours,
    /// The choreographer on an earlier run's behaviours (`trainer choreographer --from`).
    ChoreographerFrom(PathBuf),
}

impl TrainArgs {
    /// The command line's layer: every option given, as the key it sets.
    ///
    /// # Errors
    /// A `--set` that is not KEY=VALUE.
    pub fn layer(&self) -> Result<Layer> {
        let mut layer = Layer::new("the command line");
        let options: [(&str, Option<Value>); 10] = [
            ("seed", self.seed.map(Value::from)),
            ("task", self.task.as_ref().map(json)),
            ("object", self.object.as_ref().map(json)),
            ("strategy", self.strategy.as_ref().map(json)),
            ("reward", self.reward.as_ref().map(json)),
            ("train_profile", self.train_profile.clone().map(Value::from)),
            ("bc.stage_budget", self.stage_budget.map(Value::from)),
            ("bc.pipeline_budget", self.pipeline_budget.map(Value::from)),
            ("a3c.budget", self.choreographer_budget.map(Value::from)),
            ("final_eval_episodes", self.eval_episodes.map(Value::from)),
        ];
        for (key, value) in options {
            if let Some(value) = value {
                layer.set(key, value);
            }
        }
        for assignment in &self.set {
            layer.set_assignment(assignment)?;
        }
        Ok(layer)
    }

    /// The run these options configure: the file's layer, then the command line's, over
    /// the defaults; the stages and the run directory as the command says.
    ///
    /// # Errors
    /// An unreadable or invalid configuration, naming the key.
    pub fn run_config(&self, stages: &Stages) -> Result<RunConfig> {
        let mut layers = Vec::new();
        if let Some(path) = &self.config {
            layers.push(Layer::from_file(path)?);
        }
        layers.push(self.layer()?);
        let mut config = resolve(&layers)?;
        config.threads = super::threads(self.threads);
        (config.choreographer, config.behaviours_from) = match stages {
            Stages::All => (true, None),
            Stages::Behaviours => (false, None),
            Stages::ChoreographerFrom(dir) => (true, Some(dir.clone())),
        };
        config.out = self
            .run_dir
            .clone()
            .unwrap_or_else(|| default_run_dir(&config));
        config.resume = self.resume;
        Ok(config)
    }
}

/// `runs/<object>-<reward>-seed<seed>`.
pub fn default_run_dir(config: &RunConfig) -> PathBuf {
    let reward = match config.reward {
        Reward::Dense => "dense",
        Reward::Sparse => "sparse",
    };
    PathBuf::from("runs").join(format!(
        "{}-{reward}-seed{}",
        config.object.name(),
        config.seed
    ))
}

/// Refuses to train over a run directory that already holds a run, unless resuming it
/// or told to replace it.
///
/// # Errors
/// [`TrainError::Usage`] naming the directory and the two ways on.
pub fn refuse_to_overwrite(dir: &Path, resume: bool, force: bool) -> Result<()> {
    let holds_a_run = [
        "config.json",
        "summary.json",
        "checkpoints/resume.safetensors",
    ]
    .iter()
    .any(|f| dir.join(f).exists());
    if holds_a_run && !resume && !force {
        return Err(TrainError::Usage(format!(
            "{} already holds a run: pass --resume to continue it, --force to replace it, \
             or --run-dir for a new one",
            dir.display()
        )));
    }
    Ok(())
}

/// Runs the command's stages and prints the summary.
///
/// # Errors
/// A configuration error, an occupied run directory, or the run's own error (a stage
/// that missed its target among them).
pub fn run(args: &TrainArgs, stages: &Stages) -> Result<Summary> {
    let config = args.run_config(stages)?;
    refuse_to_overwrite(&config.out, args.resume, args.force)?;
    let summary = run_all(&config)?;
    let json = serde_json::to_string_pretty(&summary).map_err(TrainError::json("summary.json"))?;
    println!("{json}");
    Ok(summary)
}

/// A value as the configuration's JSON has it (the enums by their serde names).
fn json<T: serde::Serialize>(value: &T) -> Value {
    serde_json::to_value(value).unwrap_or(Value::Null)
}
