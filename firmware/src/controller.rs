//! The controller state machine: bytes in, frames out, one policy step per observation.
//!
//! Everything a board would run lives here, without `std` or a heap; the host shell
//! (`firmware-host`) only moves bytes between stdio and [`Firmware::feed`].
//!
//! What stands between a received observation and the policy is a [`Front`]: nothing
//! ([`Direct`], what [`Firmware::new`] builds) or policy-core's state estimator
//! ([`Firmware::with_estimator`]). The front is a type parameter, so an image without an
//! estimator carries none of its code or state. The entry points ([`Firmware::feed`],
//! [`Firmware::handle`]) are not generic but written out for each front: their code is
//! generated here, at this crate's optimisation level, whatever the caller's profile (the
//! board crate builds itself for size and `firmware` at `opt-level = 2`; a generic `feed`
//! would be generated in the board crate, 1.2 KiB larger).

use policy_core::estimator::{Estimator, EstimatorConfig};
use policy_core::{ModelKind, Policy, PolicyState, Precision, safe_action};

use crate::frame::{
    self, ACTION_LEN, Counters, Frame, FrameError, Identity, MAX_FRAME, NackReason, OBS_LEN,
    Payload, Split, Splitter, Status,
};

/// The most control steps a sequence gap tells the front about (see [`Firmware`]); a longer
/// gap counts as this many. By then the estimator's delay line (`MAX_DELAY` = 4 steps)
/// holds nothing but the hold, and its gripper yaw has closed all but 2^-16 of the gap to
/// the yaw command (`yaw_lag` 0.5 per step): further hold steps would only widen its
/// variances, which the next measurements replace anyway. The bound keeps a huge jump
/// from costing a huge loop.
pub const MAX_MISSED_STEPS: u32 = 16;

mod sealed {
    pub trait Sealed {}
    impl Sealed for super::Direct {}
    impl Sealed for policy_core::estimator::Estimator {}
}

/// What runs between a received observation and the policy, per control step:
/// [`Front::estimate`] turns the received input into the policy's, [`Front::commanded`]
/// is told the action that left in reply, [`Front::reset`] forgets the episode.
/// Implemented by [`Direct`] and policy-core's `Estimator` only (sealed: each front has its
/// own entry points, see the module docs).
///
/// Implementations run on received data, so they must not panic on any input (non-finite
/// values included), like the rest of the firmware.
pub trait Front: sealed::Sealed {
    /// The policy's input for the input received this step.
    fn estimate(&mut self, input: &[f32; OBS_LEN]) -> [f32; OBS_LEN];
    /// The action sent (and applied) this step.
    fn commanded(&mut self, action: &[f32; ACTION_LEN]);
    /// Forgets the episode.
    fn reset(&mut self);
}

/// No front: the policy sees the received observation itself (zero-sized).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Direct;

impl Front for Direct {
    #[inline(always)]
    fn estimate(&mut self, input: &[f32; OBS_LEN]) -> [f32; OBS_LEN] {
        *input
    }
    #[inline(always)]
    fn commanded(&mut self, _: &[f32; ACTION_LEN]) {}
    #[inline(always)]
    fn reset(&mut self) {}
}

/// policy-core's state estimator (delay compensation from the commanded actions,
/// per-coordinate Kalman filters).
impl Front for Estimator {
    fn estimate(&mut self, input: &[f32; OBS_LEN]) -> [f32; OBS_LEN] {
        Estimator::estimate(self, input)
    }
    fn commanded(&mut self, action: &[f32; ACTION_LEN]) {
        Estimator::commanded(self, action)
    }
    fn reset(&mut self) {
        Estimator::reset(self)
    }
}

/// A policy behind the link protocol: validates frames, tracks sequence numbers, steps the
/// policy and answers with action frames.
///
/// Sequence rules (see `PROTOCOL.md`): every accepted frame records its sequence number; an
/// observation must carry the recorded number plus one. A larger jump is a *gap*: the
/// policy still steps (its recurrent state should see the newest observation) but the reply
/// is the safe action with [`Status::Gap`]. An equal or older number (wrapping, half the
/// range back) is *stale*: no step, safe action with [`Status::Stale`]. Frames refused for
/// COBS, CRC or canonical-form errors get no reply at all: their sequence number cannot be
/// trusted.
///
/// Behind a [`Front`] `F` (an estimator, [`Firmware::with_estimator`]), every observation
/// that steps the policy — in sequence, after a gap, or refused by the policy — is first
/// [`Front::estimate`]d, the policy steps on the estimate, and the front is then told the
/// action of the reply ([`Front::commanded`]): the policy's action, or the safe action on
/// a gap or refusal, because that is what the host applies in that control step and the
/// estimator's dead reckoning must follow the arm, not the policy. A gap of `n` lost
/// observations also tells the front, before the new observation, of `n` control steps
/// of the safe action (at most [`MAX_MISSED_STEPS`]): a lost observation ends the host's
/// step at its deadline with the host's own safe action — hold position, keep the last
/// applied gripper command (`PROTOCOL.md`), the same as this firmware's. (A lost *reply*
/// is no gap: the firmware cannot see it, and its estimator keeps the action it sent; the
/// estimator's gating restarts a coordinate the measurements then contradict.) A stale
/// observation touches neither the policy nor the front: its reply answers a step the
/// host already took. `Reset` resets the front with the recurrent state.
#[derive(Clone, Debug)]
pub struct Firmware<'a, F: Front = Direct> {
    policy: Policy<'a>,
    state: PolicyState,
    front: F,
    last_seq: Option<u32>,
    /// Gripper command of the last action sent; the safe action keeps it.
    last_gripper: f32,
    counters: Counters,
    splitter: Splitter,
}

fn bump(c: &mut u32) {
    *c = c.saturating_add(1);
}

impl<'a> Firmware<'a> {
    /// A controller for `policy`, with zero state and no sequence history; the policy sees
    /// the received observations as they are.
    pub fn new(policy: Policy<'a>) -> Self {
        Firmware::with_front(policy, Direct)
    }
}

impl<'a> Firmware<'a, Estimator> {
    /// A controller for `policy` behind a fresh state estimator configured by `config`
    /// (for example [`policy_core::estimator::REALISTIC_CUBE`]).
    pub fn with_estimator(policy: Policy<'a>, config: EstimatorConfig) -> Self {
        Firmware::with_front(policy, Estimator::new(config))
    }

    /// The estimator's state (for tests and diagnostics).
    pub fn estimator(&self) -> &Estimator {
        &self.front
    }
}

/// `feed` and `handle` for one front, not generic (see the module docs).
macro_rules! entry_points {
    ($front:ty) => {
        impl<'a> Firmware<'a, $front> {
            /// Feeds received bytes; calls `emit` with each reply frame (terminator
            /// included). Any byte sequence is accepted: bad frames are counted and dropped.
            pub fn feed(&mut self, bytes: &[u8], emit: &mut dyn FnMut(&[u8])) {
                self.feed_bytes(bytes, emit)
            }

            /// Handles one frame (bytes between terminators); returns the encoded reply,
            /// if any.
            pub fn handle<'o>(
                &mut self,
                bytes: &[u8],
                out: &'o mut [u8; MAX_FRAME],
            ) -> Option<&'o [u8]> {
                self.handle_frame(bytes, out)
            }
        }
    };
}

entry_points!(Direct);
entry_points!(Estimator);

impl<'a, F: Front> Firmware<'a, F> {
    /// A controller for `policy` behind `front` (as it is).
    fn with_front(policy: Policy<'a>, front: F) -> Self {
        Firmware {
            policy,
            state: PolicyState::new(),
            front,
            last_seq: None,
            last_gripper: 0.0,
            counters: Counters::default(),
            splitter: Splitter::new(),
        }
    }

    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// What this firmware reports in a `HelloAck`.
    pub fn identity(&self) -> Identity {
        Identity {
            protocol: frame::VERSION,
            kind: match self.policy.kind() {
                ModelKind::Deployed => 0,
                ModelKind::EndToEnd => 1,
                ModelKind::Behaviours => 2,
            },
            precision: match self.policy.precision() {
                Precision::F32 => 0,
                Precision::Int8 => 1,
            },
            blob_crc: self.policy.crc(),
        }
    }

    /// The action sent when the policy's cannot be: hold position, keep the gripper
    /// command last sent.
    pub fn safe_action(&self) -> [f32; ACTION_LEN] {
        safe_action(self.last_gripper)
    }

    fn feed_bytes(&mut self, bytes: &[u8], emit: &mut dyn FnMut(&[u8])) {
        let mut out = [0u8; MAX_FRAME];
        for &b in bytes {
            let mut frame_buf = [0u8; MAX_FRAME];
            let frame = match self.splitter.push(b) {
                Split::Pending => continue,
                Split::Oversized => {
                    bump(&mut self.counters.frames_rx);
                    bump(&mut self.counters.oversized);
                    continue;
                }
                Split::Frame(f) => {
                    let n = f.len().min(frame_buf.len());
                    let (dst, src) = (frame_buf.get_mut(..n), f.get(..n));
                    if let (Some(dst), Some(src)) = (dst, src) {
                        dst.copy_from_slice(src);
                    }
                    n
                }
            };
            if let Some(reply) = frame_buf
                .get(..frame)
                .and_then(|f| self.handle_frame(f, &mut out))
            {
                emit(reply);
            }
        }
    }

    fn handle_frame<'o>(&mut self, bytes: &[u8], out: &'o mut [u8; MAX_FRAME]) -> Option<&'o [u8]> {
        bump(&mut self.counters.frames_rx);
        let (seq, reply) = match frame::decode(bytes) {
            Ok(Frame { seq, payload }) => {
                bump(&mut self.counters.frames_ok);
                (seq, self.serve(seq, payload)?)
            }
            Err(e) => {
                let c = &mut self.counters;
                match e {
                    FrameError::Empty => return None,
                    FrameError::Oversized => bump(&mut c.oversized),
                    FrameError::Cobs | FrameError::BufferFull => bump(&mut c.cobs_errors),
                    FrameError::Crc { .. } => bump(&mut c.crc_errors),
                    FrameError::NonCanonical => bump(&mut c.non_canonical),
                    FrameError::Version { seq, .. } => {
                        bump(&mut c.version_errors);
                        return self.reply(seq, &Payload::Nack(NackReason::WrongVersion), out);
                    }
                    FrameError::Payload { seq } => {
                        bump(&mut c.malformed);
                        return self.reply(seq, &Payload::Nack(NackReason::Malformed), out);
                    }
                }
                return None;
            }
        };
        self.reply(seq, &reply, out)
    }

    fn reply<'o>(
        &mut self,
        seq: u32,
        payload: &Payload,
        out: &'o mut [u8; MAX_FRAME],
    ) -> Option<&'o [u8]> {
        match frame::encode(seq, payload, out) {
            Ok(bytes) => Some(bytes),
            Err(_) => {
                bump(&mut self.counters.encode_errors);
                None
            }
        }
    }

    /// The reply to a valid frame.
    fn serve(&mut self, seq: u32, payload: Payload) -> Option<Payload> {
        let reply = match payload {
            Payload::Hello => Payload::HelloAck(self.identity()),
            Payload::Reset => {
                self.state.reset();
                self.front.reset();
                self.last_gripper = 0.0;
                bump(&mut self.counters.resets);
                Payload::ResetAck
            }
            Payload::GetStats => Payload::Stats(self.counters),
            Payload::Observation(obs) => return Some(self.observe(seq, &obs)),
            Payload::HelloAck(_)
            | Payload::ResetAck
            | Payload::Action { .. }
            | Payload::Stats(_)
            | Payload::Nack(_) => {
                bump(&mut self.counters.unexpected);
                Payload::Nack(NackReason::Unexpected)
            }
        };
        self.last_seq = Some(seq);
        Some(reply)
    }

    fn observe(&mut self, seq: u32, obs: &[f32; OBS_LEN]) -> Payload {
        let jump = self.last_seq.map_or(1, |last| seq.wrapping_sub(last));
        if jump == 0 || jump > u32::MAX / 2 {
            bump(&mut self.counters.stale);
            return self.safe(Status::Stale);
        }
        self.last_seq = Some(seq);
        bump(&mut self.counters.steps);
        // The lost observations' control steps: the host held (see the type's docs).
        for _ in 1..jump.min(MAX_MISSED_STEPS + 1) {
            self.front.commanded(&self.safe_action());
        }
        let input = self.front.estimate(obs);
        let out = self.policy.step(&mut self.state, &input);
        // The reply's action, which the host applies this step: the front is told it at
        // one place, whichever reply it is.
        let (action, behaviour, status) = if jump > 1 {
            bump(&mut self.counters.gaps);
            self.counters.frames_missed = self.counters.frames_missed.saturating_add(jump - 1);
            (self.safe_action(), None, Status::Gap)
        } else {
            match out {
                Ok(out) => {
                    self.last_gripper = out.action[policy_core::arch::GRIPPER];
                    let behaviour = out.behaviour.and_then(|b| u8::try_from(b.index()).ok());
                    (out.action, behaviour, Status::Ok)
                }
                Err(_) => {
                    bump(&mut self.counters.refused);
                    (self.safe_action(), None, Status::Refused)
                }
            }
        };
        self.front.commanded(&action);
        Payload::Action {
            action,
            behaviour,
            status,
        }
    }

    fn safe(&self, status: Status) -> Payload {
        Payload::Action {
            action: self.safe_action(),
            behaviour: None,
            status,
        }
    }
}
