//! The run's evaluations: every model is encoded to a blob (with the run's metadata) and
//! evaluated through policy-core on evaluation seeds; the time spent is added to the
//! run's clocks.

use std::time::Instant;

use export::{Checkpoint, Meta, Precision};
use policy_core::arch::{Head, ModelKind};
use sim_harness::Scene;
use sim_harness::conditions::Perturbation;

use super::RunConfig;
use super::record::Checkpointer;
use crate::a3c::StopRule;
use crate::error::Result;
use crate::evaluate::{EvalReport, Evaluation, Sequencing};
use crate::expert::Expert;
use crate::model::{Model, OBS_CLIP};
use crate::stopping::{Judged, StoppingRule, Verdict};

/// The blob metadata of a model of `kind` trained by `config`.
pub fn meta(config: &RunConfig, kind: ModelKind) -> Meta {
    let mut meta = Meta::untrained(config.task.name(), config.object.name(), OBS_CLIP);
    meta.model_kind = Some(kind.name().to_string());
    meta.training = serde_json::to_value(config).unwrap_or(serde_json::Value::Null);
    meta.seeds = serde_json::json!({ "run": config.seed });
    meta
}

/// What the run evaluates with.
pub struct Evaluator<'a> {
    pub config: &'a RunConfig,
    pub scene: &'a Scene,
    pub expert: Expert,
    pub clock: &'a Checkpointer<'a>,
}

impl Evaluator<'_> {
    /// `model` as a checkpoint of `kind` and its blob at `precision`.
    ///
    /// # Errors
    /// A tensor or export error.
    pub fn blob(
        &self,
        model: &Model,
        kind: ModelKind,
        precision: Precision,
    ) -> Result<(Checkpoint, Vec<u8>)> {
        let checkpoint = model.checkpoint(kind, meta(self.config, kind))?;
        let blob = export::encode(&checkpoint, precision)?;
        Ok((checkpoint, blob))
    }

    /// Evaluates `blob` on the first `episodes` evaluation seeds, timed.
    ///
    /// # Errors
    /// An invalid blob or a simulator error.
    pub fn run(&self, blob: &[u8], sequencing: Sequencing, episodes: usize) -> Result<EvalReport> {
        self.run_at(blob, sequencing, (episodes, 0), None, Perturbation::None)
    }

    /// [`Evaluator::run`] with every episode knocked after the lift.
    ///
    /// # Errors
    /// As [`Evaluator::run`].
    pub fn run_knocked(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        episodes: usize,
    ) -> Result<EvalReport> {
        self.run_at(blob, sequencing, (episodes, 0), None, Perturbation::Knock)
    }

    /// Evaluates `blob` on `episodes` evaluation seeds from the `offset`-th, timed, given
    /// up once more than `max_failures` have failed (`None`: never).
    fn run_at(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        (episodes, offset): (usize, usize),
        max_failures: Option<usize>,
        perturbation: Perturbation,
    ) -> Result<EvalReport> {
        let t = Instant::now();
        let evaluation = Evaluation {
            scene: self.scene,
            task: self.config.task,
            sequencing,
            seed: self.config.seed,
            episodes,
            offset,
            threads: self.config.threads,
            profile: self.config.train_profile.clone(),
            perturbation,
        };
        let report = EvalReport::from_results(&evaluation.results_until(blob, max_failures)?);
        self.clock
            .add_eval_time(t.elapsed().as_secs_f64(), report.env_time_s);
        Ok(report)
    }

    /// A stopping rule's evidence on `blob`: a sequential evaluation of deterministic
    /// episodes from evaluation episode [`RunConfig::evidence_offset`] on (independent of
    /// the final evaluation's), ended at the first of the rule's looks that passes or at
    /// the failure that shows none can (`Evaluator::sequential`).
    ///
    /// # Errors
    /// As [`Evaluator::run`], or a rule whose threshold no evaluation supports.
    pub fn evidence(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        rule: &StoppingRule,
    ) -> Result<Verdict> {
        let offset = self.config.evidence_offset;
        self.sequential(blob, sequencing, rule, offset, Perturbation::None)
    }

    /// `rule`'s sequential evaluation of `blob` on episodes from the `offset`-th: each
    /// look's episodes run as one block (in parallel), given up once the failures exceed
    /// the rule's allowance, and the evaluation ends at the first look with no more
    /// failures than it allows. Which episodes ran depends on the results alone, never on
    /// the thread count.
    ///
    /// # Errors
    /// As [`Evaluator::evidence`].
    fn sequential(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        rule: &StoppingRule,
        offset: usize,
        perturbation: Perturbation,
    ) -> Result<Verdict> {
        let (mut episodes, mut successes) = (0, 0);
        for (allowed, look) in rule.looks()?.into_iter().enumerate() {
            let left = rule.max_failures - (episodes - successes);
            let block = (look - episodes, offset + episodes);
            let report = self.run_at(blob, sequencing, block, Some(left), perturbation)?;
            let gave_up = report.episodes < block.0;
            episodes += report.episodes;
            successes += report.successes();
            if gave_up || episodes - successes <= allowed {
                break;
            }
        }
        Ok(rule.judge(successes, episodes)?)
    }

    /// [`Evaluator::evidence`] on knocked stopping episodes (the same episodes, each
    /// knocked after the lift), judged sequentially by the choreographer's knock gate.
    ///
    /// # Errors
    /// As [`Evaluator::evidence`].
    fn knocked_evidence(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        gate: &StoppingRule,
    ) -> Result<Verdict> {
        let offset = self.config.evidence_offset;
        let verdict = self.sequential(blob, sequencing, gate, offset, Perturbation::Knock)?;
        eprintln!(
            "choreographer: knock gate {}/{} (lower bound {:.2} %, needs {:.1} %): {}",
            verdict.evidence.successes,
            verdict.evidence.episodes,
            100.0 * verdict.evidence.lower_bound,
            100.0 * self.config.a3c.knock_threshold,
            if verdict.stops { "passed" } else { "not yet" }
        );
        Ok(verdict)
    }

    /// The periodic success of `model` as a behaviour-cloning stage leaves it.
    ///
    /// # Errors
    /// As [`Evaluator::run`].
    pub fn behaviours(&self, model: &Model, head: Head) -> Result<f64> {
        let (kind, sequencing) = match head {
            Head::EndToEnd => (ModelKind::EndToEnd, Sequencing::Head(Head::EndToEnd)),
            _ => (ModelKind::Behaviours, Sequencing::Expert(self.expert)),
        };
        let (_, blob) = self.blob(model, kind, Precision::F32)?;
        let episodes = self.config.periodic_eval_episodes;
        Ok(self.run(&blob, sequencing, episodes)?.success_rate)
    }

    /// Confirmation `k` of a pass of `rule` by `blob` ([`StoppingRule::confirmation`]):
    /// fresh evaluation episodes, in consecutive blocks after the stopping episodes (the
    /// most `rule`'s screen can take), so no two confirmations and no periodic evaluation
    /// share one. With `give_up` it is sequential (`Evaluator::sequential`); without, it
    /// runs its whole block, as a measurement.
    ///
    /// # Errors
    /// As [`Evaluator::evidence`].
    pub fn confirmation(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        rule: &StoppingRule,
        k: usize,
        give_up: bool,
    ) -> Result<Verdict> {
        let first = self.config.evidence_offset + rule.block_episodes()?;
        let (offset, episodes) = rule.confirmation_episodes(first, k)?;
        let confirm = rule.confirmation(k)?;
        if give_up {
            return self.sequential(blob, sequencing, &confirm, offset, Perturbation::None);
        }
        let report = self.run_at(
            blob,
            sequencing,
            (episodes, offset),
            None,
            Perturbation::None,
        )?;
        Ok(confirm.judge(report.successes(), report.episodes)?)
    }

    /// `rule`'s evidence on the stopping episodes ([`Evaluator::evidence`]) and, when it
    /// passes, confirmation `k` of the pass.
    ///
    /// # Errors
    /// As [`Evaluator::evidence`].
    pub fn confirmed_evidence(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        rule: &StoppingRule,
        k: usize,
    ) -> Result<Judged> {
        let (screen, gate) =
            self.gated(blob, sequencing, self.evidence(blob, sequencing, rule)?)?;
        let confirmation = match screen.stops {
            true => Some(self.confirmation(blob, sequencing, rule, k, true)?),
            false => None,
        };
        Ok(Judged {
            screen,
            confirmation,
            gate,
        })
    }

    /// `screen` as the choreographer's stopping rule counts it: a pass of a run that trains
    /// on knocks stands only when `blob` also passes the knock gate
    /// ([`crate::a3c::A3cConfig::knock_gate`]) on knocked stopping episodes; otherwise it is
    /// kept as evidence that does not stop. The gate runs only on passes, so a run without
    /// knocks, or a policy still failing the task, costs nothing more. Returns the screen as
    /// it counts and the gate's verdict when it ran.
    ///
    /// # Errors
    /// As [`Evaluator::evidence`].
    fn gated(
        &self,
        blob: &[u8],
        sequencing: Sequencing,
        screen: Verdict,
    ) -> Result<(Verdict, Option<Verdict>)> {
        match self.config.a3c.knock_gate()? {
            Some(gate) => screen.gated_by(|| self.knocked_evidence(blob, sequencing, &gate)),
            None => Ok((screen, None)),
        }
    }

    /// The periodic evaluation of `model` with its arbiter deciding, judged by the
    /// choreographer's stopping rule (`confirmations`: how many the run has spent).
    /// Under [`StopRule::Confirmed`] and [`StopRule::LowerBound`] it may end early
    /// ([`Evaluator::evidence`]); under [`StopRule::Consecutive`] it runs in full.
    ///
    /// # Errors
    /// As [`Evaluator::evidence`].
    pub fn deployed(&self, model: &Model, confirmations: usize) -> Result<Judged> {
        let (_, blob) = self.blob(model, ModelKind::Deployed, Precision::F32)?;
        let rule = self.config.a3c.stopping_rule()?;
        let arbiter = Sequencing::Arbiter;
        match self.config.a3c.stop_rule {
            StopRule::Confirmed => self.confirmed_evidence(&blob, arbiter, &rule, confirmations),
            StopRule::LowerBound => {
                let (screen, gate) =
                    self.gated(&blob, arbiter, self.evidence(&blob, arbiter, &rule)?)?;
                Ok(Judged {
                    gate,
                    ..Judged::unconfirmed(screen)
                })
            }
            StopRule::Consecutive => {
                let episodes = self.config.periodic_eval_episodes;
                let offset = self.config.evidence_offset;
                let report =
                    self.run_at(&blob, arbiter, (episodes, offset), None, Perturbation::None)?;
                Ok(Judged::unconfirmed(
                    rule.judge(report.successes(), report.episodes)?,
                ))
            }
        }
    }
}
