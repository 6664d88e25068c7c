//! The controller state machine: bytes in, frames out, one policy step per observation.
//!
//! Everything a board would run lives here, without `std` or a heap; the host shell
//! (`firmware-host`) only moves bytes between stdio and [`Firmware::feed`].

use policy_core::{ModelKind, Policy, PolicyState, Precision, safe_action};

use crate::frame::{
    self, ACTION_LEN, Counters, Frame, FrameError, Identity, MAX_FRAME, NackReason, OBS_LEN,
    Payload, Split, Splitter, Status,
};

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
#[derive(Clone, Debug)]
pub struct Firmware<'a> {
    policy: Policy<'a>,
    state: PolicyState,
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
    /// A controller for `policy`, with zero state and no sequence history.
    pub fn new(policy: Policy<'a>) -> Self {
        Firmware {
            policy,
            state: PolicyState::new(),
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

    /// Feeds received bytes; calls `emit` with each reply frame (terminator included).
    /// Any byte sequence is accepted: bad frames are counted and dropped.
    pub fn feed(&mut self, bytes: &[u8], emit: &mut dyn FnMut(&[u8])) {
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
                .and_then(|f| self.handle(f, &mut out))
            {
                emit(reply);
            }
        }
    }

    /// Handles one frame (bytes between terminators); returns the encoded reply, if any.
    pub fn handle<'o>(&mut self, bytes: &[u8], out: &'o mut [u8; MAX_FRAME]) -> Option<&'o [u8]> {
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
        let out = self.policy.step(&mut self.state, obs);
        if jump > 1 {
            bump(&mut self.counters.gaps);
            self.counters.frames_missed = self.counters.frames_missed.saturating_add(jump - 1);
            return self.safe(Status::Gap);
        }
        match out {
            Ok(out) => {
                self.last_gripper = out.action[policy_core::arch::GRIPPER];
                let behaviour = out.behaviour.and_then(|b| u8::try_from(b.index()).ok());
                Payload::Action {
                    action: out.action,
                    behaviour,
                    status: Status::Ok,
                }
            }
            Err(_) => {
                bump(&mut self.counters.refused);
                self.safe(Status::Refused)
            }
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
