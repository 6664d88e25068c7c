//! policy-core's runtime: a blob decoded by `Policy::from_blob`, its `PolicyState`, and the
//! step, with exactly policy-core's outputs.

use std::path::PathBuf;

use numpy::{AllowTypeChange, PyArray1, PyArrayLike1, PyArrayMethods};
use policy_core::{ACTION_DIM, Behaviour, Head, OBS_DIM, PolicyState, StepError, StepOut};
use pyo3::exceptions::{
    PyFileNotFoundError, PyOSError, PyPermissionError, PyRuntimeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyMemoryView};

use crate::errors;

type Decoded<'a> = policy_core::Policy<'a>;

self_cell::self_cell!(
    /// A blob's bytes and the policy that borrows them (zero copy, as on the robot).
    struct Loaded {
        owner: Vec<u8>,
        #[covariant]
        dependent: Decoded,
    }
);

/// A step refused by policy-core: bad input is a `ValueError`, the rest `RuntimeError`s.
fn step_error(e: StepError) -> PyErr {
    match e {
        StepError::NonFiniteInput { .. } | StepError::NonFiniteNoise { .. } => {
            PyValueError::new_err(e.to_string())
        }
        StepError::NonFiniteOutput | StepError::HeadMissing { .. } => {
            PyRuntimeError::new_err(e.to_string())
        }
    }
}

fn input(obs: &PyArrayLike1<'_, f32, AllowTypeChange>) -> PyResult<[f32; OBS_DIM]> {
    let values: Vec<f32> = obs.as_array().iter().copied().collect();
    values.as_slice().try_into().map_err(|_| {
        PyValueError::new_err(format!(
            "the observation has {} values; the policy takes {OBS_DIM} (observation ++ desired goal)",
            values.len()
        ))
    })
}

fn read_blob(source: &Bound<'_, PyAny>) -> PyResult<Vec<u8>> {
    if let Ok(b) = source.cast::<PyBytes>() {
        return Ok(b.as_bytes().to_vec());
    }
    if let Ok(b) = source.cast::<PyByteArray>() {
        return Ok(b.to_vec());
    }
    if let Ok(m) = source.cast::<PyMemoryView>() {
        return Ok(m
            .call_method0("tobytes")?
            .cast::<PyBytes>()?
            .as_bytes()
            .to_vec());
    }
    let path: PathBuf = source.extract().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err(
            "from_blob takes a path (str or os.PathLike) or the blob's bytes",
        )
    })?;
    std::fs::read(&path).map_err(|e| {
        let message = format!("{}: {e}", path.display());
        match e.kind() {
            std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
            std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
            _ => PyOSError::new_err(message),
        }
    })
}

/// What one [`Policy::step`] produced.
#[pyclass(module = "subsume._native", frozen, get_all)]
pub struct PolicyStep {
    /// `float32[5]`: dx, dy, dz, dyaw, gripper, in [-1, 1].
    action: Py<PyArray1<f32>>,
    /// The behaviour whose head acted (`approach`, `grasp`, `retract`), or `None` for an
    /// end-to-end model.
    behaviour: Option<&'static str>,
    /// `float32[3]`: the arbiter's softmax over behaviours (one-hot for behaviours-only
    /// models, zeros for end-to-end ones).
    probabilities: Py<PyArray1<f32>>,
    /// The critic's value estimate (deployed models only).
    value: Option<f32>,
}

#[pymethods]
impl PolicyStep {
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "PolicyStep(action={}, behaviour={}, probabilities={}, value={})",
            self.action
                .bind(py)
                .to_vec()
                .map_or_else(|_| "?".into(), |v| format!("{v:?}")),
            self.behaviour
                .map_or("None".to_string(), |b| format!("'{b}'")),
            self.probabilities
                .bind(py)
                .to_vec()
                .map_or_else(|_| "?".into(), |v| format!("{v:?}")),
            self.value.map_or("None".to_string(), |v| v.to_string())
        )
    }
}

/// A policy blob run by policy-core, with its recurrent state.
#[pyclass(module = "subsume._native")]
pub struct Policy {
    loaded: Loaded,
    state: PolicyState,
}

impl Policy {
    /// One [`Decoded::step`] on `obs` from the recurrent state, which it advances: what
    /// `step` and `act` share (the input checked first, a refusal as [`step_error`]'s
    /// exception, the state then unchanged).
    fn advance(&mut self, obs: &PyArrayLike1<'_, f32, AllowTypeChange>) -> PyResult<StepOut> {
        let obs = input(obs)?;
        self.loaded
            .borrow_dependent()
            .step(&mut self.state, &obs)
            .map_err(step_error)
    }
}

#[pymethods]
impl Policy {
    /// Decodes a blob (int8 or f32) from a path or from its bytes.
    ///
    /// # Errors
    /// `BlobError` naming what policy-core refused; `OSError` when the file cannot be read.
    #[staticmethod]
    fn from_blob(source: &Bound<'_, PyAny>) -> PyResult<Self> {
        let bytes = read_blob(source)?;
        let loaded = Loaded::try_new(bytes, |b| Decoded::from_blob(b)).map_err(errors::blob)?;
        Ok(Policy {
            loaded,
            state: PolicyState::new(),
        })
    }

    /// `deployed`, `end_to_end` or `behaviours`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.loaded.borrow_dependent().kind().name()
    }

    /// `f32` or `int8`.
    #[getter]
    fn precision(&self) -> &'static str {
        self.loaded.borrow_dependent().precision().name()
    }

    /// The blob's CRC-32.
    #[getter]
    fn crc(&self) -> u32 {
        self.loaded.borrow_dependent().crc()
    }

    /// The heads the blob carries.
    #[getter]
    fn heads(&self) -> Vec<&'static str> {
        let p = self.loaded.borrow_dependent();
        Head::ALL
            .into_iter()
            .filter(|h| p.has_head(*h))
            .map(Head::name)
            .collect()
    }

    /// The behaviour chosen at the last step (deployed models), or the one a
    /// behaviours-only model runs at the next step: set it to sequence the heads yourself.
    #[getter]
    fn behaviour(&self) -> &'static str {
        self.state.behaviour.name()
    }

    #[setter]
    fn set_behaviour(&mut self, name: &str) -> PyResult<()> {
        let behaviour = Behaviour::ALL
            .into_iter()
            .find(|b| b.name() == name)
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "unknown behaviour `{name}` (expected approach, grasp or retract)"
                ))
            })?;
        self.state.behaviour = behaviour;
        Ok(())
    }

    /// Back to the initial recurrent state, at the start of an episode.
    fn reset(&mut self) {
        self.state.reset();
    }

    /// One control step on the 28-float input (observation ++ desired goal, as `float32`).
    ///
    /// # Errors
    /// `ValueError` for a wrong length or a non-finite component (the state is then
    /// unchanged); `RuntimeError` when the network's output is not finite.
    fn step(
        &mut self,
        py: Python<'_>,
        obs: PyArrayLike1<'_, f32, AllowTypeChange>,
    ) -> PyResult<PolicyStep> {
        let out = self.advance(&obs)?;
        Ok(PolicyStep {
            action: PyArray1::from_slice(py, &out.action).unbind(),
            behaviour: out.behaviour.map(|b| b.name()),
            probabilities: PyArray1::from_slice(py, &out.probabilities).unbind(),
            value: out.value,
        })
    }

    /// [`Policy::step`]'s action alone.
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyArrayLike1<'py, f32, AllowTypeChange>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let out = self.advance(&obs)?;
        Ok(PyArray1::from_slice(py, &out.action))
    }

    /// One head's deterministic action on `obs`, without the arbiter or the state.
    fn head_action<'py>(
        &self,
        py: Python<'py>,
        head: &str,
        obs: PyArrayLike1<'py, f32, AllowTypeChange>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let head = Head::from_name(head).ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown head `{head}` (expected approach, grasp, retract or end_to_end)"
            ))
        })?;
        let obs = input(&obs)?;
        let out = self
            .loaded
            .borrow_dependent()
            .head_action(head, &obs, None)
            .map_err(step_error)?;
        Ok(PyArray1::from_slice(py, &out.action))
    }

    /// The hold-position action that keeps the last gripper command (what to send when a
    /// step is refused).
    fn safe_action<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let a: [f32; ACTION_DIM] = self.state.safe_action();
        PyArray1::from_slice(py, &a)
    }

    fn __repr__(&self) -> String {
        format!(
            "Policy(kind='{}', precision='{}', crc={:#010x})",
            self.kind(),
            self.precision(),
            self.crc()
        )
    }
}
