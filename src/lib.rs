//! subsume: behaviour-based RL for Fetch pick-and-place, from MuJoCo to a microcontroller.
//!
//! This root package only hosts the cross-crate tests in `tests/`; the work is done by the
//! workspace members `policy-core`, `export`, `sim-harness`, `trainer` and `xtask`.
