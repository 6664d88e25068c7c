//! The firmware core in this process behind an in-memory byte stream.

use std::collections::VecDeque;
use std::time::Instant;

use firmware::Firmware;
use firmware::frame::{Counters, Split, Splitter};
use policy_core::Policy;

use super::{Recv, Transport};

/// The firmware core in this process: bytes written are fed to it synchronously, its
/// replies wait in a queue. Nothing can arrive later, so `recv` never waits.
pub struct LoopbackTransport<'a> {
    firmware: Firmware<'a>,
    replies: Vec<u8>,
    splitter: Splitter,
    queue: VecDeque<Recv>,
}

impl<'a> LoopbackTransport<'a> {
    pub fn new(policy: Policy<'a>) -> Self {
        LoopbackTransport {
            firmware: Firmware::new(policy),
            replies: Vec::new(),
            splitter: Splitter::new(),
            queue: VecDeque::new(),
        }
    }

    /// The firmware's counters.
    pub fn counters(&self) -> Counters {
        self.firmware.counters()
    }
}

impl Transport for LoopbackTransport<'_> {
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let replies = &mut self.replies;
        self.firmware
            .feed(bytes, &mut |r| replies.extend_from_slice(r));
        for b in self.replies.drain(..) {
            match self.splitter.push(b) {
                Split::Pending => {}
                Split::Frame(f) => self.queue.push_back(Recv::Frame(f.to_vec())),
                Split::Oversized => self.queue.push_back(Recv::Oversized),
            }
        }
        Ok(())
    }

    fn recv(&mut self, _deadline: Instant) -> Recv {
        self.queue.pop_front().unwrap_or(Recv::Timeout)
    }
}
