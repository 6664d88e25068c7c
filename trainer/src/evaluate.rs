//! Evaluation through the deployable path: the model is encoded to a blob and run by
//! policy-core, so what is measured is what ships.

use policy_core::arch::Head;
use policy_core::{Policy, PolicyState};
use serde::Serialize;
use sim_harness::rollout::{self, Controller, EpisodeResult};
use sim_harness::{Scene, Task};

use crate::expert::Expert;
use crate::stats::{episode_seed, wilson95};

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

/// A [`Controller`] over a policy-core blob.
pub struct BlobController<'a> {
    policy: Policy<'a>,
    state: PolicyState,
    sequencing: Sequencing,
    /// Steps whose output was refused by policy-core (the safe action was sent instead).
    pub refused_steps: usize,
}

impl<'a> BlobController<'a> {
    pub fn new(policy: Policy<'a>, sequencing: Sequencing) -> Self {
        BlobController {
            policy,
            state: PolicyState::new(),
            sequencing,
            refused_steps: 0,
        }
    }
}

impl Controller for BlobController<'_> {
    fn reset(&mut self) {
        self.state.reset();
    }

    fn act(&mut self, input: &[f32; 28]) -> [f32; 5] {
        let out = match self.sequencing {
            Sequencing::Arbiter => self.policy.step(&mut self.state, input).map(|o| o.action),
            Sequencing::Head(head) => self.policy.head_action(head, input, None).map(|o| o.action),
            Sequencing::Expert(expert) => self
                .policy
                .head_action(expert.phase(input).head(), input, None)
                .map(|o| o.action),
        };
        out.unwrap_or_else(|_| {
            self.refused_steps += 1;
            self.state.safe_action()
        })
    }
}

/// Seed of evaluation episode `i`: odd indices of the run's sequence, so never a training
/// episode's seed (training uses the even ones).
pub fn eval_seed(seed: u64, i: usize) -> u64 {
    episode_seed(seed, 2 * i as u64 + 1)
}

/// Success rate and its Wilson interval over an evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub episodes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub sim_faults: usize,
    /// Simulator seconds, summed over threads.
    pub env_time_s: f64,
}

impl EvalReport {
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

/// Runs `blob` deterministically on `episodes` evaluation seeds and returns every result.
#[allow(clippy::too_many_arguments)]
pub fn run_blob(
    scene: &Scene,
    task: Task,
    blob: &[u8],
    sequencing: Sequencing,
    seed: u64,
    episodes: usize,
    offset: usize,
    threads: usize,
) -> Result<Vec<EpisodeResult>, String> {
    let policy =
        Policy::from_blob(blob).map_err(|e| format!("the policy blob is invalid: {e:?}"))?;
    let seeds: Vec<u64> = (0..episodes).map(|i| eval_seed(seed, offset + i)).collect();
    rollout::run_episodes(scene, task, &seeds, threads, || {
        BlobController::new(policy, sequencing)
    })
    .map_err(|e| e.to_string())
}

/// Evaluates `blob` deterministically on `episodes` evaluation seeds, starting at `offset`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_blob(
    scene: &Scene,
    task: Task,
    blob: &[u8],
    sequencing: Sequencing,
    seed: u64,
    episodes: usize,
    offset: usize,
    threads: usize,
) -> Result<EvalReport, String> {
    let results = run_blob(
        scene, task, blob, sequencing, seed, episodes, offset, threads,
    )?;
    Ok(EvalReport::from_results(&results))
}
