//! Python exceptions of the crates' typed errors. Messages are the errors' `Display`.

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use sim_harness::SimError;
use sim_harness::render::RenderError;

create_exception!(
    subsume,
    BlobError,
    PyValueError,
    "policy-core refused a blob (truncated, corrupted, wrong version, ...); the message \
     names the problem."
);
create_exception!(
    subsume,
    SimulationError,
    PyRuntimeError,
    "The simulator failed (the Fetch model is missing, MuJoCo refused it, or the episode is \
     over and needs a reset)."
);
create_exception!(
    subsume,
    RenderUnavailableError,
    PyRuntimeError,
    "Offscreen rendering (MuJoCo over EGL) cannot be used on this machine."
);

/// A simulator error as a Python exception: bad arguments are `ValueError`s, the rest
/// [`SimulationError`]s.
pub fn sim(e: SimError) -> PyErr {
    sim_with(e, String::new())
}

/// [`sim`] for member `index` of a vector environment, which the message names.
pub fn sim_at(index: usize, e: SimError) -> PyErr {
    sim_with(e, format!("environment {index}: "))
}

fn sim_with(e: SimError, prefix: String) -> PyErr {
    let message = format!("{prefix}{e}");
    match e {
        SimError::UnknownTask(_)
        | SimError::UnknownObject(_)
        | SimError::ActionLength { .. }
        | SimError::NonFiniteAction { .. }
        | SimError::Scenario(_) => PyValueError::new_err(message),
        _ => SimulationError::new_err(message),
    }
}

/// A renderer error as a Python exception.
pub fn render(e: RenderError) -> PyErr {
    match e {
        RenderError::Unavailable(_) => RenderUnavailableError::new_err(e.to_string()),
        RenderError::FrameSize { .. }
        | RenderError::GifTooLarge { .. }
        | RenderError::NoDirectoryName(_)
        | RenderError::NoEpisodes
        | RenderError::MissingOption { .. }
        | RenderError::BadBlob { .. }
        | RenderError::BadBlobBytes(_)
        | RenderError::BehavioursNeedExpert { .. }
        | RenderError::Conditions(_) => PyValueError::new_err(e.to_string()),
        _ => PyRuntimeError::new_err(e.to_string()),
    }
}

/// A blob refused by policy-core.
pub fn blob(e: policy_core::BlobError) -> PyErr {
    BlobError::new_err(e.to_string())
}
