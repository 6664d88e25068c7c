//! Evaluation through the deployable path: the model is encoded to a blob and run by
//! policy-core, so what is measured is what ships.

use policy_core::Policy;
use policy_core::arch::Head;
use serde::Serialize;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::rollout::{self, EpisodeResult, PolicyController};
use sim_harness::{Scene, Task};

use crate::error::{Result, TrainError};
use crate::expert::Expert;
use crate::stats::wilson95;
use sim_harness::seeds::eval_episode_seed;

/// How the evaluated policy chooses which head acts.
#[derive(Clone, Copy, Debug)]
pub enum Sequencing {
    /// The learnt arbiter (deployed models).
    Arbiter,
    /// One head for the whole episode (end-to-end models).
    Head(Head),
    /// The expert's phase logic picks the head (behaviours before the choreographer).
    Expert(Expert),
}

impl Sequencing {
    /// Runs `f` with this sequencing as sim-harness's (the expert's phase logic becomes a
    /// selector on the true state).
    pub fn in_rollout<R>(self, f: impl FnOnce(rollout::Sequencing<'_>) -> R) -> R {
        let expert_phase = move |input: &[f32; 28]| match self {
            Sequencing::Expert(expert) => expert.phase(input).head(),
            _ => Head::Approach,
        };
        f(match self {
            Sequencing::Arbiter => rollout::Sequencing::Arbiter,
            Sequencing::Head(head) => rollout::Sequencing::Head(head),
            Sequencing::Expert(_) => rollout::Sequencing::Selector(&expert_phase),
        })
    }
}

/// Success rate and its Wilson interval over an evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub episodes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub sim_faults: usize,
    /// Simulator seconds, summed over threads (a timing, not reported).
    #[serde(skip)]
    pub env_time_s: f64,
}

impl EvalReport {
    /// The successful episodes.
    pub fn successes(&self) -> usize {
        (self.success_rate * self.episodes as f64).round() as usize
    }

    /// The success rate, interval, faults and simulator time of `results`.
    pub fn from_results(results: &[EpisodeResult]) -> EvalReport {
        let n = results.len();
        let ok = results.iter().filter(|r| r.success).count();
        EvalReport {
            episodes: n,
            success_rate: if n == 0 { 0.0 } else { ok as f64 / n as f64 },
            ci95: wilson95(ok, n),
            sim_faults: results.iter().filter(|r| r.sim_fault).count(),
            env_time_s: results.iter().map(|r| r.env_time_s).sum(),
        }
    }
}

/// One deterministic evaluation: which episodes, on how many threads, sequenced how.
#[derive(Clone)]
pub struct Evaluation<'a> {
    pub scene: &'a Scene,
    pub task: Task,
    pub sequencing: Sequencing,
    /// The run's seed; episode `i` uses evaluation seed `offset + i` of it.
    pub seed: u64,
    pub episodes: usize,
    pub offset: usize,
    pub threads: usize,
    /// What the policy sees and how the world behaves (`Profile::ideal()`: the simulator
    /// as it is).
    pub profile: Profile,
    /// What happens on top of the profile (`Perturbation::None` for the task itself).
    pub perturbation: Perturbation,
}

impl Evaluation<'_> {
    /// Runs `blob` on the evaluation's episodes and returns every result.
    ///
    /// # Errors
    /// [`TrainError::Blob`] when policy-core refuses the blob, or a simulator error.
    pub fn results(&self, blob: &[u8]) -> Result<Vec<EpisodeResult>> {
        self.results_until(blob, None)
    }

    /// [`Evaluation::results`], given up once more than `max_failures` episodes have
    /// failed (`None`: never): the episodes up to and including the one that exceeded it
    /// ([`rollout::run_episodes_until_failures`]).
    ///
    /// # Errors
    /// As [`Evaluation::results`].
    pub fn results_until(
        &self,
        blob: &[u8],
        max_failures: Option<usize>,
    ) -> Result<Vec<EpisodeResult>> {
        let policy = Policy::from_blob(blob).map_err(|e| TrainError::Blob {
            what: "the evaluated policy".into(),
            problem: e.to_string(),
        })?;
        let seeds: Vec<u64> = (0..self.episodes)
            .map(|i| eval_episode_seed(self.seed, self.offset + i))
            .collect();
        let conditions = self.conditions();
        self.sequencing.in_rollout(|sequencing| {
            Ok(rollout::run_episodes_until_failures(
                self.scene,
                self.task,
                &seeds,
                self.threads,
                || PolicyController::new(policy, sequencing),
                &conditions,
                max_failures,
            )?)
        })
    }

    /// The conditions every episode of the evaluation runs under.
    pub fn conditions(&self) -> rollout::Conditions {
        rollout::Conditions::new(self.profile.clone(), self.perturbation, self.scene.object())
    }

    /// Runs `blob` on the evaluation's episodes and summarises them.
    ///
    /// # Errors
    /// As [`Evaluation::results`].
    pub fn report(&self, blob: &[u8]) -> Result<EvalReport> {
        Ok(EvalReport::from_results(&self.results(blob)?))
    }
}
