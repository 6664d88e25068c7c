//! `trainer results`: writes `docs/results.md` from the committed sweep records.

use std::path::PathBuf;

use crate::error::Result;

/// Options of `trainer results`.
#[derive(clap::Args, Debug)]
pub struct ResultsArgs {
    /// The records: one directory per sweep, each with its `sweep.csv` and `sweep.json`.
    #[arg(long, default_value = "docs/records")]
    pub records: PathBuf,
    /// The page to write.
    #[arg(long, default_value = "docs/results.md")]
    pub out: PathBuf,
}

/// Generates the page and writes it atomically.
///
/// # Errors
/// An unreadable record, or a page that cannot be written.
pub fn run(args: &ResultsArgs) -> Result<()> {
    let page = crate::results::page(&args.records)?;
    atomic_file::write(&args.out, page.as_bytes())?;
    eprintln!(
        "results: {} from {}",
        args.out.display(),
        args.records.display()
    );
    Ok(())
}
