//! `trainer compare`: the paper's Table I / Fig. 4 experiment. Every strategy learns its
//! behaviours on the same seeds; the learnt heads are sequenced by the expert's phase logic
//! (as in the paper, where the sequence is "controlled manually") and evaluated
//! deterministically every `eval_every` training episodes.

use std::fmt::Write as _;
use std::path::Path;

use export::{Meta, Precision};
use policy_core::arch::{Head, ModelKind};
use serde::Serialize;
use sim_harness::{Object, Scene, Task};

use crate::bc::{BcConfig, BcHooks, BcSetup, BcTrainer, Strategy};
use crate::error::{Result, TrainError};
use crate::evaluate::{Evaluation, Sequencing};
use crate::expert::{Expert, ExpertConfig};
use crate::model::{Model, OBS_CLIP};
use crate::plot::{Series, line_plot};
use sim_harness::conditions::{Perturbation, Profile};

/// One strategy × seed outcome.
#[derive(Clone, Debug, Serialize)]
pub struct CompareRow {
    pub strategy: String,
    pub seed: u64,
    pub train_episodes: usize,
    pub final_success: f64,
    /// (training episodes, success) of the periodic evaluations.
    pub curve: Vec<(usize, f64)>,
}

/// The comparison's settings.
pub struct CompareConfig {
    pub task: Task,
    pub object: Object,
    /// The seeds every strategy trains on.
    pub seeds: crate::sweep::SeedRange,
    pub bc: BcConfig,
    /// Periodic evaluation every this many training episodes, on `eval_episodes` episodes.
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Episodes of each final evaluation.
    pub final_episodes: usize,
    pub threads: usize,
}

/// Runs every strategy on each of `seeds` and writes compare.csv, compare.md and
/// plots/compare.svg under `out`.
///
/// # Errors
/// A simulator, tensor, evaluation or write error (naming the file).
pub fn compare(config: &CompareConfig, out: &Path) -> Result<Vec<CompareRow>> {
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots).map_err(TrainError::io(&plots))?;
    let scene = Scene::load(config.object)?;
    let expert = Expert::new(
        config.object,
        scene.initial().height_offset,
        ExpertConfig::default(),
    );
    let mut rows = Vec::new();
    for strategy in Strategy::ALL {
        for seed in config.seeds.seeds() {
            rows.push(compare_one(config, (&scene, expert), strategy, seed)?);
        }
    }
    write_outputs(&rows, config.task, config.object, out)?;
    Ok(rows)
}

/// One strategy on one seed: behaviour cloning with periodic evaluations (the learning
/// curve), then the final evaluation.
fn compare_one(
    config: &CompareConfig,
    (scene, expert): (&Scene, Expert),
    strategy: Strategy,
    seed: u64,
) -> Result<CompareRow> {
    let CompareConfig {
        task,
        object,
        ref bc,
        eval_every,
        eval_episodes,
        final_episodes,
        threads,
        ..
    } = *config;
    let (kind, sequencing) = match strategy {
        Strategy::EndToEnd => (ModelKind::EndToEnd, Sequencing::Head(Head::EndToEnd)),
        _ => (ModelKind::Behaviours, Sequencing::Expert(expert)),
    };
    let blob = |model: &Model| -> Result<Vec<u8>> {
        let meta = Meta::untrained(task.name(), object.name(), OBS_CLIP);
        let checkpoint = model.checkpoint(kind, meta)?;
        Ok(export::encode(&checkpoint, Precision::F32)?)
    };
    let evaluation = |episodes| Evaluation {
        scene,
        task,
        sequencing,
        seed,
        episodes,
        offset: 0,
        threads,
        profile: Profile::ideal(),
        perturbation: sim_harness::conditions::Perturbation::None,
    };
    let hook = |model: &Model, _head: Head| -> Result<f64> {
        Ok(evaluation(eval_episodes)
            .report(&blob(model)?)?
            .success_rate)
    };
    let mut trainer = BcTrainer::new(BcSetup {
        scene,
        task,
        strategy,
        config: bc.clone(),
        expert,
        seed,
        profile: Profile::ideal(),
        perturbation: Perturbation::None,
        ideal_share: 0.0,
    })?;
    trainer.train(&BcHooks::eval(eval_every, &hook), None)?;
    let final_success = evaluation(final_episodes)
        .report(&blob(&trainer.model)?)?
        .success_rate;
    let mut curve: Vec<(usize, f64)> = trainer.evaluations.iter().map(|e| (e.0, e.2)).collect();
    curve.push((trainer.episodes_used, final_success));
    eprintln!(
        "compare: {} seed {seed}: {:.1} % after {} episodes",
        strategy.name(),
        100.0 * final_success,
        trainer.episodes_used
    );
    Ok(CompareRow {
        strategy: strategy.name().into(),
        seed,
        train_episodes: trainer.episodes_used,
        final_success,
        curve,
    })
}

/// One row of compare.csv (success with four decimals, as the table always had).
#[derive(Serialize)]
struct CsvRow<'a> {
    strategy: &'a str,
    seed: u64,
    train_episodes: usize,
    final_success: String,
}

fn write_outputs(rows: &[CompareRow], task: Task, object: Object, out: &Path) -> Result<()> {
    let csv: Vec<CsvRow> = rows
        .iter()
        .map(|r| CsvRow {
            strategy: &r.strategy,
            seed: r.seed,
            train_episodes: r.train_episodes,
            final_success: format!("{:.4}", r.final_success),
        })
        .collect();
    crate::table::write_csv(&out.join("compare.csv"), &csv)?;
    let mut table = String::from(
        "| strategy | seeds | mean training episodes | mean final success | min | max |\n|---|---|---|---|---|---|\n",
    );
    let mut series = Vec::new();
    for strategy in Strategy::ALL {
        let mine: Vec<&CompareRow> = rows
            .iter()
            .filter(|r| r.strategy == strategy.name())
            .collect();
        if mine.is_empty() {
            continue;
        }
        let n = mine.len() as f64;
        let episodes = mine.iter().map(|r| r.train_episodes as f64).sum::<f64>() / n;
        let success: Vec<f64> = mine.iter().map(|r| r.final_success).collect();
        let mean = success.iter().sum::<f64>() / n;
        let min = success.iter().copied().fold(f64::INFINITY, f64::min);
        let max = success.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let _ = writeln!(
            table,
            "| {} | {} | {episodes:.0} | {:.1} % | {:.1} % | {:.1} % |",
            strategy.name(),
            mine.len(),
            100.0 * mean,
            100.0 * min,
            100.0 * max
        );
        // The first seed's curve stands for the strategy in the plot.
        series.push(Series {
            name: strategy.name().into(),
            points: mine[0].curve.iter().map(|(e, s)| (*e as f64, *s)).collect(),
        });
    }
    atomic_file::write(&out.join("compare.md"), table.as_bytes())?;
    let title = format!(
        "{} / {}: BC strategies, expert-sequenced success",
        task.name(),
        object.name()
    );
    let svg = line_plot(&title, "training episodes", "success rate", &series)?;
    Ok(atomic_file::write(
        &out.join("plots/compare.svg"),
        svg.as_bytes(),
    )?)
}
