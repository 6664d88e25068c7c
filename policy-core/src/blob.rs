//! The weight blob: postcard header, tensor data, CRC-32 (see `FORMAT.md`).
//!
//! `parse` reads the structure without judging it, for tools such as `export inspect`;
//! [`crate::Policy::from_blob`] additionally requires a matching CRC and a tensor table
//! that is exactly the layout the architecture expects ([`layout`]).

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::arch::{ModelKind, Role, TensorSpec};
use crate::crc32::crc32;

pub(crate) mod table;

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"SBPL";
/// The only format version this decoder reads.
pub const FORMAT_VERSION: u16 = 1;
/// Capacity of the decoded tensor table; a deployed int8 blob uses 38 entries.
pub const MAX_TENSORS: usize = 40;
/// Highest tensor rank (weights are matrices).
pub const MAX_RANK: usize = 2;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;

/// How the linear-layer weights are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Precision {
    /// f32 weights: the reference.
    F32,
    /// int8 weights, one f32 scale per output row, f32 biases and normaliser.
    Int8,
}

impl Precision {
    /// Lower-case name used by the CLI (`f32`, `int8`).
    pub const fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Int8 => "int8",
        }
    }
}

/// Element type of one stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum DType {
    /// Little-endian IEEE-754 binary32.
    F32,
    /// Two's-complement signed byte.
    I8,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::I8 => 1,
        }
    }
}

/// A tensor's shape as stored: one `u32` per dimension.
pub type Shape = heapless::Vec<u32, MAX_RANK, u8>;

/// One row of the tensor table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorEntry<'a> {
    /// PyTorch name, or `<weight name>_scale` for an int8 scale vector.
    pub name: &'a str,
    /// Dimensions, outermost first.
    pub shape: Shape,
    /// Element type.
    pub dtype: DType,
    /// Byte offset from the start of the data section.
    pub offset: u32,
    /// Byte length (`numel · dtype size`).
    pub len: u32,
}

/// The postcard-encoded header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header<'a> {
    /// [`MAGIC`].
    pub magic: [u8; 4],
    /// [`FORMAT_VERSION`].
    pub version: u16,
    /// Which heads (and whether the arbiter) are present.
    pub kind: ModelKind,
    /// Weight precision.
    pub precision: Precision,
    /// Normalised observations are clamped to `[-obs_clip, obs_clip]`.
    pub obs_clip: f32,
    /// Tensors in data order.
    #[serde(borrow)]
    pub tensors: heapless::Vec<TensorEntry<'a>, MAX_TENSORS, u8>,
}

/// Why a blob was rejected. Every malformed input maps to one of these; none panics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobError {
    /// The blob ends before its header, table or CRC says it should.
    Truncated,
    /// The first four bytes are not [`MAGIC`].
    BadMagic,
    /// A version this decoder does not read.
    UnsupportedVersion {
        /// Version found in the header.
        found: u16,
    },
    /// The trailing CRC-32 does not match the bytes before it.
    CrcMismatch {
        /// CRC stored in the blob.
        stored: u32,
        /// CRC computed over the blob.
        computed: u32,
    },
    /// The header is not valid postcard for [`Header`] (bad enum tag, invalid UTF-8,
    /// over-long varint, more than [`MAX_TENSORS`] entries, …).
    MalformedHeader,
    /// The observation clip is not finite and positive.
    BadClip,
    /// The table lacks a tensor the model kind requires.
    MissingTensor {
        /// The expected tensor.
        name: &'static str,
    },
    /// Table entry `index` names no tensor of this kind and precision, or repeats one.
    UnexpectedTensor {
        /// Position in the tensor table.
        index: usize,
    },
    /// Table entry `index` is a known tensor in the wrong position.
    TensorOutOfOrder {
        /// Position in the tensor table.
        index: usize,
    },
    /// A tensor's shape differs from the architecture.
    ShapeMismatch {
        /// The tensor.
        name: &'static str,
    },
    /// A tensor's element type differs from what the precision requires.
    DTypeMismatch {
        /// The tensor.
        name: &'static str,
    },
    /// A tensor does not start where the previous one ended.
    BadOffset {
        /// The tensor.
        name: &'static str,
    },
    /// A tensor's byte length is not `numel · dtype size`.
    BadLength {
        /// The tensor.
        name: &'static str,
    },
    /// Bytes follow the last tensor.
    TrailingData,
    /// A weight, bias or normaliser value is NaN or infinite.
    NonFiniteWeight {
        /// The tensor.
        name: &'static str,
        /// Element index.
        index: usize,
    },
    /// An int8 scale is not finite and positive.
    BadScale {
        /// The scale tensor.
        name: &'static str,
        /// Row index.
        index: usize,
    },
    /// A normaliser standard deviation is not positive.
    BadNormalizer {
        /// Observation component.
        index: usize,
    },
    /// The blob is valid but its precision's engine was left out of this build (f32
    /// blobs without policy-core's `f32` feature).
    PrecisionNotBuilt {
        /// The blob's precision.
        precision: Precision,
    },
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            BlobError::Truncated => f.write_str("blob is truncated"),
            BlobError::BadMagic => f.write_str("not a policy blob (bad magic)"),
            BlobError::UnsupportedVersion { found } => {
                write!(
                    f,
                    "unsupported format version {found} (this decoder reads {FORMAT_VERSION})"
                )
            }
            BlobError::CrcMismatch { stored, computed } => {
                write!(
                    f,
                    "CRC mismatch: stored {stored:#010x}, computed {computed:#010x}"
                )
            }
            BlobError::MalformedHeader => f.write_str("malformed header"),
            BlobError::BadClip => f.write_str("observation clip is not finite and positive"),
            BlobError::MissingTensor { name } => write!(f, "missing tensor {name}"),
            BlobError::UnexpectedTensor { index } => {
                write!(f, "unexpected tensor at table index {index}")
            }
            BlobError::TensorOutOfOrder { index } => {
                write!(f, "tensor at table index {index} is out of order")
            }
            BlobError::ShapeMismatch { name } => write!(f, "shape mismatch for {name}"),
            BlobError::DTypeMismatch { name } => write!(f, "dtype mismatch for {name}"),
            BlobError::BadOffset { name } => write!(f, "bad offset for {name}"),
            BlobError::BadLength { name } => write!(f, "bad byte length for {name}"),
            BlobError::TrailingData => f.write_str("data follows the last tensor"),
            BlobError::NonFiniteWeight { name, index } => {
                write!(f, "non-finite value in {name}[{index}]")
            }
            BlobError::BadScale { name, index } => {
                write!(f, "scale {name}[{index}] is not finite and positive")
            }
            BlobError::PrecisionNotBuilt { precision } => {
                write!(f, "this build has no {} engine", precision.name())
            }
            BlobError::BadNormalizer { index } => {
                write!(f, "normalizer.std[{index}] is not positive")
            }
        }
    }
}

impl core::error::Error for BlobError {}

fn header_error(e: postcard::Error) -> BlobError {
    match e {
        postcard::Error::DeserializeUnexpectedEnd => BlobError::Truncated,
        _ => BlobError::MalformedHeader,
    }
}

/// A structurally parsed blob whose CRC and tensors have not been judged.
#[derive(Clone, Debug)]
pub struct RawBlob<'a> {
    /// The decoded header.
    pub header: Header<'a>,
    /// Bytes taken by the header.
    pub header_len: usize,
    /// The data section (between header and CRC).
    pub data: &'a [u8],
    /// CRC-32 stored in the last four bytes.
    pub stored_crc: u32,
    /// CRC-32 computed over everything before them.
    pub computed_crc: u32,
}

impl<'a> RawBlob<'a> {
    /// Whether the stored CRC matches.
    pub fn crc_ok(&self) -> bool {
        self.stored_crc == self.computed_crc
    }

    /// The bytes of a table entry, `None` when they fall outside the data section.
    pub fn bytes(&self, entry: &TensorEntry<'_>) -> Option<&'a [u8]> {
        let start = usize::try_from(entry.offset).ok()?;
        let len = usize::try_from(entry.len).ok()?;
        self.data.get(start..start.checked_add(len)?)
    }
}

#[derive(Deserialize)]
struct Prefix {
    magic: [u8; 4],
    version: u16,
}

/// Checks magic and version; returns the body (everything before the CRC) and the stored CRC.
fn split(blob: &[u8]) -> Result<(&[u8], u32), BlobError> {
    match blob.get(..MAGIC.len()) {
        Some(m) if m == MAGIC => {}
        Some(_) => return Err(BlobError::BadMagic),
        None => return Err(BlobError::Truncated),
    }
    let (prefix, _) = postcard::take_from_bytes::<Prefix>(blob).map_err(header_error)?;
    if prefix.magic != MAGIC {
        return Err(BlobError::BadMagic);
    }
    if prefix.version != FORMAT_VERSION {
        return Err(BlobError::UnsupportedVersion {
            found: prefix.version,
        });
    }
    let split = blob
        .len()
        .checked_sub(CRC_LEN)
        .ok_or(BlobError::Truncated)?;
    let (body, crc) = blob.split_at_checked(split).ok_or(BlobError::Truncated)?;
    match crc.first_chunk::<CRC_LEN>() {
        Some(c) => Ok((body, u32::from_le_bytes(*c))),
        None => Err(BlobError::Truncated),
    }
}

fn decode<'a>(
    body: &'a [u8],
    stored_crc: u32,
    computed_crc: u32,
) -> Result<RawBlob<'a>, BlobError> {
    let (header, data) = postcard::take_from_bytes::<Header<'a>>(body).map_err(header_error)?;
    Ok(RawBlob {
        header,
        header_len: body.len() - data.len(),
        data,
        stored_crc,
        computed_crc,
    })
}

/// Parses magic, version and header, and computes the CRC, without checking the CRC or
/// the tensor table (for tools that show a damaged blob).
///
/// # Errors
/// [`BlobError::Truncated`], [`BlobError::BadMagic`], [`BlobError::UnsupportedVersion`]
/// or [`BlobError::MalformedHeader`].
pub fn parse(blob: &[u8]) -> Result<RawBlob<'_>, BlobError> {
    let (body, stored) = split(blob)?;
    decode(body, stored, crc32(body))
}

/// As [`parse`], but a CRC mismatch is reported before the header is decoded, so damage
/// anywhere reads as [`BlobError::CrcMismatch`] rather than as whatever it broke.
///
/// # Errors
/// As [`parse`], plus [`BlobError::CrcMismatch`].
pub fn parse_checked(blob: &[u8]) -> Result<RawBlob<'_>, BlobError> {
    let (body, stored) = split(blob)?;
    let computed = crc32(body);
    if stored != computed {
        return Err(BlobError::CrcMismatch { stored, computed });
    }
    decode(body, stored, computed)
}

/// One tensor of a blob layout: an architecture tensor, or the scale vector of an int8 weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayoutEntry {
    /// Name in the tensor table.
    pub name: &'static str,
    /// The architecture tensor (for a scale: the weight it scales).
    pub spec: &'static TensorSpec,
    /// Whether this is the per-row scale of `spec`.
    pub is_scale: bool,
    /// Element type.
    pub dtype: DType,
    /// Expected shape (`[rows]` for a scale).
    pub dims: [usize; MAX_RANK],
    /// Rank of `dims` actually used.
    pub rank: usize,
}

impl LayoutEntry {
    /// Element count.
    pub fn numel(&self) -> usize {
        self.dims.iter().take(self.rank).product()
    }

    /// Byte length in the data section.
    pub fn byte_len(&self) -> usize {
        self.numel() * self.dtype.size()
    }
}

/// The tensors a blob of `kind` and `precision` must hold, in order: architecture order,
/// each int8 weight followed by its `_scale` vector.
pub fn layout(kind: ModelKind, precision: Precision) -> impl Iterator<Item = LayoutEntry> {
    crate::arch::tensors(kind).flat_map(move |spec| {
        let mut dims = [0usize; MAX_RANK];
        for (d, s) in dims.iter_mut().zip(spec.shape) {
            *d = *s;
        }
        let base = LayoutEntry {
            name: spec.name,
            spec,
            is_scale: false,
            dtype: DType::F32,
            dims,
            rank: spec.shape.len(),
        };
        match (spec.role, precision) {
            (Role::Weight { scale_name }, Precision::Int8) => [
                Some(LayoutEntry {
                    dtype: DType::I8,
                    ..base
                }),
                Some(LayoutEntry {
                    name: scale_name,
                    is_scale: true,
                    dims: [spec.rows(), 0],
                    rank: 1,
                    ..base
                }),
            ],
            _ => [Some(base), None],
        }
        .into_iter()
        .flatten()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn int8_layout_interleaves_scales_after_weights() {
        let names: heapless::Vec<&str, 48> = layout(ModelKind::EndToEnd, Precision::Int8)
            .map(|l| l.name)
            .collect();
        assert_eq!(
            names.as_slice(),
            [
                "normalizer.mean",
                "normalizer.std",
                "features.0.weight",
                "features.0.weight_scale",
                "features.0.bias",
                "features.2.weight",
                "features.2.weight_scale",
                "features.2.bias",
                "heads.end_to_end.mean.weight",
                "heads.end_to_end.mean.weight_scale",
                "heads.end_to_end.mean.bias",
                "heads.end_to_end.log_std.weight",
                "heads.end_to_end.log_std.weight_scale",
                "heads.end_to_end.log_std.bias",
            ]
        );
        assert_eq!(layout(ModelKind::Deployed, Precision::Int8).count(), 38);
        assert!(layout(ModelKind::Deployed, Precision::Int8).count() <= MAX_TENSORS);
    }

    #[test]
    fn short_or_foreign_inputs_are_typed_errors() {
        assert_eq!(parse(b"").unwrap_err(), BlobError::Truncated);
        assert_eq!(parse(b"SBP").unwrap_err(), BlobError::Truncated);
        assert_eq!(
            parse(b"SBPX\x01\x00\x00\x00\x00").unwrap_err(),
            BlobError::BadMagic
        );
        assert_eq!(parse(b"SBPL").unwrap_err(), BlobError::Truncated);
        assert_eq!(
            parse(b"SBPL\x02\0\0\0\0\0\0\0").unwrap_err(),
            BlobError::UnsupportedVersion { found: 2 }
        );
        // Version as a two-byte varint (0x80 0x01 = 128).
        assert_eq!(
            parse(b"SBPL\x80\x01\0\0\0\0\0").unwrap_err(),
            BlobError::UnsupportedVersion { found: 128 }
        );
        assert_eq!(
            parse(b"SBPL\x01\0\0\0\0").unwrap_err(),
            BlobError::Truncated
        );
    }
}
