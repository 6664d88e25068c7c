//! [`LinkedController`]: the harness's safe action and a [`Trace`] around any
//! [`PolicyLink`]. Sensor noise and latency are not applied here: the episode runs under
//! [`crate::rollout::Conditions`], so the controller already receives what the profile's
//! sensor reports.

use super::Trace;
use crate::layout::{ACTION_GRIPPER, POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::link::{LinkError, Outcome, PolicyLink};
use crate::rollout::Controller;

/// A [`Controller`] over a link: the safe action whenever it gives none, and a [`Trace`].
pub struct LinkedController<'l> {
    link: Box<dyn PolicyLink + 'l>,
    last_applied: [f32; POLICY_ACTION_LEN],
    trace: Trace,
    fault_seed: u64,
    error: Option<LinkError>,
}

impl<'l> LinkedController<'l> {
    pub fn new(link: Box<dyn PolicyLink + 'l>) -> Self {
        LinkedController {
            link,
            last_applied: policy_core::SAFE_ACTION,
            trace: Trace::default(),
            fault_seed: 0,
            error: None,
        }
    }

    /// Sets the seed of the next episode's link-fault draws (call before each episode).
    pub fn set_fault_seed(&mut self, seed: u64) {
        self.fault_seed = seed;
    }

    /// The trace of the episode so far, leaving an empty one.
    pub fn take_trace(&mut self) -> Trace {
        std::mem::take(&mut self.trace)
    }

    /// A link failure from the last episode (reset handshake, dead peer).
    pub fn take_error(&mut self) -> Option<LinkError> {
        self.error.take()
    }

    /// The link.
    pub fn link_mut(&mut self) -> &mut dyn PolicyLink {
        &mut *self.link
    }

    fn safe(&self) -> [f32; POLICY_ACTION_LEN] {
        policy_core::safe_action(self.last_applied[ACTION_GRIPPER])
    }
}

impl Controller for LinkedController<'_> {
    fn reset(&mut self) {
        self.last_applied = policy_core::SAFE_ACTION;
        self.trace = Trace::default();
        if let Err(e) = self.link.begin_episode(self.fault_seed) {
            self.error.get_or_insert(e);
        }
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        self.trace.inputs.push(*input);
        let reply = self.link.step(input);
        if reply.outcome == Outcome::Down && self.error.is_none() {
            self.error = Some(LinkError::Down { log: String::new() });
        }
        let action = match reply.action {
            Some(a) => a,
            None => {
                self.trace.harness_safe += 1;
                self.safe()
            }
        };
        self.trace.actions.push(action);
        self.trace.behaviours.push(reply.behaviour);
        self.last_applied = action;
        action
    }
}
