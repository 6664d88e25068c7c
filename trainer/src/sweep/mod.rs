//! `trainer sweep`: the whole pipeline (`trainer all`) on a range of seeds, one run
//! directory each, then a table and a plot of what every seed shipped.
//!
//! Each seed runs as a child process of the trainer's own executable with the defaults a
//! user gets (all cores; learning does not depend on them), so a seed that fails or
//! crashes cannot take the others down. Every row is read back from its run directory, so
//! a killed sweep started again skips the seeds whose `summary.json` is complete (a run
//! that failed its verification is complete: training it again gives the same result) and
//! resumes a partial one with `--resume`. `sweep.json` records the options and commit the
//! sweep was started with; a later invocation with others is refused unless asked, so one
//! sweep's records never mix configurations.

mod chart;
pub mod slurm;
mod table;

use std::fs::OpenOptions;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Deserialize;

pub use table::{Action, Row, Status, median, quantile, summary_table};

/// An inclusive range of run seeds, written `A..B` (or `A..=B`, or one seed `A`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeedRange {
    pub first: u64,
    pub last: u64,
}

impl SeedRange {
    pub fn seeds(self) -> impl Iterator<Item = u64> {
        self.first..=self.last
    }
}

impl std::str::FromStr for SeedRange {
    type Err = SweepError;
    fn from_str(s: &str) -> Result<Self, SweepError> {
        let bad = || SweepError::BadSeeds(s.to_string());
        let (first, last) = match s.split_once("..") {
            Some((a, b)) => (a, b.strip_prefix('=').unwrap_or(b)),
            None => (s, s),
        };
        let first: u64 = first.trim().parse().map_err(|_| bad())?;
        let last: u64 = last.trim().parse().map_err(|_| bad())?;
        if first > last {
            return Err(bad());
        }
        Ok(SeedRange { first, last })
    }
}

/// What a sweep runs and where.
#[derive(Clone, Debug)]
pub struct SweepConfig {
    pub seeds: SeedRange,
    /// Children at once.
    pub jobs: usize,
    /// Sweep directory: `seed-N/` run directories, `logs/`, `sweep.csv`, `sweep.md`,
    /// `sweep.svg`.
    pub out: PathBuf,
    /// Options passed to every `trainer all` (not the ones the sweep sets per seed).
    pub trainer_args: Vec<String>,
    /// Episodes of the expert-sequenced evaluation of each run's heads.
    pub heads_episodes: usize,
    /// The trainer executable the children run (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// Go on with a sweep directory started with other options or at another commit.
    pub allow_mixed: bool,
    /// The first this many seeds that shipped are trained once more with `--threads 1`
    /// (into `thread-check/`), and their blobs compared byte for byte with the sweep's.
    pub thread_check: usize,
}

/// What a sweep directory was started with (`sweep.json`).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, Deserialize)]
pub struct Manifest {
    pub trainer_args: Vec<String>,
    /// The source revision the sweep ran (`git rev-parse HEAD`, `+dirty` with uncommitted
    /// changes; `unknown` outside a repository).
    pub commit: String,
}

/// The source revision of the working directory's repository.
pub fn current_commit() -> String {
    let git = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "HEAD"]) {
        Some(head) => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty { format!("{head}+dirty") } else { head }
        }
        None => "unknown".into(),
    }
}

/// Options the sweep sets itself for each seed.
const RESERVED: [&str; 5] = ["--seed", "--threads", "--run-dir", "--resume", "--force"];

/// Where a sweep records what it was started with.
pub const MANIFEST_FILE: &str = "sweep.json";

/// Where each seed's expert-sequenced heads evaluation is written.
pub const HEADS_FILE: &str = "heads-expert.json";

pub use crate::error::SweepError;

/// Why one seed has no complete row (recorded in `sweep.csv`, the sweep goes on).
#[derive(Debug, thiserror::Error)]
pub enum SeedError {
    #[error("could not start {}: {source}", exe.display())]
    Spawn {
        exe: PathBuf,
        source: std::io::Error,
    },
    #[error("`trainer {command}` failed ({status}): {last_line} (log: {})", log.display())]
    Failed {
        command: String,
        status: String,
        last_line: String,
        log: PathBuf,
    },
    #[error("{}: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Unverified(String),
}

/// The part of a run's `summary.json` the sweep reports (a run that failed before
/// shipping has no final evaluation).
#[derive(Clone, Debug, Deserialize)]
pub struct RunSummary {
    /// Runs from before the status existed read as `ok`.
    #[serde(default = "status_ok")]
    pub status: crate::run::RunStatus,
    #[serde(default)]
    pub failure: Option<crate::run::StageFailure>,
    pub task: String,
    pub object: String,
    pub strategy: String,
    pub train_episodes_total: usize,
    pub train_episodes_by_stage: StageCounts,
    #[serde(default)]
    pub eval_episodes: Option<usize>,
    #[serde(default)]
    pub eval_success_rate: Option<f64>,
    #[serde(default)]
    pub eval_ci95: Option<[f64; 2]>,
    #[serde(default)]
    pub eval_success_rate_int8: Option<f64>,
    pub wall_clock_s: f64,
    #[serde(default)]
    pub train_wall_clock_s: Option<f64>,
    /// The run's own expert-sequenced heads figure and its episode count, when the run
    /// records one; the sweep measures it itself when this is missing or smaller than
    /// [`SweepConfig::heads_episodes`].
    #[serde(default)]
    pub behaviours_expert_sequenced_success: Option<f64>,
    #[serde(default)]
    pub behaviours_expert_sequenced_episodes: Option<usize>,
    /// What the shipped arbiter was chosen on (runs from before the honest stopping rules
    /// have none); the sweep checks the final evaluation against it.
    #[serde(default)]
    pub choreographer_evidence: Option<crate::stopping::Verdict>,
    /// The int8 blob after knocks (runs whose choreographer trained on them).
    #[serde(default)]
    pub eval_knocked_success_rate_int8: Option<f64>,
}

fn status_ok() -> crate::run::RunStatus {
    crate::run::RunStatus::Ok
}

#[derive(Clone, Debug, Default, Deserialize)]
pub struct StageCounts {
    pub approach: usize,
    pub grasp: usize,
    pub retract: usize,
    #[serde(default)]
    pub pipeline: usize,
    pub end_to_end: usize,
    pub choreographer: usize,
}

/// The part of `trainer eval --out` the sweep reads back.
#[derive(Clone, Debug, Deserialize)]
pub struct HeadsReport {
    pub episodes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SeedError> {
    let text = std::fs::read_to_string(path).map_err(|source| SeedError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| SeedError::Unreadable {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Checks the configuration before any seed runs.
fn validate(config: &SweepConfig) -> Result<(), SweepError> {
    if config.jobs == 0 {
        return Err(SweepError::NoJobs);
    }
    for arg in &config.trainer_args {
        let name = arg.split('=').next().unwrap_or(arg);
        if RESERVED.contains(&name) {
            return Err(SweepError::ReservedOption(name.to_string()));
        }
    }
    Ok(())
}

/// Runs every seed of the sweep (`jobs` at once), rewriting `sweep.csv`, `sweep.md` and
/// `sweep.svg` after each one, and returns the rows in seed order.
///
/// # Errors
/// [`SweepError`] when the configuration is invalid or the sweep directory or its reports
/// cannot be written. A seed that fails does not stop the sweep; its row says why.
pub fn sweep(config: &SweepConfig) -> Result<Vec<Row>, SweepError> {
    validate(config)?;
    let logs = config.out.join("logs");
    std::fs::create_dir_all(&logs).map_err(|source| SweepError::Io {
        path: logs.clone(),
        source,
    })?;
    let commit = check_manifest(config)?;
    let seeds: Vec<u64> = config.seeds.seeds().collect();
    let rows = Mutex::new(seeds.iter().map(|&s| Row::pending(s)).collect::<Vec<_>>());
    let next = AtomicUsize::new(0);
    let report_error: Mutex<Option<SweepError>> = Mutex::new(None);
    let progress = Progress::new(seeds.len());
    std::thread::scope(|scope| {
        for _ in 0..config.jobs.min(seeds.len()) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&seed) = seeds.get(i) else { break };
                    progress.started();
                    let row = run_seed(config, seed, &commit);
                    progress.finished(&row);
                    let Ok(mut rows) = rows.lock() else { break };
                    rows[i] = row;
                    if let Err(e) = write_reports(&config.out, &rows)
                        && let Ok(mut slot) = report_error.lock()
                    {
                        slot.get_or_insert(e);
                    }
                }
            });
        }
    });
    let mut rows = rows.into_inner().unwrap_or_default();
    if let Some(e) = report_error.into_inner().ok().flatten() {
        return Err(e);
    }
    let shipped: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].f32_success.is_some())
        .take(config.thread_check)
        .collect();
    for i in shipped {
        let seed = rows[i].seed;
        match thread_check(config, seed) {
            Ok(identical) => rows[i].threads_identical = Some(identical),
            Err(e) => rows[i] = rows[i].clone().failed(&e),
        }
        write_reports(&config.out, &rows)?;
    }
    write_reports(&config.out, &rows)?;
    Ok(rows)
}

/// Trains `seed` once more with `--threads 1` into `thread-check/seed-N` (unless it is
/// there already) and says whether both blobs equal the sweep's run byte for byte.
fn thread_check(config: &SweepConfig, seed: u64) -> Result<bool, SeedError> {
    let dir = config.out.join("thread-check").join(format!("seed-{seed}"));
    let log = config
        .out
        .join("logs")
        .join(format!("thread-check-{seed}.log"));
    if !dir.join("summary.json").exists() {
        let mut args: Vec<String> = vec![
            "all".into(),
            "--seed".into(),
            seed.to_string(),
            "--threads".into(),
            "1".into(),
            "--run-dir".into(),
            dir.display().to_string(),
            "--force".into(),
        ];
        args.extend(config.trainer_args.iter().cloned());
        // A run that fails its verification still writes its blobs: compare them too.
        let trained = run_child(&config.exe, &args, &log);
        if !dir.join("summary.json").exists() {
            trained?;
        }
    }
    let sweep_dir = config.out.join(format!("seed-{seed}"));
    let mut identical = true;
    for blob in ["policy-f32.blob", "policy-int8.blob"] {
        let read = |d: &Path| {
            std::fs::read(d.join(blob)).map_err(|source| SeedError::Io {
                path: d.join(blob),
                source,
            })
        };
        identical &= read(&sweep_dir)? == read(&dir)?;
    }
    Ok(identical)
}

/// Writes `sweep.json` for a new sweep directory, or checks that the one there was
/// written with the same options at the same commit ([`SweepError::Mixed`] otherwise,
/// unless [`SweepConfig::allow_mixed`]). Returns the commit of this invocation.
fn check_manifest(config: &SweepConfig) -> Result<String, SweepError> {
    let path = config.out.join(MANIFEST_FILE);
    let now = Manifest {
        trainer_args: config.trainer_args.clone(),
        commit: current_commit(),
    };
    if let Ok(text) = std::fs::read_to_string(&path) {
        let earlier: Manifest = serde_json::from_str(&text).map_err(|e| SweepError::Report {
            path: path.clone(),
            message: e.to_string(),
        })?;
        if earlier != now && !config.allow_mixed {
            let describe = |m: &Manifest| format!("[{}] at {}", m.trainer_args.join(" "), m.commit);
            return Err(SweepError::Mixed {
                path,
                earlier: describe(&earlier),
                now: describe(&now),
            });
        }
        return Ok(now.commit);
    }
    let text = serde_json::to_string_pretty(&now).map_err(|e| SweepError::Report {
        path: path.clone(),
        message: e.to_string(),
    })?;
    atomic_file::write(&path, format!("{text}\n").as_bytes())?;
    Ok(now.commit)
}

/// Seeds done, running and failed, and the time left at the pace so far, on stderr.
struct Progress {
    total: usize,
    started: std::time::Instant,
    counts: Mutex<(usize, usize, usize)>,
}

impl Progress {
    fn new(total: usize) -> Progress {
        Progress {
            total,
            started: std::time::Instant::now(),
            counts: Mutex::new((0, 0, 0)),
        }
    }

    fn started(&self) {
        if let Ok(mut c) = self.counts.lock() {
            c.1 += 1;
        }
    }

    fn finished(&self, row: &Row) {
        let Ok(mut c) = self.counts.lock() else {
            return;
        };
        c.0 += 1;
        c.1 = c.1.saturating_sub(1);
        c.2 += usize::from(row.status == Status::Failed);
        let (done, running, failed) = *c;
        let per_seed = self.started.elapsed().as_secs_f64() / done as f64;
        let left = (self.total - done) as f64 * per_seed;
        eprintln!(
            "sweep: seed {} {}; {done}/{} done ({failed} failed), {running} running, about \
             {:.0} min left",
            row.seed,
            format!("{:?}", row.status).to_lowercase(),
            self.total,
            left / 60.0
        );
    }
}

/// `sweep.csv`, `sweep.md` and `sweep.svg` of `rows`, each written atomically.
fn write_reports(out: &Path, rows: &[Row]) -> Result<(), SweepError> {
    let csv_path = out.join("sweep.csv");
    let csv = table::csv(rows).map_err(|message| SweepError::Report {
        path: csv_path.clone(),
        message,
    })?;
    atomic_file::write(&csv_path, &csv)?;
    atomic_file::write(&out.join("sweep.md"), table::markdown(rows).as_bytes())?;
    let svg_path = out.join("sweep.svg");
    let svg = chart::svg(rows).map_err(|message| SweepError::Report {
        path: svg_path.clone(),
        message,
    })?;
    atomic_file::write(&svg_path, svg.as_bytes())?;
    Ok(())
}

/// Trains (or resumes, or skips) one seed, evaluates its heads, and returns its row: ok
/// only when the run met every target it verifies.
fn run_seed(config: &SweepConfig, seed: u64, commit: &str) -> Row {
    let dir = config.out.join(format!("seed-{seed}"));
    let log = config.out.join("logs").join(format!("seed-{seed}.log"));
    let summary_path = dir.join("summary.json");
    let provenance = dir.join(PROVENANCE_FILE);
    let mut row = Row::pending(seed);
    let summary = match read_json::<RunSummary>(&summary_path) {
        Ok(summary) => {
            row.action = Action::Skipped;
            Ok(summary)
        }
        Err(_) => {
            let resume = dir.join(crate::run::record::FILE).exists();
            row.action = if resume {
                Action::Resumed
            } else {
                Action::Trained
            };
            let trained = train(config, seed, &dir, &log, resume);
            if trained.is_ok() || summary_path.exists() {
                let _ = atomic_file::write(&provenance, commit.as_bytes());
            }
            // A run that failed its verification still wrote its summary: its figures
            // and its stage are the row.
            match read_json::<RunSummary>(&summary_path) {
                Ok(summary) => Ok(summary),
                Err(read) => Err(trained.err().unwrap_or(read)),
            }
        }
    };
    match summary {
        Ok(summary) => Row {
            action: row.action,
            ..finished_row(config, seed, commit, &summary)
        },
        Err(e) => row.failed(&e),
    }
}

/// The row of a seed whose run finished (its `summary.json`): ok only when the run met
/// every target it verifies and its heads were measured. A run directory without the
/// commit that trained it (a Slurm task writes none) gets this sweep's `commit`, which
/// its manifest holds equal to the submission's.
fn finished_row(config: &SweepConfig, seed: u64, commit: &str, summary: &RunSummary) -> Row {
    let dir = config.out.join(format!("seed-{seed}"));
    let log = config.out.join("logs").join(format!("seed-{seed}.log"));
    let provenance = dir.join(PROVENANCE_FILE);
    if !provenance.exists() {
        let _ = atomic_file::write(&provenance, commit.as_bytes());
    }
    let mut row = Row::pending(seed);
    row.commit = std::fs::read_to_string(&provenance).unwrap_or_else(|_| "unknown".into());
    row.config_hash = config_hash(&dir.join("config.json"));
    row.fill_from_summary(summary);
    if let Some(failure) = &summary.failure {
        row.failed_stage = failure.stage.clone();
        return row.failed(&SeedError::Unverified(failure.reached.clone()));
    }
    match heads(config, seed, &dir, &log, summary) {
        Ok(Some(heads)) => row.fill_heads(&heads),
        Ok(None) => {}
        Err(e) => return row.failed(&e),
    }
    row.status = Status::Ok;
    row
}

/// Where a seed's run directory records the commit that trained it.
const PROVENANCE_FILE: &str = "commit.txt";

/// A hash (FNV-1a, 64 bits, hex) of a run's config.json without what changes from seed
/// to seed or machine to machine (`seed`, `threads`): two rows with the same hash were
/// made with the same configuration. `unknown` when the file is unreadable.
fn config_hash(path: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(path) else {
        return "unknown".into();
    };
    let Ok(mut value) = serde_json::from_str::<serde_json::Value>(&text) else {
        return "unknown".into();
    };
    if let Some(map) = value.as_object_mut() {
        map.remove("seed");
        map.remove("threads");
    }
    let canonical = value.to_string();
    let hash = canonical.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    format!("{hash:016x}")
}

/// `trainer all` for one seed in `dir`.
fn train(
    config: &SweepConfig,
    seed: u64,
    dir: &Path,
    log: &Path,
    resume: bool,
) -> Result<(), SeedError> {
    let mut args: Vec<String> = vec![
        "all".into(),
        "--seed".into(),
        seed.to_string(),
        "--run-dir".into(),
        dir.display().to_string(),
    ];
    // The seed's directory is the sweep's own: a run that left no checkpoint starts over.
    args.push(if resume { "--resume" } else { "--force" }.into());
    args.extend(config.trainer_args.iter().cloned());
    run_child(&config.exe, &args, log)
}

/// The heads' expert-sequenced success: from the run's summary when it measured it on
/// enough episodes, from an earlier sweep's `heads-expert.json`, or measured now with
/// `trainer eval --sequencing expert`. `None` for end-to-end runs, which have no heads.
fn heads(
    config: &SweepConfig,
    seed: u64,
    dir: &Path,
    log: &Path,
    summary: &RunSummary,
) -> Result<Option<HeadsReport>, SeedError> {
    if summary.strategy == "end-to-end" {
        return Ok(None);
    }
    if let (Some(rate), Some(n)) = (
        summary.behaviours_expert_sequenced_success,
        summary.behaviours_expert_sequenced_episodes,
    ) && n >= config.heads_episodes
    {
        let ok = (rate * n as f64).round() as usize;
        return Ok(Some(HeadsReport {
            episodes: n,
            success_rate: rate,
            ci95: crate::stats::wilson95(ok, n),
        }));
    }
    let path = dir.join(HEADS_FILE);
    if let Ok(report) = read_json::<HeadsReport>(&path)
        && report.episodes == config.heads_episodes
    {
        return Ok(Some(report));
    }
    let checkpoint = dir.join("checkpoints/policy.safetensors");
    let args: Vec<String> = [
        "eval",
        "--checkpoint",
        &checkpoint.display().to_string(),
        "--sequencing",
        "expert",
        "--episodes",
        &config.heads_episodes.to_string(),
        "--task",
        &summary.task,
        "--object",
        &summary.object,
        "--seed",
        &seed.to_string(),
        "--out",
        &path.display().to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    run_child(&config.exe, &args, log)?;
    read_json(&path).map(Some)
}

/// Runs `exe args`, appending its output to `log`; a non-zero exit is an error carrying
/// the log's last line (the child's own error message).
fn run_child(exe: &Path, args: &[String], log: &Path) -> Result<(), SeedError> {
    let io = |source| SeedError::Io {
        path: log.to_path_buf(),
        source,
    };
    let mut file = OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(io)?;
    writeln!(file, "$ trainer {}", args.join(" ")).map_err(io)?;
    let stderr = file.try_clone().map_err(io)?;
    let mut command = Command::new(exe);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(stderr);
    // candle's tiny matrix products are fastest single-threaded.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        command.env("RAYON_NUM_THREADS", "1");
    }
    let status = command.status().map_err(|source| SeedError::Spawn {
        exe: exe.to_path_buf(),
        source,
    })?;
    if status.success() {
        return Ok(());
    }
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let last_line = text
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .to_string();
    Err(SeedError::Failed {
        command: args.first().cloned().unwrap_or_default(),
        status: status.to_string(),
        last_line,
        log: log.to_path_buf(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_ranges_parse_inclusively_and_refuse_nonsense() {
        let r: SeedRange = "1..10".parse().expect("1..10");
        assert_eq!(r.seeds().count(), 10);
        assert_eq!(
            "3..=5".parse::<SeedRange>().expect("3..=5").seeds().count(),
            3
        );
        assert_eq!(
            "7".parse::<SeedRange>()
                .expect("7")
                .seeds()
                .collect::<Vec<_>>(),
            [7]
        );
        for bad in ["5..3", "a..b", "1..", "", "1...3"] {
            assert!(bad.parse::<SeedRange>().is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn options_the_sweep_sets_are_refused_after_the_separator() {
        let config = |args: &[&str]| SweepConfig {
            seeds: SeedRange { first: 1, last: 1 },
            jobs: 1,
            out: PathBuf::from("unused"),
            trainer_args: args.iter().map(|s| s.to_string()).collect(),
            heads_episodes: 10,
            exe: PathBuf::from("unused"),
            allow_mixed: false,
            thread_check: 0,
        };
        assert!(validate(&config(&["--reward", "sparse"])).is_ok());
        for reserved in ["--seed", "--threads=2", "--run-dir", "--resume", "--force"] {
            assert!(
                matches!(
                    validate(&config(&[reserved, "3"])),
                    Err(SweepError::ReservedOption(_))
                ),
                "{reserved} accepted"
            );
        }
        assert!(matches!(
            validate(&SweepConfig {
                jobs: 0,
                ..config(&[])
            }),
            Err(SweepError::NoJobs)
        ));
    }
}
