//! The run's record: what a killed `trainer all` needs, besides tensors, to go on where it
//! stopped. It lives in `checkpoints/resume.safetensors` (see [`crate::resume`]), written
//! at every checkpoint of every stage through [`Checkpointer`].

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::RunConfig;
use crate::a3c::ChoreoProgress;
use crate::bc::BcProgress;
use crate::error::{Result, TrainError};
use crate::resume::{Snapshot, Tensors};

/// Where the checkpoint lives inside a run directory.
pub const FILE: &str = "checkpoints/resume.safetensors";

/// Bumped when [`RunRecord`] or the tensor naming changes incompatibly.
pub const VERSION: u32 = 3;

/// The non-tensor half of a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    pub version: u32,
    /// The run's configuration (config.json); a resumed run must be configured the same.
    pub config: serde_json::Value,
    /// Wall-clock, evaluation wall-clock and evaluation simulator time spent before this
    /// checkpoint, so the summary of a resumed run still covers the whole run.
    pub wall_clock_s: f64,
    pub eval_wall_s: f64,
    pub eval_env_time_s: f64,
    pub bc: BcProgress,
    /// Present once the choreographer has started.
    pub choreo: Option<ChoreoProgress>,
}

/// A checkpoint of this run: its record and tensors.
pub type RunSnapshot = Snapshot<RunRecord>;

/// The configuration as the record keeps it.
fn config_value(config: &RunConfig) -> Result<serde_json::Value> {
    serde_json::to_value(config).map_err(TrainError::json("config.json"))
}

/// The resume checkpoint of `config.out`, checked against `config`; `None` (with a note on
/// stderr) when there is none yet, so the run starts from the beginning.
///
/// # Errors
/// [`TrainError::File`] when the checkpoint is unreadable or was written with other
/// settings (naming them).
pub fn load(config: &RunConfig) -> Result<Option<RunSnapshot>> {
    let path = config.out.join(FILE);
    if !path.exists() {
        eprintln!(
            "--resume: no checkpoint at {}; starting from the beginning",
            path.display()
        );
        return Ok(None);
    }
    let snapshot = RunSnapshot::load(&path, VERSION)?;
    let now = config_value(config)?;
    // The thread count changes speed only: a run may resume on another machine.
    let without_threads = |v: &serde_json::Value| {
        let mut v = v.clone();
        if let Some(map) = v.as_object_mut() {
            map.remove("threads");
        }
        v
    };
    if without_threads(&snapshot.progress.config) != without_threads(&now) {
        let (Some(then), Some(now)) = (snapshot.progress.config.as_object(), now.as_object())
        else {
            return Err(TrainError::file(&path, "unreadable configuration"));
        };
        let differing: Vec<&str> = now
            .iter()
            .filter(|(k, v)| then.get(*k) != Some(v))
            .map(|(k, _)| k.as_str())
            .collect();
        return Err(TrainError::file(
            &path,
            format!(
                "the checkpoint was written with other settings ({}); resume with the same \
                 options or start a new run directory",
                differing.join(", ")
            ),
        ));
    }
    eprintln!("--resume: continuing from {}", path.display());
    Ok(Some(snapshot))
}

/// Wall-clock and simulator thread-seconds spent in evaluations.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalTime {
    pub wall_s: f64,
    pub env_s: f64,
}

/// The run's clocks and the one writer of its checkpoints.
pub struct Checkpointer<'a> {
    config: &'a RunConfig,
    path: PathBuf,
    started: Instant,
    /// Wall-clock of the run before it was resumed.
    earlier_wall_s: f64,
    eval_time: Mutex<EvalTime>,
}

impl<'a> Checkpointer<'a> {
    /// The clocks of a run starting now (continuing those of `resumed`, if any).
    pub fn new(config: &'a RunConfig, resumed: Option<&RunRecord>) -> Checkpointer<'a> {
        Checkpointer {
            config,
            path: config.out.join(FILE),
            started: Instant::now(),
            earlier_wall_s: resumed.map_or(0.0, |r| r.wall_clock_s),
            eval_time: Mutex::new(resumed.map_or(EvalTime::default(), |r| EvalTime {
                wall_s: r.eval_wall_s,
                env_s: r.eval_env_time_s,
            })),
        }
    }

    /// Seconds since the run first started.
    pub fn wall_clock_s(&self) -> f64 {
        self.earlier_wall_s + self.started.elapsed().as_secs_f64()
    }

    /// Time spent in evaluations so far.
    pub fn eval_time(&self) -> EvalTime {
        self.eval_time.lock().map(|t| *t).unwrap_or_default()
    }

    /// Adds one evaluation's wall-clock and simulator seconds.
    pub fn add_eval_time(&self, wall_s: f64, env_s: f64) {
        if let Ok(mut t) = self.eval_time.lock() {
            t.wall_s += wall_s;
            t.env_s += env_s;
        }
    }

    /// Writes a resume checkpoint; the test seam `halt_after` stops the run right after it.
    ///
    /// # Errors
    /// A write error, or [`TrainError::Halted`] from the test seam.
    pub fn save(
        &self,
        bc: BcProgress,
        choreo: Option<ChoreoProgress>,
        tensors: Tensors,
    ) -> Result<()> {
        let episodes = bc.episodes_used + choreo.as_ref().map_or(0, |c| c.episodes);
        let eval = self.eval_time();
        let snapshot = RunSnapshot {
            progress: RunRecord {
                version: VERSION,
                config: config_value(self.config)?,
                wall_clock_s: self.wall_clock_s(),
                eval_wall_s: eval.wall_s,
                eval_env_time_s: eval.env_s,
                bc,
                choreo,
            },
            tensors,
        };
        snapshot.save(&self.path)?;
        match self.config.halt_after {
            Some(n) if episodes >= n => Err(TrainError::Halted(episodes)),
            _ => Ok(()),
        }
    }
}

/// Where an earlier run directory keeps its behaviours.
pub fn behaviours_files(dir: &Path) -> (PathBuf, PathBuf) {
    (
        dir.join("checkpoints/behaviours.safetensors"),
        dir.join("checkpoints/behaviours.json"),
    )
}
