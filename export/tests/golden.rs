//! The encoder side of the golden vectors: seeded checkpoints and their blobs must equal the
//! files in `policy-core/tests/data` and the hex block in `policy-core/FORMAT.md` byte for
//! byte. policy-core's `tests/golden.rs` checks the decoder side against the same files.
//!
//! After an intended format change: `SUBSUME_BLESS=1 cargo test -p export --test golden`
//! rewrites them (then bump `FORMAT_VERSION` and review the diff).

use std::path::PathBuf;

use export::{Checkpoint, Precision, encode};
use policy_core::ModelKind;

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../policy-core/tests/data")
}

fn format_md() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../policy-core/FORMAT.md")
}

fn bless() -> bool {
    std::env::var_os("SUBSUME_BLESS").is_some()
}

/// (file stem, kind, seed): the golden checkpoints.
const CHECKPOINTS: [(&str, ModelKind, u64); 3] = [
    ("deployed", ModelKind::Deployed, 1),
    ("end_to_end", ModelKind::EndToEnd, 2),
    ("behaviours", ModelKind::Behaviours, 3),
];

/// Golden blobs: (checkpoint stem, precision).
const BLOBS: [(&str, Precision); 5] = [
    ("deployed", Precision::F32),
    ("deployed", Precision::Int8),
    ("end_to_end", Precision::F32),
    ("end_to_end", Precision::Int8),
    ("behaviours", Precision::Int8),
];

fn checkpoint(stem: &str) -> Checkpoint {
    let (_, kind, seed) = CHECKPOINTS
        .iter()
        .find(|c| c.0 == stem)
        .copied()
        .expect("known stem");
    Checkpoint::random(kind, seed)
}

#[test]
fn golden_checkpoints_are_the_seeded_generator_output() {
    for (stem, _, _) in CHECKPOINTS {
        // The behaviours checkpoint is only needed as a blob; keep the data dir small.
        if stem == "behaviours" {
            continue;
        }
        let ck = checkpoint(stem);
        let (st, meta) = (
            data_dir().join(format!("{stem}.safetensors")),
            data_dir().join(format!("{stem}.json")),
        );
        if bless() {
            ck.save(&st, &meta).unwrap();
        }
        let loaded = Checkpoint::load(&st, &meta).unwrap();
        assert_eq!(loaded.kind(), ck.kind());
        for ((na, ta), (nb, tb)) in loaded.tensors().zip(ck.tensors()) {
            assert_eq!(na, nb);
            assert_eq!(ta, tb, "{stem}: {na}");
        }
        assert_eq!(
            std::fs::read(&st).unwrap(),
            ck.to_safetensors().unwrap(),
            "{stem}.safetensors bytes"
        );
    }
}

#[test]
fn encoder_reproduces_golden_blobs() {
    for (stem, precision) in BLOBS {
        let blob = encode(&checkpoint(stem), precision).unwrap();
        let path = data_dir().join(format!("{stem}-{}.blob", precision.name()));
        if bless() {
            export::write_atomic(&path, &blob).unwrap();
        }
        let golden = std::fs::read(&path).unwrap();
        assert_eq!(blob.len(), golden.len(), "{}", path.display());
        assert!(
            blob == golden,
            "{} differs from the encoder output",
            path.display()
        );
    }
}

const BEGIN: &str = "<!-- golden:end_to_end-f32-header:begin -->\n```text\n";
const END: &str = "```\n<!-- golden:end_to_end-f32-header:end -->";

/// Hex dump, 16 bytes a line, offset first, as FORMAT.md shows it.
fn hexdump(bytes: &[u8]) -> String {
    let mut s = String::new();
    for (i, line) in bytes.chunks(16).enumerate() {
        s.push_str(&format!("{:04x}:", i * 16));
        for b in line {
            s.push_str(&format!(" {b:02x}"));
        }
        s.push('\n');
    }
    s
}

#[test]
fn format_md_header_vector_is_the_encoder_output() {
    let blob = encode(&checkpoint("end_to_end"), Precision::F32).unwrap();
    let raw = policy_core::blob::parse(&blob).unwrap();
    let want = hexdump(&blob[..raw.header_len]);
    let md = std::fs::read_to_string(format_md()).unwrap();
    let start = md
        .find(BEGIN)
        .expect("FORMAT.md has the golden header block")
        + BEGIN.len();
    let end = start + md[start..].find(END).expect("block is closed");
    if bless() {
        let new = format!("{}{want}{}", &md[..start], &md[end..]);
        export::write_atomic(&format_md(), new.as_bytes()).unwrap();
        return;
    }
    assert_eq!(md[start..end], want);
}
