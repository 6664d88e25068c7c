//! policy-core called directly, behind the [`PolicyLink`] interface (no frames, no faults).

use firmware::frame::Status;
use policy_core::Policy;

use super::{LinkError, LinkStats, Outcome, PolicyLink, Reply};
use crate::layout::POLICY_INPUT_LEN;
use crate::rollout::{Controller as _, PolicyController, Sequencing};

/// policy-core called directly, through the one adapter
/// ([`PolicyController`]).
pub struct InprocLink<'a> {
    controller: PolicyController<'a>,
    stats: LinkStats,
}

impl<'a> InprocLink<'a> {
    pub fn new(policy: Policy<'a>) -> Self {
        InprocLink {
            controller: PolicyController::new(policy, Sequencing::Arbiter),
            stats: LinkStats::default(),
        }
    }
}

impl PolicyLink for InprocLink<'_> {
    fn begin_episode(&mut self, _fault_seed: u64) -> Result<(), LinkError> {
        self.controller.reset();
        Ok(())
    }

    fn step(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> Reply {
        self.stats.steps += 1;
        let step = self.controller.step(input);
        if step.refused {
            self.stats.firmware_safe += 1;
            return Reply {
                action: Some(step.action),
                behaviour: None,
                outcome: Outcome::FirmwareSafe(Status::Refused),
            };
        }
        self.stats.ok += 1;
        Reply {
            action: Some(step.action),
            behaviour: step.behaviour.and_then(|b| u8::try_from(b.index()).ok()),
            outcome: Outcome::Ok,
        }
    }

    fn stats(&self) -> &LinkStats {
        &self.stats
    }
}
