//! What to connect to ([`ControllerSpec`]), how ([`LinkOptions`]) and why it failed
//! ([`LinkError`]).

use std::path::PathBuf;
use std::time::Duration;

use firmware::frame;
use policy_core::Policy;

use super::transport::{LoopbackTransport, Transport, exec, serial};
use super::{FramedLink, InprocLink, PolicyLink};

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
    /// A serial device or pty opened read+write in raw mode.
    Serial(PathBuf),
    /// The board image on an emulated Cortex-M board, e.g. `qemu:mps2-an386` (see
    /// [`crate::qemu`]).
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

/// The spec as the command line spells it (reports name the controller this way).
impl std::fmt::Display for ControllerSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControllerSpec::Inproc => f.write_str("inproc"),
            ControllerSpec::Loopback => f.write_str("loopback"),
            ControllerSpec::Exec(cmd) => write!(f, "exec:{cmd}"),
            ControllerSpec::Serial(path) => write!(f, "serial:{}", path.display()),
            ControllerSpec::Qemu(q) => write!(f, "qemu:{}:{}", q.board.name, q.image.display()),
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
        fn framed<'a, T: Transport + 'a>(
            transport: T,
            opts: &LinkOptions,
            policy: &Policy<'_>,
        ) -> Result<Box<dyn PolicyLink + 'a>, LinkError> {
            Ok(Box::new(FramedLink::connect(
                transport,
                opts,
                Some(policy.crc()),
            )?))
        }
        match self {
            ControllerSpec::Inproc => Ok(Box::new(InprocLink::new(policy))),
            ControllerSpec::Loopback => framed(LoopbackTransport::new(policy), opts, &policy),
            ControllerSpec::Exec(cmd) => framed(exec::spawn(cmd)?, opts, &policy),
            ControllerSpec::Serial(path) => framed(serial::open(path)?, opts, &policy),
            ControllerSpec::Qemu(spec) => framed(crate::qemu::spawn(spec)?, opts, &policy),
        }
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

/// Why a link could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(
        "unknown controller `{0}` (expected inproc, loopback, exec:<command>, serial:<path> or \
         qemu:<board>[:<image>])"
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
