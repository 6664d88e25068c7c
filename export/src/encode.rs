//! The encoder: checkpoint → blob (`FORMAT.md`), and the int8 quantiser.

use std::path::Path;

use policy_core::blob::{self, DType, FORMAT_VERSION, Header, MAGIC, Precision, TensorEntry};
use policy_core::{ModelKind, Policy};

use crate::io::write_atomic;
use crate::{Checkpoint, ExportError};

/// The CRC the decoder checks, computed with the `crc` crate (an implementation
/// independent of policy-core's).
pub fn crc32(bytes: &[u8]) -> u32 {
    crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(bytes)
}

/// Symmetric per-row int8 quantisation of a `[rows, cols]` matrix.
///
/// `scale_r = max_j |w_rj| / 127` (1.0 for an all-zero row, any positive value would do),
/// `q_rj = round(w_rj / scale_r)` in `[-127, 127]`, so `|w − q·scale| ≤ scale / 2`.
pub fn quantize_rows(w: &[f32], cols: usize) -> (Vec<i8>, Vec<f32>) {
    let mut q = Vec::with_capacity(w.len());
    let mut scales = Vec::with_capacity(w.len() / cols.max(1));
    for row in w.chunks(cols.max(1)) {
        let m = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let s = if m > 0.0 { m / 127.0 } else { 1.0 };
        scales.push(s);
        q.extend(
            row.iter()
                .map(|&v| (v / s).round().clamp(-127.0, 127.0) as i8),
        );
    }
    (q, scales)
}

/// One tensor to place in a blob, already in its stored form.
#[derive(Clone, Debug, PartialEq)]
pub struct RawTensor {
    /// Table name.
    pub name: String,
    /// Stored shape.
    pub shape: Vec<u32>,
    /// Element type.
    pub dtype: DType,
    /// Little-endian element bytes.
    pub bytes: Vec<u8>,
}

/// Assembles a blob from raw parts without checking them against the architecture:
/// header (offsets assigned contiguously), data, CRC. [`encode`] is the checked entry
/// point; this one exists so tests can build deliberately wrong blobs.
///
/// # Errors
/// [`ExportError::Encode`] when the table exceeds the decoder's capacities.
pub fn assemble(
    kind: ModelKind,
    precision: Precision,
    obs_clip: f32,
    tensors: &[RawTensor],
) -> Result<Vec<u8>, ExportError> {
    let mut table = heapless::Vec::new();
    let mut offset = 0u32;
    for t in tensors {
        let len = u32::try_from(t.bytes.len())
            .map_err(|_| ExportError::Encode("tensor too large".into()))?;
        let shape = heapless::Vec::from_slice(&t.shape)
            .map_err(|_| ExportError::Encode(format!("{}: rank > 2", t.name)))?;
        let entry = TensorEntry {
            name: &t.name,
            shape,
            dtype: t.dtype,
            offset,
            len,
        };
        table
            .push(entry)
            .map_err(|_| ExportError::Encode("more tensors than MAX_TENSORS".into()))?;
        offset = offset
            .checked_add(len)
            .ok_or_else(|| ExportError::Encode("blob too large".into()))?;
    }
    let header = Header {
        magic: MAGIC,
        version: FORMAT_VERSION,
        kind,
        precision,
        obs_clip,
        tensors: table,
    };
    let mut out = postcard::to_allocvec(&header).map_err(|e| ExportError::Encode(e.to_string()))?;
    for t in tensors {
        out.extend_from_slice(&t.bytes);
    }
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// The stored tensors of `checkpoint` at `precision`, in [`blob::layout`] order.
pub fn stored_tensors(
    checkpoint: &Checkpoint,
    precision: Precision,
) -> Result<Vec<RawTensor>, ExportError> {
    let mut out = Vec::new();
    let mut pending_scales: Option<Vec<f32>> = None;
    for l in blob::layout(checkpoint.kind(), precision) {
        let t = checkpoint
            .tensor(l.spec.name)
            .ok_or(ExportError::MissingTensor(l.spec.name))?;
        let bytes: Vec<u8> = match (l.dtype, l.is_scale) {
            (DType::I8, _) => {
                let (q, s) = quantize_rows(&t.data, l.spec.shape[1]);
                pending_scales = Some(s);
                q.into_iter().map(|v| v as u8).collect()
            }
            (DType::F32, true) => {
                let s = pending_scales
                    .take()
                    .ok_or(ExportError::Encode(format!("{} before its weight", l.name)))?;
                s.iter().flat_map(|v| v.to_le_bytes()).collect()
            }
            (DType::F32, false) => t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        };
        let shape = l.dims[..l.rank].iter().map(|&d| d as u32).collect();
        out.push(RawTensor {
            name: l.name.to_string(),
            shape,
            dtype: l.dtype,
            bytes,
        });
    }
    Ok(out)
}

/// Encodes `checkpoint` as a blob of `precision`, then decodes it with policy-core as a
/// self-check, so a blob this returns is one the firmware accepts.
///
/// # Errors
/// [`ExportError::Encode`], or [`ExportError::SelfCheck`] if policy-core rejects the result.
///
/// # Examples
///
/// A seeded checkpoint as an int8 and an f32 blob, both read back by policy-core.
///
/// ```
/// use export::{Checkpoint, Precision, encode};
/// use policy_core::{ModelKind, Policy};
///
/// let checkpoint = Checkpoint::random(ModelKind::Deployed, 7);
/// let int8 = encode(&checkpoint, Precision::Int8).expect("encodes");
/// let f32_blob = encode(&checkpoint, Precision::F32).expect("encodes");
/// assert!(int8.len() * 3 < f32_blob.len(), "int8 weights take a quarter of the bytes");
/// assert_eq!(Policy::from_blob(&int8).expect("decodes").kind(), ModelKind::Deployed);
/// ```
pub fn encode(checkpoint: &Checkpoint, precision: Precision) -> Result<Vec<u8>, ExportError> {
    let tensors = stored_tensors(checkpoint, precision)?;
    let blob = assemble(
        checkpoint.kind(),
        precision,
        checkpoint.meta().normalizer_clip,
        &tensors,
    )?;
    Policy::from_blob(&blob).map_err(ExportError::SelfCheck)?;
    Ok(blob)
}

/// [`encode`] and write atomically to `path`; on any error no file is created or changed.
///
/// # Errors
/// As [`encode`], plus [`ExportError::Io`].
pub fn write_blob(
    checkpoint: &Checkpoint,
    precision: Precision,
    path: &Path,
) -> Result<Vec<u8>, ExportError> {
    let blob = encode(checkpoint, precision)?;
    write_atomic(path, &blob)?;
    Ok(blob)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_error_is_at_most_half_a_step() {
        let w: Vec<f32> = (0..256)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 17.0)
            .collect();
        let (q, s) = quantize_rows(&w, 64);
        assert_eq!(s.len(), 4);
        for (r, row) in w.chunks(64).enumerate() {
            let m = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert_eq!(s[r], m / 127.0);
            for (j, &v) in row.iter().enumerate() {
                let d = q[r * 64 + j] as f32 * s[r];
                assert!((d - v).abs() <= s[r] * 0.5 * 1.0001, "row {r} col {j}");
            }
            assert!(q[r * 64..(r + 1) * 64].iter().any(|&v| v.abs() == 127));
        }
        let (q0, s0) = quantize_rows(&[0.0; 8], 8);
        assert_eq!((q0, s0), (vec![0; 8], vec![1.0]));
    }

    #[test]
    fn encoder_crc_agrees_with_decoder_crc() {
        for input in [&b""[..], b"123456789", &[0xFFu8; 1000]] {
            assert_eq!(crc32(input), policy_core::crc32(input));
        }
    }
}
