//! `--profile NAME` and `--perturb none|knock`: the condition flags of every harness
//! command that runs episodes (`faults`, `parity`, `render`), parsed in one place.

use super::{Perturbation, Profile, UnknownPerturbation, UnknownProfile};
use crate::rollout::Conditions;
use crate::scene::Object;

/// The condition flags, flattened into a command's options.
#[derive(clap::Args, Clone, Debug)]
pub struct ConditionArgs {
    /// Condition profile: ideal (the simulator as it is), realistic or harsh.
    #[arg(long, default_value = "ideal")]
    pub profile: String,
    /// none | knock (after the lift, the block is knocked to a random spot on the table;
    /// episodes then last 100 steps).
    #[arg(long, default_value = "none")]
    pub perturb: String,
}

impl Default for ConditionArgs {
    fn default() -> Self {
        ConditionArgs {
            profile: "ideal".into(),
            perturb: "none".into(),
        }
    }
}

/// A profile or perturbation name that is not known.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConditionArgsError {
    #[error(transparent)]
    Profile(#[from] UnknownProfile),
    #[error(transparent)]
    Perturbation(#[from] UnknownPerturbation),
}

impl ConditionArgs {
    /// The conditions these flags name, for episodes with `object`.
    ///
    /// # Errors
    /// [`ConditionArgsError`] naming the unknown profile or perturbation.
    pub fn conditions(&self, object: Object) -> Result<Conditions, ConditionArgsError> {
        let profile = Profile::named(&self.profile)?;
        let perturbation: Perturbation = self.perturb.parse()?;
        Ok(Conditions::new(profile, perturbation, object))
    }
}
