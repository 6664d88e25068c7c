//! export: float checkpoint → versioned, checksummed policy blob; inspection; quantisation
//! error report.
//!
//! The encoder lives here and the decoder in policy-core; both are held to the golden
//! vectors in `policy-core/tests/data` (see `policy-core/FORMAT.md`).
//!
//! ```no_run
//! use export::{Checkpoint, Calibration, Precision, encode, quant_report, write_blob};
//! # fn main() -> Result<(), export::ExportError> {
//! let ck = Checkpoint::load("run/ckpt.safetensors".as_ref(), "run/ckpt.json".as_ref())?;
//! let blob = write_blob(&ck, Precision::Int8, "run/policy-int8.blob".as_ref())?;
//! let report = quant_report(&ck, &blob, &Calibration::synthetic(&ck, 1000, 0))?;
//! println!("{report}");
//! # Ok(()) }
//! ```

use std::path::PathBuf;

use policy_core::{BlobError, ModelKind};

mod checkpoint;
mod encode;
mod inspect;
mod io;
mod report;
mod rng;

pub use checkpoint::{Checkpoint, Meta, Tensor};
pub use encode::{RawTensor, assemble, crc32, encode, quantize_rows, stored_tensors, write_blob};
pub use inspect::{Inspection, TableRow, inspect};
pub use io::{read, write_atomic};
pub use policy_core::blob::Precision;
pub use report::{
    ActionError, Calibration, EPISODE_LEN, LayerError, QuantReport, StepError, quant_report,
};
pub use rng::{Normal, SplitMix64};

/// Everything that can go wrong in export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// JSON metadata did not parse.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        source: serde_json::Error,
    },
    /// The safetensors file did not parse.
    #[error("safetensors: {0}")]
    SafeTensors(String),
    /// A tensor is not F32.
    #[error("tensor {name} has dtype {dtype}; only F32 checkpoints are supported")]
    UnsupportedDType {
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// `model_kind` in the metadata is not a known kind.
    #[error("unknown model kind {0:?} (expected deployed, end_to_end or behaviours)")]
    UnknownKind(String),
    /// The metadata's kind disagrees with the tensors present.
    #[error("model kind {} does not match the tensors, which make a {} model", meta.name(), tensors.name())]
    KindMismatch {
        /// Kind claimed.
        meta: ModelKind,
        /// Kind the tensors form.
        tensors: ModelKind,
    },
    /// A tensor the kind requires is absent.
    #[error("missing tensor {0}")]
    MissingTensor(&'static str),
    /// A tensor that is not part of the kind.
    #[error("unexpected tensor {0}")]
    UnexpectedTensor(String),
    /// Wrong shape.
    #[error("tensor {name}: shape {found:?}, architecture says {expected:?}")]
    ShapeMismatch {
        /// Tensor name.
        name: &'static str,
        /// Architecture shape.
        expected: Vec<usize>,
        /// Shape found.
        found: Vec<usize>,
    },
    /// Data length disagrees with the shape.
    #[error("tensor {name}: {found} values for {expected} elements")]
    DataLength {
        /// Tensor name.
        name: &'static str,
        /// Elements of the shape.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// A NaN or infinity.
    #[error("tensor {name}[{index}] is not finite")]
    NonFinite {
        /// Tensor name.
        name: &'static str,
        /// Element index.
        index: usize,
    },
    /// A normaliser std ≤ 0.
    #[error("normalizer.std[{index}] is not positive")]
    BadNormalizer {
        /// Component.
        index: usize,
    },
    /// The clip is not finite and positive.
    #[error("normalizer_clip {0} is not finite and positive")]
    BadClip(f32),
    /// The encoder could not represent the table.
    #[error("encode: {0}")]
    Encode(String),
    /// policy-core rejected a blob this crate just encoded (a bug, never expected).
    #[error("self-check failed, policy-core rejects the encoded blob: {0}")]
    SelfCheck(BlobError),
    /// policy-core rejected a given blob.
    #[error("invalid blob: {0}")]
    Blob(BlobError),
    /// A calibration file is unusable.
    #[error("calibration: {0}")]
    Calibration(String),
}
