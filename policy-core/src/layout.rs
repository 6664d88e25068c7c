//! The policy input and action layouts: which float means what. The input is
//! gymnasium-robotics FetchPickAndPlace's 25 observation values in its order, followed by
//! the desired goal (28 floats, as in the paper); the action has five components.
//! The simulator (sim-harness) builds its inputs by these indices, and the runtime's
//! [`crate::estimator`] reads them.

use core::ops::Range;

/// Length of the gymnasium observation vector.
pub const OBS_LEN: usize = 25;
/// Length of a goal (block position).
pub const GOAL_LEN: usize = 3;
/// Length of the policy input: observation ++ desired goal.
pub const POLICY_INPUT_LEN: usize = OBS_LEN + GOAL_LEN;
const _: () = assert!(POLICY_INPUT_LEN == crate::OBS_DIM);

/// Gripper (grip site) position, world frame.
pub const GRIP_POS: Range<usize> = 0..3;
/// Block position, world frame.
pub const OBJECT_POS: Range<usize> = 3..6;
/// Block position minus gripper position.
pub const OBJECT_REL_POS: Range<usize> = 6..9;
/// Finger joint positions (right, left).
pub const GRIPPER_STATE: Range<usize> = 9..11;
/// Block rotation, gymnasium's Euler convention. In `rotated` the z component (index 13)
/// is the block's yaw relative to the gripper's yaw, reduced by the block's rotational
/// symmetry (cube: (−π/4, π/4], bar: (−π/2, π/2]), so that a reactive policy can close the
/// yaw loop from the observation alone: it is the turn that aligns the fingers.
pub const OBJECT_ROT: Range<usize> = 11..14;
/// Index of the block's (relative, in `rotated`) yaw.
pub const OBJECT_YAW: usize = 13;
/// Block linear velocity relative to the gripper, times dt.
pub const OBJECT_VELP: Range<usize> = 14..17;
/// Block angular velocity, times dt.
pub const OBJECT_VELR: Range<usize> = 17..20;
/// Gripper linear velocity, times dt.
pub const GRIP_VELP: Range<usize> = 20..23;
/// Finger joint velocities, times dt.
pub const GRIPPER_VEL: Range<usize> = 23..25;
/// Desired goal inside the policy input.
pub const DESIRED_GOAL: Range<usize> = OBS_LEN..POLICY_INPUT_LEN;

/// Number of action components the policy emits: dx, dy, dz, dyaw, gripper.
pub const POLICY_ACTION_LEN: usize = 5;
/// Cartesian displacement components (dx, dy, dz), in units of 5 cm.
pub const ACTION_POS: Range<usize> = 0..3;
/// Gripper yaw rate, in units of the environment's largest yaw step per control step.
pub const ACTION_YAW: usize = 3;
/// Finger command: added to the current finger position.
pub const ACTION_GRIPPER: usize = 4;
