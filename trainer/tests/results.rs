//! docs/results.md is generated from the committed records (`cargo xtask results`); this
//! fails when the page and the records disagree. `SUBSUME_BLESS=1` rewrites the page.

use std::path::Path;

#[test]
fn docs_results_md_is_what_the_committed_records_generate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let page = trainer::results::page(&root.join("docs/records")).expect("records read");
    let path = root.join("docs/results.md");
    if std::env::var_os("SUBSUME_BLESS").is_some() {
        std::fs::write(&path, &page).expect("write docs/results.md");
    }
    let committed = std::fs::read_to_string(&path).expect("docs/results.md");
    assert!(
        committed == page,
        "docs/results.md is stale: run `cargo xtask results` (or SUBSUME_BLESS=1 cargo test \
         -p trainer --test results) and commit it"
    );
    // Every record the docs name is on the page.
    assert!(page.contains("## tune-1-20"), "{page}");
}
