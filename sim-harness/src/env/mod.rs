//! The Fetch pick-and-place environment: gymnasium-robotics FetchPickAndPlace-v4 semantics,
//! step for step, plus the paper's rotated-block task. What a condition profile changes
//! (dynamics, episode length, knocks) is in `env/dynamics.rs`.

mod dynamics;

use std::f64::consts::PI;
use std::sync::Arc;

use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::conditions::Dynamics;
use crate::error::SimError;
use crate::geometry::{distance, fold_yaw, mat_vec, mat2euler, quat_mul, yaw_quat};
use crate::layout::{self, GOAL_LEN, OBS_LEN};
use crate::scene::{GRIPPER_QUAT, N_SUBSTEPS, Object, Scene};

/// Control steps per episode before truncation.
pub const MAX_EPISODE_STEPS: usize = 50;
/// Success and sparse-reward threshold on the block-to-goal distance, metres.
pub const DISTANCE_THRESHOLD: f64 = 0.05;
/// Largest gripper displacement per control step, metres (action 1.0).
pub const MAX_POS_STEP: f64 = 0.05;
/// Largest change of the commanded gripper yaw per control step, radians (action 1.0).
pub const MAX_YAW_STEP: f64 = 0.25;
/// The commanded gripper yaw is clamped to ±this (radians). The parallel gripper is
/// symmetric under a half turn, so ±π/2 reaches every block orientation; the extra quarter
/// turn leaves room for overshoot near ±π/2.
pub const YAW_LIMIT: f64 = 0.75 * PI;
/// Range of the initial object and goal offsets around the initial gripper position.
pub(crate) const OBJ_RANGE: f64 = 0.15;
const TARGET_RANGE: f64 = 0.15;
/// Minimum initial horizontal distance between object and gripper.
const MIN_OBJECT_GRIPPER_DIST: f64 = 0.1;
/// Largest extra goal height (goals are in the air with probability 0.5).
const MAX_GOAL_LIFT: f64 = 0.45;
/// Table top extent (x, y), from the upstream scene: centre (1.3, 0.75), half size (0.25, 0.35).
pub const TABLE_X: (f64, f64) = (1.05, 1.55);
pub const TABLE_Y: (f64, f64) = (0.40, 1.10);

/// Which task the environment simulates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Task {
    /// gymnasium-robotics FetchPickAndPlace-v4 exactly: 4-dim action, fixed gripper yaw.
    #[serde(rename = "gym-v4")]
    GymV4,
    /// v4 plus a block yaw drawn from the full circle and a gripper yaw-rate action.
    #[serde(rename = "rotated")]
    Rotated,
}

impl Task {
    pub const ALL: [Task; 2] = [Task::GymV4, Task::Rotated];

    /// The task's name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Task::GymV4 => "gym-v4",
            Task::Rotated => "rotated",
        }
    }

    /// Length of the action this task accepts.
    pub fn action_len(self) -> usize {
        match self {
            Task::GymV4 => 4,
            Task::Rotated => 5,
        }
    }

    /// Maps the policy's five-component action (dx, dy, dz, dyaw, gripper) to this task's.
    pub fn from_policy_action(self, action: &[f64; layout::POLICY_ACTION_LEN]) -> Vec<f64> {
        match self {
            Task::GymV4 => vec![
                action[0],
                action[1],
                action[2],
                action[layout::ACTION_GRIPPER],
            ],
            Task::Rotated => action.to_vec(),
        }
    }
}

impl std::str::FromStr for Task {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let known = Task::ALL.into_iter().find(|t| t.name() == s);
        known.ok_or_else(|| SimError::UnknownTask(s.to_string()))
    }
}

/// Reward shaping, as in gymnasium: sparse −(d > 0.05) or dense −d.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RewardKind {
    #[default]
    Sparse,
    Dense,
}

/// What the environment reports after a reset or a step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub observation: [f64; OBS_LEN],
    pub achieved_goal: [f64; GOAL_LEN],
    pub desired_goal: [f64; GOAL_LEN],
}

impl Observation {
    /// The 28-float policy input (observation ++ desired goal).
    pub fn policy_input(&self) -> [f32; layout::POLICY_INPUT_LEN] {
        layout::policy_input(&self.observation, &self.desired_goal)
    }

    /// Distance from the block to the goal.
    pub fn goal_distance(&self) -> f64 {
        distance(&self.achieved_goal, &self.desired_goal)
    }
}

/// Why an episode was ended by the simulator rather than by the task.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SimFault {
    /// MuJoCo raised a warning (for example unstable or non-finite accelerations).
    Warning(String),
    /// The state became non-finite.
    NonFiniteState,
}

/// The result of one control step.
#[derive(Clone, Debug)]
pub struct Step {
    pub observation: Observation,
    pub reward: f64,
    pub is_success: bool,
    /// The time limit was reached, or a simulator fault ended the episode.
    pub truncated: bool,
    pub fault: Option<SimFault>,
}

/// The initial conditions of an episode, sampled or given by a scenario.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialConditions {
    pub object_xy: [f64; 2],
    pub object_yaw: f64,
    pub goal: [f64; 3],
}

/// One Fetch environment: a MuJoCo `MjData` over a shared [`Scene`].
pub struct FetchEnv {
    scene: Scene,
    data: MjData<Arc<MjModel>>,
    task: Task,
    reward: RewardKind,
    rng: ChaCha8Rng,
    goal: [f64; 3],
    steps: usize,
    yaw_command: f64,
    over: bool,
    faults: u64,
    /// Control steps before truncation ([`MAX_EPISODE_STEPS`] unless changed).
    max_steps: usize,
    /// The dynamics factors the current model carries.
    dynamics: Dynamics,
}

impl FetchEnv {
    /// Creates an environment over `scene` (cheap: the model is shared).
    pub fn new(scene: &Scene, task: Task, reward: RewardKind) -> Result<FetchEnv, SimError> {
        let data =
            MjData::try_new(scene.model.clone()).map_err(|e| SimError::Model(e.to_string()))?;
        let mut env = FetchEnv {
            scene: scene.clone(),
            data,
            task,
            reward,
            rng: ChaCha8Rng::seed_from_u64(0),
            goal: [0.0; 3],
            steps: 0,
            yaw_command: 0.0,
            over: true,
            faults: 0,
            max_steps: MAX_EPISODE_STEPS,
            dynamics: Dynamics::NOMINAL,
        };
        env.restore_initial_state();
        Ok(env)
    }

    /// Loads the scene for `object` and creates one environment over it.
    ///
    /// # Examples
    ///
    /// One seeded episode of the rotated cube, driven by the shipped policy: the same seed
    /// gives the same episode, bit for bit.
    ///
    /// ```
    /// use policy_core::{Policy, PolicyState};
    /// use sim_harness::{FetchEnv, Object, RewardKind, Task};
    ///
    /// let blob = std::fs::read("../models/cube-default-int8.blob").expect("shipped model");
    /// let policy = Policy::from_blob(&blob).expect("a valid blob");
    /// let mut env = FetchEnv::load(Task::Rotated, Object::Cube, RewardKind::Sparse)
    ///     .expect("MuJoCo and the Fetch assets (cargo xtask setup)");
    /// let mut state = PolicyState::new();
    /// let mut obs = env.reset_seeded(7);
    /// let start = obs.policy_input();
    /// loop {
    ///     let out = policy.step(&mut state, &obs.policy_input()).expect("finite input");
    ///     let action: Vec<f64> = out.action.iter().map(|a| f64::from(*a)).collect();
    ///     let step = env.step(&action).expect("a valid action");
    ///     if step.truncated {
    ///         assert!(step.is_success, "the shipped policy places this block");
    ///         break;
    ///     }
    ///     obs = step.observation;
    /// }
    /// assert_eq!(env.reset_seeded(7).policy_input(), start);
    /// ```
    pub fn load(task: Task, object: Object, reward: RewardKind) -> Result<FetchEnv, SimError> {
        FetchEnv::new(&Scene::load(object)?, task, reward)
    }

    pub fn task(&self) -> Task {
        self.task
    }

    pub fn object(&self) -> Object {
        self.scene.object
    }

    /// Number of episodes ended by a simulator fault since creation.
    pub fn fault_count(&self) -> u64 {
        self.faults
    }

    /// Control steps taken in the current episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn goal(&self) -> [f64; 3] {
        self.goal
    }

    /// Reseeds the generator and resets: the same seed gives the same episode, bit for bit.
    pub fn reset_seeded(&mut self, seed: u64) -> Observation {
        self.reseed(seed);
        self.reset()
    }

    /// Reseeds the generator that [`FetchEnv::reset`] and
    /// [`FetchEnv::sample_initial_conditions`] draw from.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Resets with initial conditions drawn from the environment's generator.
    pub fn reset(&mut self) -> Observation {
        let conditions = self.sample_initial_conditions();
        self.apply(&conditions);
        self.observe()
    }

    /// Resets to given initial conditions (a scenario).
    ///
    /// # Errors
    /// [`SimError::Scenario`] when a value is non-finite or the object is not on the table.
    pub fn reset_to(&mut self, conditions: &InitialConditions) -> Result<Observation, SimError> {
        validate_conditions(conditions, self.task)?;
        self.apply(conditions);
        Ok(self.observe())
    }

    /// Draws initial conditions the way gymnasium does (object, then goal), plus the yaw.
    pub fn sample_initial_conditions(&mut self) -> InitialConditions {
        let g = self.scene.initial.gripper_xpos;
        let mut object_xy = [g[0], g[1]];
        while ((object_xy[0] - g[0]).powi(2) + (object_xy[1] - g[1]).powi(2)).sqrt()
            < MIN_OBJECT_GRIPPER_DIST
        {
            object_xy = [
                g[0] + self.rng.random_range(-OBJ_RANGE..OBJ_RANGE),
                g[1] + self.rng.random_range(-OBJ_RANGE..OBJ_RANGE),
            ];
        }
        let object_yaw = match self.task {
            Task::GymV4 => 0.0,
            Task::Rotated => self.rng.random_range(-PI..PI),
        };
        let mut goal: [f64; 3] =
            std::array::from_fn(|k| g[k] + self.rng.random_range(-TARGET_RANGE..TARGET_RANGE));
        goal[2] = self.scene.initial.height_offset;
        if self.rng.random::<f64>() < 0.5 {
            goal[2] += self.rng.random_range(0.0..MAX_GOAL_LIFT);
        }
        InitialConditions {
            object_xy,
            object_yaw,
            goal,
        }
    }

    fn restore_initial_state(&mut self) {
        let initial = &self.scene.initial;
        self.data.reset();
        self.data.set_time(initial.time);
        self.data.qpos_mut().copy_from_slice(&initial.qpos);
        self.data.qvel_mut().copy_from_slice(&initial.qvel);
    }

    fn apply(&mut self, conditions: &InitialConditions) {
        self.restore_initial_state();
        let adr = self.scene.ids.object_qpos;
        let qpos = self.data.qpos_mut();
        qpos[adr] = conditions.object_xy[0];
        qpos[adr + 1] = conditions.object_xy[1];
        if self.task == Task::Rotated {
            let half = conditions.object_yaw / 2.0;
            qpos[adr + 3..adr + 7].copy_from_slice(&[half.cos(), 0.0, 0.0, half.sin()]);
        }
        self.data.forward();
        self.goal = conditions.goal;
        self.steps = 0;
        self.yaw_command = 0.0;
        self.over = false;
    }

    /// Advances one control step (20 MuJoCo substeps of 2 ms).
    ///
    /// # Errors
    /// Wrong action length, a non-finite component, or stepping a finished episode.
    pub fn step(&mut self, action: &[f64]) -> Result<Step, SimError> {
        if self.over {
            return Err(SimError::EpisodeOver);
        }
        let expected = self.task.action_len();
        if action.len() != expected {
            return Err(SimError::ActionLength {
                task: self.task.name(),
                expected,
                got: action.len(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(SimError::NonFiniteAction { index, value });
        }
        let a: Vec<f64> = action.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        let (pos, yaw_rate, gripper) = match self.task {
            Task::GymV4 => ([a[0], a[1], a[2]], 0.0, a[3]),
            Task::Rotated => ([a[0], a[1], a[2]], a[3], a[4]),
        };
        self.apply_action(pos, yaw_rate, gripper);
        for _ in 0..N_SUBSTEPS {
            self.data.step();
        }
        self.steps += 1;
        let fault = self.check_fault();
        let observation = self.observe();
        let d = observation.goal_distance();
        let reward = match self.reward {
            RewardKind::Sparse => -f64::from(u8::from(d > DISTANCE_THRESHOLD)),
            RewardKind::Dense => -d,
        };
        let truncated = fault.is_some() || self.steps >= self.max_steps;
        if fault.is_some() {
            self.faults += 1;
        }
        self.over = truncated;
        Ok(Step {
            observation,
            reward,
            is_success: d < DISTANCE_THRESHOLD,
            truncated,
            fault,
        })
    }

    /// gymnasium's `_set_action`: finger targets relative to the current finger positions,
    /// mocap reset to the gripper's pose then displaced. In `rotated` the orientation target
    /// is the v4 one turned by the commanded yaw.
    fn apply_action(&mut self, pos: [f64; 3], yaw_rate: f64, gripper: f64) {
        let ids = &self.scene.ids;
        for (i, &qadr) in ids.actuator_qpos.iter().enumerate() {
            let target = self.data.qpos()[qadr] + gripper;
            self.data.ctrl_mut()[i] = target;
        }
        self.yaw_command =
            (self.yaw_command + yaw_rate * MAX_YAW_STEP).clamp(-YAW_LIMIT, YAW_LIMIT);
        let quat_delta = match self.task {
            Task::GymV4 => GRIPPER_QUAT,
            Task::Rotated => quat_mul(&yaw_quat(self.yaw_command), &GRIPPER_QUAT),
        };
        let body_pos = self.data.xpos()[ids.gripper_body];
        let body_quat = self.data.xquat()[ids.gripper_body];
        self.data.mocap_pos_mut()[ids.mocap] =
            std::array::from_fn(|k| body_pos[k] + pos[k] * MAX_POS_STEP);
        self.data.mocap_quat_mut()[ids.mocap] =
            std::array::from_fn(|k| body_quat[k] + quat_delta[k]);
    }

    fn check_fault(&self) -> Option<SimFault> {
        let warnings: Vec<String> = self
            .data
            .warning()
            .iter()
            .enumerate()
            .filter(|(_, w)| w.number > 0)
            .map(|(i, w)| format!("warning {i} (x{}, info {})", w.number, w.lastinfo))
            .collect();
        if !warnings.is_empty() {
            return Some(SimFault::Warning(warnings.join(", ")));
        }
        let finite = self
            .data
            .qpos()
            .iter()
            .chain(self.data.qvel())
            .all(|v| v.is_finite());
        if finite {
            None
        } else {
            Some(SimFault::NonFiniteState)
        }
    }

    /// Forces a non-finite velocity, as a diverging simulation would; used to exercise the
    /// fault path in tests and fault-injection runs.
    pub fn inject_nonfinite_state(&mut self) {
        self.data.qvel_mut()[0] = f64::NAN;
    }

    /// The gripper's yaw about the vertical axis relative to the v4 orientation, radians.
    pub fn gripper_yaw(&self) -> f64 {
        let m = self.data.site_xmat()[self.scene.ids.grip_site];
        // The finger axis (the gripper's y axis) is world y at yaw 0.
        (-m[1]).atan2(m[4])
    }

    /// The commanded gripper yaw (integrated yaw-rate actions).
    pub fn yaw_command(&self) -> f64 {
        self.yaw_command
    }

    /// gymnasium's `_get_obs`.
    pub fn observe(&self) -> Observation {
        let ids = &self.scene.ids;
        let dt = N_SUBSTEPS as f64 * self.data.model().opt().timestep;
        let grip_pos = self.data.site_xpos()[ids.grip_site];
        let object_pos = self.data.site_xpos()[ids.object_site];
        let (grip_jacp, _) = self.data.jac_site(true, false, ids.grip_site);
        let (obj_jacp, obj_jacr) = self.data.jac_site(true, true, ids.object_site);
        let qvel = self.data.qvel();
        let grip_velp = mat_vec(&grip_jacp, qvel).map(|v| v * dt);
        let object_velp = mat_vec(&obj_jacp, qvel).map(|v| v * dt);
        let object_velr = mat_vec(&obj_jacr, qvel).map(|v| v * dt);
        let mut object_rot = mat2euler(&self.data.site_xmat()[ids.object_site]);
        if self.task == Task::Rotated {
            object_rot[2] = fold_yaw(
                object_rot[2] - self.gripper_yaw(),
                self.scene.object.yaw_period(),
            );
        }
        let qpos = self.data.qpos();
        let [(r_q, r_v), (l_q, l_v)] = ids.fingers;
        let mut o = [0.0; OBS_LEN];
        o[layout::GRIP_POS].copy_from_slice(&grip_pos);
        o[layout::OBJECT_POS].copy_from_slice(&object_pos);
        for k in 0..3 {
            o[layout::OBJECT_REL_POS.start + k] = object_pos[k] - grip_pos[k];
            o[layout::OBJECT_VELP.start + k] = object_velp[k] - grip_velp[k];
        }
        o[layout::GRIPPER_STATE].copy_from_slice(&[qpos[r_q], qpos[l_q]]);
        o[layout::OBJECT_ROT].copy_from_slice(&object_rot);
        o[layout::OBJECT_VELR].copy_from_slice(&object_velr);
        o[layout::GRIP_VELP].copy_from_slice(&grip_velp);
        o[layout::GRIPPER_VEL].copy_from_slice(&[qvel[r_v] * dt, qvel[l_v] * dt]);
        Observation {
            observation: o,
            achieved_goal: object_pos,
            desired_goal: self.goal,
        }
    }

    /// The MuJoCo data, for the renderer: `mjv_updateScene` reads the state and uses the
    /// data's scratch stack, so it needs `&mut`; it changes no simulation state.
    #[cfg(feature = "render")]
    pub(crate) fn mj_data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Runs `n` raw `mj_step` calls (for benchmarking the Rust layer's overhead).
    pub fn raw_mj_steps(&mut self, n: usize) {
        for _ in 0..n {
            self.data.step();
        }
    }

    /// Copies the parts of `source`'s MuJoCo state selected by `spec` (`mjtState` bits, as
    /// `mj_copyState` takes them) into `self`, reusing `self`'s buffers; the episode
    /// bookkeeping is left alone. The benchmark uses it to time raw `mj_step`s from exactly
    /// the state, controls and mocap targets a control step ran with.
    ///
    /// # Errors
    /// [`SimError::Model`] when the two environments do not share a model.
    ///
    /// # Panics
    /// When `spec` has a bit that is not an `mjtState` flag.
    pub fn copy_mj_state_from(&mut self, source: &FetchEnv, spec: u32) -> Result<(), SimError> {
        self.data
            .copy_state_from_data(&source.data, spec)
            .map_err(|e| SimError::Model(e.to_string()))
    }
}

fn validate_conditions(c: &InitialConditions, task: Task) -> Result<(), SimError> {
    let finite = c
        .object_xy
        .iter()
        .chain(&c.goal)
        .chain([&c.object_yaw])
        .all(|v| v.is_finite());
    if !finite {
        return Err(SimError::Scenario(
            "non-finite number in object_xy, object_yaw or goal".into(),
        ));
    }
    if task == Task::GymV4 && c.object_yaw != 0.0 {
        return Err(SimError::Scenario(
            "object_yaw is only valid for task `rotated`".into(),
        ));
    }
    // The object rests on the table when its centre is over the table top.
    let [x, y] = c.object_xy;
    if !(TABLE_X.0..=TABLE_X.1).contains(&x) || !(TABLE_Y.0..=TABLE_Y.1).contains(&y) {
        return Err(SimError::Scenario(format!(
            "object at ({x}, {y}) is off the table (its centre must lie in x [{}, {}], y [{}, {}])",
            TABLE_X.0, TABLE_X.1, TABLE_Y.0, TABLE_Y.1
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_and_object_names_parse_back() {
        for t in Task::ALL {
            assert_eq!(t.name().parse::<Task>().unwrap(), t);
        }
        for o in crate::scene::Object::ALL {
            assert_eq!(o.name().parse::<crate::scene::Object>().unwrap(), o);
        }
        assert!("gym-v5".parse::<Task>().is_err());
        assert!("sphere".parse::<crate::scene::Object>().is_err());
    }
}
