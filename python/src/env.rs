//! sim-harness's Fetch environment, one at a time ([`Env`]) or N stepped together with the
//! GIL released ([`VectorEnv`]), its offscreen renderer ([`Renderer`]), and the batched
//! reward that hindsight relabelling needs ([`compute_reward`]).

use numpy::PyUntypedArrayMethods;
use numpy::ndarray::{Array1, Array2, ArrayView1};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayLike1, PyArrayLike2,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use sim_harness::env::{DISTANCE_THRESHOLD, InitialConditions};
use sim_harness::layout::{GOAL_LEN, OBS_LEN, POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use sim_harness::render::View;
use sim_harness::{FetchEnv, Object, Observation, RewardKind, Scene, SimError, Task};

use crate::errors;

/// The three arrays of a gymnasium goal-conditioned observation, as numpy `float64`.
type ObsArrays<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
);

fn parse_task(task: &str) -> PyResult<Task> {
    task.parse().map_err(errors::sim)
}

fn parse_object(object: &str) -> PyResult<Object> {
    object.parse().map_err(errors::sim)
}

fn reward_kind(reward_type: &str) -> PyResult<RewardKind> {
    match reward_type {
        "sparse" => Ok(RewardKind::Sparse),
        "dense" => Ok(RewardKind::Dense),
        other => Err(PyValueError::new_err(format!(
            "unknown reward_type `{other}` (expected `sparse` or `dense`)"
        ))),
    }
}

fn reward_name(kind: RewardKind) -> &'static str {
    match kind {
        RewardKind::Sparse => "sparse",
        RewardKind::Dense => "dense",
    }
}

fn obs_arrays<'py>(py: Python<'py>, o: &Observation) -> ObsArrays<'py> {
    (
        PyArray1::from_slice(py, &o.observation),
        PyArray1::from_slice(py, &o.achieved_goal),
        PyArray1::from_slice(py, &o.desired_goal),
    )
}

fn vector_of<const N: usize>(v: ArrayView1<'_, f64>, what: &str) -> PyResult<[f64; N]> {
    let values: Vec<f64> = v.iter().copied().collect();
    values.as_slice().try_into().map_err(|_| {
        PyValueError::new_err(format!("{what} has {} values, expected {N}", values.len()))
    })
}

/// One sim-harness `FetchEnv` and the scene it runs on.
#[pyclass(module = "subsume._native")]
pub struct Env {
    scene: Scene,
    env: FetchEnv,
    reward: RewardKind,
}

#[pymethods]
impl Env {
    /// `task`: `rotated` or `gym-v4`; `object`: `cube` or `bar`; `reward_type`: `sparse`
    /// (−(d > 0.05)) or `dense` (−d).
    #[new]
    #[pyo3(signature = (task = "rotated", object = "cube", reward_type = "sparse"))]
    fn new(py: Python<'_>, task: &str, object: &str, reward_type: &str) -> PyResult<Self> {
        let (task, object, reward) = (
            parse_task(task)?,
            parse_object(object)?,
            reward_kind(reward_type)?,
        );
        let (scene, env) = py
            .detach(|| {
                let scene = Scene::load(object)?;
                let env = FetchEnv::new(&scene, task, reward)?;
                Ok::<_, SimError>((scene, env))
            })
            .map_err(errors::sim)?;
        Ok(Env { scene, env, reward })
    }

    #[getter]
    fn task(&self) -> &'static str {
        self.env.task().name()
    }

    #[getter]
    fn object(&self) -> &'static str {
        self.env.object().name()
    }

    #[getter]
    fn reward_type(&self) -> &'static str {
        reward_name(self.reward)
    }

    /// Width of the action this task takes (4 for `gym-v4`, 5 for `rotated`).
    #[getter]
    fn action_len(&self) -> usize {
        self.env.task().action_len()
    }

    /// Control steps taken in the current episode.
    #[getter]
    fn steps(&self) -> usize {
        self.env.steps()
    }

    /// The episode's goal.
    #[getter]
    fn goal(&self) -> [f64; 3] {
        self.env.goal()
    }

    /// `FetchEnv::reset_seeded(seed)` (the same seed gives the same episode as in Rust), or
    /// with no seed `FetchEnv::reset`, which continues the generator's stream.
    /// Returns `(observation, achieved_goal, desired_goal)`.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> ObsArrays<'py> {
        let env = &mut self.env;
        let o = py.detach(|| match seed {
            Some(seed) => env.reset_seeded(seed),
            None => env.reset(),
        });
        obs_arrays(py, &o)
    }

    /// `FetchEnv::reset_to`: a scenario's initial conditions (`object_yaw` only for
    /// `rotated`).
    #[pyo3(signature = (object_xy, goal, object_yaw = 0.0))]
    fn reset_to<'py>(
        &mut self,
        py: Python<'py>,
        object_xy: [f64; 2],
        goal: [f64; 3],
        object_yaw: f64,
    ) -> PyResult<ObsArrays<'py>> {
        let conditions = InitialConditions {
            object_xy,
            object_yaw,
            goal,
        };
        let env = &mut self.env;
        let o = py
            .detach(|| env.reset_to(&conditions))
            .map_err(errors::sim)?;
        Ok(obs_arrays(py, &o))
    }

    /// One control step. Returns `(observation, achieved_goal, desired_goal, reward,
    /// is_success, truncated, sim_fault)`; `sim_fault` describes a simulator fault that
    /// ended the episode, or is `None`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyArrayLike1<'py, f64, AllowTypeChange>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        f64,
        bool,
        bool,
        Option<String>,
    )> {
        let action: Vec<f64> = action.as_array().iter().copied().collect();
        let env = &mut self.env;
        let step = py.detach(|| env.step(&action)).map_err(errors::sim)?;
        let (o, a, d) = obs_arrays(py, &step.observation);
        let fault = step.fault.as_ref().map(|f| format!("{f:?}"));
        Ok((o, a, d, step.reward, step.is_success, step.truncated, fault))
    }

    /// The observation of the current state (gymnasium's `_get_obs`), without stepping.
    fn observe<'py>(&self, py: Python<'py>) -> ObsArrays<'py> {
        obs_arrays(py, &self.env.observe())
    }
}

/// What one environment of a [`VectorEnv`] did in one vector step.
struct Outcome {
    observation: Observation,
    reward: f64,
    is_success: bool,
    truncated: bool,
    fault: bool,
}

/// Steps `env` with `action`, or resets it (no seed: its own stream continues) when
/// `reset` is set: gymnasium's next-step autoreset, where the step after the last one of
/// an episode resets instead (reward 0, neither terminated nor truncated).
fn advance(env: &mut FetchEnv, action: &[f64], reset: bool) -> Result<Outcome, SimError> {
    if reset {
        return Ok(Outcome {
            observation: env.reset(),
            reward: 0.0,
            is_success: false,
            truncated: false,
            fault: false,
        });
    }
    let step = env.step(action)?;
    Ok(Outcome {
        observation: step.observation,
        reward: step.reward,
        is_success: step.is_success,
        truncated: step.truncated,
        fault: step.fault.is_some(),
    })
}

/// N sim-harness environments stepped in Rust, the GIL released, on `threads` threads.
#[pyclass(module = "subsume._native")]
pub struct VectorEnv {
    envs: Vec<FetchEnv>,
    task: Task,
    reward: RewardKind,
    threads: usize,
}

/// A batch of observations: `(n, 25)`, `(n, 3)`, `(n, 3)`.
type BatchArrays<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
);

/// Stacks observations into [`BatchArrays`].
fn stack<'py>(py: Python<'py>, obs: &[&Observation]) -> PyResult<BatchArrays<'py>> {
    let n = obs.len();
    let flat = |f: &dyn Fn(&Observation) -> &[f64]| {
        obs.iter()
            .flat_map(|o| f(o).iter().copied())
            .collect::<Vec<f64>>()
    };
    let shape = |cols: usize, v: Vec<f64>| {
        Array2::from_shape_vec((n, cols), v)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    };
    Ok((
        shape(OBS_LEN, flat(&|o| &o.observation))?,
        shape(GOAL_LEN, flat(&|o| &o.achieved_goal))?,
        shape(GOAL_LEN, flat(&|o| &o.desired_goal))?,
    ))
}

#[pymethods]
impl VectorEnv {
    #[new]
    #[pyo3(signature = (num_envs, task = "rotated", object = "cube", reward_type = "sparse", threads = 1))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        task: &str,
        object: &str,
        reward_type: &str,
        threads: usize,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        if threads == 0 {
            return Err(PyValueError::new_err("threads must be at least 1"));
        }
        let (task, object, reward) = (
            parse_task(task)?,
            parse_object(object)?,
            reward_kind(reward_type)?,
        );
        let envs = py
            .detach(|| {
                let scene = Scene::load(object)?;
                (0..num_envs)
                    .map(|_| FetchEnv::new(&scene, task, reward))
                    .collect::<Result<Vec<_>, SimError>>()
            })
            .map_err(errors::sim)?;
        Ok(VectorEnv {
            envs,
            task,
            reward,
            threads: threads.min(num_envs),
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    #[getter]
    fn task(&self) -> &'static str {
        self.task.name()
    }

    #[getter]
    fn object(&self) -> &'static str {
        self.envs.first().map_or("cube", |e| e.object().name())
    }

    #[getter]
    fn reward_type(&self) -> &'static str {
        reward_name(self.reward)
    }

    #[getter]
    fn action_len(&self) -> usize {
        self.task.action_len()
    }

    /// Resets every environment: environment `i` with `seeds[i]` (`FetchEnv::reset_seeded`)
    /// or, where that is `None` or no seeds are given, by continuing its own stream.
    #[pyo3(signature = (seeds = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Option<Vec<Option<u64>>>,
    ) -> PyResult<BatchArrays<'py>> {
        let n = self.envs.len();
        let seeds = seeds.unwrap_or_else(|| vec![None; n]);
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!(
                "{} seeds for {n} environments",
                seeds.len()
            )));
        }
        let envs = &mut self.envs;
        let obs: Vec<Observation> = py.detach(|| {
            envs.iter_mut()
                .zip(&seeds)
                .map(|(env, seed)| match seed {
                    Some(s) => env.reset_seeded(*s),
                    None => env.reset(),
                })
                .collect()
        });
        stack(py, &obs.iter().collect::<Vec<_>>())
    }

    /// Steps every environment with its row of `actions` (`(n, action_len)`), or resets it
    /// where `autoreset[i]` is true (gymnasium's next-step autoreset). Returns
    /// `(observation, achieved_goal, desired_goal, reward, is_success, truncated, sim_fault)`
    /// as arrays with one row per environment.
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (actions, autoreset = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyArrayLike2<'py, f64, AllowTypeChange>,
        autoreset: Option<Vec<bool>>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let n = self.envs.len();
        let width = self.task.action_len();
        let shape = actions.shape();
        if shape != [n, width] {
            return Err(PyValueError::new_err(format!(
                "actions have shape {shape:?}, expected ({n}, {width})"
            )));
        }
        let flat: Vec<f64> = actions.as_array().iter().copied().collect();
        let resets = autoreset.unwrap_or_else(|| vec![false; n]);
        if resets.len() != n {
            return Err(PyValueError::new_err(format!(
                "autoreset has {} entries for {n} environments",
                resets.len()
            )));
        }
        let per_thread = n.div_ceil(self.threads);
        let envs = &mut self.envs;
        let outcomes: Result<Vec<Outcome>, (usize, SimError)> = py.detach(|| {
            // Member `first + k` of the vector is `envs[k]`; an error names its member.
            let run = |first: usize, envs: &mut [FetchEnv], actions: &[f64], resets: &[bool]| {
                envs.iter_mut()
                    .zip(actions.chunks(width))
                    .zip(resets)
                    .enumerate()
                    .map(|(k, ((env, a), &r))| advance(env, a, r).map_err(|e| (first + k, e)))
                    .collect::<Result<Vec<_>, (usize, SimError)>>()
            };
            if per_thread >= n {
                return run(0, envs, &flat, &resets);
            }
            std::thread::scope(|s| {
                let handles: Vec<_> = envs
                    .chunks_mut(per_thread)
                    .zip(flat.chunks(per_thread * width))
                    .zip(resets.chunks(per_thread))
                    .enumerate()
                    .map(|(c, ((e, a), r))| s.spawn(move || run(c * per_thread, e, a, r)))
                    .collect();
                let mut all = Vec::with_capacity(n);
                for (c, h) in handles.into_iter().enumerate() {
                    let joined = h
                        .join()
                        .map_err(|_| (c * per_thread, SimError::WorkerPanicked));
                    all.extend(joined??);
                }
                Ok(all)
            })
        });
        let outcomes = outcomes.map_err(|(i, e)| errors::sim_at(i, e))?;
        let (o, a, d) = stack(
            py,
            &outcomes.iter().map(|x| &x.observation).collect::<Vec<_>>(),
        )?;
        let column =
            |f: fn(&Outcome) -> bool| Array1::from_iter(outcomes.iter().map(f)).into_pyarray(py);
        Ok((
            o,
            a,
            d,
            Array1::from_iter(outcomes.iter().map(|x| x.reward)).into_pyarray(py),
            column(|x| x.is_success),
            column(|x| x.truncated),
            column(|x| x.fault),
        ))
    }
}

/// sim-harness's offscreen renderer (MuJoCo over EGL), opened for one environment's scene
/// after its probe in a child process has shown that rendering works here.
#[pyclass(module = "subsume._native", unsendable)]
pub struct Renderer {
    view: View,
}

#[pymethods]
impl Renderer {
    /// # Errors
    /// `RenderUnavailableError` when EGL or the software renderer is missing, `ValueError`
    /// for a size beyond the model's offscreen buffer (640 × 480).
    #[new]
    #[pyo3(signature = (env, width = 480, height = 480))]
    fn new(env: PyRef<'_, Env>, width: usize, height: usize) -> PyResult<Self> {
        let view = View::new(&env.scene, width, height).map_err(errors::render)?;
        Ok(Renderer { view })
    }

    /// The RGB frame of `env`'s current state (goal drawn as a translucent sphere), as a
    /// `(height, width, 3)` `uint8` array.
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        mut env: PyRefMut<'_, Env>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let (w, h) = (self.view.width, self.view.height);
        let rgb = self.view.frame(&mut env.env).map_err(errors::render)?;
        numpy::ndarray::Array3::from_shape_vec((h, w, 3), rgb.to_vec())
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }
}

/// The environment's reward for each row of `achieved` and `desired` (`(n, 3)` each):
/// sparse −(d > 0.05), or dense −d, with d the Euclidean block-to-goal distance.
#[pyfunction]
#[pyo3(signature = (achieved, desired, reward_type = "sparse"))]
pub fn compute_reward<'py>(
    py: Python<'py>,
    achieved: PyArrayLike2<'py, f64, AllowTypeChange>,
    desired: PyArrayLike2<'py, f64, AllowTypeChange>,
    reward_type: &str,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let kind = reward_kind(reward_type)?;
    let (a, d) = (achieved.as_array(), desired.as_array());
    if a.shape() != d.shape() || a.ncols() != GOAL_LEN {
        return Err(PyValueError::new_err(format!(
            "achieved and desired goals must both have shape (n, {GOAL_LEN}); got {:?} and {:?}",
            a.shape(),
            d.shape()
        )));
    }
    let rewards = a.rows().into_iter().zip(d.rows()).map(|(x, y)| {
        // The distance as sim-harness's `geometry::distance` computes it.
        let dist = x
            .iter()
            .zip(y.iter())
            .map(|(p, q)| (p - q).powi(2))
            .sum::<f64>()
            .sqrt();
        match kind {
            RewardKind::Sparse => -f64::from(u8::from(dist > DISTANCE_THRESHOLD)),
            RewardKind::Dense => -dist,
        }
    });
    Ok(Array1::from_iter(rewards).into_pyarray(py))
}

/// The 28-float policy input (observation ++ desired goal, as `float32`), built by
/// sim-harness's `layout::policy_input`.
#[pyfunction]
pub fn policy_input<'py>(
    py: Python<'py>,
    observation: PyArrayLike1<'py, f64, AllowTypeChange>,
    desired_goal: PyArrayLike1<'py, f64, AllowTypeChange>,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let o: [f64; OBS_LEN] = vector_of(observation.as_array(), "observation")?;
    let g: [f64; GOAL_LEN] = vector_of(desired_goal.as_array(), "desired_goal")?;
    let input: [f32; POLICY_INPUT_LEN] = sim_harness::layout::policy_input(&o, &g);
    Ok(PyArray1::from_slice(py, &input))
}

/// The policy's five-component action (dx, dy, dz, dyaw, gripper) as `task` takes it
/// (`Task::from_policy_action`: `gym-v4` drops the yaw rate).
#[pyfunction]
pub fn task_action<'py>(
    py: Python<'py>,
    task: &str,
    action: PyArrayLike1<'py, f64, AllowTypeChange>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let task = parse_task(task)?;
    let a: [f64; POLICY_ACTION_LEN] = vector_of(action.as_array(), "policy action")?;
    Ok(PyArray1::from_vec(py, task.from_policy_action(&a)))
}
