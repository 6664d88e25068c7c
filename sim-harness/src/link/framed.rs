//! The harness side of the protocol over any [`Transport`]: handshake, one observation
//! frame per step, the matching reply within a deadline, and injected faults.

use std::collections::HashSet;
use std::time::{Duration, Instant};

use firmware::frame::{self, Counters, Frame, Identity, MAX_FRAME, Payload, Status};

use super::inject::{Draw, Injector, corrupt};
use super::{LinkError, LinkOptions, LinkStats, Outcome, PolicyLink, Recv, Reply, Transport};
use crate::layout::POLICY_INPUT_LEN;

/// The harness side of the protocol over any [`Transport`].
pub struct FramedLink<T: Transport> {
    transport: T,
    opts: LinkOptions,
    seq: u32,
    inject: Injector,
    /// Sequence numbers of observations sent corrupted, to spot late replies to them.
    corrupted: HashSet<u32>,
    identity: Identity,
    stats: LinkStats,
    down: bool,
}

impl<T: Transport> FramedLink<T> {
    /// Handshakes (`Hello` → `HelloAck`), checks the protocol version and, when given, the
    /// blob CRC the firmware reports.
    ///
    /// # Errors
    /// No answer within `opts.connect_timeout`, another version, another blob.
    pub fn connect(
        transport: T,
        opts: &LinkOptions,
        expect_crc: Option<u32>,
    ) -> Result<Self, LinkError> {
        let mut link = FramedLink {
            transport,
            opts: opts.clone(),
            seq: 0,
            inject: Injector::new(opts.drop_prob, opts.corrupt_prob),
            corrupted: HashSet::new(),
            identity: Identity {
                protocol: 0,
                kind: 0,
                precision: 0,
                blob_crc: 0,
            },
            stats: LinkStats::default(),
            down: false,
        };
        let reply = link.request(&Payload::Hello, opts.connect_timeout, "HelloAck")?;
        let Payload::HelloAck(id) = reply else {
            return Err(LinkError::Handshake {
                what: "HelloAck",
                timeout: opts.connect_timeout,
            });
        };
        if id.protocol != frame::VERSION {
            return Err(LinkError::Version { got: id.protocol });
        }
        if let Some(expected) = expect_crc.filter(|&c| c != id.blob_crc) {
            return Err(LinkError::BlobMismatch {
                expected,
                got: id.blob_crc,
            });
        }
        link.identity = id;
        Ok(link)
    }

    /// What the firmware reported in its `HelloAck`.
    pub fn identity(&self) -> Identity {
        self.identity
    }

    /// The transport (tests inspect in-process firmware through it).
    pub fn transport(&self) -> &T {
        &self.transport
    }

    fn next_seq(&mut self) -> u32 {
        self.seq = self.seq.wrapping_add(1);
        self.seq
    }

    fn send(&mut self, bytes: &[u8]) -> bool {
        if self.transport.send(bytes).is_err() {
            self.down = true;
        }
        !self.down
    }

    /// Sends a control frame (never fault-injected) and waits for the reply with its
    /// sequence number, skipping and counting anything else.
    fn request(
        &mut self,
        payload: &Payload,
        timeout: Duration,
        what: &'static str,
    ) -> Result<Payload, LinkError> {
        let seq = self.next_seq();
        let mut buf = [0u8; MAX_FRAME];
        let bytes = frame::encode(seq, payload, &mut buf)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        if !self.send(bytes) {
            return Err(LinkError::Down { log: String::new() });
        }
        let deadline = Instant::now() + timeout;
        loop {
            match self.transport.recv(deadline) {
                Recv::Frame(bytes) => match frame::decode(&bytes) {
                    Ok(Frame { seq: s, payload }) if s == seq => return Ok(payload),
                    Ok(Frame { seq: s, .. }) => self.note_stale(s),
                    Err(_) => self.stats.rx_rejected += 1,
                },
                Recv::Oversized => self.stats.rx_oversized += 1,
                Recv::Timeout => return Err(LinkError::Handshake { what, timeout }),
                Recv::Closed => {
                    self.down = true;
                    return Err(LinkError::Down {
                        log: self.transport.close(),
                    });
                }
            }
        }
    }

    fn note_stale(&mut self, seq: u32) {
        self.stats.stale_rx += 1;
        if self.corrupted.remove(&seq) {
            self.stats.undetected_tx += 1;
        }
    }

    fn no_action(&mut self, outcome: Outcome) -> Reply {
        self.stats.harness_safe += 1;
        Reply {
            action: None,
            behaviour: None,
            outcome,
        }
    }

    fn went_down(&mut self) -> Reply {
        self.stats.down += 1;
        self.no_action(Outcome::Down)
    }

    /// Sends the observation of step `seq` as `draw` says and returns when it left; the
    /// step's reply instead when none is to be awaited (dropped, corrupted, peer gone).
    fn send_observation(
        &mut self,
        seq: u32,
        input: &[f32; POLICY_INPUT_LEN],
        draw: &Draw,
    ) -> Result<Instant, Reply> {
        let mut buf = [0u8; MAX_FRAME];
        let Ok(bytes) = frame::encode(seq, &Payload::Observation(*input), &mut buf) else {
            return Err(self.no_action(Outcome::Rejected)); // unreachable: observations fit
        };
        let mut bytes = bytes.to_vec();
        if draw.drop_tx {
            self.stats.dropped_tx += 1;
            return Err(self.no_action(Outcome::Dropped));
        }
        if let Some(r) = draw.corrupt_tx {
            corrupt(&mut bytes, r);
            self.stats.corrupted_tx += 1;
            self.corrupted.insert(seq);
            if !self.send(&bytes) {
                return Err(self.went_down());
            }
            return Err(self.no_action(Outcome::CorruptedTx));
        }
        let t0 = Instant::now();
        if !self.send(&bytes) {
            return Err(self.went_down());
        }
        Ok(t0)
    }

    /// Waits for the reply to step `seq` (sent at `t0`) until the deadline, applying the
    /// reply's injected faults; stale replies are counted and skipped.
    fn await_reply(&mut self, seq: u32, draw: &Draw, t0: Instant) -> Reply {
        let deadline = t0 + self.opts.deadline;
        loop {
            let mut rx = match self.transport.recv(deadline) {
                Recv::Frame(f) => f,
                Recv::Oversized => {
                    self.stats.rx_oversized += 1;
                    continue;
                }
                Recv::Timeout => {
                    self.stats.timeouts += 1;
                    return self.no_action(Outcome::Timeout);
                }
                Recv::Closed => {
                    self.down = true;
                    return self.went_down();
                }
            };
            let decoded = frame::decode(&rx);
            // Injection applies to the reply to this step only, not to stale frames.
            let ours = matches!(decoded, Ok(Frame { seq: s, .. }) if s == seq);
            if ours && draw.drop_rx {
                self.stats.dropped_rx += 1;
                return self.no_action(Outcome::Dropped);
            }
            let decoded = match (ours, draw.corrupt_rx) {
                (true, Some(r)) => {
                    corrupt(&mut rx, r);
                    self.stats.corrupted_rx += 1;
                    let d = frame::decode(&rx);
                    self.stats.undetected_rx += u64::from(d.is_ok());
                    d
                }
                _ => decoded,
            };
            match decoded {
                Ok(Frame { seq: s, payload }) if s == seq => return self.answer(payload, t0),
                Ok(Frame { seq: s, .. }) => self.note_stale(s),
                Err(_) => {
                    // One reply per request: a refused frame during the wait is that reply.
                    self.stats.rx_rejected += 1;
                    return self.no_action(Outcome::Rejected);
                }
            }
        }
    }

    /// The step's reply from the payload that answered it (sent at `t0`).
    fn answer(&mut self, payload: Payload, t0: Instant) -> Reply {
        let us = u32::try_from(t0.elapsed().as_micros()).unwrap_or(u32::MAX);
        match payload {
            Payload::Action {
                action,
                behaviour,
                status,
            } => {
                self.stats.latencies_us.push(us);
                if status == Status::Ok {
                    self.stats.ok += 1;
                    Reply {
                        action: Some(action),
                        behaviour: behaviour.filter(|&b| b < frame::BEHAVIOURS),
                        outcome: Outcome::Ok,
                    }
                } else {
                    self.stats.firmware_safe += 1;
                    Reply {
                        action: Some(action),
                        behaviour: None,
                        outcome: Outcome::FirmwareSafe(status),
                    }
                }
            }
            Payload::Nack(_) => {
                self.stats.nacks += 1;
                self.no_action(Outcome::Nack)
            }
            _ => {
                self.stats.rx_rejected += 1;
                self.no_action(Outcome::Rejected)
            }
        }
    }
}

impl<T: Transport> PolicyLink for FramedLink<T> {
    fn begin_episode(&mut self, fault_seed: u64) -> Result<(), LinkError> {
        self.inject.reseed(fault_seed);
        let timeout = self.opts.deadline.max(Duration::from_secs(1));
        match self.request(&Payload::Reset, timeout, "ResetAck")? {
            Payload::ResetAck => {
                // Replies to earlier corrupted frames would have been seen by now.
                self.corrupted.clear();
                Ok(())
            }
            _ => Err(LinkError::Handshake {
                what: "ResetAck",
                timeout,
            }),
        }
    }

    fn step(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> Reply {
        self.stats.steps += 1;
        let draw = self.inject.draw();
        if self.down {
            return self.went_down();
        }
        let seq = self.next_seq();
        match self.send_observation(seq, input, &draw) {
            Ok(t0) => self.await_reply(seq, &draw, t0),
            Err(reply) => reply,
        }
    }

    fn stats(&self) -> &LinkStats {
        &self.stats
    }

    fn firmware_counters(&mut self) -> Option<Counters> {
        let timeout = self.opts.deadline.max(Duration::from_secs(1));
        match self.request(&Payload::GetStats, timeout, "Stats") {
            Ok(Payload::Stats(c)) => Some(c),
            _ => None,
        }
    }

    fn close(&mut self) -> String {
        self.transport.close()
    }
}
