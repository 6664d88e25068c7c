//! Behaviour cloning's resume state: the record a checkpoint stores, its tensors (model,
//! datasets, the running stage's optimiser) and the restore that continues from them.

use candle_core::{Device, Tensor};
use policy_core::arch::{ACTION_DIM, Head, OBS_DIM};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{BcSetup, BcTrainer, EpisodeLog, StageResult};
use crate::error::{Result, TrainError};
use crate::expert::{Action, Input};
use crate::model::Model;
use crate::optim::{AdamState, ResumableAdamW};
use crate::resume::{self, Tensors, names};

/// Where a stage in progress stands at a checkpoint (its optimiser state travels with it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageCursor {
    pub head: String,
    /// `episodes_used` when the stage began.
    pub start: usize,
    /// Success of every stage episode so far (the rolling window is taken from it).
    pub recent: Vec<bool>,
}

/// Everything of a [`BcTrainer`] that is not a tensor, as a resume checkpoint stores it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BcProgress {
    pub episodes_used: usize,
    pub env_time_s: f64,
    pub log: Vec<EpisodeLog>,
    pub stages: Vec<StageResult>,
    pub learnt: Vec<String>,
    pub evaluations: Vec<(usize, String, f64)>,
    pub rng: ChaCha8Rng,
    /// The stage that was running, if the checkpoint was taken inside one.
    pub stage: Option<StageCursor>,
    /// The pipeline stage's verdict on the heads (see [`BcTrainer::heads_evidence`]).
    #[serde(default)]
    pub heads_evidence: Option<crate::stopping::Verdict>,
}

/// A stage to continue instead of starting: its cursor and optimiser state.
pub(super) struct PendingStage {
    pub cursor: StageCursor,
    pub adam: AdamState,
}

/// The `rows × width` values of `t`, each row as an array.
fn rows<const W: usize>(t: &Tensor, what: &str) -> Result<Vec<[f32; W]>> {
    t.to_vec2::<f32>()?
        .iter()
        .map(|r| {
            r.as_slice()
                .try_into()
                .map_err(|_| TrainError::Restore(format!("{what}: rows of the wrong width")))
        })
        .collect()
}

impl BcTrainer {
    /// The trainer's non-tensor state (with `stage` when taken inside a stage).
    pub fn progress(&self, stage: Option<&StageCursor>) -> BcProgress {
        BcProgress {
            episodes_used: self.episodes_used,
            env_time_s: self.env_time_s,
            log: self.log.clone(),
            stages: self.stages.clone(),
            learnt: self.learnt.iter().map(|h| h.name().to_string()).collect(),
            evaluations: self.evaluations.clone(),
            rng: self.rng.clone(),
            stage: stage.cloned(),
            heads_evidence: self.heads_evidence,
        }
    }

    /// The datasets as tensors ([`names::dataset_inputs`] (n, 28), [`names::dataset_labels`]
    /// (n, 5)).
    ///
    /// # Errors
    /// A tensor error.
    pub fn dataset_tensors(&self) -> Result<Tensors> {
        let mut out = Tensors::new();
        for head in Head::ALL {
            let data = &self.data.per_head[head.index()];
            if data.is_empty() {
                continue;
            }
            let inputs: Vec<f32> = data.iter().flat_map(|(x, _)| *x).collect();
            let labels: Vec<f32> = data.iter().flat_map(|(_, a)| *a).collect();
            let n = data.len();
            out.insert(
                names::dataset_inputs(head),
                Tensor::from_vec(inputs, (n, OBS_DIM), &Device::Cpu)?,
            );
            out.insert(
                names::dataset_labels(head),
                Tensor::from_vec(labels, (n, ACTION_DIM), &Device::Cpu)?,
            );
        }
        Ok(out)
    }

    /// Every tensor of a behaviour-cloning checkpoint: the model, the datasets and, inside
    /// a stage, its optimiser.
    ///
    /// # Errors
    /// A tensor error.
    pub fn checkpoint_tensors(&self, stage: Option<&ResumableAdamW>) -> Result<Tensors> {
        let mut tensors: Tensors = self.model.named_tensors()?.into_iter().collect();
        tensors.extend(self.dataset_tensors()?);
        if let Some(opt) = stage {
            resume::put_adam(&mut tensors, names::BC_ADAM, &opt.state()?)?;
        }
        Ok(tensors)
    }

    /// A trainer continuing from a resume checkpoint's record and tensors.
    ///
    /// # Errors
    /// [`TrainError::Restore`] when a tensor the record promises is missing or misshaped.
    pub fn restore(setup: BcSetup, progress: &BcProgress, tensors: &Tensors) -> Result<BcTrainer> {
        let model = Model::from_named(tensors)?;
        let mut trainer = BcTrainer::with_model(setup, model, progress.rng.clone())?;
        for head in Head::ALL {
            let (Some(inputs), Some(labels)) = (
                tensors.get(&names::dataset_inputs(head)),
                tensors.get(&names::dataset_labels(head)),
            ) else {
                continue;
            };
            let what = format!("dataset of {}", head.name());
            let inputs: Vec<Input> = rows(inputs, &what)?;
            let labels: Vec<Action> = rows(labels, &what)?;
            if inputs.len() != labels.len() {
                return Err(TrainError::Restore(format!(
                    "{what}: {} inputs but {} labels",
                    inputs.len(),
                    labels.len()
                )));
            }
            trainer.data.per_head[head.index()].extend(inputs.into_iter().zip(labels));
        }
        trainer.episodes_used = progress.episodes_used;
        trainer.env_time_s = progress.env_time_s;
        trainer.log = progress.log.clone();
        trainer.stages = progress.stages.clone();
        trainer.evaluations = progress.evaluations.clone();
        trainer.heads_evidence = progress.heads_evidence;
        trainer.learnt = progress
            .learnt
            .iter()
            .map(|name| {
                Head::from_name(name)
                    .ok_or_else(|| TrainError::Restore(format!("unknown head {name}")))
            })
            .collect::<Result<_>>()?;
        trainer.pending = match &progress.stage {
            Some(cursor) => Some(PendingStage {
                cursor: cursor.clone(),
                adam: resume::take_adam(tensors, names::BC_ADAM)?,
            }),
            None => None,
        };
        Ok(trainer)
    }
}
