//! Hand-engineered reactive behaviours: approach, grasp and retract.
//!
//! Each behaviour is a pure function of the 28-float policy input (observation ++ goal) to
//! the five-component policy action, with a completion predicate; that purity is what lets
//! the expert label any state a learner visits (DAgger). [`Expert::phase`] picks the
//! behaviour from the observation alone, so the composed controller is reactive too.

use policy_core::arch::Behaviour;
use sim_harness::Object;
use sim_harness::conditions::Perturbation;
use sim_harness::env::MAX_YAW_STEP;
use sim_harness::layout::{self, POLICY_ACTION_LEN, POLICY_INPUT_LEN};

/// Policy input, as f32 (what every network and the expert see).
pub type Input = [f32; POLICY_INPUT_LEN];
/// Policy action: dx, dy, dz, dyaw, gripper.
pub type Action = [f32; POLICY_ACTION_LEN];

/// Tunables of the expert. Distances in metres, angles in radians.
#[derive(Clone, Copy, Debug)]
pub struct ExpertConfig {
    /// Height above the block's centre that approach aims for.
    pub hover: f32,
    /// Horizontal alignment needed before descending.
    pub align_xy: f32,
    /// Yaw alignment needed before descending.
    pub align_yaw: f32,
    /// Gripper height above the block's centre below which the fingers close.
    pub close_height: f32,
    /// Finger opening (sum of both finger joints) at which the block is held.
    pub held_width: f32,
    /// Block height above its resting height at which grasp is complete.
    pub lift: f32,
    /// Proportional gain from position error (m) to action units (5 cm per unit).
    pub gain: f32,
    /// Whether to turn the gripper to the block's yaw (`--no-yaw` switches it off).
    pub align_yaw_enabled: bool,
    /// Extra height approach keeps while the block is still far horizontally, so open
    /// fingers do not sweep through it (0: the approach the nominal sweeps were taught).
    pub transit_clearance: f32,
}

impl ExpertConfig {
    /// The teacher of runs whose training episodes suffer `perturbation`. After a knock the
    /// gripper sets off for the block at carrying height, where the open fingers sweep
    /// through a cube 4 cm below and push it (off the table, or turning with the gripper
    /// until the yaw command saturates): a 3 cm transit clearance takes the expert on the
    /// true state from 93.5 % to 100 % under `realistic` with knocks. Unperturbed runs keep
    /// the approach their sweeps were measured with.
    pub fn teaching(perturbation: Perturbation) -> ExpertConfig {
        ExpertConfig {
            transit_clearance: match perturbation {
                Perturbation::None => 0.0,
                Perturbation::Knock => KNOCK_TRANSIT_CLEARANCE_M,
            },
            ..ExpertConfig::default()
        }
    }
}

/// See [`ExpertConfig::teaching`].
pub const KNOCK_TRANSIT_CLEARANCE_M: f32 = 0.03;

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            hover: 0.04,
            align_xy: 0.012,
            align_yaw: 0.08,
            close_height: 0.008,
            held_width: 0.058,
            lift: 0.03,
            gain: 12.0,
            align_yaw_enabled: true,
            transit_clearance: 0.0,
        }
    }
}

/// The composed expert for one object (the yaw symmetry depends on it).
#[derive(Clone, Copy, Debug)]
pub struct Expert {
    pub config: ExpertConfig,
    /// Height of the block's centre when it rests on the table.
    pub rest_height: f32,
    /// The block's yaw symmetry period.
    pub yaw_period: f32,
}

/// Named views of the policy input.
struct View<'a>(&'a Input);

impl View<'_> {
    fn v3(&self, r: std::ops::Range<usize>) -> [f32; 3] {
        [self.0[r.start], self.0[r.start + 1], self.0[r.start + 2]]
    }
    fn rel(&self) -> [f32; 3] {
        self.v3(layout::OBJECT_REL_POS)
    }
    fn object(&self) -> [f32; 3] {
        self.v3(layout::OBJECT_POS)
    }
    fn goal(&self) -> [f32; 3] {
        self.v3(layout::DESIRED_GOAL)
    }
    fn width(&self) -> f32 {
        self.0[layout::GRIPPER_STATE.start] + self.0[layout::GRIPPER_STATE.start + 1]
    }
    fn rel_yaw(&self) -> f32 {
        self.0[layout::OBJECT_YAW]
    }
}

fn norm2(v: [f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

impl Expert {
    pub fn new(object: Object, rest_height: f64, config: ExpertConfig) -> Expert {
        Expert {
            config,
            rest_height: rest_height as f32,
            yaw_period: object.yaw_period() as f32,
        }
    }

    /// The yaw the gripper must turn by to face the block, reduced by the block's symmetry.
    fn yaw_error(&self, view: &View) -> f32 {
        if !self.config.align_yaw_enabled {
            return 0.0;
        }
        let p = self.yaw_period;
        let e = view.rel_yaw().rem_euclid(p);
        if e > p / 2.0 { e - p } else { e }
    }

    /// The block is between closed fingers.
    pub fn holding(&self, input: &Input) -> bool {
        let v = View(input);
        let rel = v.rel();
        norm2(rel) < 0.02 && rel[2].abs() < 0.03 && v.width() < self.config.held_width
    }

    /// The block is held and lifted clear of the table.
    ///
    /// Also true while a held block is lowered onto a goal on the table (within 3 cm of it
    /// horizontally): otherwise placing it would hand control back to grasp, which lifts.
    pub fn lifted(&self, input: &Input) -> bool {
        let v = View(input);
        let (o, g) = (v.object(), v.goal());
        let over_goal = ((o[0] - g[0]).powi(2) + (o[1] - g[1]).powi(2)).sqrt() < 0.03;
        self.holding(input) && (o[2] > self.rest_height + self.config.lift || over_goal)
    }

    /// The gripper is above the block, aligned in xy and yaw, and low enough to descend.
    pub fn aligned_above(&self, input: &Input) -> bool {
        let v = View(input);
        let rel = v.rel();
        norm2(rel) < self.config.align_xy
            && self.yaw_error(&v).abs() < self.config.align_yaw
            && -rel[2] < self.config.hover + 0.02
    }

    /// Which behaviour should be active in this state.
    pub fn phase(&self, input: &Input) -> Behaviour {
        if self.lifted(input) {
            Behaviour::Retract
        } else if self.holding(input) || self.aligned_above(input) {
            Behaviour::Grasp
        } else {
            Behaviour::Approach
        }
    }

    /// Completion predicate of `behaviour` (the paper's schedule switches on these).
    pub fn done(&self, behaviour: Behaviour, input: &Input) -> bool {
        match behaviour {
            Behaviour::Approach => self.aligned_above(input),
            Behaviour::Grasp => self.lifted(input),
            Behaviour::Retract => {
                let v = View(input);
                let (o, g) = (v.object(), v.goal());
                let d =
                    ((o[0] - g[0]).powi(2) + (o[1] - g[1]).powi(2) + (o[2] - g[2]).powi(2)).sqrt();
                d < sim_harness::env::DISTANCE_THRESHOLD as f32
            }
        }
    }

    /// Precondition of `behaviour`: it is the behaviour this state calls for. Exactly one
    /// behaviour's precondition holds in every state (the one [`Expert::phase`] returns).
    pub fn precondition(&self, behaviour: Behaviour, input: &Input) -> bool {
        self.phase(input) == behaviour
    }

    /// The composed controller's action.
    pub fn act(&self, input: &Input) -> Action {
        self.behaviour_action(self.phase(input), input)
    }

    /// The action `behaviour` takes in this state (used to label learner-visited states).
    pub fn behaviour_action(&self, behaviour: Behaviour, input: &Input) -> Action {
        let v = View(input);
        let rel = v.rel();
        let c = &self.config;
        let yaw = (self.yaw_error(&v) / MAX_YAW_STEP as f32).clamp(-1.0, 1.0);
        let (target_delta, gripper) = match behaviour {
            Behaviour::Approach => {
                // Full clearance from 4 cm away, none within 1 cm (where the descent begins).
                let far = ((norm2(rel) - 0.01) / 0.03).clamp(0.0, 1.0);
                let height = c.hover + c.transit_clearance * far;
                ([rel[0], rel[1], rel[2] + height], 1.0)
            }
            Behaviour::Grasp => {
                if self.holding(input) {
                    let up = self.rest_height + c.lift + 0.02 - v.object()[2];
                    ([rel[0], rel[1], up], -1.0)
                } else if -rel[2] > c.close_height {
                    ([rel[0], rel[1], rel[2]], 1.0)
                } else {
                    ([rel[0], rel[1], rel[2]], -1.0)
                }
            }
            Behaviour::Retract => {
                // Carry at least at lift height until over the goal, then descend to it,
                // so the block never drops out of `lifted` on its way (see there).
                let (o, g) = (v.object(), v.goal());
                let over_goal = ((o[0] - g[0]).powi(2) + (o[1] - g[1]).powi(2)).sqrt() < 0.03;
                let carry = self.rest_height + c.lift + 0.015;
                let z = if over_goal { g[2] } else { g[2].max(carry) };
                ([g[0] - o[0], g[1] - o[1], z - o[2]], -1.0)
            }
        };
        let p = |e: f32| (e * c.gain).clamp(-1.0, 1.0);
        [
            p(target_delta[0]),
            p(target_delta[1]),
            p(target_delta[2]),
            yaw,
            gripper,
        ]
    }
}
