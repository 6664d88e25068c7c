//! One row per seed: `sweep.csv` (every figure, for scripts) and `sweep.md` (the table with
//! min / median / max rows, for people).

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::{HeadsReport, RunSummary};
use crate::stats::wilson95;

/// Whether a seed's row is complete.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Not run yet (only in reports written while the sweep is going).
    Pending,
    /// Its Slurm task is running.
    Running,
    Ok,
    Failed,
}

/// What this sweep did for the seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    None,
    /// A fresh `trainer all`.
    Trained,
    /// `trainer all --resume` on a partial run directory.
    Resumed,
    /// The run directory already had a complete `summary.json`.
    Skipped,
    /// Submitted to Slurm by this invocation.
    Submitted,
}

/// One seed's figures (the columns of `sweep.csv`; rates in [0, 1]). Columns added after a
/// record was written read as empty.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Row {
    pub seed: u64,
    pub status: Status,
    pub action: Action,
    pub episodes_approach: Option<usize>,
    pub episodes_grasp: Option<usize>,
    pub episodes_retract: Option<usize>,
    pub episodes_pipeline: Option<usize>,
    pub episodes_end_to_end: Option<usize>,
    pub episodes_choreographer: Option<usize>,
    pub episodes_total: Option<usize>,
    pub heads_expert_success: Option<f64>,
    pub heads_expert_ci_low: Option<f64>,
    pub heads_expert_ci_high: Option<f64>,
    pub heads_expert_episodes: Option<usize>,
    pub f32_success: Option<f64>,
    pub f32_ci_low: Option<f64>,
    pub f32_ci_high: Option<f64>,
    pub int8_success: Option<f64>,
    pub int8_ci_low: Option<f64>,
    pub int8_ci_high: Option<f64>,
    pub eval_episodes: Option<usize>,
    /// The int8 blob on the final episodes knocked after the lift (runs whose
    /// choreographer trained on knocks).
    pub int8_knocked_success: Option<f64>,
    pub wall_clock_s: Option<f64>,
    /// Wall clock before the final evaluation (training with its stopping evidence).
    pub train_wall_clock_s: Option<f64>,
    /// The final evaluation lies in the choreographer's stopping evidence's interval.
    pub final_inside_evidence: Option<bool>,
    /// The stage whose verification the run failed (empty: none).
    #[serde(default)]
    pub failed_stage: String,
    /// The run's configuration, without seed and threads (see `config_hash`).
    #[serde(default)]
    pub config_hash: String,
    /// The commit that trained the run.
    #[serde(default)]
    pub commit: String,
    /// The same run with `--threads 1` wrote byte-identical blobs (seeds the sweep's
    /// thread check ran on).
    #[serde(default)]
    pub threads_identical: Option<bool>,
    pub error: String,
}

impl Row {
    pub fn pending(seed: u64) -> Row {
        Row {
            seed,
            status: Status::Pending,
            action: Action::None,
            episodes_approach: None,
            episodes_grasp: None,
            episodes_retract: None,
            episodes_pipeline: None,
            episodes_end_to_end: None,
            episodes_choreographer: None,
            episodes_total: None,
            heads_expert_success: None,
            heads_expert_ci_low: None,
            heads_expert_ci_high: None,
            heads_expert_episodes: None,
            f32_success: None,
            f32_ci_low: None,
            f32_ci_high: None,
            int8_success: None,
            int8_ci_low: None,
            int8_ci_high: None,
            eval_episodes: None,
            int8_knocked_success: None,
            wall_clock_s: None,
            train_wall_clock_s: None,
            final_inside_evidence: None,
            failed_stage: String::new(),
            config_hash: String::new(),
            commit: String::new(),
            threads_identical: None,
            error: String::new(),
        }
    }

    /// The row marked failed with `error`'s message (figures gathered so far are kept).
    pub fn failed(mut self, error: &dyn std::error::Error) -> Row {
        self.status = Status::Failed;
        self.error = error.to_string();
        self
    }

    pub fn fill_from_summary(&mut self, s: &RunSummary) {
        let stages = &s.train_episodes_by_stage;
        self.episodes_approach = Some(stages.approach);
        self.episodes_grasp = Some(stages.grasp);
        self.episodes_retract = Some(stages.retract);
        self.episodes_pipeline = Some(stages.pipeline);
        self.episodes_end_to_end = Some(stages.end_to_end);
        self.episodes_choreographer = Some(stages.choreographer);
        self.episodes_total = Some(s.train_episodes_total);
        self.wall_clock_s = Some(s.wall_clock_s);
        self.train_wall_clock_s = s.train_wall_clock_s;
        let (Some(f32), Some(ci), Some(int8), Some(n)) = (
            s.eval_success_rate,
            s.eval_ci95,
            s.eval_success_rate_int8,
            s.eval_episodes,
        ) else {
            return;
        };
        self.f32_success = Some(f32);
        self.f32_ci_low = Some(ci[0]);
        self.f32_ci_high = Some(ci[1]);
        self.int8_success = Some(int8);
        // summary.json gives the int8 rate only; its interval is over the same episodes.
        let ok = (int8 * n as f64).round() as usize;
        let [lo, hi] = wilson95(ok, n);
        self.int8_ci_low = Some(lo);
        self.int8_ci_high = Some(hi);
        self.eval_episodes = Some(n);
        self.int8_knocked_success = s.eval_knocked_success_rate_int8;
        self.final_inside_evidence = s.choreographer_evidence.map(|v| v.evidence.admits(f32));
    }

    pub fn fill_heads(&mut self, h: &HeadsReport) {
        self.heads_expert_success = Some(h.success_rate);
        self.heads_expert_ci_low = Some(h.ci95[0]);
        self.heads_expert_ci_high = Some(h.ci95[1]);
        self.heads_expert_episodes = Some(h.episodes);
    }
}

/// `sweep.csv`: a header and one record per row.
pub fn csv(rows: &[Row]) -> Result<Vec<u8>, String> {
    let mut writer = ::csv::Writer::from_writer(Vec::new());
    for row in rows {
        writer.serialize(row).map_err(|e| e.to_string())?;
    }
    writer.into_inner().map_err(|e| e.to_string())
}

/// The `q` quantile of `values` (0 ≤ q ≤ 1), interpolating linearly between the two
/// nearest order statistics; `None` when empty.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.to_vec();
    v.sort_by(f64::total_cmp);
    let last = v.len().checked_sub(1)?;
    let position = q.clamp(0.0, 1.0) * last as f64;
    let (below, above) = (position.floor() as usize, position.ceil() as usize);
    let weight = position - below as f64;
    Some(v[below] + (v[above] - v[below]) * weight)
}

/// Median of `values` (mean of the middle two for an even count); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    quantile(values, 0.5)
}

/// The 5th percentile of `values`.
fn p5(values: &[f64]) -> Option<f64> {
    quantile(values, 0.05)
}

fn percent(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x))
}

fn with_ci(x: Option<f64>, lo: Option<f64>, hi: Option<f64>) -> String {
    match (x, lo, hi) {
        (Some(x), Some(lo), Some(hi)) => {
            format!("{:.1} % ({:.1}–{:.1})", 100.0 * x, 100.0 * lo, 100.0 * hi)
        }
        _ => percent(x),
    }
}

fn count(x: Option<usize>) -> String {
    x.map_or("–".into(), |x| x.to_string())
}

/// The columns summarised by the min / median / max rows: (extract, format).
type Column = (fn(&Row) -> Option<f64>, fn(f64) -> String);

const SUMMARISED: [Column; 6] = [
    (
        |r| r.episodes_total.map(|x| x as f64),
        |x| format!("{x:.0}"),
    ),
    (|r| r.heads_expert_success, |x| percent(Some(x))),
    (|r| r.f32_success, |x| percent(Some(x))),
    (|r| r.int8_success, |x| percent(Some(x))),
    (|r| r.train_wall_clock_s, |x| format!("{x:.0} s")),
    (|r| r.wall_clock_s, |x| format!("{x:.0} s")),
];

/// The header of `sweep.md`'s table (and of [`summary`]'s rows).
pub const HEADER: &str = "| seed | training episodes (approach / grasp / retract / pipeline / choreographer) \
     | total | heads, expert-sequenced (95 % CI) | f32 (95 % CI) | int8 (95 % CI) \
     | final inside stopping evidence | training wall clock | wall clock |\n\
     |---|---|---|---|---|---|---|---|---|\n";

/// `sweep.md`: one line per seed, then min / 5th percentile / median / max over every seed
/// that has run (failed runs included: a distribution without them would flatter the
/// recipe), then the failed seeds' errors.
pub fn markdown(rows: &[Row]) -> String {
    let mut md = String::from(HEADER);
    for r in rows {
        let stages = match (r.episodes_approach, r.episodes_choreographer) {
            (Some(_), Some(_)) => format!(
                "{} / {} / {} / {} / {}",
                count(r.episodes_approach),
                count(r.episodes_grasp),
                count(r.episodes_retract),
                count(r.episodes_pipeline),
                count(r.episodes_choreographer)
            ),
            _ => format!("{:?}", r.status).to_lowercase(),
        };
        let _ = writeln!(
            md,
            "| {} | {stages} | {} | {} | {} | {} | {} | {} | {} |",
            r.seed,
            count(r.episodes_total),
            with_ci(
                r.heads_expert_success,
                r.heads_expert_ci_low,
                r.heads_expert_ci_high
            ),
            with_ci(r.f32_success, r.f32_ci_low, r.f32_ci_high),
            with_ci(r.int8_success, r.int8_ci_low, r.int8_ci_high),
            r.final_inside_evidence
                .map_or("–", |inside| if inside { "yes" } else { "no" }),
            r.train_wall_clock_s
                .map_or("–".into(), |s| format!("{s:.0} s")),
            r.wall_clock_s.map_or("–".into(), |s| format!("{s:.0} s")),
        );
    }
    md.push_str(&summary(rows));
    md
}

/// `HEADER` and `summary`: the distribution alone (for `docs/results.md`).
pub fn summary_table(rows: &[Row]) -> String {
    format!("{HEADER}{}", summary(rows))
}

/// The min / 5th percentile / median / max rows of `sweep.md`'s table (under its header),
/// over every seed that has run, then the knocked figure, the count of failed seeds, the
/// thread checks and the failed seeds' errors.
pub fn summary(rows: &[Row]) -> String {
    let done: Vec<&Row> = rows
        .iter()
        .filter(|r| !matches!(r.status, Status::Pending | Status::Running))
        .collect();
    let mut md = distribution_rows(&done);
    md.push_str(&knocked_line(&done));
    let judged: Vec<bool> = done
        .iter()
        .filter_map(|r| r.final_inside_evidence)
        .collect();
    let failed = rows.iter().filter(|r| r.status == Status::Failed).count();
    let _ = writeln!(
        md,
        "\n{} of {} seeds have run, {failed} of them failed (the summary rows are over every \
         seed that ran). The final evaluation lies inside the stopping evidence's 95 % \
         interval on {} of {} judged seeds.",
        done.len(),
        rows.len(),
        judged.iter().filter(|inside| **inside).count(),
        judged.len()
    );
    md.push_str(&verdict_lines(rows));
    md
}

/// The min / 5th percentile / median / max rows over the seeds that ran.
fn distribution_rows(done: &[&Row]) -> String {
    let mut md = String::new();
    for (name, pick) in [
        (
            "min",
            (|v: &[f64]| v.iter().copied().reduce(f64::min)) as fn(&[f64]) -> _,
        ),
        ("5th percentile", p5),
        ("median", median),
        ("max", |v: &[f64]| v.iter().copied().reduce(f64::max)),
    ] {
        let cells: Vec<String> = SUMMARISED
            .iter()
            .map(|(get, fmt)| {
                let values: Vec<f64> = done.iter().filter_map(|r| get(r)).collect();
                pick(&values).map_or("–".into(), fmt)
            })
            .collect();
        let _ = writeln!(
            md,
            "| **{name}** | | {} | {} | {} | {} | | {} | {} |",
            cells[0], cells[1], cells[2], cells[3], cells[4], cells[5]
        );
    }
    md
}

/// The knocked int8 figure over the seeds that measured it (empty when none did).
fn knocked_line(done: &[&Row]) -> String {
    let knocked: Vec<f64> = done.iter().filter_map(|r| r.int8_knocked_success).collect();
    let (Some(lo), Some(mid), Some(hi)) = (
        knocked.iter().copied().reduce(f64::min),
        median(&knocked),
        knocked.iter().copied().reduce(f64::max),
    ) else {
        return String::new();
    };
    format!(
        "\nint8 on the final episodes, each knocked after the lift ({} seeds): {} / {} / {} \
         (min / median / max).\n",
        knocked.len(),
        percent(Some(lo)),
        percent(Some(mid)),
        percent(Some(hi))
    )
}

/// One line per thread check and per failed seed.
fn verdict_lines(rows: &[Row]) -> String {
    let mut md = String::new();
    for r in rows.iter() {
        if let Some(identical) = r.threads_identical {
            let verdict = if identical {
                "byte-identical blobs"
            } else {
                "DIFFERENT blobs"
            };
            let _ = writeln!(
                md,
                "- thread check: seed {} trained again with `--threads 1` gave {verdict}.",
                r.seed
            );
        }
    }
    for r in rows.iter().filter(|r| r.status == Status::Failed) {
        let _ = writeln!(
            md,
            "- seed {} failed: {}",
            r.seed,
            r.error.replace('\n', " ")
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knocked_figures_are_summarised_over_every_seed_that_ran() {
        let rows: Vec<Row> = [
            (1, 0.95, Status::Ok),
            (2, 0.97, Status::Ok),
            (3, 0.10, Status::Failed),
            (4, 0.50, Status::Pending),
        ]
        .into_iter()
        .map(|(seed, knocked, status)| {
            let mut row = Row::pending(seed);
            row.status = status;
            row.int8_knocked_success = Some(knocked);
            row
        })
        .collect();
        let md = markdown(&rows);
        assert!(
            md.contains("knocked after the lift (3 seeds): 10.0 % / 95.0 % / 97.0 %"),
            "{md}"
        );
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let values: Vec<f64> = (0..=40).map(f64::from).rev().collect();
        assert_eq!(quantile(&values, 0.05), Some(2.0));
        assert_eq!(quantile(&values, 0.0), Some(0.0));
        assert_eq!(quantile(&values, 1.0), Some(40.0));
        // 21 values: the 5th percentile lies at position 1 of 0..=20.
        let short: Vec<f64> = (0..=20).map(|x| f64::from(x) * 10.0).collect();
        assert_eq!(quantile(&short, 0.05), Some(10.0));
        assert_eq!(quantile(&[1.0, 2.0], 0.25), Some(1.25));
    }

    #[test]
    fn pending_rows_are_listed_but_not_summarised_and_failed_ones_are() {
        let mut ok = Row::pending(1);
        ok.status = Status::Ok;
        ok.f32_success = Some(0.97);
        ok.episodes_total = Some(600);
        let mut failed = Row::pending(2);
        failed.status = Status::Failed;
        failed.error = "boom".into();
        failed.f32_success = Some(0.1);
        let md = markdown(&[ok, failed, Row::pending(3)]);
        assert_eq!(
            md.matches("\n| 1 |").count() + md.matches("\n| 2 |").count(),
            2
        );
        assert!(md.contains("| 3 | pending |"), "{md}");
        // The failed seed's 10 % counts: a distribution without it would flatter.
        assert!(md.contains("| **min** | | 600 | – | 10.0 % |"), "{md}");
        assert!(md.contains("| **max** | | 600 | – | 97.0 % |"), "{md}");
        assert!(md.contains("seed 2 failed: boom"), "{md}");
        assert!(
            md.contains("2 of 3 seeds have run, 1 of them failed"),
            "{md}"
        );
        assert!(
            !md.contains("knocked"),
            "no knock line without knocked runs: {md}"
        );
        let csv = String::from_utf8(csv(&[Row::pending(4)]).expect("csv")).expect("utf-8");
        assert!(csv.starts_with("seed,status,action,"), "{csv}");
        assert!(
            csv.lines()
                .nth(1)
                .expect("a record")
                .starts_with("4,pending,none,")
        );
    }
}
