//! Evaluation through the deployable path: the model is encoded to a blob and run by
//! policy-core, so what is measured is what ships.

use policy_core::Policy;
use policy_core::arch::Head;
use serde::Serialize;
use sim_harness::rollout::{self, EpisodeResult, PolicyController};
use sim_harness::{Scene, Task};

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
    let seeds: Vec<u64> = (0..episodes)
        .map(|i| eval_episode_seed(seed, offset + i))
        .collect();
    let expert_phase = |input: &[f32; 28]| match sequencing {
        Sequencing::Expert(expert) => expert.phase(input).head(),
        _ => Head::Approach,
    };
    let sequencing = match sequencing {
        Sequencing::Arbiter => rollout::Sequencing::Arbiter,
        Sequencing::Head(head) => rollout::Sequencing::Head(head),
        Sequencing::Expert(_) => rollout::Sequencing::Selector(&expert_phase),
    };
    rollout::run_episodes(scene, task, &seeds, threads, || {
        PolicyController::new(policy, sequencing)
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
