//! trainer: the hand-engineered expert behaviours, behaviour cloning of reactive behaviours,
//! and the choreographer that sequences them.

pub mod expert;
pub mod expert_eval;
pub mod stats;
