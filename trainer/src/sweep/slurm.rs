//! `trainer sweep --backend slurm`: the sweep's seeds as one Slurm job array, one task per
//! seed, each `trainer all` into the sweep's shared run directory.
//!
//! The sweep keeps no state the cluster could contradict: each invocation reads every
//! seed's run directory (a complete `summary.json` is a finished seed, whatever the
//! scheduler says), asks the scheduler about the seeds still open (`sacct` where
//! accounting is on, else `squeue`), rewrites `sweep.csv`, `sweep.md` and `sweep.svg`, and
//! submits one array for the seeds that are neither finished nor queued nor running. A
//! task the scheduler killed left its last checkpoint, so its resubmission resumes it.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use super::table::{Action, Row, Status};
use super::{RunSummary, SweepConfig, SweepError, read_json, write_reports};

/// Slurm options of a sweep.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    /// `--partition` of every task (the cluster's default when `None`).
    pub partition: Option<String>,
    /// `--time` limit of every task (`HH:MM:SS`; the partition's when `None`).
    pub time: Option<String>,
    /// `--cpus-per-task`; the task's `trainer all` runs that many threads.
    pub cpus_per_task: usize,
    /// `--mem` of every task (`4G`; the cluster's default when `None`).
    pub mem: Option<String>,
    /// Further `sbatch` arguments, one per item (`--account=lab`, `--qos=short`).
    pub sbatch_args: Vec<String>,
    /// Print the batch script and submit nothing.
    pub dry_run: bool,
    /// Collect and report only: submit nothing, even for missing or failed seeds.
    pub collect_only: bool,
}

/// What the sweep directory remembers of its submissions (`slurm/jobs.json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Submissions {
    pub jobs: Vec<Submission>,
}

/// One submitted array: its job id and the seeds its tasks train.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    pub job_id: String,
    /// First seed of the sweep range: task `i` trains seed `first + i`.
    pub first: u64,
    pub seeds: Vec<u64>,
}

/// A seed's task as the scheduler sees it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TaskState {
    Pending,
    Running,
    /// Ended without a complete run (the scheduler's word for why: FAILED, TIMEOUT,
    /// CANCELLED, …; `gone` when the scheduler no longer knows the task).
    Ended(String),
}

/// The scheduler's states of a job array's tasks, by task index.
fn task_states(job_id: &str) -> Vec<(u64, TaskState)> {
    let parse = |text: &str| -> Vec<(u64, TaskState)> {
        text.lines()
            .filter_map(|line| {
                let (id, state) = line.trim().split_once('|')?;
                let (job, tasks) = id.split_once('_')?;
                if job != job_id {
                    return None;
                }
                let state = classify(state.split_whitespace().next().unwrap_or(""));
                Some(
                    task_indices(tasks)
                        .into_iter()
                        .map(move |t| (t, state.clone())),
                )
            })
            .flatten()
            .collect()
    };
    let sacct = output(
        "sacct",
        &["-n", "-P", "-X", "-j", job_id, "--format=JobID,State"],
    );
    if let Some(text) = sacct.filter(|t| !t.trim().is_empty()) {
        return parse(&text);
    }
    output("squeue", &["-h", "-r", "-j", job_id, "-o", "%i|%T"])
        .map(|t| parse(&t))
        .unwrap_or_default()
}

/// The task indices of `4` or of a not yet expanded `[0-2,5%4]` (`%`: a throttle).
fn task_indices(tasks: &str) -> Vec<u64> {
    let inner = tasks.trim_start_matches('[').trim_end_matches(']');
    let inner = inner.split('%').next().unwrap_or("");
    let mut out = Vec::new();
    for part in inner.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<u64>(), b.parse::<u64>()) {
                    out.extend(a..=b);
                }
            }
            None => out.extend(part.parse::<u64>().ok()),
        }
    }
    out
}

fn classify(state: &str) -> TaskState {
    match state {
        "PENDING" | "REQUEUED" | "RESIZING" | "SUSPENDED" => TaskState::Pending,
        "RUNNING" | "CONFIGURING" | "COMPLETING" | "STAGE_OUT" => TaskState::Running,
        other => TaskState::Ended(other.to_owned()),
    }
}

/// A command's standard output when it ran and succeeded.
fn output(program: &str, args: &[&str]) -> Option<String> {
    let out = Command::new(program).args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The batch script of one array over `seeds` (task `i` trains `first + i`).
pub fn batch_script(config: &SweepConfig, slurm: &SlurmOptions, seeds: &[u64]) -> String {
    let first = config.seeds.first;
    let indices: Vec<String> = seeds.iter().map(|s| (s - first).to_string()).collect();
    let out = absolute(&config.out);
    let mut lines = vec![
        "#!/bin/bash".to_owned(),
        "#SBATCH --job-name=subsume-sweep".to_owned(),
        format!("#SBATCH --array={}", indices.join(",")),
        format!("#SBATCH --cpus-per-task={}", slurm.cpus_per_task.max(1)),
        format!("#SBATCH --output={}/logs/slurm-%A_%a.log", out.display()),
    ];
    if let Some(p) = &slurm.partition {
        lines.push(format!("#SBATCH --partition={p}"));
    }
    if let Some(t) = &slurm.time {
        lines.push(format!("#SBATCH --time={t}"));
    }
    if let Some(m) = &slurm.mem {
        lines.push(format!("#SBATCH --mem={m}"));
    }
    let quoted: Vec<String> = config.trainer_args.iter().map(|a| shell_quote(a)).collect();
    lines.extend([
        String::new(),
        "# One task per seed; a seed with a checkpoint resumes, any other starts afresh."
            .to_owned(),
        format!("seed=$(( {first} + SLURM_ARRAY_TASK_ID ))"),
        format!("dir={}/seed-$seed", shell_quote(&out.display().to_string())),
        "if [ -f \"$dir/checkpoints/resume.safetensors\" ]; then start=--resume; else start=--force; fi"
            .to_owned(),
        "export RAYON_NUM_THREADS=1".to_owned(),
        format!(
            "exec {} all --seed \"$seed\" --threads \"${{SLURM_CPUS_PER_TASK:-1}}\" \
             --run-dir \"$dir\" \"$start\"{}{}",
            shell_quote(&absolute(&config.exe).display().to_string()),
            if quoted.is_empty() { "" } else { " " },
            quoted.join(" ")
        ),
    ]);
    lines.join("\n") + "\n"
}

/// `path` from the filesystem root, so tasks on another node find it on the shared
/// filesystem.
fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}

/// `text` quoted for bash.
fn shell_quote(text: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c);
    if !text.is_empty() && text.chars().all(plain) {
        return text.to_owned();
    }
    format!("'{}'", text.replace('\'', r"'\''"))
}

fn jobs_path(out: &Path) -> PathBuf {
    out.join("slurm").join("jobs.json")
}

/// Collects every seed's row, writes the reports and submits one array for the seeds left
/// (none when all are finished, queued or running). Returns the rows and the job id of
/// the new submission, if any.
///
/// # Errors
/// [`SweepError`] for an invalid configuration, an unwritable sweep directory or report,
/// or an `sbatch` that fails.
pub fn sweep(
    config: &SweepConfig,
    slurm: &SlurmOptions,
) -> Result<(Vec<Row>, Option<String>), SweepError> {
    super::validate(config)?;
    for dir in [config.out.join("logs"), config.out.join("slurm")] {
        std::fs::create_dir_all(&dir).map_err(|source| SweepError::Io {
            path: dir.clone(),
            source,
        })?;
    }
    let commit = super::check_manifest(config)?;
    let jobs_file = jobs_path(&config.out);
    let mut submissions: Submissions = match jobs_file.exists() {
        true => read_json(&jobs_file).map_err(|e| SweepError::Report {
            path: jobs_file.clone(),
            message: e.to_string(),
        })?,
        false => Submissions::default(),
    };
    let (mut rows, open) = collect(config, &commit, &submissions);
    write_reports(&config.out, &rows)?;
    if open.is_empty() || slurm.collect_only {
        return Ok((rows, None));
    }
    let script = batch_script(config, slurm, &open);
    if slurm.dry_run {
        print!("{script}");
        return Ok((rows, None));
    }
    let script_path = config.out.join("slurm").join("sweep.sbatch");
    atomic_file::write(&script_path, script.as_bytes())?;
    let job_id = submit(&script_path, slurm)?;
    for row in rows.iter_mut().filter(|r| open.contains(&r.seed)) {
        *row = Row {
            action: Action::Submitted,
            ..Row::pending(row.seed)
        };
    }
    submissions.jobs.push(Submission {
        job_id: job_id.clone(),
        first: config.seeds.first,
        seeds: open,
    });
    let text = serde_json::to_string_pretty(&submissions).map_err(|e| SweepError::Report {
        path: jobs_file.clone(),
        message: e.to_string(),
    })?;
    atomic_file::write(&jobs_file, format!("{text}\n").as_bytes())?;
    write_reports(&config.out, &rows)?;
    Ok((rows, Some(job_id)))
}

/// Every seed's row from its run directory and the scheduler's task states, and the seeds
/// still to submit (never submitted, or submitted and ended without a summary).
fn collect(config: &SweepConfig, commit: &str, submissions: &Submissions) -> (Vec<Row>, Vec<u64>) {
    let mut states = std::collections::HashMap::new();
    for job in &submissions.jobs {
        for (task, state) in task_states(&job.job_id) {
            states.insert(job.first + task, state);
        }
    }
    let mut rows = Vec::new();
    let mut open = Vec::new();
    for seed in config.seeds.seeds() {
        let summary = config.out.join(format!("seed-{seed}/summary.json"));
        if let Ok(summary) = read_json::<RunSummary>(&summary) {
            let mut row = super::finished_row(config, seed, commit, &summary);
            row.action = Action::Skipped;
            rows.push(row);
            continue;
        }
        let submitted = submissions.jobs.iter().any(|j| j.seeds.contains(&seed));
        let mut row = Row::pending(seed);
        match (submitted, states.get(&seed)) {
            (_, Some(TaskState::Pending)) => {}
            (_, Some(TaskState::Running)) => row.status = Status::Running,
            (true, ended) => {
                let why = match ended {
                    Some(TaskState::Ended(state)) => state.clone(),
                    _ => "gone".to_owned(),
                };
                row = row.failed(&SlurmTaskEnded { seed, state: why });
                open.push(seed);
            }
            (false, _) => open.push(seed),
        }
        rows.push(row);
    }
    (rows, open)
}

/// `sbatch --parsable SCRIPT`, with the sweep's extra arguments; the job id.
fn submit(script: &Path, slurm: &SlurmOptions) -> Result<String, SweepError> {
    let mut command = Command::new("sbatch");
    command
        .arg("--parsable")
        .args(&slurm.sbatch_args)
        .arg(script);
    let out = command.output().map_err(|source| SweepError::Io {
        path: PathBuf::from("sbatch"),
        source,
    })?;
    if !out.status.success() {
        return Err(SweepError::Report {
            path: script.to_path_buf(),
            message: format!(
                "sbatch refused it: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        });
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // `--parsable` prints `jobid` or `jobid;cluster`.
    Ok(text.trim().split(';').next().unwrap_or("").to_owned())
}

/// A seed whose task ended without a complete run directory.
#[derive(Debug, thiserror::Error)]
#[error("seed {seed}: its Slurm task ended ({state}) without a summary.json; resubmitted")]
struct SlurmTaskEnded {
    seed: u64,
    state: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(args: &[&str]) -> SweepConfig {
        SweepConfig {
            seeds: super::super::SeedRange {
                first: 5000,
                last: 5003,
            },
            jobs: 1,
            out: PathBuf::from("/shared/runs/heldout"),
            trainer_args: args.iter().map(|s| s.to_string()).collect(),
            heads_episodes: 1000,
            exe: PathBuf::from("/shared/bin/trainer"),
            allow_mixed: false,
            thread_check: 0,
        }
    }

    #[test]
    fn the_batch_script_maps_task_indices_to_seeds_and_resumes_checkpointed_ones() {
        let slurm = SlurmOptions {
            partition: Some("cpu".into()),
            time: Some("00:30:00".into()),
            cpus_per_task: 4,
            mem: Some("4G".into()),
            ..SlurmOptions::default()
        };
        let script = batch_script(
            &config(&["--config", "recipes/bar.toml", "--set", "a3c.gamma=0.9"]),
            &slurm,
            &[5000, 5002],
        );
        for line in [
            "#SBATCH --array=0,2",
            "#SBATCH --cpus-per-task=4",
            "#SBATCH --partition=cpu",
            "#SBATCH --time=00:30:00",
            "#SBATCH --mem=4G",
            "#SBATCH --output=/shared/runs/heldout/logs/slurm-%A_%a.log",
            "seed=$(( 5000 + SLURM_ARRAY_TASK_ID ))",
            "dir=/shared/runs/heldout/seed-$seed",
        ] {
            assert!(
                script.lines().any(|l| l == line),
                "{line} missing:\n{script}"
            );
        }
        assert!(script.contains("start=--resume; else start=--force"));
        assert!(script.contains(
            "exec /shared/bin/trainer all --seed \"$seed\" --threads \"${SLURM_CPUS_PER_TASK:-1}\" \
             --run-dir \"$dir\" \"$start\" --config recipes/bar.toml --set a3c.gamma=0.9"
        ), "{script}");
    }

    #[test]
    fn odd_arguments_are_quoted_for_the_shell() {
        assert_eq!(shell_quote("a3c.gamma=0.9"), "a3c.gamma=0.9");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        assert_eq!(shell_quote("two words"), "'two words'");
        assert_eq!(shell_quote(""), "''");
    }

    #[test]
    fn array_task_ids_expand_as_the_scheduler_writes_them() {
        assert_eq!(task_indices("4"), [4]);
        assert_eq!(task_indices("[0-2,5%4]"), [0, 1, 2, 5]);
        assert_eq!(task_indices("[7]"), [7]);
        assert!(task_indices("x").is_empty());
    }

    #[test]
    fn scheduler_states_fall_into_pending_running_and_ended() {
        assert_eq!(classify("PENDING"), TaskState::Pending);
        assert_eq!(classify("RUNNING"), TaskState::Running);
        assert_eq!(classify("TIMEOUT"), TaskState::Ended("TIMEOUT".into()));
        assert_eq!(classify("CANCELLED"), TaskState::Ended("CANCELLED".into()));
    }
}
