//! Typed errors of the simulator and its tools.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(
        "the Fetch model was not found in {0}; run `cargo xtask setup` (or set SUBSUME_ASSETS_DIR \
         to a directory holding fetch/pick_and_place.xml)"
    )]
    AssetsMissing(PathBuf),
    #[error("MuJoCo could not load the Fetch model: {0}")]
    Model(String),
    #[error("unknown task `{0}` (expected `gym-v4` or `rotated`)")]
    UnknownTask(String),
    #[error("unknown object `{0}` (expected `cube` or `bar`)")]
    UnknownObject(String),
    #[error("action has {got} components but task `{task}` takes {expected}")]
    ActionLength {
        task: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("action component {index} is not finite ({value})")]
    NonFiniteAction { index: usize, value: f64 },
    #[error("the episode is over (truncated or faulted); call reset first")]
    EpisodeOver,
    #[error("a worker thread panicked")]
    WorkerPanicked,
    #[error("invalid scenario: {0}")]
    Scenario(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The workspace's atomic write failed; the path is the file that was to be written.
impl From<atomic_file::Error> for SimError {
    fn from(e: atomic_file::Error) -> Self {
        SimError::Io {
            path: e.path,
            source: e.source,
        }
    }
}

/// Errors of closed-loop runs over a link, parity and fault sweeps.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Link(#[from] crate::link::LinkError),
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Blob {
        path: PathBuf,
        source: policy_core::BlobError,
    },
    #[error(transparent)]
    Write(#[from] atomic_file::Error),
    /// A report could not be rendered (CSV, JSON or SVG); names the file.
    #[error("{file}: {reason}")]
    Render { file: &'static str, reason: String },
    #[error("{0}")]
    Invalid(String),
}
