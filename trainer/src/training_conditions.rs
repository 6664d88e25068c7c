//! The conditions of each training episode: the run's profile, or for a share of the
//! episodes its ideal counterpart, and a knock for a share of them. Training on both
//! keeps a policy trained under noise good on an exact sensor, where it is also used.

use sim_harness::Object;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::rollout::Conditions;
use sim_harness::seeds::Stream;

/// Both sets of conditions a run trains under, and which one each episode gets.
pub struct TrainingConditions {
    profile: Conditions,
    ideal: Conditions,
    ideal_share: f64,
}

impl TrainingConditions {
    /// Episodes under `profile`, except a share `ideal_share` (0 to 1) of them under
    /// [`Profile::ideal_counterpart`].
    pub fn new(profile: &Profile, ideal_share: f64, object: Object) -> TrainingConditions {
        TrainingConditions {
            profile: Conditions::new(profile.clone(), Perturbation::None, object),
            ideal: Conditions::new(profile.ideal_counterpart(), Perturbation::None, object),
            ideal_share,
        }
    }

    /// The conditions of the training episode seeded `seed`, knocked with probability
    /// `knock_share` (independent draws per episode, [`Stream::picks`]).
    pub fn episode(&mut self, seed: u64, knock_share: f64) -> &mut Conditions {
        let conditions = match Stream::TrainingIdeal.picks(seed, self.ideal_share) {
            true => &mut self.ideal,
            false => &mut self.profile,
        };
        conditions.perturbation = match Stream::TrainingKnock.picks(seed, knock_share) {
            true => Perturbation::Knock,
            false => Perturbation::None,
        };
        conditions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_harness::seeds::train_episode_seed;

    #[test]
    fn a_share_of_episodes_gets_the_ideal_profile_and_a_share_is_knocked() {
        let realistic = Profile::named("realistic+estimator").expect("a profile");
        let mut training = TrainingConditions::new(&realistic, 0.25, Object::Cube);
        let (mut ideal, mut knocked) = (0, 0);
        let n = 4000;
        for i in 0..n {
            let conditions = training.episode(train_episode_seed(3, i), 0.5);
            ideal += usize::from(conditions.profile.is_ideal());
            knocked += usize::from(conditions.perturbation == Perturbation::Knock);
            assert!(
                conditions.profile.estimator,
                "both keep the controller's estimator"
            );
        }
        // Four standard deviations of a share over 4,000 draws is under 0.032.
        assert!((ideal as f64 / n as f64 - 0.25).abs() < 0.032, "{ideal}");
        assert!((knocked as f64 / n as f64 - 0.5).abs() < 0.032, "{knocked}");
        let mut none = TrainingConditions::new(&realistic, 0.0, Object::Cube);
        for i in 0..200 {
            let conditions = none.episode(train_episode_seed(3, i), 0.0);
            assert!(!conditions.profile.is_ideal());
            assert_eq!(conditions.perturbation, Perturbation::None);
        }
        let mut all = TrainingConditions::new(&realistic, 1.0, Object::Cube);
        assert!(
            all.episode(train_episode_seed(3, 0), 1.0)
                .profile
                .is_ideal()
        );
    }
}
