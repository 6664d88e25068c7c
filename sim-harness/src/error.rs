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
    /// `--profile` or `--perturb` names no known profile or perturbation.
    #[error(transparent)]
    Conditions(#[from] crate::conditions::ConditionArgsError),
    /// A report could not be serialised as JSON.
    #[error("the report could not be serialised as JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Dropped or corrupted frames were asked of a controller that exchanges no frames.
    #[error(
        "dropped or corrupted frames need a framed controller (loopback, exec:<command>, \
         serial:<path> or qemu:<board>), not `{controller}`; pick one with --controller, or \
         leave the drop and corruption levels out"
    )]
    FaultsNeedFramedController {
        controller: crate::link::ControllerSpec,
    },
    /// One of the two blobs parity compares is not a valid policy blob.
    #[error("the {role} blob is not a valid policy blob: {source}")]
    ParityBlob {
        role: BlobRole,
        source: policy_core::BlobError,
    },
    /// Parity's reference runs policy-core's float path; an int8 reference compares nothing.
    #[error(
        "the reference must be an f32 blob (policy-core's float path) but it is {}; give \
         the checkpoint's f32 export (policy-f32.blob) as the reference",
        .precision.name()
    )]
    ReferenceNotF32 { precision: policy_core::Precision },
    /// Parity compares two blobs of one model kind.
    #[error(
        "the reference is a `{}` model and the candidate a `{}` model; parity compares two blobs of the same \
         kind (export both from one checkpoint)",
        .reference.name(),
        .candidate.name()
    )]
    ReferenceCandidateMismatch {
        reference: policy_core::ModelKind,
        candidate: policy_core::ModelKind,
    },
}

/// Which of the two blobs of a parity run an error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobRole {
    /// The f32 blob the candidate is judged against (`--reference`).
    Reference,
    /// The blob under test (`--blob`).
    Candidate,
}

impl std::fmt::Display for BlobRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BlobRole::Reference => "reference",
            BlobRole::Candidate => "candidate",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::{ConditionArgsError, UnknownPerturbation};
    use crate::link::ControllerSpec;

    #[test]
    fn condition_names_keep_their_own_message() {
        let err = RunError::from(ConditionArgsError::from(UnknownPerturbation("kick".into())));
        assert!(matches!(err, RunError::Conditions(_)), "{err:?}");
        assert_eq!(
            err.to_string(),
            "unknown perturbation `kick` (expected `none` or `knock`)"
        );
    }

    #[test]
    fn a_json_failure_is_its_own_variant() {
        let json = serde_json::from_str::<u8>("[").err().map(RunError::from);
        assert!(matches!(json, Some(RunError::Json(_))), "{json:?}");
        let message = json.map(|e| e.to_string()).unwrap_or_default();
        assert!(message.starts_with("the report could not be serialised as JSON: "));
    }

    #[test]
    fn parity_and_fault_errors_name_what_is_wrong_and_what_to_do() {
        let framed = RunError::FaultsNeedFramedController {
            controller: ControllerSpec::Inproc,
        };
        assert!(
            framed
                .to_string()
                .contains("not `inproc`; pick one with --controller")
        );
        let blob = RunError::ParityBlob {
            role: BlobRole::Reference,
            source: policy_core::BlobError::BadMagic,
        };
        assert_eq!(
            blob.to_string(),
            "the reference blob is not a valid policy blob: not a policy blob (bad magic)"
        );
        let precision = RunError::ReferenceNotF32 {
            precision: policy_core::Precision::Int8,
        };
        assert!(
            precision.to_string().starts_with(
                "the reference must be an f32 blob (policy-core's float path) but it is int8"
            ),
            "{precision}"
        );
        let kinds = RunError::ReferenceCandidateMismatch {
            reference: policy_core::ModelKind::Deployed,
            candidate: policy_core::ModelKind::EndToEnd,
        };
        assert!(kinds.to_string().starts_with(
            "the reference is a `deployed` model and the candidate a `end_to_end` model"
        ));
    }
}
