//! policy-core: the `no_std` runtime that robot firmware links to run a subsume policy.
//!
//! A blob (written by the `export` crate, specified in `FORMAT.md`) holds the observation
//! normaliser, the shared feature extractor, the behaviour heads and the LSTM arbiter.
//! [`Policy::from_blob`] validates it once and borrows the weights in place; each control
//! period the firmware calls [`Policy::step`] with a 28-float observation and a
//! [`PolicyState`] it owns, and sends the returned 5-float action.
//!
//! ```
//! use policy_core::{Policy, PolicyState, OBS_DIM};
//!
//! static BLOB: &[u8] = include_bytes!("../tests/data/deployed-int8.blob");
//!
//! let policy = Policy::from_blob(BLOB).expect("blob was validated by export");
//! let mut state = PolicyState::new();
//! let obs = [0.0f32; OBS_DIM];
//! let action = match policy.step(&mut state, &obs) {
//!     Ok(out) => out.action,
//!     Err(_) => state.safe_action(), // hold position, keep the gripper command
//! };
//! assert!(action.iter().all(|a| a.abs() <= 1.0));
//! ```
//!
//! # Guarantees, and what shows each
//! - **No heap.** The crate is `#![no_std]` without `alloc`; `tests/no_alloc.rs` runs
//!   `from_blob` and 10,000 steps under a counting global allocator and asserts zero
//!   allocations.
//! - **No panics on the step path.** Kernels iterate with `zip` over chunks (no indexing
//!   that could fail), integer sums wrap by construction, and float-to-int casts saturate.
//!   `examples/no_panic.rs` wraps `step` in `#[no_panic]`: its whole-program release build
//!   fails to link if any panic path survives (`CARGO_PROFILE_RELEASE_LTO=fat cargo build
//!   -p policy-core --release --example no_panic --features check-no-panic`), and
//!   `examples/firmware --features panic-never` does the same for a whole image,
//!   `from_blob` included.
//! - **No unsafe, but for one instruction module.** `#![deny(unsafe_code)]`; the only
//!   `#[allow(unsafe_code)]` is the Cortex-M4/M7 int8 kernel (`kernels/dsp.rs`, built only
//!   for Arm targets with the DSP extension), whose `asm!` blocks are each one
//!   register-only instruction (`SXTB16`, `SMLAD`) that stable Rust has no intrinsic for.
//!   `tests/source_rules.rs` holds every other file to no `unsafe` at all.
//! - **f32 only.** No `f64` appears in the source (`tests/source_rules.rs` checks), so
//!   single-precision FPUs never fall back to soft-float doubles.
//! - **Bad input is refused, not propagated.** Non-finite observations (or a non-finite
//!   result) give a [`StepError`] and leave the state untouched; [`safe_action`] is the
//!   documented fallback. Every malformed blob gives a typed [`BlobError`] (fuzzed, and
//!   100,000 mutated blobs in `tests/mutated_blobs.rs`).
//!
//! Memory (measured by `cargo bench -p policy-core --bench footprint`): `PolicyState` is
//! 264 bytes and an int8 `step` uses 1.8 KiB of stack, state included; the deployed int8
//! blob is 49 KiB of flash. Details and the firmware example are in `README.md`.
#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod arch;
pub mod blob;
mod crc32;
pub mod estimator;
pub mod kernels;
pub mod layout;
mod policy;
pub mod splitmix;

pub use arch::{
    ACTION_DIM, Behaviour, FEATURE_DIM, Head, LOG_STD_MAX, LOG_STD_MIN, LSTM_HIDDEN, ModelKind,
    N_BEHAVIOURS, OBS_DIM,
};
pub use blob::{BlobError, Precision};
pub use crc32::crc32;
pub use policy::{HeadOut, Policy, PolicyState, SAFE_ACTION, StepError, StepOut, safe_action};

#[cfg(test)]
mod tests {
    #[test]
    fn the_named_input_fields_tile_the_policy_input_exactly() {
        use super::layout::*;
        let fields = [
            GRIP_POS,
            OBJECT_POS,
            OBJECT_REL_POS,
            GRIPPER_STATE,
            OBJECT_ROT,
            OBJECT_VELP,
            OBJECT_VELR,
            GRIP_VELP,
            GRIPPER_VEL,
            DESIRED_GOAL,
        ];
        let mut next = 0;
        for field in fields {
            assert_eq!(field.start, next, "a gap or an overlap before {field:?}");
            next = field.end;
        }
        assert_eq!(next, super::OBS_DIM, "the fields end where the input does");
        assert!(OBJECT_ROT.contains(&OBJECT_YAW));
        assert_eq!(DESIRED_GOAL.start, OBS_LEN);
    }
}
