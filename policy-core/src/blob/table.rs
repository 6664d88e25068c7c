//! The tensor table read one entry at a time: [`crate::Policy::from_blob`]'s path.
//!
//! A decoded [`Header`](super::Header) holds the whole table (up to 40 entries), and
//! postcard moves it through several frames on the way out: that made `from_blob` take
//! 12 KiB of stack on x86-64 (4.4 KiB now; 1.5 KiB on a Cortex-M4). Here the table is
//! walked twice with a serde visitor that holds one [`TensorEntry`] at a time: once for its
//! structure (so a malformed header is reported exactly as [`super::parse`] reports it),
//! once to judge each entry against the layout, in the order and with the errors of the
//! table-based check it replaces.

use core::fmt;

use serde::de::{self, DeserializeSeed, Deserializer, SeqAccess, Visitor};

use super::{
    BlobError, DType, LayoutEntry, MAX_TENSORS, Precision, TensorEntry, crc32, header_error,
    layout, split,
};
use crate::arch::ModelKind;

/// What `from_blob` keeps of a valid blob besides the tensor bytes.
pub(crate) struct Checked {
    pub kind: ModelKind,
    pub precision: Precision,
    pub obs_clip: f32,
    pub stored_crc: u32,
}

/// The header's fields before the table.
struct Fixed {
    kind: ModelKind,
    precision: Precision,
    obs_clip: f32,
}

/// Calls `f` on each table entry; an error from `f` is parked in `failed`.
struct Entries<'f, F> {
    f: &'f mut F,
    failed: &'f mut Option<BlobError>,
}

impl<'de, F> Visitor<'de> for Entries<'_, F>
where
    F: FnMut(usize, TensorEntry<'de>) -> Result<(), BlobError>,
{
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a tensor table")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut index = 0;
        while let Some(entry) = seq.next_element::<TensorEntry<'de>>()? {
            if index == MAX_TENSORS {
                return Err(de::Error::invalid_length(index + 1, &self));
            }
            if let Err(e) = (self.f)(index, entry) {
                *self.failed = Some(e);
                return Err(de::Error::custom("entry refused"));
            }
            index += 1;
        }
        Ok(())
    }
}

impl<'de, F> DeserializeSeed<'de> for Entries<'_, F>
where
    F: FnMut(usize, TensorEntry<'de>) -> Result<(), BlobError>,
{
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

/// The whole header as postcard lays it out (a struct is its fields in order).
struct HeaderSeed<'f, F>(Entries<'f, F>);

impl<'de, F> Visitor<'de> for HeaderSeed<'_, F>
where
    F: FnMut(usize, TensorEntry<'de>) -> Result<(), BlobError>,
{
    type Value = Fixed;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a blob header")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Fixed, A::Error> {
        let missing = || de::Error::invalid_length(0, &"six header fields");
        seq.next_element::<[u8; 4]>()?.ok_or_else(missing)?;
        seq.next_element::<u16>()?.ok_or_else(missing)?;
        let kind = seq.next_element::<ModelKind>()?.ok_or_else(missing)?;
        let precision = seq.next_element::<Precision>()?.ok_or_else(missing)?;
        let obs_clip = seq.next_element::<f32>()?.ok_or_else(missing)?;
        seq.next_element_seed(self.0)?.ok_or_else(missing)?;
        Ok(Fixed {
            kind,
            precision,
            obs_clip,
        })
    }
}

/// Walks the header in `body`, calling `f` per entry; returns the fixed fields and the
/// data section after the header.
fn walk<'a, F>(body: &'a [u8], mut f: F) -> Result<(Fixed, &'a [u8]), BlobError>
where
    F: FnMut(usize, TensorEntry<'a>) -> Result<(), BlobError>,
{
    let mut failed = None;
    let mut de = postcard::Deserializer::from_bytes(body);
    let seed = HeaderSeed(Entries {
        f: &mut f,
        failed: &mut failed,
    });
    let fixed = (&mut de).deserialize_tuple(6, seed);
    if let Some(e) = failed {
        return Err(e);
    }
    let fixed = fixed.map_err(header_error)?;
    Ok((fixed, de.finalize().map_err(header_error)?))
}

/// Checks magic, version, CRC, header and every tensor against the layout of the blob's
/// kind and precision, handing each layout entry and its bytes to `sink` in order.
pub(crate) fn check<'a>(
    blob: &'a [u8],
    mut sink: impl FnMut(&LayoutEntry, &'a [u8]),
) -> Result<Checked, BlobError> {
    let (body, stored_crc) = split(blob)?;
    let computed = crc32(body);
    if stored_crc != computed {
        return Err(BlobError::CrcMismatch {
            stored: stored_crc,
            computed,
        });
    }
    let (h, data) = walk(body, |_, _| Ok(()))?;
    if !(h.obs_clip.is_finite() && h.obs_clip > 0.0) {
        return Err(BlobError::BadClip);
    }
    let mut wanted = layout(h.kind, h.precision);
    let mut offset = 0usize;
    walk(body, |index, got| {
        let want = wanted.next().ok_or(BlobError::UnexpectedTensor { index })?;
        let bytes = judge(&want, index, &got, h.kind, h.precision, data, offset)?;
        offset += bytes.len();
        sink(&want, bytes);
        Ok(())
    })?;
    if let Some(want) = wanted.next() {
        return Err(BlobError::MissingTensor { name: want.name });
    }
    if offset != data.len() {
        return Err(BlobError::TrailingData);
    }
    Ok(Checked {
        kind: h.kind,
        precision: h.precision,
        obs_clip: h.obs_clip,
        stored_crc,
    })
}

/// Entry `index` of the table (`got`) against the layout's `want`, `offset` bytes into
/// `data`; returns its bytes.
fn judge<'a>(
    want: &LayoutEntry,
    index: usize,
    got: &TensorEntry<'_>,
    kind: ModelKind,
    precision: Precision,
    data: &'a [u8],
    offset: usize,
) -> Result<&'a [u8], BlobError> {
    if got.name != want.name {
        let known = layout(kind, precision).any(|l| l.name == got.name);
        return Err(if known {
            BlobError::TensorOutOfOrder { index }
        } else {
            BlobError::UnexpectedTensor { index }
        });
    }
    let shape_ok = got.shape.len() == want.rank
        && got
            .shape
            .iter()
            .zip(&want.dims)
            .all(|(&g, &w)| usize::try_from(g) == Ok(w));
    if !shape_ok {
        return Err(BlobError::ShapeMismatch { name: want.name });
    }
    if got.dtype != want.dtype {
        return Err(BlobError::DTypeMismatch { name: want.name });
    }
    if usize::try_from(got.offset) != Ok(offset) {
        return Err(BlobError::BadOffset { name: want.name });
    }
    if usize::try_from(got.len) != Ok(want.byte_len()) {
        return Err(BlobError::BadLength { name: want.name });
    }
    let start = usize::try_from(got.offset).map_err(|_| BlobError::Truncated)?;
    let len = usize::try_from(got.len).map_err(|_| BlobError::Truncated)?;
    let end = start.checked_add(len).ok_or(BlobError::Truncated)?;
    let bytes = data.get(start..end).ok_or(BlobError::Truncated)?;
    check_values(want, bytes)?;
    Ok(bytes)
}

fn check_values(entry: &LayoutEntry, bytes: &[u8]) -> Result<(), BlobError> {
    if entry.dtype != DType::F32 {
        return Ok(()); // every byte is a valid int8 weight
    }
    let is_std = entry.name == "normalizer.std";
    for (index, b) in bytes.as_chunks::<4>().0.iter().enumerate() {
        let v = f32::from_le_bytes(*b);
        let name = entry.name;
        if entry.is_scale {
            if !(v.is_finite() && v > 0.0) {
                return Err(BlobError::BadScale { name, index });
            }
        } else if !v.is_finite() {
            return Err(BlobError::NonFiniteWeight { name, index });
        } else if is_std && v <= 0.0 {
            return Err(BlobError::BadNormalizer { index });
        }
    }
    Ok(())
}
