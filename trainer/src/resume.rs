//! Resume checkpoints, generically: one safetensors file holding named F32 tensors and, in
//! its header's metadata under `progress`, a JSON record of whatever type the caller keeps
//! (the run's record: [`crate::run::record`]). One file means a reader never sees tensors
//! of one checkpoint with the progress of another. Also the optimiser-state layout, and
//! every tensor name a checkpoint uses ([`names`]).
//!
//! This module knows no stage: stages build their tensors and records, and the run puts
//! them together.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{Result, TrainError};
use crate::optim::AdamState;

/// Named F32 tensors.
pub type Tensors = BTreeMap<String, Tensor>;

/// Every tensor name of a resume checkpoint, in one place.
pub mod names {
    use policy_core::arch::Head;

    /// The model's parameters and normaliser: `model.<policy-core name>`.
    pub const MODEL: &str = "model";
    /// The optimiser of the behaviour-cloning stage in progress.
    pub const BC_ADAM: &str = "bc.adam";
    /// The choreographer's optimiser.
    pub const CHOREO_ADAM: &str = "choreo.adam";
    /// The inputs of the choreographer's self-imitation buffer, one row per decision.
    pub const CHOREO_SUCCESS_INPUTS: &str = "choreo.successes.inputs";

    /// `model.<name>`.
    pub fn model(name: &str) -> String {
        format!("{MODEL}.{name}")
    }

    /// The best evaluated arbiter's `i`-th parameter.
    pub fn choreo_best(i: usize) -> String {
        format!("choreo.best.{i:03}")
    }

    /// The behaviour-cloning dataset of `head`: inputs (n, 28).
    pub fn dataset_inputs(head: Head) -> String {
        format!("data.{}.inputs", head.name())
    }

    /// The behaviour-cloning dataset of `head`: expert labels (n, 5).
    pub fn dataset_labels(head: Head) -> String {
        format!("data.{}.labels", head.name())
    }
}

/// One checkpoint: a progress record plus tensors.
pub struct Snapshot<P> {
    pub progress: P,
    pub tensors: Tensors,
}

/// The part of every record [`Snapshot::load`] checks before parsing the rest.
#[derive(serde::Deserialize)]
struct Versioned {
    version: u32,
}

fn to_bytes(t: &Tensor) -> candle_core::Result<Vec<u8>> {
    Ok(t.flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect())
}

impl<P: Serialize + DeserializeOwned> Snapshot<P> {
    /// Writes the checkpoint to `path` atomically.
    ///
    /// # Errors
    /// A tensor, encoding or write error, naming `path`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let at = |e: String| TrainError::file(path, e);
        let bytes: Vec<(&str, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, t)| Ok((name.as_str(), t.dims().to_vec(), to_bytes(t)?)))
            .collect::<candle_core::Result<_>>()?;
        let views = bytes
            .iter()
            .map(|(name, shape, b)| {
                TensorView::new(Dtype::F32, shape.clone(), b).map(|v| (*name, v))
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| at(e.to_string()))?;
        let progress = serde_json::to_string(&self.progress).map_err(TrainError::json(path))?;
        let metadata = HashMap::from([("progress".to_string(), progress)]);
        let file = safetensors::serialize(views, Some(metadata)).map_err(|e| at(e.to_string()))?;
        Ok(atomic_file::write(path, &file)?)
    }

    /// Reads a checkpoint whose record carries `version`.
    ///
    /// # Errors
    /// [`TrainError::File`] naming the file and the problem when it is unreadable, of
    /// another version, or not F32.
    pub fn load(path: &Path, version: u32) -> Result<Snapshot<P>> {
        let at = |e: String| TrainError::file(path, e);
        let file = std::fs::read(path).map_err(TrainError::io(path))?;
        let st = SafeTensors::deserialize(&file).map_err(|e| at(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&file).map_err(|e| at(e.to_string()))?;
        let text = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("progress"))
            .ok_or_else(|| at("no progress record in the header".into()))?;
        let found: Versioned =
            serde_json::from_str(text).map_err(|e| at(format!("progress record: {e}")))?;
        if found.version != version {
            return Err(at(format!(
                "written by checkpoint format {}, this trainer reads {version}",
                found.version
            )));
        }
        let progress: P =
            serde_json::from_str(text).map_err(|e| at(format!("progress record: {e}")))?;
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
}

/// The tensor `name`.
///
/// # Errors
/// [`TrainError::Restore`] naming it when it is missing.
pub fn tensor<'t>(tensors: &'t Tensors, name: &str) -> Result<&'t Tensor> {
    tensors
        .get(name)
        .ok_or_else(|| TrainError::Restore(format!("no tensor {name}")))
}

/// Adds an optimiser state under `prefix` (`<prefix>.step` is kept in the tensor too, so
/// the state is self-contained).
///
/// # Errors
/// A tensor error building the step count.
pub fn put_adam(tensors: &mut Tensors, prefix: &str, state: &AdamState) -> Result<()> {
    let step = Tensor::new(&[state.step as f32], &Device::Cpu)?;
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
///
/// # Errors
/// [`TrainError::Restore`] when the step count is missing or not a count.
pub fn take_adam(tensors: &Tensors, prefix: &str) -> Result<AdamState> {
    let step = tensor(tensors, &format!("{prefix}.step"))?.to_vec1::<f32>()?;
    let step = match step.as_slice() {
        [s] if *s >= 0.0 && s.fract() == 0.0 => *s as usize,
        _ => {
            return Err(TrainError::Restore(format!(
                "{prefix}.step is not a step count"
            )));
        }
    };
    let mut state = AdamState {
        step,
        first_moments: Vec::new(),
        second_moments: Vec::new(),
    };
    for i in 0.. {
        let (Some(m), Some(v)) = (
            tensors.get(&format!("{prefix}.m.{i:03}")),
            tensors.get(&format!("{prefix}.v.{i:03}")),
        ) else {
            break;
        };
        state.first_moments.push(m.clone());
        state.second_moments.push(v.clone());
    }
    Ok(state)
}
