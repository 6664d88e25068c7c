//! Knocks: after the lift, the block is moved out of the gripper to a random spot on the
//! table, once per episode.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::seeds::Stream;

/// Something done to the world during an episode (`--perturb`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Perturbation {
    #[default]
    None,
    /// After the block is lifted, it is knocked out of the gripper to a random spot on the
    /// table; success means it still ends at the goal.
    Knock,
}

/// A perturbation name that is not `none` or `knock`.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("unknown perturbation `{0}` (expected `none` or `knock`)")]
pub struct UnknownPerturbation(pub String);

impl Perturbation {
    /// The name `--perturb` accepts.
    pub fn name(self) -> &'static str {
        match self {
            Perturbation::None => "none",
            Perturbation::Knock => "knock",
        }
    }
}

impl std::str::FromStr for Perturbation {
    type Err = UnknownPerturbation;
    fn from_str(s: &str) -> Result<Self, UnknownPerturbation> {
        match s {
            "none" => Ok(Perturbation::None),
            "knock" => Ok(Perturbation::Knock),
            other => Err(UnknownPerturbation(other.to_string())),
        }
    }
}

/// Episode length when knocks happen: a knock comes at most [`KNOCK_LATEST_AFTER_LIFT`]
/// steps after the lift, and a trained policy reaches the goal by step 20 (median) and 32
/// (99th percentile) without knocks (`sim-harness conditions`), so 100 steps leave room for
/// the whole task again after the latest knock.
pub const KNOCK_EPISODE_STEPS: usize = 100;
/// The block counts as lifted when its centre is this far above its resting height.
pub const LIFT_HEIGHT_M: f64 = 0.03;
/// A knock comes 1 to this many control steps after the lift.
pub const KNOCK_LATEST_AFTER_LIFT: usize = 10;
/// The block lands at least this far (horizontally) from the gripper.
const KNOCK_MIN_DISTANCE_M: f64 = 0.1;

/// When and where this episode's knock moves the block.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KnockPlan {
    pub steps_after_lift: usize,
    /// Landing spot: offset from the gripper's home position (within the range where
    /// blocks start, so reachable), and yaw.
    pub offset_xy: [f64; 2],
    pub yaw: f64,
}

impl KnockPlan {
    /// The knock of the episode seeded `episode_seed`.
    pub fn draw(episode_seed: u64) -> KnockPlan {
        let mut rng = ChaCha8Rng::seed_from_u64(Stream::Knock.of(episode_seed));
        let range = crate::env::OBJ_RANGE;
        KnockPlan {
            steps_after_lift: rng.random_range(1..=KNOCK_LATEST_AFTER_LIFT),
            offset_xy: [
                rng.random_range(-range..range),
                rng.random_range(-range..range),
            ],
            yaw: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        }
    }
}

/// Tracks one episode's knock: waits for the lift, then moves the block once.
#[derive(Clone, Debug)]
pub struct Knocker {
    plan: KnockPlan,
    lifted_for: Option<usize>,
    /// The control step (1-based) at which the knock happened.
    pub knocked_at: Option<usize>,
}

impl Knocker {
    pub fn new(plan: KnockPlan) -> Knocker {
        Knocker {
            plan,
            lifted_for: None,
            knocked_at: None,
        }
    }

    /// Call after every step with the block's true position; knocks when it is time.
    /// Returns true on the step the knock happened.
    pub fn after_step(&mut self, env: &mut crate::FetchEnv, object_pos: &[f64; 3]) -> bool {
        if self.knocked_at.is_some() {
            return false;
        }
        let lifted = object_pos[2] > env.table_height() + LIFT_HEIGHT_M;
        self.lifted_for = match (self.lifted_for, lifted) {
            (Some(n), _) => Some(n + 1),
            (None, true) => Some(0),
            (None, false) => None,
        };
        if self.lifted_for != Some(self.plan.steps_after_lift) {
            return false;
        }
        let home = env.gripper_home();
        let grip = [object_pos[0], object_pos[1]];
        let mut xy = [
            home[0] + self.plan.offset_xy[0],
            home[1] + self.plan.offset_xy[1],
        ];
        // Out of the gripper's reach for this step: push the spot away if it is too close.
        let (dx, dy) = (xy[0] - grip[0], xy[1] - grip[1]);
        let d = dx.hypot(dy);
        if d < KNOCK_MIN_DISTANCE_M {
            let (ux, uy) = if d > 1e-9 {
                (dx / d, dy / d)
            } else {
                (1.0, 0.0)
            };
            xy = [
                grip[0] + ux * KNOCK_MIN_DISTANCE_M,
                grip[1] + uy * KNOCK_MIN_DISTANCE_M,
            ];
        }
        env.knock_object(xy, self.plan.yaw);
        self.knocked_at = Some(env.steps());
        true
    }
}
