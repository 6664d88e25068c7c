//! The decoder side of the golden vectors: the files listed in FORMAT.md decode, the hex
//! header printed there is the file's header, and the rejected inputs it lists give the
//! errors it says. `export/tests/golden.rs` checks that the encoder writes the same bytes.

mod common;

use policy_core::blob::{self, DType, MAGIC, Precision};
use policy_core::{BlobError, ModelKind, Policy, crc32};

fn format_md() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/FORMAT.md")).unwrap()
}

fn section<'a>(md: &'a str, name: &str) -> &'a str {
    let begin = format!("<!-- golden:{name}:begin -->");
    let end = format!("<!-- golden:{name}:end -->");
    let start = md
        .find(&begin)
        .unwrap_or_else(|| panic!("FORMAT.md lacks {begin}"))
        + begin.len();
    &md[start..start + md[start..].find(&end).unwrap()]
}

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

/// Rows of a markdown table: cells with backticks stripped, header and rule skipped.
fn rows(table: &str) -> Vec<Vec<String>> {
    table
        .lines()
        .filter(|l| l.starts_with('|') && !l.starts_with("|---"))
        .skip(1)
        .map(|l| {
            l.trim_matches('|')
                .split('|')
                .map(|c| c.trim().replace('`', ""))
                .collect()
        })
        .collect()
}

#[test]
fn listed_golden_files_decode_with_their_size_and_crc() {
    let md = format_md();
    let files = rows(section(&md, "files"));
    assert_eq!(files.len(), 5);
    for row in files {
        let (name, size, crc) = (&row[0], row[1].parse::<usize>().unwrap(), &row[2]);
        let blob = common::read(name);
        assert_eq!(blob.len(), size, "{name}");
        let stored = u32::from_le_bytes(blob[blob.len() - 4..].try_into().unwrap());
        assert_eq!(format!("{stored:#010x}"), *crc, "{name}");
        assert_eq!(crc32(&blob[..blob.len() - 4]), stored, "{name}");
        let p = Policy::from_blob(&blob).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (kind, precision) = name.trim_end_matches(".blob").rsplit_once('-').unwrap();
        assert_eq!(p.kind(), ModelKind::from_name(kind).unwrap(), "{name}");
        assert_eq!(p.precision().name(), precision, "{name}");
        assert_eq!(p.crc(), stored);
    }
}

#[test]
fn format_md_header_hex_is_the_golden_header() {
    let md = format_md();
    let block = section(&md, "end_to_end-f32-header");
    let bytes: Vec<u8> = block
        .lines()
        .filter_map(|l| l.split_once(':'))
        .flat_map(|(_, rest)| hex(rest))
        .collect();
    let blob = common::read("end_to_end-f32.blob");
    let raw = blob::parse(&blob).unwrap();
    assert_eq!(bytes.len(), raw.header_len);
    assert_eq!(bytes, blob[..raw.header_len]);
    // And it says what FORMAT.md's annotation says it says.
    let h = &raw.header;
    assert_eq!((h.magic, h.version), (MAGIC, 1));
    assert_eq!(
        (h.kind, h.precision, h.obs_clip),
        (ModelKind::EndToEnd, Precision::F32, 5.0)
    );
    assert_eq!(h.tensors.len(), 10);
    let t = &h.tensors[2];
    assert_eq!(
        (t.name, t.shape.as_slice(), t.dtype, t.offset, t.len),
        ("features.0.weight", &[128, 28][..], DType::F32, 224, 14336)
    );
    assert_eq!(raw.header_len, 0x136);
}

#[test]
fn format_md_rejected_inputs_give_the_listed_errors() {
    let md = format_md();
    let cases = rows(section(&md, "rejects"));
    assert!(cases.len() >= 6);
    for row in cases {
        let bytes = if row[0] == "(empty)" {
            vec![]
        } else {
            hex(&row[0])
        };
        let want = row[1].split(" (").next().unwrap();
        let got: BlobError = Policy::from_blob(&bytes).unwrap_err();
        assert_eq!(format!("{got:?}"), want, "{}", row[0]);
    }
}
