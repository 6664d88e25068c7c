//! [`LinkedController`]: the faults a link cannot inject itself (observation noise, added
//! latency) and the harness's safe action, around any [`PolicyLink`].

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Faults, Trace};
use crate::layout::{ACTION_GRIPPER, OBS_LEN, POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::link::{LinkError, Outcome, PolicyLink};
use crate::rollout::Controller;
use crate::seeds::Stream;

/// Box–Muller standard normal.
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A [`Controller`] over a link: noise before it, added latency after it, the safe action
/// whenever it gives none, and a [`Trace`].
pub struct LinkedController<'l> {
    link: Box<dyn PolicyLink + 'l>,
    faults: Faults,
    rng: ChaCha8Rng,
    queue: VecDeque<[f32; POLICY_ACTION_LEN]>,
    last_applied: [f32; POLICY_ACTION_LEN],
    trace: Trace,
    fault_seed: u64,
    error: Option<LinkError>,
}

impl<'l> LinkedController<'l> {
    pub fn new(link: Box<dyn PolicyLink + 'l>, faults: Faults) -> Self {
        LinkedController {
            link,
            faults,
            rng: ChaCha8Rng::seed_from_u64(0),
            queue: VecDeque::new(),
            last_applied: policy_core::SAFE_ACTION,
            trace: Trace::default(),
            fault_seed: 0,
            error: None,
        }
    }

    /// Sets the seed of the next episode's fault draws (call before each episode).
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
        self.rng = ChaCha8Rng::seed_from_u64(Stream::ObservationNoise.of(self.fault_seed));
        self.queue.clear();
        self.last_applied = policy_core::SAFE_ACTION;
        self.trace = Trace::default();
        if let Err(e) = self.link.begin_episode(self.fault_seed) {
            self.error.get_or_insert(e);
        }
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        self.trace.inputs.push(*input);
        let mut noisy = *input;
        if self.faults.noise_sigma > 0.0 {
            for x in noisy.iter_mut().take(OBS_LEN) {
                *x += (self.faults.noise_sigma * standard_normal(&mut self.rng)) as f32;
            }
        }
        let reply = self.link.step(&noisy);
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
        self.queue.push_back(action);
        let applied = if self.queue.len() > self.faults.latency_steps {
            self.queue.pop_front().unwrap_or_else(|| self.safe())
        } else {
            self.safe()
        };
        self.last_applied = applied;
        applied
    }
}
