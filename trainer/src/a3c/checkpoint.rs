//! The choreographer's progress: what each round records after its episodes (see
//! `rounds`), what a resume checkpoint stores of it, and its restore.

use candle_core::Tensor;
use policy_core::arch::Part;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::expert::Input;
use crate::model::{self, Model};
use crate::optim::{AdamState, ResumableAdamW};
use crate::resume::{self, Tensors, names};

/// One logged choreographer episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChoreoLog {
    pub episode: usize,
    /// The environment slot of its round that ran it ([`crate::a3c::A3cConfig::envs`]).
    pub worker: usize,
    pub success: bool,
    pub rolling_success: f64,
    pub loss: f32,
    pub decisions: usize,
    /// Share of decisions that picked the behaviour whose precondition held.
    pub admissible_share: f64,
    /// Share of decisions whose sampled behaviour was the most likely one (see
    /// `Trajectory::greedy`; records written before it existed read as 0).
    #[serde(default)]
    pub greedy_share: f64,
}

/// The choreographer's non-tensor state at a checkpoint (see [`crate::resume`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ChoreoProgress {
    /// Choreographer episodes handed out before the checkpoint (the next episode index).
    pub episodes: usize,
    pub log: Vec<ChoreoLog>,
    pub recent: Vec<bool>,
    pub evaluations: Vec<(usize, f64)>,
    /// The evaluation of the arbiter kept in `best` (what ships without a later one).
    pub best_evidence: Option<crate::stopping::Verdict>,
    /// [`crate::a3c::A3cConfig::rank`] of the evaluation kept in `best` (checkpoints
    /// written before it existed derive it from `best_evidence`).
    #[serde(default)]
    pub best_rank: Option<f64>,
    /// Confirmations of passes spent so far (records written before they existed: 0).
    #[serde(default)]
    pub confirmations: usize,
    pub env_time_s: f64,
    /// Training episodes each environment slot of a round ran (one or more optimiser
    /// steps each).
    pub updates_per_env: Vec<usize>,
    /// The self-imitation buffer, oldest first (inputs travel as the tensor
    /// [`names::CHOREO_SUCCESS_INPUTS`]).
    pub successes: Vec<Success>,
}

/// A successful episode kept for self-imitation: what the arbiter saw and chose, and the
/// discounted return from each decision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Success {
    #[serde(skip)]
    pub inputs: Vec<Input>,
    pub choices: Vec<usize>,
    pub returns: Vec<f64>,
}

/// The choreographer's progress: the record a checkpoint stores and a copy of the best
/// evaluated arbiter.
#[derive(Clone)]
pub(super) struct State {
    pub record: ChoreoProgress,
    pub best: Option<Vec<Tensor>>,
}

impl State {
    /// A fresh run over `envs` environment slots.
    pub fn fresh(envs: usize) -> State {
        State {
            record: ChoreoProgress {
                episodes: 0,
                log: Vec::new(),
                recent: Vec::new(),
                evaluations: Vec::new(),
                best_evidence: None,
                best_rank: None,
                confirmations: 0,
                updates_per_env: vec![0; envs],
                env_time_s: 0.0,
                successes: Vec::new(),
            },
            best: None,
        }
    }

    /// The state a checkpoint stored, for a run over `envs` environment slots, and the
    /// optimiser state to restore.
    ///
    /// # Errors
    /// [`TrainError::Restore`] when a tensor the record promises is missing or misshaped,
    /// or the checkpoint was written with another number of slots.
    pub fn restore(
        envs: usize,
        progress: &ChoreoProgress,
        tensors: &Tensors,
        model: &Model,
    ) -> Result<(State, AdamState)> {
        let adam = resume::take_adam(tensors, names::CHOREO_ADAM)?;
        if progress.updates_per_env.len() != envs {
            return Err(TrainError::Restore(format!(
                "the checkpoint's choreographer ran {} environments per round, the \
                 configuration {envs}",
                progress.updates_per_env.len()
            )));
        }
        let best = match progress.best_evidence {
            Some(_) => Some(
                (0..model.part_vars(Part::Arbiter).len())
                    .map(|i| resume::tensor(tensors, &names::choreo_best(i)).cloned())
                    .collect::<Result<Vec<_>>>()?,
            ),
            None => None,
        };
        let mut record = progress.clone();
        restore_success_inputs(
            &mut record.successes,
            tensors.get(names::CHOREO_SUCCESS_INPUTS),
        )?;
        Ok((State { record, best }, adam))
    }

    /// The record and tensors of a checkpoint after `episodes` choreographer episodes.
    ///
    /// # Errors
    /// A tensor error while copying the optimiser state.
    pub fn checkpoint(
        &self,
        optimiser: &ResumableAdamW,
        first_episode: usize,
        episodes: usize,
    ) -> Result<(ChoreoProgress, Tensors)> {
        let mut tensors = Tensors::new();
        resume::put_adam(&mut tensors, names::CHOREO_ADAM, &optimiser.state()?)?;
        for (i, t) in self.best.iter().flatten().enumerate() {
            tensors.insert(names::choreo_best(i), t.clone());
        }
        if let Some(inputs) = success_inputs(&self.record.successes)? {
            tensors.insert(names::CHOREO_SUCCESS_INPUTS.to_string(), inputs);
        }
        let mut record = self.record.clone();
        record.episodes = episodes;
        record.log.retain(|l| l.episode <= first_episode + episodes);
        record.log.sort_by_key(|l| l.episode);
        Ok((record, tensors))
    }
}

/// The inputs of every stored success, one row per decision, in order (`None` if empty).
fn success_inputs(successes: &[Success]) -> candle_core::Result<Option<Tensor>> {
    let inputs: Vec<Input> = successes
        .iter()
        .flat_map(|s| s.inputs.iter().copied())
        .collect();
    if inputs.is_empty() {
        return Ok(None);
    }
    model::batch_tensor(&inputs).map(Some)
}

/// Puts back the inputs [`success_inputs`] stored: each success takes as many rows as it
/// has choices; any mismatch is an error naming the problem.
fn restore_success_inputs(successes: &mut [Success], rows: Option<&Tensor>) -> Result<()> {
    let rows = match rows {
        Some(t) => t.to_vec2::<f32>()?,
        None => Vec::new(),
    };
    let needed: usize = successes.iter().map(|s| s.choices.len()).sum();
    if rows.len() != needed {
        return Err(TrainError::Restore(format!(
            "{} self-imitation input rows for {needed} decisions",
            rows.len()
        )));
    }
    let mut rows = rows.into_iter();
    for success in successes {
        success.inputs = rows
            .by_ref()
            .take(success.choices.len())
            .map(|r| Input::try_from(r.as_slice()))
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| TrainError::Restore("self-imitation inputs of the wrong width".into()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn self_imitation_buffer_round_trips_through_its_tensor() {
        let success = |n: usize, base: f32| Success {
            inputs: (0..n)
                .map(|i| std::array::from_fn(|k| base + i as f32 + k as f32 / 100.0))
                .collect(),
            choices: vec![1; n],
            returns: vec![0.5; n],
        };
        let stored = vec![success(3, 0.0), success(2, 10.0)];
        let tensor = success_inputs(&stored).expect("tensor").expect("not empty");
        let mut restored: Vec<Success> = stored
            .iter()
            .map(|s| Success {
                inputs: Vec::new(),
                ..s.clone()
            })
            .collect();
        restore_success_inputs(&mut restored, Some(&tensor)).expect("restore");
        assert_eq!(restored, stored);
        // One row short: refused, not silently misaligned.
        let short = tensor.narrow(0, 0, 4).expect("narrow");
        assert!(restore_success_inputs(&mut restored, Some(&short)).is_err());
        assert!(success_inputs(&[]).expect("empty").is_none());
    }
}
