//! The conditions of a control loop, as named profiles: what the policy sees (sensor noise,
//! calibration bias, latency) and what the world does (object mass and table friction drawn
//! per episode). One home for training, evaluation, parity and fault sweeps, so "realistic"
//! means the same thing everywhere.
//!
//! The simulator's true state stays available to whoever needs it (the expert labels from
//! it); [`Sensor`] turns it into what a camera-and-encoder pipeline would report.
//!
//! Noise sizes are physical, per quantity: positions in metres, angles in radians. The
//! velocity entries of a noisy profile are what a real estimator without a filter reports:
//! finite differences of the measured positions and angles over one control step (the
//! observation's velocities are already "per control step"), so they carry the position
//! noise, not a σ of their own.

mod args;
mod knock;
mod sensor;
#[cfg(test)]
mod tests;

pub use args::{ConditionArgs, ConditionArgsError};
pub use knock::{
    KNOCK_EPISODE_STEPS, KNOCK_LATEST_AFTER_LIFT, KnockPlan, Knocker, LIFT_HEIGHT_M, Perturbation,
    UnknownPerturbation,
};
pub use sensor::Sensor;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::seeds::Stream;

/// Sensor noise of a profile (standard deviations; 0 = exact).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorNoise {
    /// Object position, drawn every step, metres.
    pub object_pos_m: f64,
    /// Object position bias, drawn once per episode (camera calibration), metres.
    pub object_bias_m: f64,
    /// Object yaw (about the vertical), radians. Roll and pitch of a block on a table or in
    /// a gripper are not estimated by the camera pipeline this models; they stay exact.
    pub object_yaw_rad: f64,
    /// Gripper position (arm kinematics), metres.
    pub grip_pos_m: f64,
    /// Finger joint positions, metres.
    pub finger_m: f64,
}

impl SensorNoise {
    pub const EXACT: SensorNoise = SensorNoise {
        object_pos_m: 0.0,
        object_bias_m: 0.0,
        object_yaw_rad: 0.0,
        grip_pos_m: 0.0,
        finger_m: 0.0,
    };

    /// Every σ multiplied by `k`.
    pub fn scaled(self, k: f64) -> SensorNoise {
        SensorNoise {
            object_pos_m: self.object_pos_m * k,
            object_bias_m: self.object_bias_m * k,
            object_yaw_rad: self.object_yaw_rad * k,
            grip_pos_m: self.grip_pos_m * k,
            finger_m: self.finger_m * k,
        }
    }

    pub fn is_exact(&self) -> bool {
        *self == SensorNoise::EXACT
    }
}

/// Per-episode dynamics randomisation: each factor is drawn uniformly in `[1 − r, 1 + r]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsRange {
    /// Object mass (and inertia, as for a change of density).
    pub object_mass: f64,
    /// Sliding friction of the block on the table.
    pub table_friction: f64,
}

impl DynamicsRange {
    pub const NOMINAL: DynamicsRange = DynamicsRange {
        object_mass: 0.0,
        table_friction: 0.0,
    };
}

/// A named set of conditions. `ideal` is the simulator as it is; the others are what a
/// real arm with a camera sees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub name: String,
    pub sensor: SensorNoise,
    /// The policy acts on the observation this many control steps old (40 ms each).
    pub delay_steps: usize,
    pub dynamics: DynamicsRange,
    /// The controller runs [`crate::estimator::Estimator`] (configured for this sensor and
    /// delay) on what the sensor reports and acts on its estimate.
    pub estimator: bool,
}

/// The profile names `--profile` / `--train-profile` accept.
pub const PROFILE_NAMES: [&str; 3] = ["ideal", "realistic", "harsh"];

/// A profile name that is not one of [`PROFILE_NAMES`], with or without `+estimator`.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "unknown profile `{0}` (expected one of: ideal, realistic, harsh; `+estimator` after \
     the name puts the estimator in front of the controller)"
)]
pub struct UnknownProfile(pub String);

impl Profile {
    /// Today's environment: exact state, no delay, nominal dynamics.
    pub fn ideal() -> Profile {
        Profile {
            name: "ideal".into(),
            sensor: SensorNoise::EXACT,
            delay_steps: 0,
            dynamics: DynamicsRange::NOMINAL,
            estimator: false,
        }
    }

    /// A calibrated camera and a 25 Hz loop: object position σ 5 mm per step plus a 3 mm
    /// per-episode bias, yaw σ 3°, gripper σ 1 mm, fingers σ 0.5 mm, one step (40 ms) of
    /// latency, object mass and table friction within ±30 %.
    pub fn realistic() -> Profile {
        Profile {
            name: "realistic".into(),
            sensor: SensorNoise {
                object_pos_m: 0.005,
                object_bias_m: 0.003,
                object_yaw_rad: 3f64.to_radians(),
                grip_pos_m: 0.001,
                finger_m: 0.0005,
            },
            delay_steps: 1,
            dynamics: DynamicsRange {
                object_mass: 0.3,
                table_friction: 0.3,
            },
            estimator: false,
        }
    }

    /// Twice `realistic`'s noise, two steps of latency, ±50 % dynamics.
    pub fn harsh() -> Profile {
        Profile {
            name: "harsh".into(),
            sensor: Profile::realistic().sensor.scaled(2.0),
            delay_steps: 2,
            dynamics: DynamicsRange {
                object_mass: 0.5,
                table_friction: 0.5,
            },
            estimator: false,
        }
    }

    /// The profile called `name`; `<name>+estimator` is that profile
    /// [`Profile::with_estimator`].
    ///
    /// # Errors
    /// [`UnknownProfile`] for any other name.
    pub fn named(name: &str) -> Result<Profile, UnknownProfile> {
        if let Some(base) = name.strip_suffix("+estimator") {
            return Profile::named(base)
                .map(|p| p.with_estimator())
                .map_err(|_| UnknownProfile(name.to_string()));
        }
        match name {
            "ideal" => Ok(Profile::ideal()),
            "realistic" => Ok(Profile::realistic()),
            "harsh" => Ok(Profile::harsh()),
            other => Err(UnknownProfile(other.to_string())),
        }
    }

    /// This profile with its sensor noise replaced by `k` times `realistic`'s (`k` = 0: the
    /// exact state); delay and dynamics unchanged. Noise sweeps are expressed this way, so
    /// every noise level is a physical one. Named `<name>+noise<k>x` unless unchanged.
    pub fn with_noise_scale(&self, k: f64) -> Profile {
        let sensor = Profile::realistic().sensor.scaled(k);
        Profile {
            name: if sensor == self.sensor {
                self.name.clone()
            } else {
                format!("{}+noise{k}x", self.name)
            },
            sensor,
            ..self.clone()
        }
    }

    /// This profile with `steps` control steps of latency; named `<name>+delay<steps>`
    /// unless unchanged.
    pub fn with_delay(&self, steps: usize) -> Profile {
        Profile {
            name: if steps == self.delay_steps {
                self.name.clone()
            } else {
                format!("{}+delay{steps}", self.name)
            },
            delay_steps: steps,
            ..self.clone()
        }
    }

    /// This profile's world (dynamics) seen through an exact, immediate sensor: what a
    /// privileged observer (the expert on the true state) acts on. Named `<name>/true-state`.
    pub fn true_state(&self) -> Profile {
        Profile {
            name: format!("{}/true-state", self.name),
            sensor: SensorNoise::EXACT,
            delay_steps: 0,
            estimator: false,
            ..self.clone()
        }
    }

    /// This profile with the estimator in front of the controller; named
    /// `<name>+estimator` unless it already had one.
    pub fn with_estimator(&self) -> Profile {
        Profile {
            name: match self.estimator {
                true => self.name.clone(),
                false => format!("{}+estimator", self.name),
            },
            estimator: true,
            ..self.clone()
        }
    }

    /// The ideal conditions behind this profile's controller: the simulator as it is, with
    /// the estimator in front when this profile has one (what a controller built for this
    /// profile meets on an exact, immediate sensor).
    pub fn ideal_counterpart(&self) -> Profile {
        match self.estimator {
            true => Profile::ideal().with_estimator(),
            false => Profile::ideal(),
        }
    }

    /// Whether two profiles describe the same conditions (names aside).
    pub fn same_conditions(&self, other: &Profile) -> bool {
        self.sensor == other.sensor
            && self.delay_steps == other.delay_steps
            && self.dynamics == other.dynamics
            && self.estimator == other.estimator
    }

    /// True when the policy sees the true state at once and the dynamics are nominal.
    pub fn is_ideal(&self) -> bool {
        self.sensor.is_exact() && self.delay_steps == 0 && self.dynamics == DynamicsRange::NOMINAL
    }

    /// The dynamics of the episode seeded `episode_seed`.
    pub fn draw_dynamics(&self, episode_seed: u64) -> Dynamics {
        let mut rng = ChaCha8Rng::seed_from_u64(Stream::Dynamics.of(episode_seed));
        let mut factor = |r: f64| {
            if r > 0.0 {
                rng.random_range(1.0 - r..=1.0 + r)
            } else {
                1.0
            }
        };
        Dynamics {
            object_mass: factor(self.dynamics.object_mass),
            table_friction: factor(self.dynamics.table_friction),
        }
    }
}

impl Default for Profile {
    /// [`Profile::ideal`].
    fn default() -> Profile {
        Profile::ideal()
    }
}

/// The dynamics factors of one episode (1.0 = the model as loaded).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Dynamics {
    pub object_mass: f64,
    pub table_friction: f64,
}

impl Dynamics {
    pub const NOMINAL: Dynamics = Dynamics {
        object_mass: 1.0,
        table_friction: 1.0,
    };
}
