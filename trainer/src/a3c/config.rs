//! The choreographer's hyperparameters and reward conditions, in one place.

use serde::{Deserialize, Serialize};

use crate::stopping::{Judged, StoppingError, StoppingRule, Verdict};

/// The paper's two reward conditions (section IV).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Reward {
    /// `success_reward` (2 by default) when the block is at the goal at the end of the
    /// episode, else 0.
    Sparse,
    /// +1 when the chosen behaviour completes, a penalty for choosing a behaviour whose
    /// precondition does not hold, plus the sparse success reward.
    Dense,
}

/// When the arbiter decides.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Every control step (the default; the deployed policy needs no phase logic).
    EveryStep,
    /// Only when the active behaviour's completion predicate fires (the paper's schedule).
    OnCompletion,
}

/// Which state the dense reward's precondition penalty judges a choice on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PreconditionFrom {
    /// The simulator's true state (a privileged training signal). Under sensor noise it
    /// can ask for what the arbiter cannot see: an approach head that has centred the
    /// gripper on the block as sensed, off by the camera's bias, is "not aligned" on the
    /// true state, so grasp is penalised there and the arbiter keeps approach for the
    /// rest of the episode.
    TrueState,
    /// What the sensors report (through the estimator, when there is one): the arbiter
    /// learns the precondition it can observe, which is the one its heads act on. The
    /// same as the true state under ideal conditions.
    Sensed,
}

/// How the choreographer's periodic deterministic evaluations end training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum StopRule {
    /// One evaluation's lower confidence bound (at `stop_confidence`) reaches `threshold`
    /// on the stopping episodes, and the pass is confirmed on fresh episodes
    /// ([`crate::stopping::StoppingRule::confirmation`]): every periodic evaluation looks
    /// at the same stopping episodes, so the one that passes first is partly luck; the
    /// confirmation is not. The confirmed weights ship, with the confirmation as their
    /// evidence. Without a stop, the evaluation with the best lower bound is shipped, and
    /// measured once more on fresh episodes for its evidence.
    Confirmed,
    /// As [`StopRule::Confirmed`] without the confirmation: the first pass on the stopping
    /// episodes stops the run (the previous default; its final evaluation can fall outside
    /// the evidence it stopped on).
    LowerBound,
    /// The last `stop_evaluations` evaluations each reach `threshold`, and the best
    /// evaluation's weights ship (the first version's rule: on 100-episode evaluations it
    /// selects luck).
    Consecutive,
}

/// A3C hyperparameters, in one place.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct A3cConfig {
    pub gamma: f64,
    pub gae_lambda: f64,
    pub learning_rate: f64,
    /// The learning rate falls linearly from `learning_rate` to this fraction of it at
    /// the end of the budget (1: constant), so late updates refine the greedy policy
    /// instead of swinging it: Adam's steps keep their size however good the policy is,
    /// and per-episode advantage normalisation gives a nearly perfect episode's residuals
    /// unit scale. Configurations written before it existed read as 1.
    #[serde(default = "constant_lr")]
    pub final_lr_fraction: f64,
    pub entropy_coef: f64,
    pub value_coef: f64,
    pub grad_clip: f64,
    /// Episode budget of the choreographer stage.
    pub budget: usize,
    /// Training episodes of the whole run, every stage counted (`None`: no such cap): the
    /// choreographer's budget is cut to what the behaviour-cloning stages left.
    #[serde(default)]
    pub run_budget: Option<usize>,
    /// Stop when the last `stop_evaluations` periodic deterministic evaluations all reach
    /// `threshold` (or, when periodic evaluation is off, when the training success over the
    /// last `window` episodes does).
    pub window: usize,
    pub threshold: f64,
    pub stop_evaluations: usize,
    pub stop_rule: StopRule,
    /// Confidence of [`StopRule::Confirmed`]'s and [`StopRule::LowerBound`]'s one-sided
    /// lower bound (all confirmations of a run together err at most this often).
    pub stop_confidence: f64,
    /// The most failures a passing stopping evaluation (or confirmation) may have
    /// ([`crate::stopping::StoppingRule::max_failures`]).
    #[serde(default = "crate::bc::config::allowed_failures_default")]
    pub stop_max_failures: usize,
    pub reward: Reward,
    pub schedule: Schedule,
    /// Reward for success at the end of the episode (both conditions).
    pub success_reward: f64,
    /// Dense condition: penalty for choosing a behaviour whose precondition does not hold.
    pub wrong_choice_penalty: f64,
    /// Dense condition: the state whose precondition the penalty checks (the sensed one by
    /// default). Configurations written before it existed read as the true state, which
    /// they were trained with.
    #[serde(default = "precondition_before_the_option")]
    pub precondition_from: PreconditionFrom,
    /// Decisions per optimiser step (n-step updates, truncated backpropagation in time).
    pub segment: usize,
    /// Episodes per synchronous round: rolled out against the same weights (in
    /// parallel when the run has threads for it), then learnt from in episode order. Part
    /// of what is learnt, so it is fixed here and never follows the machine's cores
    /// (`--threads` only decides how many of a round's episodes run at once).
    /// Configurations written before it existed read as 2.
    #[serde(default = "envs_default")]
    pub envs: usize,
    /// Normalise each episode's advantages to zero mean and unit deviation. Right for the
    /// dense reward, whose rewards come throughout the episode; wrong for the sparse one,
    /// where it would turn a failed episode's uniformly bad outcome into noise of both
    /// signs and make the early choices of a successful episode look bad.
    pub normalize_advantages: bool,
    /// Exploration with persistence: in training, the arbiter keeps its previous choice
    /// with this probability and samples a new one otherwise, so early exploration tries
    /// whole stretches of a behaviour rather than a new one every step. It falls linearly
    /// to 0 at half the budget, so the second half trains the per-step policy that is
    /// deployed (which always takes the most likely behaviour). The policy gradient is
    /// taken through the mixture actually sampled (0: off).
    pub persistence: f64,
    /// Self-imitation (Oh et al., 2018): weight of the extra loss that replays the
    /// arbiter's own successful episodes, pushing it toward choices whose return beat the
    /// critic's estimate (0: off).
    pub self_imitation: f64,
    /// Successful episodes kept for self-imitation (the most recent ones).
    pub self_imitation_buffer: usize,
    /// The share of training episodes in which the block is knocked out of the gripper
    /// after the lift (drawn per episode), so the arbiter meets the states after a knock
    /// and learns to re-select approach (0: none). Configurations written before it
    /// existed read as 0.
    #[serde(default)]
    pub knock_share: f64,
    /// With knocked training episodes, a pass of the stopping rule counts only once the
    /// arbiter also recovers from knocks: on knocked stopping episodes, the lower
    /// confidence bound (at `stop_confidence`) of its success must reach this
    /// ([`A3cConfig::knock_gate`]). Configurations written before it existed read as 0.95.
    #[serde(default = "knock_gate_default")]
    pub knock_threshold: f64,
    /// Weight of the expert's guidance: a cross-entropy toward the behaviour the expert's
    /// phase logic names on each decision's state (the one `precondition_from` judges: the
    /// sensed one by default), added to the actor-critic loss on
    /// the arbiter's own episodes (DAgger's labels on the states the arbiter visits; 0:
    /// off). The heads are cloned from the same expert; without its labels the arbiter
    /// meets rare states (a block slipping out in retract) too seldom for the reward alone
    /// to teach it to re-select grasp there. Configurations written before it existed
    /// read as 0.
    #[serde(default)]
    pub expert_guidance: f64,
}

fn constant_lr() -> f64 {
    1.0
}

fn precondition_before_the_option() -> PreconditionFrom {
    PreconditionFrom::TrueState
}

fn knock_gate_default() -> f64 {
    0.95
}

fn envs_default() -> usize {
    2
}

impl Default for A3cConfig {
    fn default() -> Self {
        A3cConfig {
            gamma: 0.5,
            gae_lambda: 0.95,
            learning_rate: 3e-3,
            final_lr_fraction: 0.1,
            entropy_coef: 0.01,
            value_coef: 0.25,
            grad_clip: 1.0,
            budget: 1500,
            run_budget: None,
            window: 100,
            threshold: 0.99,
            stop_evaluations: 2,
            stop_rule: StopRule::Confirmed,
            stop_confidence: 0.95,
            stop_max_failures: crate::bc::config::ALLOWED_FAILURES,
            reward: Reward::Dense,
            schedule: Schedule::EveryStep,
            success_reward: 2.0,
            wrong_choice_penalty: 0.5,
            precondition_from: PreconditionFrom::Sensed,
            segment: 10,
            envs: envs_default(),
            normalize_advantages: true,
            persistence: 0.0,
            self_imitation: 0.0,
            self_imitation_buffer: 64,
            knock_share: 0.0,
            knock_threshold: knock_gate_default(),
            expert_guidance: 1.0,
        }
    }
}

impl A3cConfig {
    /// The persistence of choreographer episode `index`: `persistence` at the start,
    /// falling linearly to 0 at half the budget.
    pub fn persistence_at(&self, index: usize) -> f64 {
        let half = (self.budget / 2).max(1) as f64;
        self.persistence * (1.0 - index as f64 / half).max(0.0)
    }

    /// The learning rate of choreographer episode `index`'s updates (see
    /// [`A3cConfig::final_lr_fraction`]).
    pub fn learning_rate_at(&self, index: usize) -> f64 {
        let progress = (index as f64 / self.budget.max(1) as f64).min(1.0);
        self.learning_rate * (1.0 - (1.0 - self.final_lr_fraction) * progress)
    }

    /// This configuration with its budget cut to what a run that has used `used`
    /// training episodes has left of [`A3cConfig::run_budget`].
    pub fn within_run_budget(&self, used: usize) -> A3cConfig {
        let budget = self.run_budget.map_or(self.budget, |total| {
            self.budget.min(total.saturating_sub(used))
        });
        A3cConfig {
            budget,
            ..self.clone()
        }
    }

    /// The stopping rule without periodic evaluations: the (sampled) training success over
    /// the last `window` episodes (`window`: the most recent ones) reaches `threshold`.
    pub fn stops_on_training(&self, window: &[bool]) -> bool {
        let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
        window.len() == self.window && rolling >= self.threshold
    }

    /// The stopping rule with periodic evaluations, after the latest one (`latest`, judged
    /// by [`A3cConfig::stopping_rule`]; `evaluations`: (episode, success), oldest first,
    /// the latest included). [`StopRule::Confirmed`], [`StopRule::LowerBound`]: the latest's
    /// verdict (under the first, a confirmation's when one ran).
    /// [`StopRule::Consecutive`]: the deterministic policy reached `threshold` in each of
    /// the last `stop_evaluations`.
    pub fn stops_on_evaluations(&self, latest: &Verdict, evaluations: &[(usize, f64)]) -> bool {
        match self.stop_rule {
            StopRule::Confirmed | StopRule::LowerBound => latest.stops,
            StopRule::Consecutive => {
                let last = &evaluations[evaluations.len().saturating_sub(self.stop_evaluations)..];
                last.len() == self.stop_evaluations && last.iter().all(|e| e.1 >= self.threshold)
            }
        }
    }

    /// Whether `candidate` should replace `best` as the arbiter to ship: a higher lower
    /// bound ([`StopRule::Confirmed`], [`StopRule::LowerBound`]) or success rate ([`StopRule::Consecutive`]); an
    /// evaluation that stops the run always does.
    pub fn improves(&self, candidate: &Judged, best: Option<f64>) -> bool {
        candidate.verdict().stops && self.stop_rule != StopRule::Consecutive
            || best.is_none_or(|b| self.rank(candidate) > b)
    }

    /// What [`A3cConfig::improves`] compares: the lower bound ([`StopRule::Confirmed`],
    /// [`StopRule::LowerBound`]) or success rate ([`StopRule::Consecutive`]) of the
    /// verdict that counts. A pass that met the knock gate's evaluation ranks above every
    /// evaluation that did not get that far, by the gate's lower bound (1 + it), so a run
    /// that spends its budget ships the arbiter that recovered best from knocks among
    /// those that solved the task.
    pub fn rank(&self, judged: &Judged) -> f64 {
        let verdict = judged.verdict();
        match (self.stop_rule, judged.gate) {
            (StopRule::Consecutive, _) => verdict.evidence.rate(),
            (_, Some(gate)) => 1.0 + gate.evidence.lower_bound,
            (_, None) => verdict.evidence.lower_bound,
        }
    }

    /// The rule periodic evaluations are judged by (`threshold` at `stop_confidence`).
    ///
    /// # Errors
    /// [`StoppingError`] for a threshold or confidence outside (0, 1).
    pub fn stopping_rule(&self) -> Result<StoppingRule, StoppingError> {
        StoppingRule::sequential(self.threshold, self.stop_confidence, self.stop_max_failures)
    }

    /// The rule knocked stopping episodes must pass before a pass of
    /// [`A3cConfig::stopping_rule`] counts; `None` when training is not knocked (the
    /// stopping evidence alone then decides, as before).
    ///
    /// # Errors
    /// [`StoppingError`] for a threshold or confidence outside (0, 1).
    pub fn knock_gate(&self) -> Result<Option<StoppingRule>, StoppingError> {
        match self.knock_share > 0.0 {
            true => StoppingRule::sequential(
                self.knock_threshold,
                self.stop_confidence,
                self.stop_max_failures,
            )
            .map(Some),
            false => Ok(None),
        }
    }

    /// The defaults for `reward`, in one place. Dense (the `Default`): short horizon
    /// (γ = 0.5, its rewards are immediate), per-episode advantage normalisation, a
    /// learning rate falling to a tenth over the budget (it cut the worst of ten seeds'
    /// training episodes from 1,200 to 700, docs/history.md "Seed sweeps"). Sparse:
    /// γ = 0.99 (the reward must reach back across the episode), no normalisation, a lower
    /// learning rate, a smaller entropy bonus (the deployed arbiter takes the most likely
    /// behaviour, so the sampled one must not stay undecided), persistent exploration early
    /// on, self-imitation of the arbiter's own successes, and a run budget of 3,000
    /// episodes.
    pub fn for_reward(reward: Reward) -> A3cConfig {
        match reward {
            Reward::Dense => A3cConfig::default(),
            Reward::Sparse => A3cConfig {
                reward,
                gamma: 0.99,
                learning_rate: 1e-3,
                final_lr_fraction: 1.0,
                normalize_advantages: false,
                entropy_coef: 0.001,
                persistence: 0.75,
                self_imitation: 1.0,
                budget: 2800,
                run_budget: Some(3000),
                // The sparse condition learns from success alone, as the paper's does.
                expert_guidance: 0.0,
                ..A3cConfig::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_configuration_written_before_precondition_from_reads_as_the_true_state() {
        let mut written = serde_json::to_value(A3cConfig::default()).expect("serialises");
        assert_eq!(written["precondition_from"], "sensed");
        let fields = written.as_object_mut().expect("an object");
        fields.remove("precondition_from");
        let read: A3cConfig = serde_json::from_value(written).expect("reads back");
        assert_eq!(read.precondition_from, PreconditionFrom::TrueState);
    }

    #[test]
    fn the_learning_rate_falls_linearly_to_its_final_fraction() {
        let config = A3cConfig {
            learning_rate: 1e-3,
            final_lr_fraction: 0.1,
            budget: 1000,
            ..A3cConfig::default()
        };
        assert!((config.learning_rate_at(0) - 1e-3).abs() < 1e-15);
        assert!((config.learning_rate_at(500) - 5.5e-4).abs() < 1e-15);
        assert!((config.learning_rate_at(1000) - 1e-4).abs() < 1e-15);
        assert!((config.learning_rate_at(5000) - 1e-4).abs() < 1e-15);
        let constant = A3cConfig::for_reward(Reward::Sparse);
        assert_eq!(constant.final_lr_fraction, 1.0);
        assert_eq!(
            constant.learning_rate_at(0),
            constant.learning_rate_at(1400)
        );
        let dense = A3cConfig::for_reward(Reward::Dense);
        assert!(dense.learning_rate_at(dense.budget) < dense.learning_rate_at(0) / 9.0);
    }

    #[test]
    fn a_run_budget_cuts_the_choreographers_budget_to_what_is_left() {
        let sparse = A3cConfig::for_reward(Reward::Sparse);
        assert_eq!(sparse.run_budget, Some(3000));
        assert_eq!(sparse.within_run_budget(150).budget, 2800);
        assert_eq!(sparse.within_run_budget(317).budget, 2683);
        assert_eq!(sparse.within_run_budget(3500).budget, 0);
        let dense = A3cConfig::default();
        assert_eq!(dense.within_run_budget(900).budget, dense.budget);
    }

    #[test]
    fn passes_that_met_the_knock_gate_rank_by_it_above_every_other_evaluation() {
        let config = A3cConfig {
            knock_share: 1.0,
            ..A3cConfig::default()
        };
        let rule = config.stopping_rule().expect("rule");
        let gate = config
            .knock_gate()
            .expect("gate")
            .expect("a knocked run has one");
        let judge = |rule: &StoppingRule, ok, n| rule.judge(ok, n).expect("verdict");
        let failing = Judged::unconfirmed(judge(&rule, 297, 300));
        let refused = |knocked_ok| Judged {
            screen: Verdict {
                stops: false,
                ..judge(&rule, 300, 300)
            },
            confirmation: None,
            gate: Some(judge(&gate, knocked_ok, 300)),
        };
        // Without a gate the rank is the lower bound, as it always was.
        assert_eq!(config.rank(&failing), failing.screen.evidence.lower_bound);
        assert!(config.rank(&refused(250)) > config.rank(&failing));
        assert!(config.rank(&refused(280)) > config.rank(&refused(250)));
        assert!(config.improves(&refused(280), Some(config.rank(&refused(250)))));
        assert!(!config.improves(&refused(250), Some(config.rank(&refused(280)))));
        assert!(!config.improves(&failing, Some(config.rank(&refused(250)))));
    }
}
