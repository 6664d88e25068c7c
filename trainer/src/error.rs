//! The trainer's one error type: every fallible trainer function returns [`Result`].

use std::path::PathBuf;

/// Everything that can stop a training run, an evaluation or a report.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A tensor operation failed (shape mismatch, missing parameter, ...).
    #[error("tensor operation: {0}")]
    Candle(#[from] candle_core::Error),
    /// The simulator refused (missing assets, bad action, worker panic, ...).
    #[error(transparent)]
    Sim(#[from] sim_harness::SimError),
    /// A checkpoint or blob could not be built, read or written.
    #[error(transparent)]
    Export(#[from] export::ExportError),
    /// An atomic write failed (the error names the file).
    #[error(transparent)]
    Write(#[from] atomic_file::Error),
    /// A file could not be read or a directory created.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A JSON record (configuration, summary, progress) did not encode or parse.
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A file (resume checkpoint, earlier run's summary, CSV) is unusable or was not
    /// written; `path` is the file.
    #[error("{}: {problem}", path.display())]
    File { path: PathBuf, problem: String },
    /// Rendering evaluation episodes failed (no offscreen OpenGL, an unwritable output,
    /// a replay that diverged).
    #[error("rendering: {0}")]
    Render(String),
    /// A seed sweep could not run or record its seeds.
    #[error(transparent)]
    Sweep(#[from] SweepError),
    /// Some seeds of a sweep failed (each is recorded in sweep.md with its error).
    #[error("{failed} of {total} seeds failed (see sweep.md)")]
    SeedsFailed { failed: usize, total: usize },
    /// The sweep's thread check found blobs that depend on the thread count (a bug).
    #[error("seeds {0:?} learnt different blobs with --threads 1: learning depends on the cores")]
    ThreadDependent(Vec<u64>),
    /// A stopping rule was configured with a threshold or confidence it cannot use.
    #[error("stopping rule: {0}")]
    Stopping(#[from] crate::stopping::StoppingError),
    /// A plot could not be drawn.
    #[error("plot: {0}")]
    Plot(String),
    /// policy-core refused a blob.
    #[error("{what} is not a valid policy blob: {problem}")]
    Blob { what: String, problem: String },
    /// A state restored from a checkpoint does not fit the run continuing it.
    #[error("resume checkpoint: {0}")]
    Restore(String),
    /// An internal invariant did not hold (a bug, not bad input).
    #[error("internal error: {0}")]
    Invariant(&'static str),
    /// A command-line value is not one the trainer knows.
    #[error("{0}")]
    Usage(String),
    /// A configuration file, key or value the trainer cannot use.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A worker thread (a choreographer rollout, an evaluation) panicked or poisoned
    /// shared state.
    #[error("a worker thread panicked")]
    WorkerPanicked,
    /// A stage of a run missed its target; the run directory's summary.json says so.
    #[error(
        "the run failed at stage {stage}: {reached}; {} has status failed, and `latest` was \
         left where it was",
        dir.display()
    )]
    StageFailed {
        stage: String,
        reached: String,
        dir: PathBuf,
    },
    /// The test seam `RunConfig::halt_after` stopped the run after a checkpoint.
    #[error("halted after the checkpoint at {0} training episodes")]
    Halted(usize),
}

/// The trainer's result type.
pub type Result<T> = std::result::Result<T, TrainError>;

impl TrainError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> TrainError {
        let path = path.into();
        move |source| TrainError::Io { path, source }
    }

    /// A JSON error on `path`.
    pub fn json(path: impl Into<PathBuf>) -> impl FnOnce(serde_json::Error) -> TrainError {
        let path = path.into();
        move |source| TrainError::Json { path, source }
    }

    /// A problem with the file at `path`.
    pub fn file(path: impl Into<PathBuf>, problem: impl Into<String>) -> TrainError {
        TrainError::File {
            path: path.into(),
            problem: problem.into(),
        }
    }
}

impl<T> From<std::sync::PoisonError<T>> for TrainError {
    fn from(_: std::sync::PoisonError<T>) -> Self {
        TrainError::WorkerPanicked
    }
}

/// Why a sweep could not run or could not write its reports (a failing seed is not one:
/// it is recorded in its row).
/// (Defined here, not in `sweep`, so that this module imports nothing it is imported by.)
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("--seeds `{0}`: expected A..B with A ≤ B (both included), e.g. 1..10")]
    BadSeeds(String),
    #[error("`{0}` is set by the sweep for each seed; remove it from the options after `--`")]
    ReservedOption(String),
    #[error("--jobs must be at least 1")]
    NoJobs,
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Write(#[from] atomic_file::Error),
    #[error("{}: {message}", path.display())]
    Report { path: PathBuf, message: String },
    #[error(
        "{} was started with {earlier}, this sweep has {now}: its records would mix \
         configurations; use another --run-dir, or --allow-mixed to go on anyway",
        path.display()
    )]
    Mixed {
        path: PathBuf,
        earlier: String,
        now: String,
    },
}

/// Why a configuration could not be resolved; each names the key and its origin.
/// (Defined here, not in `config`, so that this module imports nothing it is imported by.)
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read the config file {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} is not valid TOML: {problem}", path.display())]
    Syntax { path: PathBuf, problem: String },
    #[error(
        "unknown config key `{key}` in {origin} (the keys and their defaults: \
         docs/configuration.md)"
    )]
    UnknownKey { key: String, origin: String },
    #[error("`{key}` in {origin} is set by the command ({how}), not by a configuration")]
    CommandOwned {
        key: String,
        origin: String,
        how: &'static str,
    },
    #[error("`{key}` in {origin}: {problem}")]
    Invalid {
        key: String,
        origin: String,
        problem: String,
    },
    #[error("`--set {0}` is not KEY=VALUE (for example `--set a3c.gamma=0.9`)")]
    SetSyntax(String),
    #[error("`{key}` = {value} is out of range: it must be {expected}")]
    OutOfRange {
        key: &'static str,
        value: f64,
        expected: &'static str,
    },
}
