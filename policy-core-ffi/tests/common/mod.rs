//! Shared test helpers: policy-core's golden blobs, its input generator (policy-core's own
//! file), aligned memory, and blob surgery (a value changed in place, the CRC re-sealed, as
//! policy-core's `tests/mutated_blobs.rs` does).
#![allow(dead_code)]

use std::path::PathBuf;

use policy_core::blob::{self, CRC_LEN};

/// policy-core's test generator and its `tests/step_semantics.rs` input (`rng::obs`), the
/// same file, so that inputs are the same on both sides of the C ABI.
#[path = "../../../policy-core/tests/common/rng.rs"]
pub mod rng;

/// policy-core's golden blobs (`policy-core/tests/data`, FORMAT.md "Golden vectors"):
/// every kind and precision the exporter writes.
pub const BLOBS: [&str; 5] = [
    "deployed-int8.blob",
    "deployed-f32.blob",
    "end_to_end-int8.blob",
    "end_to_end-f32.blob",
    "behaviours-int8.blob",
];

pub fn blob_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../policy-core/tests/data")
        .join(name)
}

pub fn read(name: &str) -> Vec<u8> {
    std::fs::read(blob_path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Memory for a policy object, aligned more than any target needs.
#[repr(C, align(16))]
pub struct Mem(pub [u8; 2048]);

impl Mem {
    pub fn new() -> Box<Mem> {
        Box::new(Mem([0xA5; 2048]))
    }
    pub fn ptr(&mut self) -> *mut std::ffi::c_void {
        self.0.as_mut_ptr().cast()
    }
}

/// Replaces the CRC of `b` (its last four bytes) by the CRC of everything before them.
pub fn reseal(b: &mut [u8]) {
    let body = b.len() - CRC_LEN;
    let crc = policy_core::crc32(&b[..body]);
    b[body..].copy_from_slice(&crc.to_le_bytes());
}

/// `body` (a blob without its CRC) with a correct CRC appended.
pub fn sealed(body: &[u8]) -> Vec<u8> {
    let mut b = body.to_vec();
    b.extend_from_slice(&[0; CRC_LEN]);
    reseal(&mut b);
    b
}

/// Byte offset, within the whole blob, of element `index` of tensor `name`.
pub fn element_offset(b: &[u8], name: &str, index: usize) -> usize {
    let raw = blob::parse(b).unwrap();
    let e = raw
        .header
        .tensors
        .iter()
        .find(|e| e.name == name)
        .unwrap_or_else(|| panic!("no tensor {name}"));
    let size = match e.dtype {
        blob::DType::F32 => 4,
        blob::DType::I8 => 1,
    };
    raw.header_len + e.offset as usize + index * size
}

/// Writes `v` over f32 element `index` of tensor `name` and re-seals the CRC.
pub fn set_f32(b: &mut [u8], name: &str, index: usize, v: f32) {
    let at = element_offset(b, name, index);
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
    reseal(b);
}

pub fn bits(a: &[f32]) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}
