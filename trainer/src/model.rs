//! The float model in candle: the network policy-core defines, with its tensor names.
//!
//! Parameters live in one name → `Var` map using policy-core's PyTorch names, so a
//! checkpoint is that map written out. Initialisation draws from a seeded ChaCha generator
//! (candle's own initialisers use an unseeded thread RNG).

use std::collections::BTreeMap;

use candle_core::{D, DType, Device, Module, Tensor, Var};
use candle_nn::Linear;
use export::{Checkpoint, Meta};
use policy_core::arch::{
    self, FEATURE_DIM, Head, LOG_STD_MAX, LOG_STD_MIN, LSTM_HIDDEN, ModelKind, OBS_DIM, Part, Role,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::TrainError;
use crate::resume::{self, names};

pub type Result<T> = candle_core::Result<T>;

/// Normalised observations are clamped to ±this.
pub const OBS_CLIP: f32 = 5.0;

/// All parameters of the full architecture (every head and the arbiter).
pub struct Model {
    vars: BTreeMap<&'static str, Var>,
    norm_mean: Tensor,
    norm_std: Tensor,
    mean_values: Vec<f32>,
    std_values: Vec<f32>,
}

/// PyTorch's default initialisation: uniform ±1/sqrt(fan_in) (LSTMCell: ±1/sqrt(hidden)).
fn init_tensor(spec: &arch::TensorSpec, rng: &mut ChaCha8Rng) -> Result<Tensor> {
    let fan_in = if spec.name.starts_with("arbiter.lstm") {
        LSTM_HIDDEN
    } else if matches!(spec.role, Role::Weight { .. }) {
        spec.shape[1]
    } else {
        let weight = format!("{}.weight", spec.name.trim_end_matches(".bias"));
        arch::spec(&weight).map_or(1, |w| w.shape[1])
    };
    let bound = 1.0 / (fan_in as f32).sqrt();
    let n: usize = spec.shape.iter().product();
    let values: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..bound)).collect();
    Tensor::from_vec(values, spec.shape, &Device::Cpu)
}

impl Model {
    /// A freshly initialised model with the given observation normaliser.
    ///
    /// # Errors
    /// A tensor error building a parameter.
    pub fn new(rng: &mut ChaCha8Rng, norm_mean: &[f32], norm_std: &[f32]) -> Result<Model> {
        let mut vars = BTreeMap::new();
        for spec in arch::TENSORS.iter().filter(|t| t.part != Part::Normalizer) {
            vars.insert(spec.name, Var::from_tensor(&init_tensor(spec, rng)?)?);
        }
        Model::with_vars(vars, norm_mean, norm_std)
    }

    fn with_vars(vars: BTreeMap<&'static str, Var>, mean: &[f32], std: &[f32]) -> Result<Model> {
        Ok(Model {
            vars,
            norm_mean: Tensor::from_slice(mean, (1, OBS_DIM), &Device::Cpu)?,
            norm_std: Tensor::from_slice(std, (1, OBS_DIM), &Device::Cpu)?,
            mean_values: mean.to_vec(),
            std_values: std.to_vec(),
        })
    }

    fn var(&self, name: &str) -> Result<&Var> {
        self.vars
            .get(name)
            .ok_or_else(|| candle_core::Error::Msg(format!("no parameter {name}")))
    }

    fn linear(&self, prefix: &str) -> Result<Linear> {
        Ok(Linear::new(
            self.var(&format!("{prefix}.weight"))?.as_tensor().clone(),
            Some(self.var(&format!("{prefix}.bias"))?.as_tensor().clone()),
        ))
    }

    /// The parameters of one part of the network (what an optimiser is given).
    pub fn part_vars(&self, part: Part) -> Vec<Var> {
        arch::TENSORS
            .iter()
            .filter(|t| t.part == part)
            .filter_map(|t| self.vars.get(t.name).cloned())
            .collect()
    }

    /// Normalise, clip, and run the two ELU layers: (batch, 28) → (batch, 128).
    ///
    /// # Errors
    /// A tensor error (an input of the wrong width).
    pub fn features(&self, obs: &Tensor) -> Result<Tensor> {
        let n = obs
            .broadcast_sub(&self.norm_mean)?
            .broadcast_div(&self.norm_std)?;
        let n = n.clamp(-OBS_CLIP, OBS_CLIP)?;
        let f1 = self.linear("features.0")?.forward(&n)?.elu(1.0)?;
        self.linear("features.2")?.forward(&f1)?.elu(1.0)
    }

    /// A head's mean and clamped log-std: (batch, 128) → 2 × (batch, 5).
    ///
    /// # Errors
    /// A tensor error (features of the wrong width).
    pub fn head(&self, head: Head, features: &Tensor) -> Result<(Tensor, Tensor)> {
        let p = format!("heads.{}", head.name());
        let mean = self.linear(&format!("{p}.mean"))?.forward(features)?;
        let log_std = self
            .linear(&format!("{p}.log_std"))?
            .forward(features)?
            .clamp(LOG_STD_MIN, LOG_STD_MAX)?;
        Ok((mean, log_std))
    }

    /// One LSTM cell step (PyTorch LSTMCell, gate order i, f, g, o).
    ///
    /// # Errors
    /// A tensor error (inputs or state of the wrong width).
    pub fn lstm_step(&self, x: &Tensor, h: &Tensor, c: &Tensor) -> Result<(Tensor, Tensor)> {
        let w_ih = self.var("arbiter.lstm.weight_ih")?.as_tensor();
        let w_hh = self.var("arbiter.lstm.weight_hh")?.as_tensor();
        let b_ih = self.var("arbiter.lstm.bias_ih")?.as_tensor();
        let b_hh = self.var("arbiter.lstm.bias_hh")?.as_tensor();
        let gates = x
            .matmul(&w_ih.t()?)?
            .broadcast_add(b_ih)?
            .add(&h.matmul(&w_hh.t()?)?.broadcast_add(b_hh)?)?;
        let chunk = |k: usize| gates.narrow(D::Minus1, k * LSTM_HIDDEN, LSTM_HIDDEN);
        let i = candle_nn::ops::sigmoid(&chunk(0)?)?;
        let f = candle_nn::ops::sigmoid(&chunk(1)?)?;
        let g = chunk(2)?.tanh()?;
        let o = candle_nn::ops::sigmoid(&chunk(3)?)?;
        let c_next = f.mul(c)?.add(&i.mul(&g)?)?;
        let h_next = o.mul(&c_next.tanh()?)?;
        Ok((h_next, c_next))
    }

    /// Actor logits (batch, 3) and critic value (batch, 1) from the LSTM output.
    ///
    /// # Errors
    /// A tensor error (a state of the wrong width).
    pub fn actor_critic(&self, h: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((
            self.linear("arbiter.actor")?.forward(h)?,
            self.linear("arbiter.critic")?.forward(h)?,
        ))
    }

    /// A zero LSTM state for a batch of one.
    ///
    /// # Errors
    /// A tensor error allocating the state.
    pub fn zero_state() -> Result<(Tensor, Tensor)> {
        let z = Tensor::zeros((1, LSTM_HIDDEN), DType::F32, &Device::Cpu)?;
        Ok((z.clone(), z))
    }

    /// The parameters of `kind` as a float checkpoint (safetensors-ready).
    ///
    /// # Errors
    /// A tensor error reading a parameter, or export refusing the tensors.
    pub fn checkpoint(&self, kind: ModelKind, meta: Meta) -> crate::error::Result<Checkpoint> {
        let mut tensors = BTreeMap::new();
        for spec in arch::tensors(kind) {
            let data = match spec.name {
                "normalizer.mean" => self.mean_values.clone(),
                "normalizer.std" => self.std_values.clone(),
                name => self
                    .var(name)
                    .and_then(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>())?,
            };
            tensors.insert(
                spec.name.to_string(),
                export::Tensor {
                    shape: spec.shape.to_vec(),
                    data,
                },
            );
        }
        Ok(Checkpoint::new(meta, tensors)?)
    }

    /// Loads every parameter present in `checkpoint`; others keep their current values.
    ///
    /// # Errors
    /// A tensor error: a tensor of a shape or name this model does not have.
    pub fn load_checkpoint(&mut self, checkpoint: &Checkpoint) -> Result<()> {
        for (name, tensor) in checkpoint.tensors() {
            match name {
                "normalizer.mean" => self.mean_values = tensor.data.clone(),
                "normalizer.std" => self.std_values = tensor.data.clone(),
                _ => {
                    let t =
                        Tensor::from_slice(&tensor.data, tensor.shape.as_slice(), &Device::Cpu)?;
                    self.var(name)?.set(&t)?;
                }
            }
        }
        self.norm_mean = Tensor::from_slice(&self.mean_values, (1, OBS_DIM), &Device::Cpu)?;
        self.norm_std = Tensor::from_slice(&self.std_values, (1, OBS_DIM), &Device::Cpu)?;
        Ok(())
    }

    /// Every parameter and the normaliser, under `model.<name>` (for resume checkpoints).
    ///
    /// # Errors
    /// A tensor error copying a parameter.
    pub fn named_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out = vec![
            (
                names::model("normalizer.mean"),
                Tensor::from_slice(&self.mean_values, OBS_DIM, &Device::Cpu)?,
            ),
            (
                names::model("normalizer.std"),
                Tensor::from_slice(&self.std_values, OBS_DIM, &Device::Cpu)?,
            ),
        ];
        for (name, var) in &self.vars {
            out.push((names::model(name), var.as_tensor().copy()?));
        }
        Ok(out)
    }

    /// The model [`Model::named_tensors`] wrote; every parameter must be present with its
    /// architecture shape.
    ///
    /// # Errors
    /// [`TrainError::Restore`] naming the missing or misshaped tensor.
    pub fn from_named(tensors: &BTreeMap<String, Tensor>) -> crate::error::Result<Model> {
        let get = |name: &str| resume::tensor(tensors, &names::model(name));
        let values = |name: &str| -> crate::error::Result<Vec<f32>> {
            let v = get(name)?.to_vec1::<f32>()?;
            if v.len() != OBS_DIM {
                return Err(TrainError::Restore(format!(
                    "model.{name} has {} values, not {OBS_DIM}",
                    v.len()
                )));
            }
            Ok(v)
        };
        let (mean, std) = (values("normalizer.mean")?, values("normalizer.std")?);
        let mut vars = BTreeMap::new();
        for spec in arch::TENSORS.iter().filter(|t| t.part != Part::Normalizer) {
            let t = get(spec.name)?;
            if t.dims() != spec.shape {
                return Err(TrainError::Restore(format!(
                    "model.{} has shape {:?}, the architecture says {:?}",
                    spec.name,
                    t.dims(),
                    spec.shape
                )));
            }
            vars.insert(spec.name, Var::from_tensor(&t.copy()?)?);
        }
        Ok(Model::with_vars(vars, &mean, &std)?)
    }

    /// A bit-exact snapshot of some parameters (used to prove freezing).
    ///
    /// # Errors
    /// A tensor error reading a parameter.
    pub fn snapshot(&self, part: Part) -> Result<Vec<Vec<u32>>> {
        self.part_vars(part)
            .iter()
            .map(|v| {
                Ok(v.as_tensor()
                    .flatten_all()?
                    .to_vec1::<f32>()?
                    .iter()
                    .map(|x| x.to_bits())
                    .collect())
            })
            .collect()
    }
}

/// Converts one policy input into a (1, 28) tensor.
///
/// # Errors
/// A tensor error.
pub fn input_tensor(input: &[f32; OBS_DIM]) -> Result<Tensor> {
    Tensor::from_slice(input, (1, OBS_DIM), &Device::Cpu)
}

/// Converts a batch of policy inputs into a (n, 28) tensor.
///
/// # Errors
/// A tensor error.
pub fn batch_tensor(inputs: &[[f32; OBS_DIM]]) -> Result<Tensor> {
    let flat: Vec<f32> = inputs.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (inputs.len(), OBS_DIM), &Device::Cpu)
}

/// Feature width, re-exported for callers that size buffers.
pub const FEATURES: usize = FEATURE_DIM;
