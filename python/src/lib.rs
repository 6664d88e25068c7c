//! `subsume._native`: the Rust side of the Python package `subsume`.
//!
//! A thin layer over the workspace's crates: the environments are sim-harness's
//! [`sim_harness::FetchEnv`] (its seeded reset, its step, its renderer), the runtime is
//! policy-core's [`policy_core::Policy`]. Nothing here decides what a reset, a step or a
//! policy output is; it converts arguments, releases the GIL around simulation, and maps
//! the crates' typed errors to Python exceptions whose messages are the errors' `Display`.
//! The gymnasium conventions (spaces, registration, the vector API) are in the pure-Python
//! package beside this crate.

mod env;
mod errors;
mod policy;
mod seeds;

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<env::Env>()?;
    m.add_class::<env::VectorEnv>()?;
    m.add_class::<env::Renderer>()?;
    m.add_class::<policy::Policy>()?;
    m.add_class::<policy::PolicyStep>()?;
    m.add_function(wrap_pyfunction!(env::compute_reward, m)?)?;
    m.add_function(wrap_pyfunction!(env::policy_input, m)?)?;
    m.add_function(wrap_pyfunction!(env::task_action, m)?)?;
    m.add_function(wrap_pyfunction!(seeds::episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(seeds::train_episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(seeds::eval_episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(seeds::harness_episode_seeds, m)?)?;
    m.add("BlobError", py.get_type::<errors::BlobError>())?;
    m.add("SimulationError", py.get_type::<errors::SimulationError>())?;
    m.add(
        "RenderUnavailableError",
        py.get_type::<errors::RenderUnavailableError>(),
    )?;
    m.add("MAX_EPISODE_STEPS", sim_harness::env::MAX_EPISODE_STEPS)?;
    m.add("DISTANCE_THRESHOLD", sim_harness::env::DISTANCE_THRESHOLD)?;
    m.add("OBS_LEN", sim_harness::layout::OBS_LEN)?;
    m.add("GOAL_LEN", sim_harness::layout::GOAL_LEN)?;
    m.add("POLICY_INPUT_LEN", sim_harness::layout::POLICY_INPUT_LEN)?;
    m.add("POLICY_ACTION_LEN", sim_harness::layout::POLICY_ACTION_LEN)?;
    m.add("RENDER_MAX_WIDTH", sim_harness::render::view::MAX_WIDTH)?;
    m.add("RENDER_MAX_HEIGHT", sim_harness::render::view::MAX_HEIGHT)?;
    Ok(())
}
