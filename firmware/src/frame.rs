//! The link's wire format, version 1 (byte-level spec: `sim-harness/PROTOCOL.md`).
//!
//! A frame on the wire is `COBS(envelope) 0x00` (COBS as postcard's flavour writes it,
//! implemented panic-free in `cobs`). The
//! envelope is the postcard encoding of [`Envelope`]: protocol version (`u8`), sequence
//! number (varint `u32`), payload (varint length, then the postcard encoding of a
//! [`Payload`]) and a CRC-32/ISO-HDLC, four bytes little-endian, over every envelope byte
//! before it. The envelope layout is frozen across versions so that a receiver can always
//! check the CRC and read the version before it tries to understand the payload.
//!
//! Decoding is strict: only the canonical encoding of a frame is accepted (re-encoding the
//! decoded frame must give back the received bytes), so a frame has exactly one spelling
//! and trailing bytes cannot hide behind a valid CRC.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::cobs;

/// Protocol version carried in every envelope.
pub const VERSION: u8 = 1;
/// Largest payload encoding, bytes. The largest v1 payload (an observation) takes 113.
pub const MAX_PAYLOAD: usize = 192;
/// Largest encoded frame including the `0x00` terminator. Longer runs of non-zero bytes
/// are discarded as oversized.
pub const MAX_FRAME: usize = 256;
/// Largest encoded frame without its terminator.
pub const MAX_ENCODED: usize = MAX_FRAME - 1;
/// Observation floats per frame (observation ++ desired goal).
pub const OBS_LEN: usize = policy_core::OBS_DIM;
/// Action floats per frame.
pub const ACTION_LEN: usize = policy_core::ACTION_DIM;
/// `behaviour` value meaning "no behaviour" is never sent; `None` is used instead. The
/// values of `Some(b)` are the arbiter rows: 0 approach, 1 grasp, 2 retract.
pub const BEHAVIOURS: u8 = policy_core::N_BEHAVIOURS as u8;

/// Why the firmware answered an observation with its safe action instead of the policy's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Status {
    /// The policy's action.
    Ok,
    /// Frames were missed since the last accepted one: the policy stepped on this
    /// observation (so its recurrent state keeps up) but the reply is the safe action.
    Gap,
    /// The sequence number is not newer than the last accepted one (duplicate or replay):
    /// the policy did not step.
    Stale,
    /// The policy refused the step (non-finite input or output): safe action, state kept.
    Refused,
}

/// Why a frame with a valid CRC was refused; sent back in [`Payload::Nack`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum NackReason {
    /// The envelope's version is not [`VERSION`].
    WrongVersion,
    /// The payload does not decode as a v1 [`Payload`].
    Malformed,
    /// The payload is one the receiver never accepts (for example an action sent to the
    /// firmware).
    Unexpected,
}

/// Identity of the model a firmware runs, so the host can check it talks to the blob it
/// expects.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Identity {
    /// The firmware's protocol version.
    pub protocol: u8,
    /// Model kind: 0 deployed, 1 end-to-end, 2 behaviours.
    pub kind: u8,
    /// Weight precision: 0 f32, 1 int8.
    pub precision: u8,
    /// CRC-32 stored in the blob.
    pub blob_crc: u32,
}

/// The firmware's counters, each saturating at `u32::MAX`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Non-empty frames received (terminated by `0x00`), valid or not.
    pub frames_rx: u32,
    /// Frames that passed every check.
    pub frames_ok: u32,
    /// Frames refused because COBS decoding (or the envelope's postcard) failed.
    pub cobs_errors: u32,
    /// Frames refused because the CRC did not match.
    pub crc_errors: u32,
    /// Frames whose bytes were not the canonical encoding of what they decode to.
    pub non_canonical: u32,
    /// Frames of another protocol version.
    pub version_errors: u32,
    /// Frames whose payload did not decode.
    pub malformed: u32,
    /// Runs of more than [`MAX_FRAME`] bytes without a terminator, discarded.
    pub oversized: u32,
    /// Valid frames of a type the firmware never accepts.
    pub unexpected: u32,
    /// Observations that arrived after a sequence gap.
    pub gaps: u32,
    /// Frames missed in those gaps (sum of gap sizes).
    pub frames_missed: u32,
    /// Observations with an old or repeated sequence number.
    pub stale: u32,
    /// Steps the policy refused (non-finite input or output).
    pub refused: u32,
    /// Policy steps run.
    pub steps: u32,
    /// Resets served.
    pub resets: u32,
    /// Replies that did not fit the output buffer (never expected; a bug if non-zero).
    pub encode_errors: u32,
}

impl Counters {
    /// Frames refused for any reason detected on the wire (COBS, CRC, canonical form,
    /// version, payload, size).
    pub fn rejected(&self) -> u32 {
        self.cobs_errors
            .saturating_add(self.crc_errors)
            .saturating_add(self.non_canonical)
            .saturating_add(self.version_errors)
            .saturating_add(self.malformed)
            .saturating_add(self.oversized)
    }

    /// Adds `other`'s counts to these, saturating (the host sums the firmwares of a run).
    pub fn merge(&mut self, other: &Counters) {
        // Destructured so that a new counter cannot be forgotten here.
        let Counters {
            frames_rx,
            frames_ok,
            cobs_errors,
            crc_errors,
            non_canonical,
            version_errors,
            malformed,
            oversized,
            unexpected,
            gaps,
            frames_missed,
            stale,
            refused,
            steps,
            resets,
            encode_errors,
        } = *other;
        let add = |a: &mut u32, b: u32| *a = a.saturating_add(b);
        add(&mut self.frames_rx, frames_rx);
        add(&mut self.frames_ok, frames_ok);
        add(&mut self.cobs_errors, cobs_errors);
        add(&mut self.crc_errors, crc_errors);
        add(&mut self.non_canonical, non_canonical);
        add(&mut self.version_errors, version_errors);
        add(&mut self.malformed, malformed);
        add(&mut self.oversized, oversized);
        add(&mut self.unexpected, unexpected);
        add(&mut self.gaps, gaps);
        add(&mut self.frames_missed, frames_missed);
        add(&mut self.stale, stale);
        add(&mut self.refused, refused);
        add(&mut self.steps, steps);
        add(&mut self.resets, resets);
        add(&mut self.encode_errors, encode_errors);
    }
}

/// What a frame carries. The discriminant is postcard's varint variant index, so new
/// variants may only be appended.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Payload {
    /// Host → firmware: who are you?
    Hello,
    /// Firmware → host: the model it runs.
    HelloAck(Identity),
    /// Host → firmware: start an episode (zero recurrent state, sequence restarts here).
    Reset,
    /// Firmware → host: reset done.
    ResetAck,
    /// Host → firmware: one control step's policy input.
    Observation([f32; OBS_LEN]),
    /// Firmware → host: the action to apply, with the same sequence number as the
    /// observation it answers.
    Action {
        /// dx, dy, dz, dyaw, gripper in `[-1, 1]`.
        action: [f32; ACTION_LEN],
        /// Arbiter row chosen (0 approach, 1 grasp, 2 retract); `None` for end-to-end
        /// models and for safe actions.
        behaviour: Option<u8>,
        /// Whether this is the policy's action or the safe action, and why.
        status: Status,
    },
    /// Host → firmware: send your counters.
    GetStats,
    /// Firmware → host: counters.
    Stats(Counters),
    /// Firmware → host: a frame with a valid CRC was refused.
    Nack(NackReason),
}

/// The envelope as postcard sees it. `payload` holds the postcard encoding of a
/// [`Payload`]; `crc` covers every byte before it.
#[derive(Serialize, Deserialize)]
pub struct Envelope<'a> {
    /// Protocol version.
    pub version: u8,
    /// Sequence number.
    pub seq: u32,
    /// Encoded payload.
    pub payload: &'a [u8],
    /// CRC-32 of the preceding envelope bytes, little-endian.
    pub crc: [u8; 4],
}

/// A decoded, validated frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Sequence number.
    pub seq: u32,
    /// Contents.
    pub payload: Payload,
}

/// Why a frame could not be encoded or was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// No bytes between two terminators.
    Empty,
    /// More than [`MAX_FRAME`] bytes.
    Oversized,
    /// COBS decoding or the envelope's postcard failed.
    Cobs,
    /// CRC mismatch.
    Crc {
        /// CRC carried by the frame.
        stored: u32,
        /// CRC of the received bytes.
        computed: u32,
    },
    /// The bytes decode, but are not the canonical encoding.
    NonCanonical,
    /// Another protocol version (CRC was valid).
    Version {
        /// Version in the envelope.
        got: u8,
        /// Its sequence number, for the NACK.
        seq: u32,
    },
    /// The payload does not decode as a v1 payload (CRC was valid).
    Payload {
        /// Sequence number, for the NACK.
        seq: u32,
    },
    /// The output buffer is too small (encoding only).
    BufferFull,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FrameError::Empty => f.write_str("empty frame"),
            FrameError::Oversized => write!(f, "frame longer than {MAX_FRAME} bytes"),
            FrameError::Cobs => f.write_str("COBS or envelope decoding failed"),
            FrameError::Crc { stored, computed } => {
                write!(
                    f,
                    "CRC mismatch (frame {stored:#010x}, computed {computed:#010x})"
                )
            }
            FrameError::NonCanonical => f.write_str("frame is not canonically encoded"),
            FrameError::Version { got, .. } => {
                write!(f, "protocol version {got}, expected {VERSION}")
            }
            FrameError::Payload { .. } => f.write_str("payload does not decode"),
            FrameError::BufferFull => f.write_str("output buffer too small"),
        }
    }
}

impl core::error::Error for FrameError {}

/// Encodes a frame of version [`VERSION`] into `out`; returns the bytes written, the
/// `0x00` terminator included.
///
/// # Errors
/// [`FrameError::BufferFull`] if `out` is too small (never with [`MAX_FRAME`] bytes).
pub fn encode<'o>(seq: u32, payload: &Payload, out: &'o mut [u8]) -> Result<&'o [u8], FrameError> {
    encode_versioned(VERSION, seq, payload, out)
}

/// [`encode`] with an arbitrary version byte: for tests of version handling.
///
/// # Errors
/// As [`encode`].
pub fn encode_versioned<'o>(
    version: u8,
    seq: u32,
    payload: &Payload,
    out: &'o mut [u8],
) -> Result<&'o [u8], FrameError> {
    let mut pbuf = [0u8; MAX_PAYLOAD];
    let p = postcard::to_slice(payload, &mut pbuf).map_err(|_| FrameError::BufferFull)?;
    encode_raw(version, seq, p, out)
}

/// Encodes an envelope around already-encoded payload bytes (tests use it to send payloads
/// no v1 sender would).
///
/// # Errors
/// As [`encode`].
pub fn encode_raw<'o>(
    version: u8,
    seq: u32,
    payload: &[u8],
    out: &'o mut [u8],
) -> Result<&'o [u8], FrameError> {
    let crc = body_crc(version, seq, payload).ok_or(FrameError::BufferFull)?;
    let env = Envelope {
        version,
        seq,
        payload,
        crc: crc.to_le_bytes(),
    };
    let n = encode_envelope(&env, out).ok_or(FrameError::BufferFull)?;
    out.get(..n).ok_or(FrameError::BufferFull)
}

/// COBS-encodes the postcard encoding of `env` into `out`, terminator included; returns the
/// length, `None` if it does not fit.
fn encode_envelope(env: &Envelope<'_>, out: &mut [u8]) -> Option<usize> {
    let mut scratch = [0u8; MAX_FRAME];
    let body = postcard::to_slice(env, &mut scratch).ok()?;
    cobs::encode(body, out).ok()
}

/// CRC of the envelope bytes before the CRC field; `None` if they exceed the scratch space.
fn body_crc(version: u8, seq: u32, payload: &[u8]) -> Option<u32> {
    let mut scratch = [0u8; MAX_FRAME];
    let body = postcard::to_slice(&(version, seq, payload), &mut scratch).ok()?;
    Some(policy_core::crc32(body))
}

/// Decodes and validates one frame: `bytes` are what arrived between two `0x00`
/// terminators (a trailing terminator is also accepted). Checks, in order: size, COBS and
/// envelope, CRC, canonical form, version, payload.
///
/// # Errors
/// The first failed check as a [`FrameError`].
pub fn decode(bytes: &[u8]) -> Result<Frame, FrameError> {
    let bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
    if bytes.is_empty() {
        return Err(FrameError::Empty);
    }
    if bytes.len() > MAX_ENCODED {
        return Err(FrameError::Oversized);
    }
    let mut buf = [0u8; MAX_FRAME];
    let n = cobs::decode(bytes, &mut buf).map_err(|_| FrameError::Cobs)?;
    let decoded = buf.get(..n).ok_or(FrameError::Cobs)?;
    let env: Envelope<'_> = postcard::from_bytes(decoded).map_err(|_| FrameError::Cobs)?;
    let stored = u32::from_le_bytes(env.crc);
    let computed = body_crc(env.version, env.seq, env.payload).ok_or(FrameError::Oversized)?;
    if stored != computed {
        return Err(FrameError::Crc { stored, computed });
    }
    let mut again = [0u8; MAX_FRAME];
    let len = encode_envelope(&env, &mut again).ok_or(FrameError::Oversized)?;
    if again.get(..len).and_then(|c| c.strip_suffix(&[0])) != Some(bytes) {
        return Err(FrameError::NonCanonical);
    }
    let seq = env.seq;
    if env.version != VERSION {
        return Err(FrameError::Version {
            got: env.version,
            seq,
        });
    }
    let payload = match postcard::take_from_bytes::<Payload>(env.payload) {
        Ok((payload, [])) => payload,
        _ => return Err(FrameError::Payload { seq }),
    };
    // The payload has one spelling too (found by tests/mutated_frames.rs: a re-sealed edit
    // decoded to a payload that encodes differently).
    let mut pbuf = [0u8; MAX_PAYLOAD];
    match postcard::to_slice(&payload, &mut pbuf) {
        Ok(canonical) if canonical == env.payload => Ok(Frame { seq, payload }),
        _ => Err(FrameError::NonCanonical),
    }
}

/// Splits a byte stream into frames at `0x00`, in a fixed buffer. Runs longer than `N`
/// bytes are dropped whole (reported once, at their terminator), so a hostile stream
/// cannot grow memory or desynchronise the framing for more than one frame.
#[derive(Clone, Debug)]
pub struct Splitter<const N: usize = { MAX_ENCODED }> {
    buf: [u8; N],
    len: usize,
    overflow: bool,
}

/// What one byte fed to a [`Splitter`] completed.
#[derive(Debug, PartialEq, Eq)]
pub enum Split<'a> {
    /// Nothing yet (or an empty frame: a lone terminator is a no-op, so senders may
    /// prefix frames with `0x00` to resynchronise).
    Pending,
    /// A complete frame, terminator excluded.
    Frame(&'a [u8]),
    /// A run of more than `N` bytes ended; it was discarded.
    Oversized,
}

impl<const N: usize> Splitter<N> {
    /// An empty splitter.
    pub const fn new() -> Self {
        Splitter {
            buf: [0; N],
            len: 0,
            overflow: false,
        }
    }

    /// Feeds one byte.
    pub fn push(&mut self, byte: u8) -> Split<'_> {
        if byte == 0 {
            let (len, overflow) = (self.len, self.overflow);
            self.len = 0;
            self.overflow = false;
            return match (overflow, self.buf.get(..len)) {
                (true, _) => Split::Oversized,
                (false, Some(frame)) if !frame.is_empty() => Split::Frame(frame),
                _ => Split::Pending,
            };
        }
        match self.buf.get_mut(self.len) {
            Some(slot) if !self.overflow => {
                *slot = byte;
                self.len += 1;
            }
            _ => self.overflow = true,
        }
        Split::Pending
    }
}

impl<const N: usize> Default for Splitter<N> {
    fn default() -> Self {
        Self::new()
    }
}
