//! Human-readable view of a blob: header, tensor table, sizes, CRC and validation status.

use std::fmt;

use policy_core::blob::{self, DType, Precision};
use policy_core::{BlobError, ModelKind, Policy};
use serde::Serialize;

/// One tensor-table row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TableRow {
    /// Table name.
    pub name: String,
    /// Stored shape.
    pub shape: Vec<u32>,
    /// `f32` or `i8`.
    pub dtype: &'static str,
    /// Offset in the data section.
    pub offset: u32,
    /// Bytes.
    pub len: u32,
}

/// What `export inspect` reports.
#[derive(Clone, Debug, Serialize)]
pub struct Inspection {
    /// Total blob bytes.
    pub len: usize,
    /// Format version.
    pub version: u16,
    /// Model kind name.
    pub kind: &'static str,
    /// Precision name.
    pub precision: &'static str,
    /// Observation clip.
    pub obs_clip: f32,
    /// Header bytes (magic through tensor table).
    pub header_len: usize,
    /// Data-section bytes.
    pub data_len: usize,
    /// CRC stored in the blob.
    pub stored_crc: u32,
    /// CRC computed over the blob.
    pub computed_crc: u32,
    /// The tensor table.
    pub tensors: Vec<TableRow>,
    /// `None` when policy-core accepts the blob, otherwise why not.
    pub error: Option<String>,
    #[serde(skip)]
    kind_value: ModelKind,
    #[serde(skip)]
    precision_value: Precision,
}

impl Inspection {
    /// Whether policy-core's `Policy::from_blob` accepts the blob.
    pub fn valid(&self) -> bool {
        self.error.is_none()
    }

    /// The header's model kind.
    pub fn model_kind(&self) -> ModelKind {
        self.kind_value
    }

    /// The header's precision.
    pub fn model_precision(&self) -> Precision {
        self.precision_value
    }
}

/// Parses `blob` and runs policy-core's full validation on it.
///
/// # Errors
/// The [`BlobError`] when not even the header can be parsed (then there is nothing to show).
pub fn inspect(blob: &[u8]) -> Result<Inspection, BlobError> {
    let raw = blob::parse(blob)?;
    let h = &raw.header;
    let tensors = h
        .tensors
        .iter()
        .map(|t| TableRow {
            name: t.name.to_string(),
            shape: t.shape.to_vec(),
            dtype: match t.dtype {
                DType::F32 => "f32",
                DType::I8 => "i8",
            },
            offset: t.offset,
            len: t.len,
        })
        .collect();
    Ok(Inspection {
        len: blob.len(),
        version: h.version,
        kind: h.kind.name(),
        precision: h.precision.name(),
        obs_clip: h.obs_clip,
        header_len: raw.header_len,
        data_len: raw.data.len(),
        stored_crc: raw.stored_crc,
        computed_crc: raw.computed_crc,
        tensors,
        error: Policy::from_blob(blob).err().map(|e| e.to_string()),
        kind_value: h.kind,
        precision_value: h.precision,
    })
}

impl fmt::Display for Inspection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let crc = if self.stored_crc == self.computed_crc {
            "ok"
        } else {
            "MISMATCH"
        };
        writeln!(
            f,
            "format v{}  kind {}  precision {}  obs_clip {}",
            self.version, self.kind, self.precision, self.obs_clip
        )?;
        writeln!(
            f,
            "size {} B = header {} + data {} + crc 4;  crc {:#010x} ({crc}, computed {:#010x})",
            self.len, self.header_len, self.data_len, self.stored_crc, self.computed_crc
        )?;
        writeln!(
            f,
            "{:<40} {:>12} {:>5} {:>8} {:>8}",
            "tensor", "shape", "dtype", "offset", "bytes"
        )?;
        for t in &self.tensors {
            let shape = t
                .shape
                .iter()
                .map(u32::to_string)
                .collect::<Vec<_>>()
                .join("x");
            writeln!(
                f,
                "{:<40} {:>12} {:>5} {:>8} {:>8}",
                t.name, shape, t.dtype, t.offset, t.len
            )?;
        }
        match &self.error {
            None => write!(f, "valid: policy-core accepts this blob"),
            Some(e) => write!(f, "INVALID: {e}"),
        }
    }
}
