//! The controller boundary a hardware-in-the-loop rig has: the harness sends observation
//! frames over a byte stream and reads action frames back (wire format: `PROTOCOL.md`,
//! implemented once in `firmware::frame`).
//!
//! A [`PolicyLink`] answers one control step at a time and never fails a step: a missed
//! deadline, a refused reply or a dead peer becomes an [`Outcome`] without an action, and
//! the caller applies the safe action. Dropped and corrupted frames are injected here, in
//! the transport, so the firmware sees exactly what a noisy wire would give it.

use std::collections::{HashSet, VecDeque};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use firmware::Firmware;
use firmware::frame::{
    self, Counters, Frame, Identity, MAX_FRAME, NackReason, Payload, Split, Splitter, Status,
};
use policy_core::Policy;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::rollout::{Controller as _, PolicyController, Sequencing};

/// Where the policy runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ControllerSpec {
    /// policy-core called directly, no frames.
    Inproc,
    /// The firmware core in this process behind an in-memory byte stream: the whole
    /// protocol, no process or device (fast; used by tests and fault sweeps).
    Loopback,
    /// A child process speaking the protocol on stdin/stdout, e.g.
    /// `exec:target/release/firmware-host policy-int8.blob`. Split on whitespace, no shell.
    Exec(String),
    /// A serial device or pty opened read+write (raw mode set with `stty` when possible).
    Serial(PathBuf),
    /// The board image on an emulated Cortex-M board, e.g. `qemu:mps2-an386` (see `qemu`).
    Qemu(crate::qemu::QemuSpec),
}

impl std::str::FromStr for ControllerSpec {
    type Err = LinkError;
    fn from_str(s: &str) -> Result<Self, LinkError> {
        match s.split_once(':') {
            _ if s == "inproc" => Ok(ControllerSpec::Inproc),
            _ if s == "loopback" => Ok(ControllerSpec::Loopback),
            Some(("exec", cmd)) if !cmd.trim().is_empty() => {
                Ok(ControllerSpec::Exec(cmd.to_string()))
            }
            Some(("serial", path)) if !path.is_empty() => {
                Ok(ControllerSpec::Serial(PathBuf::from(path)))
            }
            Some(("qemu", spec)) => crate::qemu::QemuSpec::parse(spec)
                .map(ControllerSpec::Qemu)
                .ok_or_else(|| LinkError::BadSpec(s.to_string())),
            _ => Err(LinkError::BadSpec(s.to_string())),
        }
    }
}

impl ControllerSpec {
    /// Whether steps travel as frames (so drops and corruption can be injected).
    pub fn is_framed(&self) -> bool {
        !matches!(self, ControllerSpec::Inproc)
    }

    /// Whether several links may run at once (one per thread).
    pub fn parallel(&self) -> bool {
        !matches!(self, ControllerSpec::Serial(_))
    }

    /// Opens a link running `blob` (in-process kinds) or expected to run it (exec and
    /// serial peers must report the blob's CRC in their `HelloAck`).
    ///
    /// # Errors
    /// Invalid blob, spawn or open failure, failed handshake, or a peer running another blob.
    pub fn connect<'a>(
        &self,
        blob: &'a [u8],
        opts: &LinkOptions,
    ) -> Result<Box<dyn PolicyLink + 'a>, LinkError> {
        let policy = Policy::from_blob(blob).map_err(LinkError::Blob)?;
        let link: Box<dyn PolicyLink + 'a> = match self {
            ControllerSpec::Inproc => Box::new(InprocLink::new(policy)),
            ControllerSpec::Loopback => Box::new(FramedLink::connect(
                LoopbackTransport::new(policy),
                opts,
                Some(policy.crc()),
            )?),
            ControllerSpec::Exec(cmd) => Box::new(FramedLink::connect(
                StreamTransport::spawn(cmd)?,
                opts,
                Some(policy.crc()),
            )?),
            ControllerSpec::Serial(path) => Box::new(FramedLink::connect(
                StreamTransport::open_serial(path)?,
                opts,
                Some(policy.crc()),
            )?),
            ControllerSpec::Qemu(spec) => Box::new(FramedLink::connect(
                crate::qemu::QemuTransport::spawn(spec)?,
                opts,
                Some(policy.crc()),
            )?),
        };
        Ok(link)
    }
}

/// Timing and injected faults of a framed link.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkOptions {
    /// How long to wait for an action after sending an observation (wall clock).
    pub deadline: Duration,
    /// How long to wait for the handshake (process start-up, board boot).
    pub connect_timeout: Duration,
    /// Probability that a frame (either direction) is lost.
    pub drop_prob: f64,
    /// Probability that a frame (either direction) has 1–3 bytes flipped.
    pub corrupt_prob: f64,
}

impl Default for LinkOptions {
    fn default() -> Self {
        LinkOptions {
            deadline: Duration::from_millis(200),
            connect_timeout: Duration::from_secs(10),
            drop_prob: 0.0,
            corrupt_prob: 0.0,
        }
    }
}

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

/// Counts of everything that happened on a link; all faults and recoveries are here.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct LinkStats {
    /// Control steps requested.
    pub steps: u64,
    /// Steps answered with the policy's action.
    pub ok: u64,
    /// Steps answered with the firmware's safe action.
    pub firmware_safe: u64,
    /// Steps that ended without an action (the harness applied its safe action).
    pub harness_safe: u64,
    /// Observation frames dropped by injection.
    pub dropped_tx: u64,
    /// Reply frames dropped by injection.
    pub dropped_rx: u64,
    /// Observation frames corrupted by injection.
    pub corrupted_tx: u64,
    /// Reply frames corrupted by injection.
    pub corrupted_rx: u64,
    /// Corrupted observations the firmware nevertheless answered (must stay 0).
    pub undetected_tx: u64,
    /// Corrupted replies that passed validation (must stay 0).
    pub undetected_rx: u64,
    /// Received frames that failed validation.
    pub rx_rejected: u64,
    /// Received runs longer than a frame.
    pub rx_oversized: u64,
    /// Valid replies with an old sequence number, discarded.
    pub stale_rx: u64,
    /// NACKs received.
    pub nacks: u64,
    /// Deadlines missed while waiting.
    pub timeouts: u64,
    /// Steps attempted after the peer went away.
    pub down: u64,
    /// Round-trip times of answered steps, microseconds.
    #[serde(skip)]
    pub latencies_us: Vec<u32>,
}

impl LinkStats {
    /// Adds `other`'s counts to these.
    pub fn merge(&mut self, other: &LinkStats) {
        macro_rules! add {
            ($($f:ident),*) => { $( self.$f += other.$f; )* };
        }
        add!(
            steps,
            ok,
            firmware_safe,
            harness_safe,
            dropped_tx,
            dropped_rx,
            corrupted_tx,
            corrupted_rx,
            undetected_tx,
            undetected_rx,
            rx_rejected,
            rx_oversized,
            stale_rx,
            nacks,
            timeouts,
            down
        );
        self.latencies_us.extend_from_slice(&other.latencies_us);
    }

    /// Share of injected corruptions that were detected (1 when none were injected).
    pub fn detection_rate(&self) -> f64 {
        let injected = self.corrupted_tx + self.corrupted_rx;
        if injected == 0 {
            return 1.0;
        }
        1.0 - (self.undetected_tx + self.undetected_rx) as f64 / injected as f64
    }

    /// Latency percentile `q` in `[0, 1]`, microseconds (nearest rank); `None` without data.
    pub fn latency_us(&self, q: f64) -> Option<u32> {
        percentile_u32(&self.latencies_us, q)
    }
}

/// Nearest-rank percentile of unsorted data.
pub fn percentile_u32(data: &[u32], q: f64) -> Option<u32> {
    let mut v = data.to_vec();
    v.sort_unstable();
    let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len().max(1));
    v.get(rank - 1).copied()
}

/// Why a link could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(
        "unknown controller `{0}` (expected inproc, loopback, exec:<command>, serial:<path> or qemu:<board>[:<image>])"
    )]
    BadSpec(String),
    #[error("invalid blob: {0}")]
    Blob(policy_core::BlobError),
    #[error("cannot start `{command}`: {source}")]
    Spawn {
        command: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("link i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error("no {what} from the firmware within {timeout:?}")]
    Handshake {
        what: &'static str,
        timeout: Duration,
    },
    #[error("the firmware speaks protocol v{got}, this harness v{expected}", expected = frame::VERSION)]
    Version { got: u8 },
    #[error("the firmware runs blob crc {got:#010x}, expected {expected:#010x}")]
    BlobMismatch { expected: u32, got: u32 },
    #[error("the firmware went away{log}")]
    Down { log: String },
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

/// policy-core called directly, through the one adapter
/// ([`PolicyController`](crate::rollout::PolicyController)).
pub struct InprocLink<'a> {
    controller: PolicyController<'a>,
    stats: LinkStats,
}

impl<'a> InprocLink<'a> {
    pub fn new(policy: Policy<'a>) -> Self {
        InprocLink {
            controller: PolicyController::new(policy, Sequencing::Arbiter),
            stats: LinkStats::default(),
        }
    }
}

impl PolicyLink for InprocLink<'_> {
    fn begin_episode(&mut self, _fault_seed: u64) -> Result<(), LinkError> {
        self.controller.reset();
        Ok(())
    }

    fn step(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> Reply {
        self.stats.steps += 1;
        let step = self.controller.step(input);
        if step.refused {
            self.stats.firmware_safe += 1;
            return Reply {
                action: Some(step.action),
                behaviour: None,
                outcome: Outcome::FirmwareSafe(Status::Refused),
            };
        }
        self.stats.ok += 1;
        Reply {
            action: Some(step.action),
            behaviour: step.behaviour.and_then(|b| u8::try_from(b.index()).ok()),
            outcome: Outcome::Ok,
        }
    }

    fn stats(&self) -> &LinkStats {
        &self.stats
    }
}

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

/// A child process's stdio or a serial device: a writer, and a reader thread that splits
/// the incoming stream into frames (so waiting with a deadline is a channel timeout).
pub struct StreamTransport {
    writer: Option<Box<dyn Write + Send>>,
    frames: Receiver<Recv>,
    child: Option<Child>,
    stderr: Option<std::thread::JoinHandle<String>>,
    closed: bool,
    /// Tells the reader thread to stop, so a closed serial link cannot swallow frames meant
    /// for the next link opened on the same device.
    stop: Arc<AtomicBool>,
}

impl StreamTransport {
    /// Spawns `command` (whitespace-separated, no shell) with piped stdio.
    ///
    /// # Errors
    /// [`LinkError::Spawn`].
    pub fn spawn(command: &str) -> Result<StreamTransport, LinkError> {
        let spawn_err = |source| LinkError::Spawn {
            command: command.to_string(),
            source,
        };
        let mut parts = command.split_whitespace();
        let program = parts
            .next()
            .ok_or_else(|| spawn_err(std::io::Error::other("empty command")))?;
        let mut child = Command::new(program)
            .args(parts)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(spawn_err)?;
        let missing = || spawn_err(std::io::Error::other("stdio not captured"));
        let stdin = child.stdin.take().ok_or_else(missing)?;
        let stdout = child.stdout.take().ok_or_else(missing)?;
        let mut stderr = child.stderr.take().ok_or_else(missing)?;
        let log = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        });
        let stop = Arc::new(AtomicBool::new(false));
        Ok(StreamTransport {
            writer: Some(Box::new(stdin)),
            frames: spawn_reader(stdout, stop.clone()),
            child: Some(child),
            stderr: Some(log),
            closed: false,
            stop,
        })
    }

    /// Opens a tty or pty read+write, non-blocking (the reader thread polls, so it can be
    /// stopped when the link closes) and without becoming the controlling tty. Raw mode (no echo, no line editing, 8-bit clean) is
    /// set with `stty -F <path> raw -echo` when `stty` exists; the baud rate is left as
    /// the device has it (set it beforehand, e.g. `stty -F /dev/ttyACM0 115200`).
    ///
    /// # Errors
    /// [`LinkError::Open`].
    pub fn open_serial(path: &Path) -> Result<StreamTransport, LinkError> {
        let open_err = |source| LinkError::Open {
            path: path.to_path_buf(),
            source,
        };
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
            .open(path)
            .map_err(open_err)?;
        let raw = Command::new("stty")
            .arg("-F")
            .arg(path)
            .args(["raw", "-echo"])
            .status();
        if !raw.is_ok_and(|s| s.success()) {
            eprintln!(
                "sim-harness: warning: could not set {} to raw mode with stty",
                path.display()
            );
        }
        let reader = file.try_clone().map_err(open_err)?;
        let stop = Arc::new(AtomicBool::new(false));
        Ok(StreamTransport {
            writer: Some(Box::new(Patient(file))),
            frames: spawn_reader(reader, stop.clone()),
            child: None,
            stderr: None,
            closed: false,
            stop,
        })
    }
}

/// A non-blocking writer that waits (up to a second) instead of failing when the device's
/// output buffer is full.
struct Patient(std::fs::File);

impl Write for Patient {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let t0 = Instant::now();
        loop {
            match self.0.write(buf) {
                Err(e)
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        && t0.elapsed() < Duration::from_secs(1) =>
                {
                    std::thread::sleep(Duration::from_micros(100));
                }
                r => return r,
            }
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }
}

/// Reads `r` until end of stream or `stop`, sending frames as they complete. A
/// non-blocking `r` is polled every 100 µs.
pub(crate) fn spawn_reader(
    mut r: impl Read + Send + 'static,
    stop: Arc<AtomicBool>,
) -> Receiver<Recv> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut splitter: Splitter = Splitter::new();
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            let n = match r.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_micros(100));
                    continue;
                }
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
    });
    rx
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

    fn close(&mut self) -> String {
        self.stop.store(true, Ordering::Relaxed);
        self.writer = None; // EOF on the child's stdin: firmware-host prints counters and exits
        if let Some(mut child) = self.child.take() {
            let t0 = Instant::now();
            while matches!(child.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(2) {
                std::thread::sleep(Duration::from_millis(5));
            }
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
        self.stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for StreamTransport {
    fn drop(&mut self) {
        self.close();
    }
}

/// Per-step fault decisions, all drawn up front so the random stream does not depend on
/// what the link did.
struct Draw {
    drop_tx: bool,
    drop_rx: bool,
    corrupt_tx: Option<[u32; 4]>,
    corrupt_rx: Option<[u32; 4]>,
}

/// Flips 1–3 bytes of `bytes` (terminator excluded) as `r` says: `r[0]` picks the count,
/// the others a position and a non-zero XOR mask each.
fn corrupt(bytes: &mut [u8], r: [u32; 4]) {
    let len = bytes.len().saturating_sub(1).max(1); // keep a trailing terminator intact
    let count = 1 + (r[0] % 3) as usize;
    for k in 0..count {
        let x = r[1 + k % 3].rotate_left(11 * k as u32);
        let pos = (x as usize >> 8) % len;
        let mask = (x as u8).max(1);
        if let Some(b) = bytes.get_mut(pos) {
            *b ^= mask;
        }
    }
}

/// The harness side of the protocol over any [`Transport`].
pub struct FramedLink<T: Transport> {
    transport: T,
    opts: LinkOptions,
    seq: u32,
    rng: ChaCha8Rng,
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
            rng: ChaCha8Rng::seed_from_u64(0),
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

    fn draw(&mut self) -> Draw {
        // Every coin is tossed every step, so each fault kind has its own stream position.
        let mut coin = |p: f64| self.rng.random::<f64>() < p;
        let (drop_tx, drop_rx) = (coin(self.opts.drop_prob), coin(self.opts.drop_prob));
        let (ctx, crx) = (coin(self.opts.corrupt_prob), coin(self.opts.corrupt_prob));
        let mut bytes = || -> [u32; 4] { std::array::from_fn(|_| self.rng.random()) };
        let (rtx, rrx) = (bytes(), bytes());
        Draw {
            drop_tx,
            drop_rx,
            corrupt_tx: ctx.then_some(rtx),
            corrupt_rx: crx.then_some(rrx),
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
}

impl<T: Transport> PolicyLink for FramedLink<T> {
    fn begin_episode(&mut self, fault_seed: u64) -> Result<(), LinkError> {
        self.rng = ChaCha8Rng::seed_from_u64(fault_seed);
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
        let draw = self.draw();
        if self.down {
            self.stats.down += 1;
            return self.no_action(Outcome::Down);
        }
        let seq = self.next_seq();
        let mut buf = [0u8; MAX_FRAME];
        let Ok(bytes) = frame::encode(seq, &Payload::Observation(*input), &mut buf) else {
            return self.no_action(Outcome::Rejected); // unreachable: observations always fit
        };
        let mut bytes = bytes.to_vec();
        if draw.drop_tx {
            self.stats.dropped_tx += 1;
            return self.no_action(Outcome::Dropped);
        }
        if let Some(r) = draw.corrupt_tx {
            corrupt(&mut bytes, r);
            self.stats.corrupted_tx += 1;
            self.corrupted.insert(seq);
            if !self.send(&bytes) {
                self.stats.down += 1;
                return self.no_action(Outcome::Down);
            }
            return self.no_action(Outcome::CorruptedTx);
        }
        let t0 = Instant::now();
        if !self.send(&bytes) {
            self.stats.down += 1;
            return self.no_action(Outcome::Down);
        }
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
                    self.stats.down += 1;
                    return self.no_action(Outcome::Down);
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
                    if d.is_ok() {
                        self.stats.undetected_rx += 1;
                    }
                    d
                }
                _ => decoded,
            };
            match decoded {
                Ok(Frame { seq: s, payload }) if s == seq => {
                    let us = u32::try_from(t0.elapsed().as_micros()).unwrap_or(u32::MAX);
                    return match payload {
                        Payload::Action {
                            action,
                            behaviour,
                            status,
                        } => {
                            self.stats.latencies_us.push(us);
                            let behaviour = behaviour.filter(|&b| b < frame::BEHAVIOURS);
                            if status == Status::Ok {
                                self.stats.ok += 1;
                                Reply {
                                    action: Some(action),
                                    behaviour,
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
                    };
                }
                Ok(Frame { seq: s, .. }) => self.note_stale(s),
                Err(_) => {
                    // One reply per request: a refused frame during the wait is that reply.
                    self.stats.rx_rejected += 1;
                    return self.no_action(Outcome::Rejected);
                }
            }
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

/// Why the firmware refused a frame, in words (for logs).
pub fn nack_reason(r: NackReason) -> &'static str {
    match r {
        NackReason::WrongVersion => "wrong protocol version",
        NackReason::Malformed => "malformed payload",
        NackReason::Unexpected => "unexpected frame type",
    }
}
