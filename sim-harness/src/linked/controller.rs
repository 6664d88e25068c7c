//! [`LinkedController`]: the faults a link cannot inject itself (observation noise, added
//! latency) and the harness's safe action, around any [`PolicyLink`].

use std::collections::VecDeque;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::{Faults, Trace};
use crate::layout::{ACTION_GRIPPER, OBS_LEN, POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::link::{LinkError, Outcome, PolicyLink};
use crate::rollout::Controller;
use crate::seeds::Stream;

/// A [`Controller`] over a link: noise before it, added latency after it, the safe action
/// whenever it gives none, and a [`Trace`].
pub struct LinkedController<'l> {
    link: Box<dyn PolicyLink + 'l>,
    faults: Faults,
    /// Observation noise, when `faults.noise_sigma` is positive.
    noise: Option<Normal<f64>>,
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
            noise: (faults.noise_sigma > 0.0)
                .then(|| Normal::new(0.0, faults.noise_sigma).ok())
                .flatten(),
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
        if let Some(noise) = &self.noise {
            for x in noisy.iter_mut().take(OBS_LEN) {
                *x += noise.sample(&mut self.rng) as f32;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{LinkStats, Reply};

    /// Records what it is sent and answers with a fixed action.
    struct Recorder<'a> {
        inputs: &'a mut Vec<[f32; POLICY_INPUT_LEN]>,
        stats: LinkStats,
    }

    impl PolicyLink for Recorder<'_> {
        fn begin_episode(&mut self, _fault_seed: u64) -> Result<(), LinkError> {
            Ok(())
        }
        fn step(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> Reply {
            self.inputs.push(*input);
            Reply {
                action: Some([0.1; POLICY_ACTION_LEN]),
                behaviour: None,
                outcome: Outcome::Ok,
            }
        }
        fn stats(&self) -> &LinkStats {
            &self.stats
        }
    }

    /// What the link saw over `steps` steps of an episode with `faults` and `seed`.
    fn seen(faults: Faults, seed: u64, steps: usize) -> Vec<[f32; POLICY_INPUT_LEN]> {
        let mut inputs = Vec::new();
        let rec = Recorder {
            inputs: &mut inputs,
            stats: LinkStats::default(),
        };
        let mut ctl = LinkedController::new(Box::new(rec), faults);
        ctl.set_fault_seed(seed);
        ctl.reset();
        for _ in 0..steps {
            ctl.act(&[0.5; POLICY_INPUT_LEN]);
        }
        drop(ctl);
        inputs
    }

    #[test]
    fn noise_has_its_sigma_on_the_observation_only_and_follows_the_seed() {
        let faults = Faults {
            noise_sigma: 0.02,
            ..Faults::default()
        };
        let inputs = seen(faults, 9, 2000);
        let d: Vec<f64> = inputs
            .iter()
            .flat_map(|x| x[..OBS_LEN].iter().map(|&v| f64::from(v) - 0.5))
            .collect();
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(mean.abs() < 0.001, "mean {mean}");
        assert!((sd - 0.02).abs() < 0.0005, "sd {sd}");
        assert!(
            inputs.iter().all(|x| x[OBS_LEN..] == [0.5; 3]),
            "goal changed"
        );
        assert_eq!(seen(faults, 9, 20), inputs[..20]);
        assert_ne!(seen(faults, 10, 20), inputs[..20]);
        let clean = seen(Faults::default(), 9, 20);
        assert!(clean.iter().all(|x| *x == [0.5; POLICY_INPUT_LEN]));
    }
}
