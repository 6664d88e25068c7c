//! The pipeline stage: after each head has been cloned on its own, the learnt heads drive
//! the whole task together, sequenced by the expert's phase logic (what the choreographer
//! will build on), and every head learns from the expert's labels of the states the
//! composition visits. It stops on evidence, not on its training success: a
//! deterministic evaluation whose lower confidence bound clears the threshold
//! ([`super::BcConfig::heads_rule`]).

use policy_core::arch::{Head, Part};

use super::update::Update;
use super::{BcHooks, BcTrainer, EpisodeLog, StageResult};
use crate::error::Result;
use crate::model::Model;
use crate::optim::ResumableAdamW;
use crate::stopping::Verdict;

/// Name of the pipeline stage in logs, stage results and summaries.
pub const PIPELINE: &str = "pipeline";

/// Judges the current heads, sequenced by the expert, with the stage's stopping rule.
pub type HeadsCheck<'a> = &'a (dyn Fn(&Model) -> Result<Verdict> + Sync);

impl BcTrainer {
    /// The pipeline stage (see [`super::BcConfig::pipeline_budget`]). Without a `check`
    /// it stops on its first full window of successes. A stage whose budget runs out
    /// before the evidence clears the threshold is recorded unsaturated, with its last
    /// verdict in [`BcTrainer::heads_evidence`], and the run reports the shortfall.
    ///
    /// # Errors
    /// A tensor, simulator or hook error.
    pub(super) fn train_pipeline(
        &mut self,
        hooks: &BcHooks,
        check: Option<HeadsCheck>,
    ) -> Result<()> {
        if self.config.pipeline_budget == 0 || self.strategy == super::Strategy::EndToEnd {
            return Ok(());
        }
        let heads = self.strategy.stages();
        let params = self.adam_params();
        let mut opts = heads
            .iter()
            .map(|h| ResumableAdamW::new(self.model.part_vars(Part::Head(*h)), params.clone()))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let bar = crate::progress::stage_bar(PIPELINE, self.config.pipeline_budget);
        self.composing = true;
        let (start, mut recent, mut saturated) = (self.episodes_used, Vec::new(), false);
        while self.episodes_used - start < self.config.pipeline_budget {
            let rolling = self.pipeline_episode(heads, &mut opts, &mut recent)?;
            crate::progress::tick(&bar, rolling);
            let window = self.config.pipeline_window.max(1);
            if recent.len() < window || recent[recent.len() - window..].contains(&false) {
                continue;
            }
            let Some(check) = check else {
                saturated = true;
                break;
            };
            let verdict = check(&self.model)?;
            self.heads_evidence = Some(verdict);
            if verdict.stops {
                saturated = true;
                break;
            }
            recent.clear();
        }
        bar.abandon();
        self.composing = false;
        self.stages.push(StageResult {
            head: PIPELINE.into(),
            episodes: self.episodes_used - start,
            rolling_success: self.log.last().map_or(0.0, |l| l.rolling_success),
            saturated,
        });
        if let Some(checkpoint) = hooks.checkpoint.filter(|_| hooks.checkpoint_every > 0) {
            checkpoint(self.progress(None), self.checkpoint_tensors(None)?)?;
        }
        Ok(())
    }

    /// One composed episode and every head's gradient steps (features frozen), logged;
    /// returns the stage's rolling success over its window.
    fn pipeline_episode(
        &mut self,
        heads: &[Head],
        opts: &mut [ResumableAdamW],
        recent: &mut Vec<bool>,
    ) -> Result<f64> {
        // Retract's episode: its success is the whole task's, and every other phase is
        // driven by its learnt head because the stage composes.
        let success = self.episode(Some(Head::Retract))?;
        let mut loss = 0.0;
        for (&head, opt) in heads.iter().zip(opts.iter_mut()) {
            let update = Update {
                model: &self.model,
                config: &self.config,
                head,
                frozen: true,
            };
            let data = &self.data.per_head[head.index()];
            loss += update.run(data, &mut self.features, &mut self.rng, opt)?;
        }
        recent.push(success);
        let window = &recent[recent
            .len()
            .saturating_sub(self.config.pipeline_window.max(1))..];
        let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
        self.log.push(EpisodeLog {
            stage: PIPELINE.into(),
            episode: self.episodes_used,
            stage_success: success,
            rolling_success: rolling,
            loss,
        });
        Ok(rolling)
    }
}
