//! One typed configuration of a training run, [`RunConfig`], resolved in layers that each
//! override the one before: the defaults (of the run's reward), a TOML file (`--config
//! FILE`: a recipe under `recipes/`, or a run's own `config.toml`), then what the command
//! line gives (`--seed`, `--set KEY=VALUE`, …). Every key a layer sets must name a field
//! of the configuration, with a value of its type and range; the error names the key and
//! where it came from. Every run directory writes the resolved `config.toml`, from which
//! `trainer all --config <run>/config.toml` reproduces the run (threads aside, which
//! change speed only).

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};
use sim_harness::conditions::Profile;

use crate::a3c::{A3cConfig, Reward};
use crate::bc::BcConfig;
use crate::run::RunConfig;

pub use crate::error::ConfigError;

/// Keys the command decides, never a configuration: how many threads run (speed only),
/// which stages run, where the behaviours come from, and the choreographer's copy of the
/// run's reward.
const COMMAND_OWNED: [(&str, &str); 4] = [
    ("threads", "--threads"),
    (
        "choreographer",
        "`trainer all`, `behaviours` or `choreographer`",
    ),
    ("behaviours_from", "`trainer choreographer --from`"),
    ("a3c.reward", "the top-level `reward`"),
];

/// One layer of settings and where it came from (a file's path, or the command line).
#[derive(Clone, Debug)]
pub struct Layer {
    pub origin: String,
    table: Map<String, Value>,
}

impl Layer {
    /// The settings of a TOML file.
    ///
    /// # Errors
    /// [`ConfigError::Read`] or [`ConfigError::Syntax`].
    pub fn from_file(path: &Path) -> Result<Layer, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.into(),
            source,
        })?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
            path: path.into(),
            problem: e.message().to_owned(),
        })?;
        Ok(Layer {
            origin: path.display().to_string(),
            table: json_table(table),
        })
    }

    /// An empty layer from `origin`.
    pub fn new(origin: &str) -> Layer {
        Layer {
            origin: origin.into(),
            table: Map::new(),
        }
    }

    /// Sets dotted `key` (`a3c.gamma`) to `value`, creating its sections.
    pub fn set(&mut self, key: &str, value: impl Into<Value>) {
        let mut parts: Vec<&str> = key.split('.').collect();
        let last = parts.pop().unwrap_or(key);
        let mut table = &mut self.table;
        for part in parts {
            let entry = table
                .entry(part)
                .or_insert_with(|| Value::Object(Map::new()));
            if !entry.is_object() {
                *entry = Value::Object(Map::new());
            }
            let Value::Object(inner) = entry else {
                unreachable!("made an object just above")
            };
            table = inner;
        }
        table.insert(last.into(), value.into());
    }

    /// Applies `--set KEY=VALUE`: the value is read as TOML (`0.9`, `true`, `"text"`),
    /// and a bare word that is not TOML as a string (`--set a3c.stop_rule=lower-bound`).
    ///
    /// # Errors
    /// [`ConfigError::SetSyntax`] without `=` or with an empty key.
    pub fn set_assignment(&mut self, assignment: &str) -> Result<(), ConfigError> {
        let Some((key, value)) = assignment.split_once('=') else {
            return Err(ConfigError::SetSyntax(assignment.into()));
        };
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(ConfigError::SetSyntax(assignment.into()));
        }
        let value = value.trim();
        let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"));
        let json = match parsed {
            Some(v) => serde_json::to_value(v).unwrap_or(Value::Null),
            None => Value::String(value.into()),
        };
        self.set(key, json);
        Ok(())
    }

    /// The reward this layer sets, if it sets one.
    fn reward(&self) -> Result<Option<Reward>, ConfigError> {
        self.table
            .get("reward")
            .map(|v| {
                serde_json::from_value(v.clone()).map_err(|e| ConfigError::Invalid {
                    key: "reward".into(),
                    origin: self.origin.clone(),
                    problem: e.to_string(),
                })
            })
            .transpose()
    }
}

/// A TOML table as JSON (the configuration's schema is checked against its JSON form,
/// where an unset optional field is still a key, `null`).
fn json_table(table: toml::Table) -> Map<String, Value> {
    match serde_json::to_value(table) {
        Ok(Value::Object(map)) => map,
        _ => Map::new(),
    }
}

/// The defaults of a run with `reward`, before any file or flag: what `trainer all`
/// with no option trains.
pub fn defaults(reward: Reward) -> RunConfig {
    RunConfig {
        task: sim_harness::Task::Rotated,
        object: sim_harness::Object::Cube,
        strategy: crate::bc::Strategy::SeparateFreeze,
        reward,
        seed: 1,
        threads: 1,
        bc: BcConfig::default(),
        a3c: A3cConfig::for_reward(reward),
        train_profile: Profile::ideal(),
        train_perturbation: sim_harness::conditions::Perturbation::None,
        ideal_share: 0.0,
        eval_every: 100,
        periodic_eval_episodes: 300,
        evidence_offset: 10_000,
        final_eval_episodes: 1000,
        choreographer: true,
        behaviours_from: None,
        checkpoint_every: 100,
        out: PathBuf::new(),
        resume: false,
        halt_after: None,
    }
}

/// The configuration `layers` resolve to over the defaults of the reward the last of
/// them sets (dense when none does); `threads`, the stages and the output directory are
/// left for the command to fill in.
///
/// # Errors
/// A [`ConfigError`] naming the first key that does not exist, is the command's, has the
/// wrong type or is out of range.
pub fn resolve(layers: &[Layer]) -> Result<RunConfig, ConfigError> {
    let mut reward = Reward::Dense;
    for layer in layers {
        if let Some(r) = layer.reward()? {
            reward = r;
        }
    }
    let base = defaults(reward);
    let mut merged = to_json(&base)?;
    for layer in layers {
        let table = with_named_profile(layer)?;
        check_keys(&table, &merged, "", &layer.origin)?;
        merge(&mut merged, &table);
    }
    let mut config: RunConfig = match serde_json::from_value(Value::Object(merged.clone())) {
        Ok(config) => config,
        Err(e) => return Err(blame(layers, &base, e)),
    };
    config.a3c.reward = config.reward;
    config.validate()?;
    Ok(config)
}

/// The layer's table with a `train_profile` given by name (`"realistic+estimator"`)
/// replaced by the profile it names.
fn with_named_profile(layer: &Layer) -> Result<Map<String, Value>, ConfigError> {
    let mut table = layer.table.clone();
    if let Some(Value::String(name)) = table.get("train_profile") {
        let profile = Profile::named(name).map_err(|e| ConfigError::Invalid {
            key: "train_profile".into(),
            origin: layer.origin.clone(),
            problem: e.to_string(),
        })?;
        let value = serde_json::to_value(profile).map_err(|e| ConfigError::Invalid {
            key: "train_profile".into(),
            origin: layer.origin.clone(),
            problem: e.to_string(),
        })?;
        table.insert("train_profile".into(), value);
    }
    Ok(table)
}

fn to_json(config: &RunConfig) -> Result<Map<String, Value>, ConfigError> {
    match serde_json::to_value(config) {
        Ok(Value::Object(map)) => Ok(map),
        other => Err(ConfigError::Invalid {
            key: String::new(),
            origin: "the defaults".into(),
            problem: format!("do not serialise to a table: {other:?}"),
        }),
    }
}

/// Every key of `table` (under `prefix`) must exist in `known` and not be the command's;
/// a section must stay a section.
fn check_keys(
    table: &Map<String, Value>,
    known: &Map<String, Value>,
    prefix: &str,
    origin: &str,
) -> Result<(), ConfigError> {
    for (key, value) in table {
        let path = match prefix {
            "" => key.clone(),
            _ => format!("{prefix}.{key}"),
        };
        if let Some((_, how)) = COMMAND_OWNED.iter().find(|(k, _)| *k == path) {
            return Err(ConfigError::CommandOwned {
                key: path,
                origin: origin.into(),
                how,
            });
        }
        let Some(expected) = known.get(key) else {
            return Err(ConfigError::UnknownKey {
                key: path,
                origin: origin.into(),
            });
        };
        match (expected, value) {
            (Value::Object(inner_known), Value::Object(inner)) => {
                check_keys(inner, inner_known, &path, origin)?;
            }
            (Value::Object(_), _) => {
                return Err(ConfigError::Invalid {
                    key: path,
                    origin: origin.into(),
                    problem: "is a section ([…]), not a value".into(),
                });
            }
            _ => {}
        }
    }
    Ok(())
}

/// `layer` over `base`: sections merge key by key, values replace.
fn merge(base: &mut Map<String, Value>, layer: &Map<String, Value>) {
    for (key, value) in layer {
        match (base.get_mut(key), value) {
            (Some(Value::Object(inner)), Value::Object(over)) => merge(inner, over),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

/// The key whose value made the merged configuration fail to read: each layer key is
/// applied alone to the defaults until one fails, so the message can name it.
fn blame(layers: &[Layer], base: &RunConfig, error: serde_json::Error) -> ConfigError {
    let Ok(defaults) = to_json(base) else {
        return invalid_whole(error);
    };
    for layer in layers {
        let Ok(table) = with_named_profile(layer) else {
            continue;
        };
        for (path, value) in leaves(&table, "") {
            let mut alone = Layer::new(&layer.origin);
            alone.set(&path, value);
            let mut merged = defaults.clone();
            merge(&mut merged, &alone.table);
            if let Err(e) = serde_json::from_value::<RunConfig>(Value::Object(merged)) {
                return ConfigError::Invalid {
                    key: path,
                    origin: layer.origin.clone(),
                    problem: e.to_string(),
                };
            }
        }
    }
    invalid_whole(error)
}

fn invalid_whole(error: serde_json::Error) -> ConfigError {
    ConfigError::Invalid {
        key: "(configuration)".into(),
        origin: "the merged layers".into(),
        problem: error.to_string(),
    }
}

/// Every value of `table` with its dotted key.
fn leaves(table: &Map<String, Value>, prefix: &str) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    for (key, value) in table {
        let path = match prefix {
            "" => key.clone(),
            _ => format!("{prefix}.{key}"),
        };
        match value {
            Value::Object(inner) => out.extend(leaves(inner, &path)),
            _ => out.push((path, value.clone())),
        }
    }
    out
}

impl RunConfig {
    /// Refuses values a run cannot use, naming the key.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] for the first value out of its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        const SHARE: &str = "a number from 0 to 1";
        const WEIGHT: &str = "a finite number of at least 0";
        let shares = [
            ("ideal_share", self.ideal_share),
            ("a3c.gamma", self.a3c.gamma),
            ("a3c.gae_lambda", self.a3c.gae_lambda),
            ("a3c.final_lr_fraction", self.a3c.final_lr_fraction),
            ("a3c.persistence", self.a3c.persistence),
            ("a3c.knock_share", self.a3c.knock_share),
            ("a3c.knock_threshold", self.a3c.knock_threshold),
            ("a3c.threshold", self.a3c.threshold),
            ("a3c.stop_confidence", self.a3c.stop_confidence),
            ("bc.threshold", self.bc.threshold),
            ("bc.heads_threshold", self.bc.heads_threshold),
            ("bc.heads_confidence", self.bc.heads_confidence),
        ];
        for (key, value) in shares {
            if !(0.0..=1.0).contains(&value) {
                return Err(ConfigError::OutOfRange {
                    key,
                    value,
                    expected: SHARE,
                });
            }
        }
        let weights = [
            ("a3c.entropy_coef", self.a3c.entropy_coef),
            ("a3c.self_imitation", self.a3c.self_imitation),
            ("a3c.expert_guidance", self.a3c.expert_guidance),
            ("a3c.wrong_choice_penalty", self.a3c.wrong_choice_penalty),
            ("a3c.value_coef", self.a3c.value_coef),
            ("a3c.learning_rate", self.a3c.learning_rate),
            ("bc.learning_rate", self.bc.learning_rate),
        ];
        for (key, value) in weights {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError::OutOfRange {
                    key,
                    value,
                    expected: WEIGHT,
                });
            }
        }
        let counts = [
            ("a3c.envs", self.a3c.envs),
            ("a3c.segment", self.a3c.segment),
            ("bc.batch_size", self.bc.batch_size),
            ("bc.window", self.bc.window),
            ("final_eval_episodes", self.final_eval_episodes),
        ];
        for (key, value) in counts {
            if value == 0 {
                return Err(ConfigError::OutOfRange {
                    key,
                    value: 0.0,
                    expected: "at least 1",
                });
            }
        }
        Ok(())
    }

    /// The resolved configuration as the TOML a run directory keeps (`config.toml`):
    /// every key but the command's, so `trainer all --config` on it reproduces the run.
    ///
    /// # Errors
    /// A value TOML cannot hold.
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        let mut table = to_json(self)?;
        drop_nulls(&mut table);
        for (key, _) in COMMAND_OWNED {
            match key.split_once('.') {
                Some((section, inner)) => {
                    if let Some(Value::Object(s)) = table.get_mut(section) {
                        s.remove(inner);
                    }
                }
                None => {
                    table.remove(key);
                }
            }
        }
        let body = toml::to_string(&Value::Object(table)).map_err(|e| ConfigError::Invalid {
            key: "(configuration)".into(),
            origin: "the resolved run".into(),
            problem: e.to_string(),
        })?;
        Ok(format!(
            "# The resolved configuration of this run: `trainer all --config <this file>`\n\
             # trains it again (docs/configuration.md lists every key).\n\n{body}"
        ))
    }
}

/// Removes unset optional values (`null`), which TOML cannot write: unset is the default.
fn drop_nulls(table: &mut Map<String, Value>) {
    table.retain(|_, v| !v.is_null());
    for value in table.values_mut() {
        if let Value::Object(inner) = value {
            drop_nulls(inner);
        }
    }
}
