//! Float checkpoints: safetensors weights with PyTorch names, plus JSON metadata.

use std::collections::BTreeMap;
use std::path::Path;

use policy_core::arch::{self, ModelKind, Part, Role};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use crate::ExportError;
use crate::io::{read, write_atomic};
use crate::rng::SplitMix64;

/// Metadata stored beside the weights. Unknown fields are kept and written back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// Task the policy was trained on (`gym-v4`, `rotated`).
    pub task: String,
    /// Object (`cube`, `bar`).
    pub object: String,
    /// Normalised observations are clamped to `[-clip, clip]`.
    pub normalizer_clip: f32,
    /// `deployed`, `end_to_end` or `behaviours`; inferred from the tensors when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_kind: Option<String>,
    /// Training configuration, free-form.
    #[serde(default)]
    pub training: serde_json::Value,
    /// Seeds used, free-form.
    #[serde(default)]
    pub seeds: serde_json::Value,
    /// Any other fields, kept verbatim.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Meta {
    /// Metadata for a checkpoint made outside training (tests, demos).
    pub fn untrained(task: &str, object: &str, clip: f32) -> Meta {
        Meta {
            task: task.into(),
            object: object.into(),
            normalizer_clip: clip,
            model_kind: None,
            training: serde_json::Value::Null,
            seeds: serde_json::Value::Null,
            extra: serde_json::Map::new(),
        }
    }
}

/// One f32 tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// A validated float checkpoint of one [`ModelKind`].
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    meta: Meta,
    kind: ModelKind,
    tensors: BTreeMap<String, Tensor>,
}

impl Checkpoint {
    /// Checks `tensors` against the architecture: the kind is inferred from which parts are
    /// present (and must agree with `meta.model_kind` when set), every tensor of that kind
    /// must be there with its shape, nothing else may be, and every value must be finite.
    ///
    /// # Errors
    /// [`ExportError::MissingTensor`], [`ExportError::UnexpectedTensor`],
    /// [`ExportError::ShapeMismatch`], [`ExportError::NonFinite`],
    /// [`ExportError::BadNormalizer`], [`ExportError::BadClip`], [`ExportError::KindMismatch`].
    pub fn new(meta: Meta, tensors: BTreeMap<String, Tensor>) -> Result<Checkpoint, ExportError> {
        let present = |part: Part| {
            tensors
                .keys()
                .any(|k| arch::spec(k).is_some_and(|s| s.part == part))
        };
        let inferred = if present(Part::Arbiter) {
            ModelKind::Deployed
        } else if present(Part::Head(arch::Head::EndToEnd)) {
            ModelKind::EndToEnd
        } else {
            ModelKind::Behaviours
        };
        let kind = match &meta.model_kind {
            None => inferred,
            Some(name) => {
                let k = ModelKind::from_name(name)
                    .ok_or_else(|| ExportError::UnknownKind(name.clone()))?;
                if k != inferred {
                    return Err(ExportError::KindMismatch {
                        meta: k,
                        tensors: inferred,
                    });
                }
                k
            }
        };
        if !(meta.normalizer_clip.is_finite() && meta.normalizer_clip > 0.0) {
            return Err(ExportError::BadClip(meta.normalizer_clip));
        }
        for name in tensors.keys() {
            if !arch::spec(name).is_some_and(|s| kind.has(s.part)) {
                return Err(ExportError::UnexpectedTensor(name.clone()));
            }
        }
        for spec in arch::tensors(kind) {
            let t = tensors
                .get(spec.name)
                .ok_or(ExportError::MissingTensor(spec.name))?;
            if t.shape != spec.shape {
                return Err(ExportError::ShapeMismatch {
                    name: spec.name,
                    expected: spec.shape.to_vec(),
                    found: t.shape.clone(),
                });
            }
            if t.data.len() != spec.numel() {
                return Err(ExportError::DataLength {
                    name: spec.name,
                    expected: spec.numel(),
                    found: t.data.len(),
                });
            }
            if let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(ExportError::NonFinite {
                    name: spec.name,
                    index,
                });
            }
            if spec.name == "normalizer.std"
                && let Some(index) = t.data.iter().position(|&v| v <= 0.0)
            {
                return Err(ExportError::BadNormalizer { index });
            }
        }
        Ok(Checkpoint {
            meta,
            kind,
            tensors,
        })
    }

    /// [`Checkpoint::new`] from `name → (shape, values)` pairs, as the trainer holds them.
    ///
    /// # Errors
    /// As [`Checkpoint::new`].
    pub fn from_tensors(
        meta: Meta,
        tensors: impl IntoIterator<Item = (String, (Vec<usize>, Vec<f32>))>,
    ) -> Result<Checkpoint, ExportError> {
        let map = tensors
            .into_iter()
            .map(|(n, (shape, data))| (n, Tensor { shape, data }))
            .collect();
        Checkpoint::new(meta, map)
    }

    /// Reads `weights` (safetensors, F32) and `meta` (JSON).
    ///
    /// # Errors
    /// I/O, parse and dtype errors, then as [`Checkpoint::new`].
    pub fn load(weights: &Path, meta: &Path) -> Result<Checkpoint, ExportError> {
        let bytes = read(weights)?;
        let meta_bytes = read(meta)?;
        let meta: Meta =
            serde_json::from_slice(&meta_bytes).map_err(|source| ExportError::Json {
                path: meta.to_path_buf(),
                source,
            })?;
        Checkpoint::from_safetensors(meta, &bytes)
    }

    /// Parses safetensors bytes (F32 tensors only).
    ///
    /// # Errors
    /// [`ExportError::SafeTensors`], [`ExportError::UnsupportedDType`], then as
    /// [`Checkpoint::new`].
    pub fn from_safetensors(meta: Meta, bytes: &[u8]) -> Result<Checkpoint, ExportError> {
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| ExportError::SafeTensors(e.to_string()))?;
        let mut map = BTreeMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(ExportError::UnsupportedDType {
                    name,
                    dtype: format!("{:?}", view.dtype()),
                });
            }
            let data = view
                .data()
                .as_chunks::<4>()
                .0
                .iter()
                .map(|c| f32::from_le_bytes(*c))
                .collect();
            map.insert(
                name,
                Tensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Checkpoint::new(meta, map)
    }

    /// The weights as safetensors bytes (F32, little-endian; deterministic for equal input).
    ///
    /// # Errors
    /// [`ExportError::SafeTensors`] (not expected for a validated checkpoint).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, ExportError> {
        let bytes: Vec<(&str, &[usize], Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                (
                    n.as_str(),
                    &t.shape[..],
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                )
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(n, shape, b)| TensorView::new(Dtype::F32, shape.to_vec(), b).map(|v| (*n, v)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| ExportError::SafeTensors(e.to_string()))?;
        safetensors::serialize(views, None).map_err(|e| ExportError::SafeTensors(e.to_string()))
    }

    /// Writes weights and metadata, each atomically (temp file in the same directory, then
    /// rename), so a reader never sees a partial file.
    ///
    /// # Errors
    /// [`ExportError::Io`].
    pub fn save(&self, weights: &Path, meta: &Path) -> Result<(), ExportError> {
        let st = self.to_safetensors()?;
        let mut meta_json =
            serde_json::to_vec_pretty(&self.meta_with_kind()).map_err(|source| {
                ExportError::Json {
                    path: meta.to_path_buf(),
                    source,
                }
            })?;
        meta_json.push(b'\n');
        write_atomic(weights, &st)?;
        write_atomic(meta, &meta_json)
    }

    fn meta_with_kind(&self) -> Meta {
        Meta {
            model_kind: Some(self.kind.name().into()),
            ..self.meta.clone()
        }
    }

    /// A checkpoint with seeded weights drawn like PyTorch's default `nn.Linear` /
    /// `nn.LSTMCell` init (uniform ±1/√fan_in), normaliser mean in ±1 and std in
    /// [0.1, 1.1]. The generator is SplitMix64, fixed here, so the same seed gives the
    /// same bits on every platform and release (golden vectors depend on it).
    pub fn random(kind: ModelKind, seed: u64) -> Checkpoint {
        let mut rng = SplitMix64::new(seed);
        let mut tensors = BTreeMap::new();
        for spec in arch::tensors(kind) {
            let bound = match (spec.part, spec.role) {
                (Part::Arbiter, _) if spec.name.starts_with("arbiter.lstm") => {
                    1.0 / (arch::LSTM_HIDDEN as f32).sqrt()
                }
                (_, Role::Buffer) => 1.0,
                _ => {
                    let w = arch::spec(&weight_of(spec.name)).map_or(spec.shape, |w| w.shape);
                    1.0 / (w[1] as f32).sqrt()
                }
            };
            let data = (0..spec.numel())
                .map(|_| match spec.name {
                    "normalizer.std" => rng.uniform(0.1, 1.1),
                    _ => rng.uniform(-bound, bound),
                })
                .collect();
            tensors.insert(
                spec.name.to_string(),
                Tensor {
                    shape: spec.shape.to_vec(),
                    data,
                },
            );
        }
        let mut meta = Meta::untrained("rotated", "cube", 5.0);
        meta.training = serde_json::json!({ "source": "random", "init": "pytorch-uniform" });
        meta.seeds = serde_json::json!({ "weights": seed });
        // Valid by construction (a test passes it through `Checkpoint::new`).
        Checkpoint {
            meta,
            kind,
            tensors,
        }
    }

    /// Which parts the checkpoint carries.
    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    /// The metadata as loaded (with `model_kind` possibly absent).
    pub fn meta(&self) -> &Meta {
        &self.meta
    }

    /// A tensor by PyTorch name.
    pub fn tensor(&self, name: &str) -> Option<&Tensor> {
        self.tensors.get(name)
    }

    /// All tensors, sorted by name.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.tensors.iter().map(|(n, t)| (n.as_str(), t))
    }
}

/// `features.0.bias` → `features.0.weight`; `arbiter.lstm.*` handled by the caller.
fn weight_of(name: &str) -> String {
    match name.strip_suffix(".bias") {
        Some(stem) => format!("{stem}.weight"),
        None => name.to_string(),
    }
}
