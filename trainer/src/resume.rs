//! Resume checkpoints: what a killed `trainer all` needs to go on where it stopped.
//!
//! One file, `checkpoints/resume.safetensors`, written atomically at every checkpoint:
//! the tensors (all weights, the optimiser moments, the behaviour-cloning datasets, the
//! best arbiter so far) and, in the safetensors header's metadata under `progress`, a JSON
//! [`Progress`] record with the counters, logs and generator states. One file means a
//! reader never sees tensors of one checkpoint with the progress of another.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::a3c::ChoreoProgress;
use crate::bc::BcProgress;
use crate::optim::AdamState;

/// Where the checkpoint lives inside a run directory.
pub const FILE: &str = "checkpoints/resume.safetensors";

/// Bumped when [`Progress`] or the tensor naming changes incompatibly.
pub const VERSION: u32 = 1;

/// Named F32 tensors.
pub type Tensors = BTreeMap<String, Tensor>;

/// The non-tensor half of a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Progress {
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

/// One checkpoint: progress plus tensors.
pub struct Snapshot {
    pub progress: Progress,
    pub tensors: Tensors,
}

fn to_bytes(t: &Tensor) -> candle_core::Result<Vec<u8>> {
    Ok(t.flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect())
}

impl Snapshot {
    /// Writes the checkpoint to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let at = |e: String| format!("{}: {e}", path.display());
        let bytes: Vec<(&str, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, t)| Ok((name.as_str(), t.dims().to_vec(), to_bytes(t)?)))
            .collect::<candle_core::Result<_>>()
            .map_err(|e| at(e.to_string()))?;
        let views = bytes
            .iter()
            .map(|(name, shape, b)| {
                TensorView::new(Dtype::F32, shape.clone(), b).map(|v| (*name, v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| at(e.to_string()))?;
        let progress = serde_json::to_string(&self.progress).map_err(|e| at(e.to_string()))?;
        let metadata = HashMap::from([("progress".to_string(), progress)]);
        let file = safetensors::serialize(views, Some(metadata)).map_err(|e| at(e.to_string()))?;
        atomic_file::write(path, &file).map_err(|e| e.to_string())
    }

    /// Reads a checkpoint, naming the file and the problem when it is unusable.
    pub fn load(path: &Path) -> Result<Snapshot, String> {
        let at = |e: String| format!("resume checkpoint {}: {e}", path.display());
        let file = std::fs::read(path).map_err(|e| at(e.to_string()))?;
        let st = SafeTensors::deserialize(&file).map_err(|e| at(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&file).map_err(|e| at(e.to_string()))?;
        let text = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("progress"))
            .ok_or_else(|| at("no progress record in the header".into()))?;
        let progress: Progress =
            serde_json::from_str(text).map_err(|e| at(format!("progress record: {e}")))?;
        if progress.version != VERSION {
            return Err(at(format!(
                "written by checkpoint format {}, this trainer reads {VERSION}",
                progress.version
            )));
        }
        let mut tensors = Tensors::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(at(format!("tensor {name} is {:?}, not F32", view.dtype())));
            }
            let data: Vec<f32> = view
                .data()
                .as_chunks::<4>()
                .0
                .iter()
                .map(|c| f32::from_le_bytes(*c))
                .collect();
            let t = Tensor::from_vec(data, view.shape(), &Device::Cpu)
                .map_err(|e| at(format!("tensor {name}: {e}")))?;
            tensors.insert(name, t);
        }
        Ok(Snapshot { progress, tensors })
    }

    /// The tensor `name`, or an error naming it.
    pub fn tensor(&self, name: &str) -> Result<&Tensor, String> {
        self.tensors
            .get(name)
            .ok_or_else(|| format!("resume checkpoint has no tensor {name}"))
    }
}

/// Adds an optimiser state under `prefix` (`<prefix>.step` is kept in the tensor too, so
/// the state is self-contained).
pub fn put_adam(tensors: &mut Tensors, prefix: &str, state: &AdamState) -> Result<(), String> {
    let step = Tensor::new(&[state.step as f32], &Device::Cpu).map_err(|e| e.to_string())?;
    tensors.insert(format!("{prefix}.step"), step);
    for (i, (m, v)) in state
        .first_moments
        .iter()
        .zip(&state.second_moments)
        .enumerate()
    {
        tensors.insert(format!("{prefix}.m.{i:03}"), m.clone());
        tensors.insert(format!("{prefix}.v.{i:03}"), v.clone());
    }
    Ok(())
}

/// Reads back what [`put_adam`] stored under `prefix`.
pub fn take_adam(snapshot: &Snapshot, prefix: &str) -> Result<AdamState, String> {
    let step = snapshot
        .tensor(&format!("{prefix}.step"))?
        .to_vec1::<f32>()
        .map_err(|e| e.to_string())?;
    let step = match step.as_slice() {
        [s] if *s >= 0.0 && s.fract() == 0.0 => *s as usize,
        _ => return Err(format!("{prefix}.step is not a step count")),
    };
    let mut state = AdamState {
        step,
        first_moments: Vec::new(),
        second_moments: Vec::new(),
    };
    for i in 0.. {
        let (Some(m), Some(v)) = (
            snapshot.tensors.get(&format!("{prefix}.m.{i:03}")),
            snapshot.tensors.get(&format!("{prefix}.v.{i:03}")),
        ) else {
            break;
        };
        state.first_moments.push(m.clone());
        state.second_moments.push(v.clone());
    }
    Ok(state)
}
