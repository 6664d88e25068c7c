//! Behaviour cloning's hyperparameters and the five strategies of the paper's Table I.

use policy_core::arch::Head;
use serde::{Deserialize, Serialize};

use crate::stopping::{StoppingError, StoppingRule};

/// The five strategies of the paper's Table I.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    Sequential,
    SequentialFreeze,
    Separate,
    SeparateFreeze,
    EndToEnd,
}

impl Strategy {
    pub const ALL: [Strategy; 5] = [
        Strategy::Sequential,
        Strategy::SequentialFreeze,
        Strategy::Separate,
        Strategy::SeparateFreeze,
        Strategy::EndToEnd,
    ];

    /// The strategy's command-line and report name.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Sequential => "sequential",
            Strategy::SequentialFreeze => "sequential-freeze",
            Strategy::Separate => "separate",
            Strategy::SeparateFreeze => "separate-freeze",
            Strategy::EndToEnd => "end-to-end",
        }
    }

    /// Later stages keep the features the first stage learnt.
    pub fn freezes(self) -> bool {
        matches!(self, Strategy::SequentialFreeze | Strategy::SeparateFreeze)
    }

    /// Phases whose head is learnt are driven by it (else by the expert).
    pub fn sequential(self) -> bool {
        matches!(self, Strategy::Sequential | Strategy::SequentialFreeze)
    }

    /// The heads trained, in order.
    pub fn stages(self) -> &'static [Head] {
        match self {
            Strategy::EndToEnd => &[Head::EndToEnd],
            _ => &[Head::Approach, Head::Grasp, Head::Retract],
        }
    }
}

/// Behaviour-cloning hyperparameters, in one place.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BcConfig {
    pub learning_rate: f64,
    pub batch_size: usize,
    /// Adam steps after each episode.
    pub updates_per_episode: usize,
    /// Pure-expert episodes that fix the observation normaliser and seed the datasets
    /// (counted in the first stage's budget).
    pub warmup_episodes: usize,
    /// A stage stops when its success over the last `window` episodes reaches `threshold`.
    pub window: usize,
    pub threshold: f64,
    /// Or when it has used this many episodes.
    pub stage_budget: usize,
    /// Sample the learner's actions in training rollouts (else tanh(mean), as deployed, so
    /// a stage's success is the deployed behaviour's success).
    pub explore: bool,
    /// After the per-head stages, a pipeline stage of at most this many episodes (0:
    /// none): the learnt heads drive every phase, sequenced by the expert (what the
    /// choreographer builds on), the expert labels every visited state, and every head
    /// trains on its aggregated data with the features frozen (DAgger on the composed
    /// behaviours). The per-head stages judge each head in isolation; this stage gathers
    /// data where the heads fail one another (a grasp from where approach really stops).
    pub pipeline_budget: usize,
    /// The pipeline stage asks for evidence each time this many of its episodes in a row
    /// have succeeded (the window starts afresh after a refusal).
    pub pipeline_window: usize,
    /// The pipeline stage stops when the expert-sequenced heads' lower confidence bound,
    /// on a sequential deterministic evaluation, reaches this.
    pub heads_threshold: f64,
    /// Confidence of that lower bound (one-sided, all the evaluation's looks together).
    pub heads_confidence: f64,
    /// The most failures a passing evaluation of the heads may have
    /// ([`crate::stopping::StoppingRule::max_failures`]).
    #[serde(default = "allowed_failures_default")]
    pub heads_max_failures: usize,
}

/// Failures a passing stopping evaluation may have by default: three keep a clean
/// policy's first look short (381 episodes for 99 % at 95 %) and pass a 99.8 % policy on
/// nine evaluations in ten. Configurations written before it existed read as none, the
/// single look they were judged by.
pub(crate) fn allowed_failures_default() -> usize {
    0
}

/// The default allowance of new configurations (`allowed_failures_default`).
pub const ALLOWED_FAILURES: usize = 3;

impl BcConfig {
    /// The rule the pipeline stage stops on.
    ///
    /// # Errors
    /// [`StoppingError`] for a threshold or confidence outside (0, 1).
    pub fn heads_rule(&self) -> Result<StoppingRule, StoppingError> {
        StoppingRule::sequential(
            self.heads_threshold,
            self.heads_confidence,
            self.heads_max_failures,
        )
    }
}

impl BcConfig {
    /// The stopping rule of a stage: its success over the last `window` episodes
    /// (`window`: the most recent ones) reaches `threshold`.
    pub fn saturated(&self, window: &[bool]) -> bool {
        let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
        window.len() == self.window && rolling >= self.threshold
    }
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            learning_rate: 1e-3,
            batch_size: 256,
            updates_per_episode: 40,
            warmup_episodes: 10,
            window: 30,
            threshold: 0.97,
            stage_budget: 400,
            explore: false,
            pipeline_budget: 400,
            pipeline_window: 50,
            heads_threshold: 0.995,
            heads_confidence: 0.95,
            heads_max_failures: ALLOWED_FAILURES,
        }
    }
}
