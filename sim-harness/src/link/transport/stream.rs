//! A byte stream read by its own thread: the writer is used in place, a reader thread
//! splits the incoming bytes into frames, so waiting with a deadline is a channel timeout.

use std::io::{ErrorKind, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use firmware::frame::{Split, Splitter};

use super::{Recv, Transport};

/// How long closing waits for the reader thread to notice.
const READER_GRACE: Duration = Duration::from_secs(1);

/// What closing the peer involves besides closing the stream (reaping a child process,
/// releasing a device); returns what the peer logged.
pub type OnClose = Box<dyn FnOnce() -> String + Send>;

/// A writer and a reader thread over one peer (a child's stdio, a serial device).
pub struct StreamTransport {
    writer: Option<Box<dyn Write + Send>>,
    frames: Receiver<Recv>,
    reader: Option<JoinHandle<()>>,
    /// Tells the reader thread to stop, so a closed serial link cannot swallow frames meant
    /// for the next link opened on the same device.
    stop: Arc<AtomicBool>,
    on_close: Option<OnClose>,
    closed: bool,
}

impl StreamTransport {
    /// Starts the reader thread over `reader`. A reader that times out
    /// ([`ErrorKind::TimedOut`] or [`ErrorKind::WouldBlock`]) is read again until the
    /// transport closes; end of stream or any other error ends it.
    pub fn new(
        writer: Box<dyn Write + Send>,
        reader: impl Read + Send + 'static,
        on_close: OnClose,
    ) -> Self {
        let (tx, frames) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let reader = std::thread::spawn(move || read_frames(reader, &flag, &tx));
        StreamTransport {
            writer: Some(writer),
            frames,
            reader: Some(reader),
            stop,
            on_close: Some(on_close),
            closed: false,
        }
    }
}

/// Reads `r` until end of stream or `stop`, sending frames as they complete.
fn read_frames(mut r: impl Read, stop: &AtomicBool, tx: &Sender<Recv>) {
    let mut splitter: Splitter = Splitter::new();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        let n = match r.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => continue,
            Err(_) => break,
        };
        for &b in buf.get(..n).unwrap_or(&[]) {
            let item = match splitter.push(b) {
                Split::Pending => continue,
                Split::Frame(f) => Recv::Frame(f.to_vec()),
                Split::Oversized => Recv::Oversized,
            };
            if tx.send(item).is_err() {
                return;
            }
        }
    }
    let _ = tx.send(Recv::Closed);
}

impl Transport for StreamTransport {
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let w = self
            .writer
            .as_mut()
            .ok_or_else(|| std::io::Error::other("link closed"))?;
        w.write_all(bytes)?;
        w.flush()
    }

    fn recv(&mut self, deadline: Instant) -> Recv {
        if self.closed {
            return Recv::Closed;
        }
        match self
            .frames
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            Ok(Recv::Closed) | Err(RecvTimeoutError::Disconnected) => {
                self.closed = true;
                Recv::Closed
            }
            Ok(item) => item,
            Err(RecvTimeoutError::Timeout) => Recv::Timeout,
        }
    }

    /// Stops the reader, closes the writer (end of stream for a child's stdin), runs the
    /// peer's own close and waits (up to `READER_GRACE`) for the reader thread, so the
    /// device is free when this returns. Closing twice is a no-op.
    fn close(&mut self) -> String {
        self.stop.store(true, Ordering::Relaxed);
        self.writer = None;
        let log = self.on_close.take().map(|f| f()).unwrap_or_default();
        if let Some(reader) = self.reader.take() {
            let t0 = Instant::now();
            while !reader.is_finished() && t0.elapsed() < READER_GRACE {
                std::thread::sleep(Duration::from_millis(1));
            }
            // A reader still blocked (a grandchild holding the pipe open) is left detached.
            if reader.is_finished() {
                let _ = reader.join();
            }
        }
        log
    }
}

impl Drop for StreamTransport {
    fn drop(&mut self) {
        self.close();
    }
}
