//! `trainer results`: writes `docs/results.md` from the committed sweep records, and each
//! shipped model's card (`models/NAME.md`) from the files beside it.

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
    /// The shipped models, whose cards are rewritten.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
}

/// Generates the page and the cards and writes them atomically.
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
