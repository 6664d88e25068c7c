//! The controller boundary a hardware-in-the-loop rig has: the harness sends observation
//! frames over a byte stream and reads action frames back (wire format: `PROTOCOL.md`,
//! implemented once in `firmware::frame`).
//!
//! A [`PolicyLink`] answers one control step at a time and never fails a step: a missed
//! deadline, a refused reply or a dead peer becomes an [`Outcome`] without an action, and
//! the caller applies the safe action. Dropped and corrupted frames are injected here, in
//! the framed client, so the firmware sees exactly what a noisy wire would give it.
//!
//! One concept per file: what to connect to and how ([`spec`]), what happened on a link
//! ([`stats`]), the byte streams to a firmware ([`transport`], one file per kind), the
//! framed client ([`framed`]) with its fault injection ([`inject`]), and policy-core called
//! directly ([`inproc`]). A new transport is one file under `transport/` plus one
//! [`ControllerSpec`] variant.

use firmware::frame::{Counters, Status};

use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};

pub mod framed;
pub mod inject;
pub mod inproc;
pub mod spec;
pub mod stats;
pub mod transport;

pub use framed::FramedLink;
pub use inproc::InprocLink;
pub use spec::{ControllerSpec, LinkError, LinkOptions};
pub use stats::LinkStats;
pub use transport::{LoopbackTransport, Recv, StreamTransport, Transport};

/// How a step ended. Only [`Outcome::Ok`] and [`Outcome::FirmwareSafe`] carry an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The policy's action arrived in time.
    Ok,
    /// The firmware answered with its safe action (gap, stale or refused step).
    FirmwareSafe(Status),
    /// The observation or the reply was dropped by injection; counted as a missed deadline
    /// without waiting it out (simulated time stands still while the harness waits).
    Dropped,
    /// The observation was corrupted by injection; the firmware must refuse it, so no reply
    /// is awaited (a reply would arrive late and be counted as undetected).
    CorruptedTx,
    /// A reply arrived but failed validation (CRC, COBS, ...).
    Rejected,
    /// The firmware refused the frame with a NACK.
    Nack,
    /// No reply within the deadline.
    Timeout,
    /// The peer is gone (end of stream, write error).
    Down,
}

/// One step's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply {
    /// The action to apply; `None` means the caller applies its safe action.
    pub action: Option<[f32; POLICY_ACTION_LEN]>,
    /// Arbiter row chosen, when the model has an arbiter and the action is the policy's.
    pub behaviour: Option<u8>,
    /// How the step ended.
    pub outcome: Outcome,
}

/// A policy reachable one control step at a time.
pub trait PolicyLink {
    /// Starts an episode: clears recurrent state; `fault_seed` seeds the injected faults of
    /// the episode so results do not depend on which thread ran it.
    ///
    /// # Errors
    /// The reset handshake failed (control frames are never fault-injected).
    fn begin_episode(&mut self, fault_seed: u64) -> Result<(), LinkError>;
    /// One control step. Never fails; see [`Outcome`].
    fn step(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> Reply;
    /// Counts so far.
    fn stats(&self) -> &LinkStats;
    /// The firmware's own counters, if there is a firmware to ask.
    fn firmware_counters(&mut self) -> Option<Counters> {
        None
    }
    /// Closes the link; returns whatever the peer logged (stderr of `exec:`).
    fn close(&mut self) -> String {
        String::new()
    }
}
