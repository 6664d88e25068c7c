//! The Rust reference for the Python package's tests: it runs sim-harness's `FetchEnv` and
//! policy-core's `Policy` directly (no Python, no binding code) and prints what they did,
//! so that `python/tests/` can hold the binding to the crates bit for bit.
//!
//! Reads one JSON request on stdin, writes one JSON document on stdout. Every float, in
//! and out, is its IEEE-754 bit pattern (`f64::to_bits` / `f32::to_bits`), so nothing is
//! lost to decimal printing or parsing (serde_json's default float parser is not exact to
//! the last bit). Requests:
//!
//! - `{"mode":"episode","task":T,"object":O,"seed":S,"actions":[[f64 bit patterns],..]}`:
//!   `FetchEnv::reset_seeded(S)`, then one `step` per action (stopping at the end of the
//!   episode); `steps[0]` is the reset.
//! - `{"mode":"policy","blob":PATH,"inputs":[[28 f32 bit patterns],..],"resets":[k,..]}`:
//!   `Policy::from_blob` and `Policy::step` on each input, the state reset before the
//!   inputs whose index is listed; a refused step is reported with its error.
//! - `{"mode":"closed_loop","task":T,"object":O,"seed":S,"blob":PATH}`: one episode of
//!   the blob driving the environment in sim-harness's own episode loop
//!   (`rollout::drive_episode`, as evaluations run it) through its `PolicyController`
//!   (arbiter sequencing): each step's policy input, action, behaviour and observation,
//!   and the episode's result.
//!
//! Run: `cargo run -p subsume-py --example reference < request.json`.

use std::io::Read;
use std::process::ExitCode;

use policy_core::{OBS_DIM, Policy, PolicyState};
use serde_json::{Value, json};
use sim_harness::layout::POLICY_INPUT_LEN;
use sim_harness::rollout::{Agent, PolicyController, Sequencing, drive_episode};
use sim_harness::{FetchEnv, Observation, RewardKind, SimError, Step, Task};

fn bits64(v: &[f64]) -> Value {
    json!(v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>())
}

fn bits32(v: &[f32]) -> Value {
    json!(v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>())
}

fn obs_json(o: &Observation) -> Value {
    json!({
        "observation": bits64(&o.observation),
        "achieved_goal": bits64(&o.achieved_goal),
        "desired_goal": bits64(&o.desired_goal),
    })
}

fn field<'a>(req: &'a Value, key: &str) -> Result<&'a Value, String> {
    req.get(key)
        .ok_or_else(|| format!("request has no `{key}`"))
}

fn text<'a>(req: &'a Value, key: &str) -> Result<&'a str, String> {
    field(req, key)?
        .as_str()
        .ok_or_else(|| format!("`{key}` is not a string"))
}

fn env_of(req: &Value) -> Result<FetchEnv, String> {
    let task: Task = text(req, "task")?.parse().map_err(|e| format!("{e}"))?;
    let object = text(req, "object")?.parse().map_err(|e| format!("{e}"))?;
    FetchEnv::load(task, object, RewardKind::Sparse).map_err(|e| e.to_string())
}

fn seed_of(req: &Value) -> Result<u64, String> {
    field(req, "seed")?
        .as_u64()
        .ok_or_else(|| "`seed` is not a u64".to_string())
}

fn episode(req: &Value) -> Result<Value, String> {
    let mut env = env_of(req)?;
    let actions: Vec<Vec<u64>> =
        serde_json::from_value(field(req, "actions")?.clone()).map_err(|e| e.to_string())?;
    let actions: Vec<Vec<f64>> = actions
        .iter()
        .map(|a| a.iter().map(|b| f64::from_bits(*b)).collect())
        .collect();
    let mut steps = vec![obs_json(&env.reset_seeded(seed_of(req)?))];
    for action in &actions {
        let step = env.step(action).map_err(|e| e.to_string())?;
        let mut line = obs_json(&step.observation);
        line["reward"] = json!(step.reward.to_bits());
        line["is_success"] = json!(step.is_success);
        line["truncated"] = json!(step.truncated);
        steps.push(line);
        if step.truncated {
            break;
        }
    }
    Ok(json!({ "steps": steps }))
}

fn read_blob(req: &Value) -> Result<Vec<u8>, String> {
    let path = text(req, "blob")?;
    std::fs::read(path).map_err(|e| format!("{path}: {e}"))
}

fn policy(req: &Value) -> Result<Value, String> {
    let bytes = read_blob(req)?;
    let policy = Policy::from_blob(&bytes).map_err(|e| e.to_string())?;
    let inputs: Vec<Vec<u32>> =
        serde_json::from_value(field(req, "inputs")?.clone()).map_err(|e| e.to_string())?;
    let resets: Vec<usize> = match req.get("resets") {
        Some(v) => serde_json::from_value(v.clone()).map_err(|e| e.to_string())?,
        None => Vec::new(),
    };
    let mut state = PolicyState::new();
    let mut outputs = Vec::new();
    for (i, bits) in inputs.iter().enumerate() {
        if resets.contains(&i) {
            state.reset();
        }
        let obs: [f32; OBS_DIM] = bits
            .iter()
            .map(|b| f32::from_bits(*b))
            .collect::<Vec<_>>()
            .try_into()
            .map_err(|_| format!("input {i} does not have {OBS_DIM} values"))?;
        outputs.push(match policy.step(&mut state, &obs) {
            Ok(out) => json!({
                "action": bits32(&out.action),
                "behaviour": out.behaviour.map(|b| b.name()),
                "probabilities": bits32(&out.probabilities),
                "value": out.value.map(f32::to_bits),
            }),
            Err(e) => json!({ "error": e.to_string() }),
        });
    }
    Ok(json!({
        "kind": policy.kind().name(),
        "precision": policy.precision().name(),
        "outputs": outputs,
    }))
}

/// A [`PolicyController`] as an [`Agent`] of sim-harness's episode loop that records what
/// it was given, what it chose and every step.
struct Recording<'a> {
    controller: PolicyController<'a>,
    steps: Vec<Value>,
}

impl Agent for Recording<'_> {
    type Error = SimError;

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> Result<[f32; 5], SimError> {
        let out = self.controller.step(input);
        self.steps.push(json!({
            "input": bits32(input),
            "policy_action": bits32(&out.action),
            "behaviour": out.behaviour.map(|b| b.name()),
        }));
        Ok(out.action)
    }

    fn observe(&mut self, _input: &[f32; POLICY_INPUT_LEN], step: &Step) -> Result<(), SimError> {
        if let Some(line) = self.steps.last_mut() {
            line["observation"] = obs_json(&step.observation);
            line["reward"] = json!(step.reward.to_bits());
            line["is_success"] = json!(step.is_success);
        }
        Ok(())
    }
}

/// One episode of `drive_episode`, the loop evaluations run, with the blob's arbiter.
fn closed_loop(req: &Value) -> Result<Value, String> {
    let mut env = env_of(req)?;
    let bytes = read_blob(req)?;
    let policy = Policy::from_blob(&bytes).map_err(|e| e.to_string())?;
    let mut agent = Recording {
        controller: PolicyController::new(policy, Sequencing::Arbiter),
        steps: Vec::new(),
    };
    let result = drive_episode(&mut env, &mut agent, seed_of(req)?).map_err(|e| e.to_string())?;
    Ok(json!({
        "steps": agent.steps,
        "refused_steps": agent.controller.refused_steps,
        "success": result.success,
        "first_success_step": result.first_success_step,
        "episode_steps": result.steps,
    }))
}

fn main() -> ExitCode {
    let mut request = String::new();
    let result = std::io::stdin()
        .read_to_string(&mut request)
        .map_err(|e| format!("reading stdin: {e}"))
        .and_then(|_| serde_json::from_str::<Value>(&request).map_err(|e| e.to_string()))
        .and_then(|req| match text(&req, "mode")? {
            "episode" => episode(&req),
            "policy" => policy(&req),
            "closed_loop" => closed_loop(&req),
            other => Err(format!("unknown mode `{other}`")),
        });
    match result {
        Ok(v) => {
            println!("{v}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("reference: {e}");
            ExitCode::FAILURE
        }
    }
}
