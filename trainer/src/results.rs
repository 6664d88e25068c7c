//! `trainer results`: `docs/results.md`, generated from the committed sweep records
//! (`docs/records/NAME/sweep.csv` with its `sweep.json`), so that every learning figure in
//! the docs traces to a record and the command that made it. A test holds the committed
//! page to what this generates from the committed records.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Result, TrainError};
use crate::sweep::{Manifest, Row, Status, median, summary_table};

/// One record: its directory name, manifest and rows.
struct Record {
    name: String,
    manifest: Manifest,
    rows: Vec<Row>,
}

fn read_record(dir: &Path) -> Result<Record> {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let manifest_path = dir.join(crate::sweep::MANIFEST_FILE);
    let text = std::fs::read_to_string(&manifest_path).map_err(TrainError::io(&manifest_path))?;
    let manifest: Manifest =
        serde_json::from_str(&text).map_err(TrainError::json(&manifest_path))?;
    let csv_path = dir.join("sweep.csv");
    let mut reader = csv::Reader::from_path(&csv_path)
        .map_err(|e| TrainError::file(&csv_path, e.to_string()))?;
    let rows = reader
        .deserialize()
        .collect::<std::result::Result<Vec<Row>, _>>()
        .map_err(|e| TrainError::file(&csv_path, e.to_string()))?;
    Ok(Record {
        name,
        manifest,
        rows,
    })
}

/// The command that made a record (its run directory named after the record).
fn command(record: &Record) -> String {
    let first = record.rows.iter().map(|r| r.seed).min().unwrap_or(0);
    let last = record.rows.iter().map(|r| r.seed).max().unwrap_or(0);
    let mut line = format!(
        "trainer sweep --seeds {first}..{last} --run-dir runs/{}",
        record.name
    );
    if !record.manifest.trainer_args.is_empty() {
        let _ = write!(line, " -- {}", record.manifest.trainer_args.join(" "));
    }
    line
}

/// A target of issue #23 for the default held-out sweep, and whether the record meets it.
fn targets(rows: &[Row]) -> Vec<(&'static str, String, bool)> {
    let values = |get: fn(&Row) -> Option<f64>| -> Vec<f64> {
        rows.iter().filter_map(get).collect::<Vec<_>>()
    };
    let ran = rows
        .iter()
        .filter(|r| !matches!(r.status, Status::Pending | Status::Running))
        .count();
    let worst = |get: fn(&Row) -> Option<f64>| {
        let v = values(get);
        // A seed that ran without shipping has no figure: it misses the target.
        let shipped_all = v.len() == ran;
        (v.iter().copied().reduce(f64::min), shipped_all)
    };
    let (f32_min, f32_all) = worst(|r| r.f32_success);
    let (int8_min, int8_all) = worst(|r| r.int8_success);
    let episodes = values(|r| r.episodes_total.map(|e| e as f64));
    let max_episodes = episodes.iter().copied().reduce(f64::max);
    let failed = rows.iter().filter(|r| r.status == Status::Failed).count();
    let pct = |x: Option<f64>| x.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x));
    let secs = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:.0} s"));
    let count = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:.0}"));
    let median_train = median(&values(|r| r.train_wall_clock_s));
    let median_run = median(&values(|r| r.wall_clock_s));
    let median_episodes = median(&episodes);
    vec![
        (
            "f32 ≥ 99 % on every seed",
            format!("worst {}", pct(f32_min)),
            f32_all && f32_min.is_some_and(|x| x >= 0.99),
        ),
        (
            "int8 ≥ 99 % on every seed",
            format!("worst {}", pct(int8_min)),
            int8_all && int8_min.is_some_and(|x| x >= 0.99),
        ),
        (
            "training episodes ≤ 1,000 on every seed",
            format!("worst {}", count(max_episodes)),
            max_episodes.is_some_and(|x| x <= 1000.0),
        ),
        (
            "training episodes ≤ 600 median",
            format!("median {}", count(median_episodes)),
            median_episodes.is_some_and(|x| x <= 600.0),
        ),
        (
            "training wall clock ≤ 60 s median",
            format!("median {}", secs(median_train)),
            median_train.is_some_and(|x| x <= 60.0),
        ),
        (
            "whole run ≤ 180 s median",
            format!("median {}", secs(median_run)),
            median_run.is_some_and(|x| x <= 180.0),
        ),
        (
            "no failed run",
            format!("{failed} failed of {ran}"),
            failed == 0 && ran > 0,
        ),
    ]
}

/// `docs/results.md` for the records under `records` (one subdirectory each, in name
/// order).
///
/// # Errors
/// An unreadable records directory, manifest or CSV, naming the file.
pub fn page(records: &Path) -> Result<String> {
    let mut dirs: Vec<_> = std::fs::read_dir(records)
        .map_err(TrainError::io(records))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("sweep.csv").is_file())
        .collect();
    dirs.sort();
    let mut md = String::from(
        "# Results\n\n\
         Generated by `cargo xtask results` from the sweep records in\n\
         [docs/records/](records/); do not edit by hand (a test fails when this page and the\n\
         records disagree). Which seed ranges were for tuning and which are held out, and\n\
         why: [held-out.md](held-out.md).\n",
    );
    for dir in dirs {
        let record = read_record(&dir)?;
        let commits: std::collections::BTreeSet<&str> =
            record.rows.iter().map(|r| r.commit.as_str()).collect();
        let _ = write!(
            md,
            "\n## {}\n\n`{}`, sweep started at commit `{}`; rows trained at {}.\n\
             Per-seed rows: [records/{0}/sweep.md](records/{0}/sweep.md).\n\n",
            record.name,
            command(&record),
            short(&record.manifest.commit),
            commits
                .iter()
                .map(|c| format!("`{}`", short(c)))
                .collect::<Vec<_>>()
                .join(", ")
        );
        md.push_str(&summary_table(&record.rows));
        let default_held_out =
            record.name.starts_with("heldout") && record.manifest.trainer_args.is_empty();
        if default_held_out {
            md.push_str(
                "\nIssue #23's targets for the default `trainer all` on held-out seeds:\n\n\
                 | target | measured | met |\n|---|---|---|\n",
            );
            for (target, measured, met) in targets(&record.rows) {
                let _ = writeln!(
                    md,
                    "| {target} | {measured} | {} |",
                    if met { "yes" } else { "**no**" }
                );
            }
        }
    }
    Ok(md)
}

/// A commit's first 7 characters (and its `+dirty` mark).
fn short(commit: &str) -> String {
    let (hash, rest) = commit.split_at(commit.find('+').unwrap_or(commit.len()));
    format!("{}{rest}", &hash[..hash.len().min(7)])
}
