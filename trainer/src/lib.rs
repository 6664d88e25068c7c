//! trainer: the hand-engineered expert behaviours, behaviour cloning of reactive behaviours,
//! and the choreographer that sequences them.

pub mod a3c;
pub mod bc;
pub mod cli;
pub mod compare;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod expert;
pub mod expert_eval;
pub mod hooks;
pub mod model;
pub mod optim;
pub mod plot;
pub mod progress;
pub mod results;
pub mod resume;
pub mod robustness;
pub mod run;
pub mod stats;
pub mod stopping;
pub mod sweep;
pub mod table;
pub mod trace;
pub mod training_conditions;
