//! firmware: what a robot controller board runs behind the hardware-in-the-loop link.
//!
//! [`frame`] is the wire format (postcard + COBS, sequence number, CRC-32; specified byte
//! for byte in `sim-harness/PROTOCOL.md`) and is shared with the harness, so both ends of
//! the link use one implementation. [`Firmware`] is the controller state machine over
//! [`policy_core::Policy`]: observation frame in, one policy step, action frame out;
//! optionally behind policy-core's state estimator ([`Firmware::with_estimator`]).
//!
//! Like policy-core the crate is `#![no_std]` without `alloc` and never panics on received
//! data: every malformed input becomes a counter, and a sequence gap is answered with the
//! documented safe action (hold position, keep the gripper command). `firmware-host` is
//! the thin std shell (stdin/stdout) the harness runs with `--controller exec:`.
//!
//! ```
//! use firmware::{Firmware, frame::{self, Payload, MAX_FRAME}};
//! # let blob = export::encode(&export::Checkpoint::random(policy_core::ModelKind::Deployed, 1),
//! #     policy_core::Precision::Int8).unwrap();
//! let policy = policy_core::Policy::from_blob(&blob).expect("valid blob");
//! let mut fw = Firmware::new(policy);
//! let mut buf = [0u8; MAX_FRAME];
//! let request = frame::encode(1, &Payload::Observation([0.0; 28]), &mut buf).unwrap();
//! let mut replies = 0;
//! fw.feed(request, &mut |reply| {
//!     assert!(matches!(frame::decode(reply).unwrap().payload, Payload::Action { .. }));
//!     replies += 1;
//! });
//! assert_eq!(replies, 1);
//! ```
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod cobs;
mod controller;
pub mod frame;

pub use controller::{Direct, Firmware, Front, MAX_MISSED_STEPS};
