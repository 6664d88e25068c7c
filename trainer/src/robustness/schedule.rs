//! The paper's on-completion schedule at evaluation time: the learnt arbiter re-decides only
//! when the running behaviour's completion predicate ([`Expert::done`]) fires on what the
//! controller sees; in between, the running behaviour's head acts alone and the arbiter's
//! LSTM does not step (as in training with `--schedule on-completion`). Everything runs
//! through policy-core ([`PolicyController`]), so it measures the shipped blob.

use policy_core::Policy;
use policy_core::arch::{Behaviour, Head};
use sim_harness::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use sim_harness::rollout::{Controller, PolicyController, Sequencing};

use crate::expert::Expert;

/// A [`Controller`] running a deployed blob on the on-completion schedule.
pub struct OnCompletion<'a> {
    /// Runs the arbiter (and the chosen head) at decisions.
    arbiter: PolicyController<'a>,
    /// One controller per behaviour head, for the steps between decisions.
    heads: [PolicyController<'a>; 3],
    expert: Expert,
    active: Option<Behaviour>,
    /// Decisions taken in the current episode.
    pub decisions: usize,
}

impl<'a> OnCompletion<'a> {
    /// `policy` must be a deployed blob (arbiter and three behaviour heads); `expert`
    /// supplies the completion predicates.
    pub fn new(policy: Policy<'a>, expert: Expert) -> OnCompletion<'a> {
        let head = |h: Head| PolicyController::new(policy, Sequencing::Head(h));
        OnCompletion {
            arbiter: PolicyController::new(policy, Sequencing::Arbiter),
            heads: [head(Head::Approach), head(Head::Grasp), head(Head::Retract)],
            expert,
            active: None,
            decisions: 0,
        }
    }

    /// The behaviour running now (`None` before the first decision, or while the arbiter
    /// has refused every input so far).
    pub fn active(&self) -> Option<Behaviour> {
        self.active
    }
}

impl Controller for OnCompletion<'_> {
    fn reset(&mut self) {
        self.arbiter.reset();
        for h in &mut self.heads {
            h.reset();
        }
        self.active = None;
        self.decisions = 0;
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        let running = self.active.filter(|&b| !self.expert.done(b, input));
        match running {
            Some(b) => self.heads[b.index()].act(input),
            None => {
                self.decisions += 1;
                let step = self.arbiter.step(input);
                // A refused input (safe action) keeps the behaviour that was running.
                if step.behaviour.is_some() {
                    self.active = step.behaviour;
                }
                step.action
            }
        }
    }
}
