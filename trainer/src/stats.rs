//! Small statistics used in reports (the Wilson interval lives with the harness, which
//! reports success rates too).

pub use sim_harness::stats::wilson95;
