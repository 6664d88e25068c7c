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
    // A seed that ran without shipping has no figure: it misses the target.
    let worst = |get: fn(&Row) -> Option<f64>| {
        let v = values(get);
        (v.iter().copied().reduce(f64::min), ran - v.len())
    };
    let (f32_min, f32_unshipped) = worst(|r| r.f32_success);
    let (int8_min, int8_unshipped) = worst(|r| r.int8_success);
    let episodes = values(|r| r.episodes_total.map(|e| e as f64));
    let max_episodes = episodes.iter().copied().reduce(f64::max);
    let failed = rows.iter().filter(|r| r.status == Status::Failed).count();
    let pct = |x: Option<f64>| x.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x));
    let worst_text = |x: Option<f64>, unshipped: usize| match unshipped {
        0 => format!("worst {}", pct(x)),
        n => format!("worst {} of those that shipped; {n} shipped none", pct(x)),
    };
    let secs = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:.0} s"));
    let count = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:.0}"));
    let median_train = median(&values(|r| r.train_wall_clock_s));
    let median_run = median(&values(|r| r.wall_clock_s));
    let median_episodes = median(&episodes);
    vec![
        (
            "f32 ≥ 99 % on every seed",
            worst_text(f32_min, f32_unshipped),
            f32_unshipped == 0 && f32_min.is_some_and(|x| x >= 0.99),
        ),
        (
            "int8 ≥ 99 % on every seed",
            worst_text(int8_min, int8_unshipped),
            int8_unshipped == 0 && int8_min.is_some_and(|x| x >= 0.99),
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
        let commits: std::collections::BTreeSet<&str> = record
            .rows
            .iter()
            .map(|r| r.commit.as_str())
            .filter(|c| !c.is_empty())
            .collect();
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

/// The condition profiles a model card reports, in order.
const CARD_PROFILES: [&str; 3] = ["ideal", "realistic", "harsh"];

/// The precisions a model ships in, as its blob names spell them.
const PRECISIONS: [&str; 2] = ["f32", "int8"];

/// The shipped models under `models`: every `NAME.summary.json`, by name.
///
/// # Errors
/// An unreadable directory.
pub fn model_names(models: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(models)
        .map_err(TrainError::io(models))?
        .filter_map(|e| {
            let name = e.ok()?.file_name().to_string_lossy().into_owned();
            name.strip_suffix(".summary.json").map(str::to_owned)
        })
        .collect();
    names.sort();
    Ok(names)
}

/// The evaluation report `trainer eval --out` wrote for `blob` under `profile`.
fn eval_report(models: &Path, name: &str, precision: &str, profile: &str) -> Result<Evaluated> {
    let path = models.join(format!("{name}-{precision}.{profile}.json"));
    let text = std::fs::read_to_string(&path).map_err(TrainError::io(&path))?;
    serde_json::from_str(&text).map_err(TrainError::json(&path))
}

/// What a model card reads from a `trainer eval --out` report.
#[derive(serde::Deserialize)]
struct Evaluated {
    episodes: usize,
    success_rate: f64,
    ci95: [f64; 2],
}

/// The SHA-256 of `bytes`, in hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest as _;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The card's table rows of the shipped blobs: name, size and SHA-256 of each precision.
fn blob_rows(models: &Path, name: &str) -> Result<String> {
    let mut md = String::new();
    for precision in PRECISIONS {
        let path = models.join(format!("{name}-{precision}.blob"));
        let bytes = std::fs::read(&path).map_err(TrainError::io(&path))?;
        let _ = writeln!(
            md,
            "| `{name}-{precision}.blob` | {} | `{}` |",
            bytes.len(),
            sha256_hex(&bytes)
        );
    }
    Ok(md)
}

/// The card's table rows of success under each condition profile, f32 beside int8, from
/// the evaluation reports beside the blobs.
fn profile_rows(models: &Path, name: &str) -> Result<String> {
    let mut md = String::new();
    for profile in CARD_PROFILES {
        let mut cells = Vec::new();
        for precision in PRECISIONS {
            let r = eval_report(models, name, precision, profile)?;
            cells.push(format!(
                "{:.1} % ({:.1}–{:.1}) of {}",
                100.0 * r.success_rate,
                100.0 * r.ci95[0],
                100.0 * r.ci95[1],
                r.episodes
            ));
        }
        let _ = writeln!(md, "| {profile} | {} | {} |", cells[0], cells[1]);
    }
    Ok(md)
}

/// The card of shipped model `name` (`models/NAME.md`), generated from the files beside it:
/// the run's `NAME.summary.json` and `NAME.config.toml`, the blobs `NAME-f32.blob` and
/// `NAME-int8.blob`, and their evaluations `NAME-PRECISION.PROFILE.json`.
///
/// # Errors
/// A missing or unreadable file, naming it.
pub fn model_card(models: &Path, name: &str) -> Result<String> {
    let summary_path = models.join(format!("{name}.summary.json"));
    let text = std::fs::read_to_string(&summary_path).map_err(TrainError::io(&summary_path))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(TrainError::json(&summary_path))?;
    let commit = summary_path.with_file_name(format!("{name}.commit"));
    let commit = std::fs::read_to_string(&commit).map_err(TrainError::io(&commit))?;
    let seed = summary["seed"].as_u64().unwrap_or(0);
    let stages = &summary["train_episodes_by_stage"];
    let evidence = |key: &str| {
        let e = &summary[key]["evidence"];
        format!(
            "{}/{} (lower bound {:.2} %)",
            e["successes"],
            e["episodes"],
            100.0 * e["lower_bound"].as_f64().unwrap_or(0.0)
        )
    };
    let mut md = format!(
        "# Model card: {name}\n\n\
         Generated by `cargo xtask results` from the files beside it; do not edit by hand\n\
         (`trainer/tests/models.rs` fails when it is stale, and evaluates each blob afresh).\n\n\
         - **What**: the deployed policy of subsume (approach, grasp and retract behaviours on a\n  \
         shared feature extractor, sequenced by the LSTM arbiter) for FetchPickAndPlace with a\n  \
         {} {} task, {} reward.\n\
         - **Made by**: `trainer all --config models/{name}.config.toml` (seed {seed}) at commit\n  \
         `{}`.\n\
         - **Training**: {} episodes (approach {} / grasp {} / retract {} / pipeline {} /\n  \
         choreographer {}). Stopping evidence: the heads sequenced by the expert {}, the\n  \
         choreographer {}.\n\n\
         | blob | bytes | SHA-256 |\n|---|---|---|\n",
        summary["task"].as_str().unwrap_or("?"),
        summary["object"].as_str().unwrap_or("?"),
        summary["reward"].as_str().unwrap_or("?"),
        short(commit.trim()),
        summary["train_episodes_total"],
        stages["approach"],
        stages["grasp"],
        stages["retract"],
        stages["pipeline"],
        stages["choreographer"],
        evidence("heads_evidence"),
        evidence("choreographer_evidence"),
    );
    md.push_str(&blob_rows(models, name)?);
    let _ = write!(
        md,
        "\nSuccess on the run's 1,000 final evaluation episodes under each condition profile\n\
         (`trainer eval --blob models/{name}-PRECISION.blob --seed {seed} --episodes 1000\n\
         --profile PROFILE`), with the 95 % Wilson interval:\n\n\
         | profile | f32 | int8 |\n|---|---|---|\n"
    );
    md.push_str(&profile_rows(models, name)?);
    if summary["profile"]["name"].as_str() == Some("ideal") {
        md.push_str(
            "\nTrained under `ideal` conditions, it is not meant for sensor noise and latency:\n\
             for those, train with `recipes/robust.toml`.\n",
        );
    }
    let _ = write!(
        md,
        "\nTry it without training: `trainer eval --blob models/{name}-int8.blob`, or over the\n\
         firmware link (build `firmware-host` first: `cargo build --release -p firmware`),\n\
         `sim-harness parity --blob models/{name}-int8.blob --reference models/{name}-f32.blob\n\
         --episodes 200 --controller \"exec:target/release/firmware-host models/{name}-int8.blob\"\n\
         --out parity.json`.\n"
    );
    Ok(md)
}
