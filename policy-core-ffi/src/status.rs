//! `subsume_status_t`: what every function of the C ABI returns.

use core::ffi::CStr;

/// What a call did: `SUBSUME_STATUS_OK` (0), or why it refused.
///
/// Values are fixed (they are the ABI): 1–15 misuse of the C interface, 16–47 a blob that
/// `subsume_policy_init` refused (one per policy-core `BlobError`, in FORMAT.md's order of
/// checks), 48–63 a step that policy-core refused (one per `StepError`). New codes are
/// only ever added. The C type is an `int32_t`, whatever the compiler's enum size
/// (`-fshort-enums` included).
///
/// The variants are spelled as in C (with the `SUBSUME_STATUS_` prefix that cbindgen
/// adds), so that a code reads the same in both languages.
#[repr(i32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[allow(non_camel_case_types, clippy::upper_case_acronyms)]
pub enum SubsumeStatus {
    /// Success.
    OK = 0,
    /// A pointer argument that must not be NULL was NULL.
    NULL_POINTER = 1,
    /// The memory given to `subsume_policy_init` is smaller than `subsume_policy_size()`.
    BUFFER_TOO_SMALL = 2,
    /// A pointer argument is not aligned for its type (the policy memory: to
    /// `subsume_policy_align()`; floats: to 4 bytes).
    MISALIGNED = 3,
    /// The policy memory overlaps the blob it would borrow.
    OVERLAP = 4,
    /// `blob_len` does not fit the address space (larger than `PTRDIFF_MAX`, or the blob
    /// would wrap past the end of memory).
    BLOB_TOO_LARGE = 5,
    /// The policy pointer does not point to an object built by `subsume_policy_init`.
    INVALID_HANDLE = 6,

    /// The blob ends before its header, table or CRC says it should.
    TRUNCATED = 16,
    /// The blob does not start with the magic bytes `SBPL`: not a policy blob.
    BAD_MAGIC = 17,
    /// The blob's format version is not the one this library reads.
    UNSUPPORTED_VERSION = 18,
    /// The blob's trailing CRC-32 does not match its bytes: it was damaged.
    CRC_MISMATCH = 19,
    /// The blob's header does not decode.
    MALFORMED_HEADER = 20,
    /// The blob's observation clip is not finite and positive.
    BAD_CLIP = 21,
    /// The blob lacks a tensor its model kind needs.
    MISSING_TENSOR = 22,
    /// The blob's tensor table names a tensor its kind does not have, or repeats one.
    UNEXPECTED_TENSOR = 23,
    /// A known tensor is in the wrong position of the blob's table.
    TENSOR_OUT_OF_ORDER = 24,
    /// A tensor's shape differs from the network's.
    SHAPE_MISMATCH = 25,
    /// A tensor's element type differs from what the blob's precision requires.
    DTYPE_MISMATCH = 26,
    /// A tensor does not start where the previous one ended.
    BAD_OFFSET = 27,
    /// A tensor's byte length does not match its shape.
    BAD_LENGTH = 28,
    /// Bytes follow the blob's last tensor.
    TRAILING_DATA = 29,
    /// A weight, bias or normaliser value in the blob is NaN or infinite.
    NON_FINITE_WEIGHT = 30,
    /// An int8 scale in the blob is not finite and positive.
    BAD_SCALE = 31,
    /// A normaliser standard deviation in the blob is not positive.
    BAD_NORMALIZER = 32,
    /// The blob is valid, but this library was built without its precision's engine (an
    /// f32 blob, policy-core's `f32` feature off).
    PRECISION_NOT_BUILT = 33,

    /// An input value is NaN or infinite; the step was refused and the state is unchanged.
    NON_FINITE_INPUT = 48,
    /// A noise value is NaN or infinite (noise is not part of this interface; kept so that
    /// every policy-core step error has a code).
    NON_FINITE_NOISE = 49,
    /// The network produced a NaN or infinity; the step was refused and the state is
    /// unchanged.
    NON_FINITE_OUTPUT = 50,
    /// The blob has no head for the behaviour asked for (validated blobs always do).
    HEAD_MISSING = 51,
}

impl SubsumeStatus {
    /// Every code, in value order.
    /// cbindgen:ignore
    pub const ALL: [SubsumeStatus; 29] = [
        SubsumeStatus::OK,
        SubsumeStatus::NULL_POINTER,
        SubsumeStatus::BUFFER_TOO_SMALL,
        SubsumeStatus::MISALIGNED,
        SubsumeStatus::OVERLAP,
        SubsumeStatus::BLOB_TOO_LARGE,
        SubsumeStatus::INVALID_HANDLE,
        SubsumeStatus::TRUNCATED,
        SubsumeStatus::BAD_MAGIC,
        SubsumeStatus::UNSUPPORTED_VERSION,
        SubsumeStatus::CRC_MISMATCH,
        SubsumeStatus::MALFORMED_HEADER,
        SubsumeStatus::BAD_CLIP,
        SubsumeStatus::MISSING_TENSOR,
        SubsumeStatus::UNEXPECTED_TENSOR,
        SubsumeStatus::TENSOR_OUT_OF_ORDER,
        SubsumeStatus::SHAPE_MISMATCH,
        SubsumeStatus::DTYPE_MISMATCH,
        SubsumeStatus::BAD_OFFSET,
        SubsumeStatus::BAD_LENGTH,
        SubsumeStatus::TRAILING_DATA,
        SubsumeStatus::NON_FINITE_WEIGHT,
        SubsumeStatus::BAD_SCALE,
        SubsumeStatus::BAD_NORMALIZER,
        SubsumeStatus::PRECISION_NOT_BUILT,
        SubsumeStatus::NON_FINITE_INPUT,
        SubsumeStatus::NON_FINITE_NOISE,
        SubsumeStatus::NON_FINITE_OUTPUT,
        SubsumeStatus::HEAD_MISSING,
    ];

    /// The code's C name, as the header spells it.
    pub const fn name(self) -> &'static CStr {
        match self {
            SubsumeStatus::OK => c"SUBSUME_STATUS_OK",
            SubsumeStatus::NULL_POINTER => c"SUBSUME_STATUS_NULL_POINTER",
            SubsumeStatus::BUFFER_TOO_SMALL => c"SUBSUME_STATUS_BUFFER_TOO_SMALL",
            SubsumeStatus::MISALIGNED => c"SUBSUME_STATUS_MISALIGNED",
            SubsumeStatus::OVERLAP => c"SUBSUME_STATUS_OVERLAP",
            SubsumeStatus::BLOB_TOO_LARGE => c"SUBSUME_STATUS_BLOB_TOO_LARGE",
            SubsumeStatus::INVALID_HANDLE => c"SUBSUME_STATUS_INVALID_HANDLE",
            SubsumeStatus::TRUNCATED => c"SUBSUME_STATUS_TRUNCATED",
            SubsumeStatus::BAD_MAGIC => c"SUBSUME_STATUS_BAD_MAGIC",
            SubsumeStatus::UNSUPPORTED_VERSION => c"SUBSUME_STATUS_UNSUPPORTED_VERSION",
            SubsumeStatus::CRC_MISMATCH => c"SUBSUME_STATUS_CRC_MISMATCH",
            SubsumeStatus::MALFORMED_HEADER => c"SUBSUME_STATUS_MALFORMED_HEADER",
            SubsumeStatus::BAD_CLIP => c"SUBSUME_STATUS_BAD_CLIP",
            SubsumeStatus::MISSING_TENSOR => c"SUBSUME_STATUS_MISSING_TENSOR",
            SubsumeStatus::UNEXPECTED_TENSOR => c"SUBSUME_STATUS_UNEXPECTED_TENSOR",
            SubsumeStatus::TENSOR_OUT_OF_ORDER => c"SUBSUME_STATUS_TENSOR_OUT_OF_ORDER",
            SubsumeStatus::SHAPE_MISMATCH => c"SUBSUME_STATUS_SHAPE_MISMATCH",
            SubsumeStatus::DTYPE_MISMATCH => c"SUBSUME_STATUS_DTYPE_MISMATCH",
            SubsumeStatus::BAD_OFFSET => c"SUBSUME_STATUS_BAD_OFFSET",
            SubsumeStatus::BAD_LENGTH => c"SUBSUME_STATUS_BAD_LENGTH",
            SubsumeStatus::TRAILING_DATA => c"SUBSUME_STATUS_TRAILING_DATA",
            SubsumeStatus::NON_FINITE_WEIGHT => c"SUBSUME_STATUS_NON_FINITE_WEIGHT",
            SubsumeStatus::BAD_SCALE => c"SUBSUME_STATUS_BAD_SCALE",
            SubsumeStatus::BAD_NORMALIZER => c"SUBSUME_STATUS_BAD_NORMALIZER",
            SubsumeStatus::PRECISION_NOT_BUILT => c"SUBSUME_STATUS_PRECISION_NOT_BUILT",
            SubsumeStatus::NON_FINITE_INPUT => c"SUBSUME_STATUS_NON_FINITE_INPUT",
            SubsumeStatus::NON_FINITE_NOISE => c"SUBSUME_STATUS_NON_FINITE_NOISE",
            SubsumeStatus::NON_FINITE_OUTPUT => c"SUBSUME_STATUS_NON_FINITE_OUTPUT",
            SubsumeStatus::HEAD_MISSING => c"SUBSUME_STATUS_HEAD_MISSING",
        }
    }

    /// The code with integer value `raw`, if there is one.
    pub fn from_raw(raw: i32) -> Option<SubsumeStatus> {
        SubsumeStatus::ALL.into_iter().find(|s| *s as i32 == raw)
    }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::*;
    use policy_core::blob::Precision;
    use policy_core::{BlobError, Head, StepError};

    #[test]
    fn all_is_in_value_order_and_complete_up_to_the_last_code() {
        let values: std::vec::Vec<i32> = SubsumeStatus::ALL.iter().map(|s| *s as i32).collect();
        assert!(values.windows(2).all(|w| w[0] < w[1]), "{values:?}");
        // Every value a variant has is found; `name` is an exhaustive match, so a variant
        // missing from ALL shows up as a value `from_raw` cannot find.
        for s in SubsumeStatus::ALL {
            assert_eq!(SubsumeStatus::from_raw(s as i32), Some(s));
        }
        assert_eq!(SubsumeStatus::from_raw(-1), None);
        assert_eq!(SubsumeStatus::from_raw(7), None);
        assert_eq!(SubsumeStatus::from_raw(i32::MAX), None);
    }

    #[test]
    fn every_policy_core_error_has_its_own_code_in_its_range() {
        let blob = [
            BlobError::Truncated,
            BlobError::BadMagic,
            BlobError::UnsupportedVersion { found: 2 },
            BlobError::CrcMismatch {
                stored: 1,
                computed: 2,
            },
            BlobError::MalformedHeader,
            BlobError::BadClip,
            BlobError::MissingTensor { name: "x" },
            BlobError::UnexpectedTensor { index: 3 },
            BlobError::TensorOutOfOrder { index: 3 },
            BlobError::ShapeMismatch { name: "x" },
            BlobError::DTypeMismatch { name: "x" },
            BlobError::BadOffset { name: "x" },
            BlobError::BadLength { name: "x" },
            BlobError::TrailingData,
            BlobError::NonFiniteWeight {
                name: "x",
                index: 1,
            },
            BlobError::BadScale {
                name: "x",
                index: 1,
            },
            BlobError::BadNormalizer { index: 1 },
            BlobError::PrecisionNotBuilt {
                precision: Precision::F32,
            },
        ];
        let step = [
            StepError::NonFiniteInput { index: 0 },
            StepError::NonFiniteNoise { index: 0 },
            StepError::NonFiniteOutput,
            StepError::HeadMissing {
                head: Head::EndToEnd,
            },
        ];
        let blob_codes: std::vec::Vec<i32> = blob
            .iter()
            .map(|e| SubsumeStatus::from(*e) as i32)
            .collect();
        let step_codes: std::vec::Vec<i32> = step
            .iter()
            .map(|e| SubsumeStatus::from(*e) as i32)
            .collect();
        // In FORMAT.md's order, consecutive from 16; step errors from 48.
        assert_eq!(
            blob_codes,
            (16..16 + blob.len() as i32).collect::<std::vec::Vec<_>>()
        );
        assert_eq!(
            step_codes,
            (48..48 + step.len() as i32).collect::<std::vec::Vec<_>>()
        );
        // Every code that is neither is FFI misuse or OK, below 16.
        let mapped = blob_codes.len() + step_codes.len();
        let misuse = SubsumeStatus::ALL
            .iter()
            .filter(|s| (**s as i32) < 16)
            .count();
        assert_eq!(mapped + misuse, SubsumeStatus::ALL.len());
    }
}
