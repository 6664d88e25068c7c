//! Quantisation error: per-layer weight error read back from a blob, and action error of
//! the blob against the f32 reference on calibration observations.

use std::fmt;
use std::path::Path;

use policy_core::arch::Role;
use policy_core::blob;
use policy_core::{ACTION_DIM, Head, ModelKind, OBS_DIM, Policy, PolicyState, Precision};
use serde::Serialize;

use crate::io::read;
use crate::rng::{Normal, SplitMix64};
use crate::{Checkpoint, ExportError, encode};

/// Steps between LSTM resets when replaying calibration observations (a Fetch episode).
pub const EPISODE_LEN: usize = 50;

/// Observations to evaluate quantisation error on.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// Where they came from (a path, or `synthetic(n, seed)`).
    pub source: String,
    /// The observations, in episode order.
    pub observations: Vec<[f32; OBS_DIM]>,
}

impl Calibration {
    /// `n` observations drawn as `mean + std · N(0, 1)` from the checkpoint's normaliser,
    /// i.e. what the normaliser says typical inputs look like.
    pub fn synthetic(checkpoint: &Checkpoint, n: usize, seed: u64) -> Calibration {
        let get = |name| {
            checkpoint
                .tensor(name)
                .map(|t| t.data.clone())
                .unwrap_or_else(|| vec![0.0; OBS_DIM])
        };
        let (mean, std) = (get("normalizer.mean"), get("normalizer.std"));
        let mut rng = SplitMix64::new(seed);
        let observations = (0..n)
            .map(|_| {
                let mut o = [0.0f32; OBS_DIM];
                for ((o, m), s) in o.iter_mut().zip(&mean).zip(&std) {
                    *o = m + s * rng.normal();
                }
                o
            })
            .collect();
        Calibration {
            source: format!("synthetic({n}, seed {seed})"),
            observations,
        }
    }

    /// Reads a JSON array of 28-float arrays, or JSON lines each holding either a 28-float
    /// array or an object with `observation` (25) and `desired_goal` (3), as sim-harness
    /// replay writes them.
    ///
    /// # Errors
    /// [`ExportError::Io`], or [`ExportError::Calibration`] naming the bad line.
    pub fn load(path: &Path) -> Result<Calibration, ExportError> {
        let text = String::from_utf8(read(path)?)
            .map_err(|_| ExportError::Calibration(format!("{}: not UTF-8", path.display())))?;
        let bad = |line: usize, why: &str| {
            ExportError::Calibration(format!("{}:{line}: {why}", path.display()))
        };
        let observations = if text.trim_start().starts_with("[[") {
            let rows: Vec<Vec<f32>> =
                serde_json::from_str(&text).map_err(|e| bad(1, &e.to_string()))?;
            rows.into_iter()
                .enumerate()
                .map(|(i, r)| to_obs(&r).ok_or_else(|| bad(i + 1, "not 28 floats")))
                .collect::<Result<_, _>>()?
        } else {
            let mut out = Vec::new();
            for (i, line) in text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
            {
                let v: serde_json::Value =
                    serde_json::from_str(line).map_err(|e| bad(i + 1, &e.to_string()))?;
                out.push(obs_of_value(&v).ok_or_else(|| {
                    bad(
                        i + 1,
                        "expected 28 floats or observation(25)+desired_goal(3)",
                    )
                })?);
            }
            out
        };
        if observations.is_empty() {
            return Err(ExportError::Calibration(format!(
                "{}: no observations",
                path.display()
            )));
        }
        if let Some(i) = observations
            .iter()
            .position(|o| o.iter().any(|v| !v.is_finite()))
        {
            return Err(bad(i + 1, "non-finite value"));
        }
        Ok(Calibration {
            source: path.display().to_string(),
            observations,
        })
    }
}

fn to_obs(v: &[f32]) -> Option<[f32; OBS_DIM]> {
    v.try_into().ok()
}

fn floats(v: &serde_json::Value) -> Option<Vec<f32>> {
    v.as_array()?
        .iter()
        .map(|x| x.as_f64().map(|f| f as f32))
        .collect()
}

fn obs_of_value(v: &serde_json::Value) -> Option<[f32; OBS_DIM]> {
    if v.is_array() {
        return to_obs(&floats(v)?);
    }
    let mut o = floats(v.get("observation")?)?;
    o.extend(floats(v.get("desired_goal")?)?);
    to_obs(&o)
}

/// Weight error of one layer.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LayerError {
    /// Weight tensor name.
    pub name: String,
    /// Output channels.
    pub rows: usize,
    /// Input channels.
    pub cols: usize,
    /// Largest |stored − checkpoint|.
    pub max_abs: f32,
    /// Mean |stored − checkpoint|.
    pub mean_abs: f32,
    /// Largest per-row scale (half of it bounds `max_abs`); 0 for f32 blobs.
    pub max_scale: f32,
}

/// Per-component action error of one head run directly on every observation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActionError {
    /// Head name.
    pub head: &'static str,
    /// Largest |a_blob − a_f32| per component.
    pub max_abs: [f32; ACTION_DIM],
    /// Mean |a_blob − a_f32| per component.
    pub mean_abs: [f32; ACTION_DIM],
}

/// Closed-loop-free comparison of the full step (LSTM, argmax, head) against f32.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepError {
    /// Steps compared (both states advance on their own outputs).
    pub steps: usize,
    /// Fraction of steps where both chose the same behaviour (1.0 without an arbiter).
    pub behaviour_agreement: f64,
    /// Largest |p_blob − p_f32| over behaviours and steps.
    pub max_probability_error: f32,
    /// Largest |v_blob − v_f32|.
    pub max_value_error: f32,
    /// Largest per-component action error over steps where behaviours agree.
    pub action_max_abs: [f32; ACTION_DIM],
}

/// The full report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct QuantReport {
    /// Precision of the blob under test.
    pub precision: &'static str,
    /// Calibration source.
    pub calibration: String,
    /// Observations used.
    pub observations: usize,
    /// One entry per weight matrix.
    pub layers: Vec<LayerError>,
    /// One entry per head.
    pub heads: Vec<ActionError>,
    /// Full-step comparison.
    pub step: StepError,
}

impl QuantReport {
    /// Largest per-component action error over all heads.
    pub fn max_action_error(&self) -> f32 {
        self.heads
            .iter()
            .flat_map(|h| h.max_abs)
            .fold(0.0, f32::max)
    }
}

/// Compares `blob` with `checkpoint`: weights read back from the blob, and actions of the
/// blob against an f32 blob of the same checkpoint on `calibration`.
///
/// # Errors
/// [`ExportError::Blob`] when `blob` is invalid or of another kind; encoding errors.
pub fn quant_report(
    checkpoint: &Checkpoint,
    blob: &[u8],
    calibration: &Calibration,
) -> Result<QuantReport, ExportError> {
    let test = Policy::from_blob(blob).map_err(ExportError::Blob)?;
    if test.kind() != checkpoint.kind() {
        return Err(ExportError::KindMismatch {
            meta: test.kind(),
            tensors: checkpoint.kind(),
        });
    }
    let layers = layer_errors(checkpoint, blob)?;
    let reference_blob = encode(checkpoint, Precision::F32)?;
    let reference = Policy::from_blob(&reference_blob).map_err(ExportError::SelfCheck)?;
    let obs = &calibration.observations;
    Ok(QuantReport {
        precision: test.precision().name(),
        calibration: calibration.source.clone(),
        observations: obs.len(),
        layers,
        heads: head_errors(&test, &reference, obs),
        step: step_error(checkpoint.kind(), &test, &reference, obs),
    })
}

/// Action error of each head of `test` against `reference`, run directly on every
/// observation (no state, no arbiter); an observation either refuses is skipped.
fn head_errors(test: &Policy, reference: &Policy, obs: &[[f32; OBS_DIM]]) -> Vec<ActionError> {
    let mut heads = Vec::new();
    for head in Head::ALL.into_iter().filter(|&h| test.has_head(h)) {
        let mut max_abs = [0.0f32; ACTION_DIM];
        let mut sum = [0.0f64; ACTION_DIM];
        for o in obs {
            let (Ok(a), Ok(b)) = (
                test.head_action(head, o, None),
                reference.head_action(head, o, None),
            ) else {
                continue;
            };
            for k in 0..ACTION_DIM {
                let d = (a.action[k] - b.action[k]).abs();
                max_abs[k] = max_abs[k].max(d);
                sum[k] += f64::from(d);
            }
        }
        let n = obs.len().max(1) as f64;
        heads.push(ActionError {
            head: head.name(),
            max_abs,
            mean_abs: sum.map(|s| (s / n) as f32),
        });
    }
    heads
}

/// The full step of `test` against `reference` on the observations replayed as episodes of
/// [`EPISODE_LEN`] steps (both states reset at each start and advanced on their own
/// outputs; a behaviours-only model is given each behaviour in turn, one per episode).
fn step_error(
    kind: ModelKind,
    test: &Policy,
    reference: &Policy,
    obs: &[[f32; OBS_DIM]],
) -> StepError {
    let (mut st, mut sr) = (PolicyState::new(), PolicyState::new());
    let mut step = StepError {
        steps: 0,
        behaviour_agreement: 0.0,
        max_probability_error: 0.0,
        max_value_error: 0.0,
        action_max_abs: [0.0; ACTION_DIM],
    };
    let mut agree = 0usize;
    for (i, o) in obs.iter().enumerate() {
        if i.is_multiple_of(EPISODE_LEN) {
            st.reset();
            sr.reset();
        }
        if kind == ModelKind::Behaviours {
            let b = policy_core::Behaviour::ALL[(i / EPISODE_LEN) % 3];
            st.behaviour = b;
            sr.behaviour = b;
        }
        let (Ok(a), Ok(b)) = (test.step(&mut st, o), reference.step(&mut sr, o)) else {
            continue;
        };
        step.steps += 1;
        for (p, q) in a.probabilities.iter().zip(&b.probabilities) {
            step.max_probability_error = step.max_probability_error.max((p - q).abs());
        }
        if let (Some(v), Some(w)) = (a.value, b.value) {
            step.max_value_error = step.max_value_error.max((v - w).abs());
        }
        if a.behaviour == b.behaviour {
            agree += 1;
            for k in 0..ACTION_DIM {
                step.action_max_abs[k] =
                    step.action_max_abs[k].max((a.action[k] - b.action[k]).abs());
            }
        }
    }
    step.behaviour_agreement = agree as f64 / step.steps.max(1) as f64;
    step
}

/// Weight error of every matrix in `blob`, dequantised from the blob's own bytes.
fn layer_errors(checkpoint: &Checkpoint, blob: &[u8]) -> Result<Vec<LayerError>, ExportError> {
    let raw = blob::parse(blob).map_err(ExportError::Blob)?;
    let entry = |name: &str| {
        raw.header
            .tensors
            .iter()
            .find(|t| t.name == name)
            .and_then(|t| raw.bytes(t))
    };
    let mut out = Vec::new();
    for spec in policy_core::arch::tensors(checkpoint.kind()) {
        let Role::Weight { scale_name } = spec.role else {
            continue;
        };
        let Some(orig) = checkpoint.tensor(spec.name) else {
            continue;
        };
        let (rows, cols) = (spec.shape[0], spec.shape[1]);
        let stored: Vec<f32> = match (entry(spec.name), raw.header.precision) {
            (Some(w), Precision::F32) => w
                .as_chunks::<4>()
                .0
                .iter()
                .map(|b| f32::from_le_bytes(*b))
                .collect(),
            (Some(w), Precision::Int8) => {
                let scales: Vec<f32> = entry(scale_name)
                    .unwrap_or(&[])
                    .as_chunks::<4>()
                    .0
                    .iter()
                    .map(|b| f32::from_le_bytes(*b))
                    .collect();
                w.iter()
                    .enumerate()
                    .map(|(i, &q)| {
                        f32::from(q as i8) * scales.get(i / cols).copied().unwrap_or(0.0)
                    })
                    .collect()
            }
            (None, _) => continue,
        };
        let max_scale = match raw.header.precision {
            Precision::Int8 => orig
                .data
                .chunks(cols)
                .map(|r| r.iter().fold(0.0f32, |m, v| m.max(v.abs())) / 127.0)
                .fold(0.0, f32::max),
            Precision::F32 => 0.0,
        };
        let diffs = stored.iter().zip(&orig.data).map(|(a, b)| (a - b).abs());
        let (max_abs, sum) = diffs.fold((0.0f32, 0.0f64), |(m, s), d| (m.max(d), s + f64::from(d)));
        out.push(LayerError {
            name: spec.name.to_string(),
            rows,
            cols,
            max_abs,
            mean_abs: (sum / orig.data.len().max(1) as f64) as f32,
            max_scale,
        });
    }
    Ok(out)
}

impl fmt::Display for QuantReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "quantisation error ({} vs checkpoint), calibration {} ({} obs)",
            self.precision, self.calibration, self.observations
        )?;
        writeln!(
            f,
            "{:<36} {:>9} {:>11} {:>11} {:>11}",
            "weight", "shape", "max|dw|", "mean|dw|", "scale/2"
        )?;
        for l in &self.layers {
            writeln!(
                f,
                "{:<36} {:>9} {:>11.3e} {:>11.3e} {:>11.3e}",
                l.name,
                format!("{}x{}", l.rows, l.cols),
                l.max_abs,
                l.mean_abs,
                l.max_scale / 2.0
            )?;
        }
        writeln!(
            f,
            "action error vs f32, per component (dx dy dz dyaw grip):"
        )?;
        for h in &self.heads {
            writeln!(f, "  {:<11} max  {}", h.head, fmt5(&h.max_abs))?;
            writeln!(f, "  {:<11} mean {}", "", fmt5(&h.mean_abs))?;
        }
        let s = &self.step;
        write!(
            f,
            "step ({} steps, LSTM reset every {EPISODE_LEN}): behaviour agreement {:.2}%, max |dp| {:.3e}, max |dv| {:.3e}, action max {}",
            s.steps,
            100.0 * s.behaviour_agreement,
            s.max_probability_error,
            s.max_value_error,
            fmt5(&s.action_max_abs)
        )
    }
}

fn fmt5(v: &[f32; ACTION_DIM]) -> String {
    v.iter()
        .map(|x| format!("{x:.2e}"))
        .collect::<Vec<_>>()
        .join(" ")
}
