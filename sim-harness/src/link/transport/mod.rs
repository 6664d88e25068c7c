//! Byte streams to a firmware. Each kind is one file: [`loopback`] (the firmware core in
//! this process), [`exec`] (a child process's stdio) and [`serial`] (a tty or pty); the
//! last two share [`StreamTransport`], a writer plus a reader thread that splits frames.

use std::time::Instant;

pub mod exec;
pub mod loopback;
pub mod serial;
pub mod stream;

pub use loopback::LoopbackTransport;
pub use stream::StreamTransport;

/// What a transport's receive side produced.
#[derive(Debug, PartialEq, Eq)]
pub enum Recv {
    /// Bytes of one frame, terminator excluded.
    Frame(Vec<u8>),
    /// A run longer than a frame was discarded.
    Oversized,
    /// Nothing before the deadline.
    Timeout,
    /// The peer closed the stream.
    Closed,
}

/// A byte stream to a firmware.
pub trait Transport {
    /// Writes bytes (whole frames).
    ///
    /// # Errors
    /// The stream is broken.
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<()>;
    /// The next frame, or what stopped it, waiting at most until `deadline`.
    fn recv(&mut self, deadline: Instant) -> Recv;
    /// Closes the stream; returns what the peer logged.
    fn close(&mut self) -> String {
        String::new()
    }
}
