//! `trainer robustness`: its options and the command.

use std::path::PathBuf;

use sim_harness::{Object, Task};

use super::{BlobUnderTest, RobustnessConfig, report, run};
use crate::error::{Result, TrainError};

/// Options of `trainer robustness`.
#[derive(clap::Args, Debug)]
pub struct RobustnessArgs {
    /// A policy blob, `PATH` or `LABEL=PATH` (repeat for more: f32 and int8, nominal and
    /// robust). The label defaults to the file's stem, prefixed by its directory's name
    /// when two blobs share a stem. None: the experts' rows only.
    #[arg(long)]
    pub blob: Vec<String>,
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// Harness episode seeds (the same `--seed` as `sim-harness conditions`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value = "rotated")]
    pub task: Task,
    #[arg(long, default_value = "cube")]
    pub object: Object,
    /// Worker threads (default: all cores; results do not depend on it).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the report, writes its files and prints its Markdown.
///
/// # Errors
/// An unreadable or invalid blob, a simulator error, or a file that cannot be written.
pub fn robustness(args: RobustnessArgs) -> Result<()> {
    let blobs = read_blobs(&args.blob)?;
    let config = RobustnessConfig {
        episodes: args.episodes,
        seed: args.seed,
        threads: crate::cli::threads(args.threads),
        ..RobustnessConfig::new(args.task, args.object, blobs)
    };
    let report = run(&config)?;
    report::write(&args.out, &report)?;
    println!("{}", report::markdown(&report));
    eprintln!(
        "robustness: robustness.csv, sweeps.csv, robustness.json, robustness.md, noise.svg and \
         latency.svg in {}",
        args.out.display()
    );
    Ok(())
}

/// Reads `PATH` / `LABEL=PATH` arguments, labelling them.
fn read_blobs(specs: &[String]) -> Result<Vec<BlobUnderTest>> {
    let parsed: Vec<(Option<String>, PathBuf)> = specs
        .iter()
        .map(|s| match s.split_once('=') {
            Some((label, path)) if !label.is_empty() => (Some(label.to_string()), path.into()),
            _ => (None, PathBuf::from(s)),
        })
        .collect();
    let stem = |p: &PathBuf| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let shared = |p: &PathBuf| {
        parsed
            .iter()
            .filter(|(l, q)| l.is_none() && stem(q) == stem(p))
            .count()
            > 1
    };
    parsed
        .iter()
        .map(|(label, path)| {
            let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
            let label = label.clone().unwrap_or_else(|| {
                let parent = path.parent().and_then(|d| d.file_name());
                match parent {
                    Some(dir) if shared(path) => {
                        format!("{}/{}", dir.to_string_lossy(), stem(path))
                    }
                    _ => stem(path),
                }
            });
            Ok(BlobUnderTest {
                label,
                path: path.clone(),
                bytes,
            })
        })
        .collect()
}
