//! The typed configuration: layers over the defaults, recipes, the run directory's
//! config.toml reproducing the run, and errors that name the key and where it came from.

use std::path::{Path, PathBuf};

use trainer::a3c::Reward;
use trainer::config::{ConfigError, Layer, defaults, resolve};
use trainer::run::RunConfig;

fn json(config: &RunConfig) -> serde_json::Value {
    serde_json::to_value(config).expect("serialises")
}

fn recipe(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../recipes")
        .join(name)
}

fn file_layer(text: &str) -> (tempfile::TempDir, Layer) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("c.toml");
    std::fs::write(&path, text).expect("write");
    let layer = Layer::from_file(&path).expect("reads");
    (dir, layer)
}

fn set(assignments: &[&str]) -> Layer {
    let mut layer = Layer::new("the command line");
    for a in assignments {
        layer.set_assignment(a).expect("KEY=VALUE");
    }
    layer
}

#[test]
fn no_layer_resolves_to_the_defaults_and_the_default_recipe_changes_nothing() {
    let plain = resolve(&[]).expect("defaults");
    assert_eq!(json(&plain), json(&defaults(Reward::Dense)));
    let layer = Layer::from_file(&recipe("default.toml")).expect("recipe");
    assert_eq!(json(&resolve(&[layer]).expect("recipe")), json(&plain));
}

#[test]
fn every_recipe_resolves_and_says_what_it_changes() {
    let sparse = resolve(&[Layer::from_file(&recipe("sparse.toml")).expect("sparse")])
        .expect("sparse resolves");
    assert_eq!(json(&sparse), json(&defaults(Reward::Sparse)));
    assert_eq!(sparse.a3c.gamma, 0.99, "the sparse reward's own defaults");
    let bar = resolve(&[Layer::from_file(&recipe("bar.toml")).expect("bar")]).expect("bar");
    assert_eq!(bar.object, sim_harness::Object::Bar);
    let robust =
        resolve(&[Layer::from_file(&recipe("robust.toml")).expect("robust")]).expect("robust");
    assert_eq!(robust.train_profile.name, "realistic+estimator");
    assert!(robust.train_profile.estimator);
    assert_eq!(robust.a3c.knock_share, 1.0);
    assert_eq!(robust.ideal_share, 0.25);
    assert_eq!(robust.a3c.final_lr_fraction, 1.0);
    assert_eq!(
        robust.train_perturbation,
        sim_harness::conditions::Perturbation::Knock
    );
}

#[test]
fn later_layers_override_earlier_ones_key_by_key() {
    let (_dir, file) = file_layer("reward = \"sparse\"\n[a3c]\ngamma = 0.9\nbudget = 50\n");
    let config = resolve(&[file, set(&["a3c.gamma=0.8", "seed=7"])]).expect("resolves");
    assert_eq!(config.a3c.gamma, 0.8, "the command line wins");
    assert_eq!(config.a3c.budget, 50, "the file's other keys stay");
    assert_eq!(config.seed, 7);
    assert_eq!(config.a3c.self_imitation, 1.0, "sparse defaults under both");
    assert_eq!(
        config.a3c.reward,
        Reward::Sparse,
        "one reward for the whole run"
    );
}

#[test]
fn a_resolved_config_toml_reads_back_as_the_same_configuration() {
    let robust =
        resolve(&[Layer::from_file(&recipe("robust.toml")).expect("robust")]).expect("robust");
    let config = resolve(&[set(&["a3c.run_budget=900", "seed=11"])])
        .map(|c| RunConfig {
            train_profile: robust.train_profile.clone(),
            ..c
        })
        .expect("resolves");
    let (_dir, layer) = file_layer(&config.to_toml().expect("toml"));
    let back = resolve(&[layer]).expect("reads back");
    assert_eq!(json(&back), json(&config));
    assert_eq!(back.a3c.run_budget, Some(900));
}

fn error(layers: &[Layer]) -> String {
    resolve(layers).expect_err("refused").to_string()
}

#[test]
fn unknown_keys_wrong_types_and_bad_values_are_refused_by_name_and_origin() {
    let (dir, typo) = file_layer("[a3c]\ngama = 0.9\n");
    let message = error(&[typo]);
    assert!(
        message.contains("unknown config key `a3c.gama`"),
        "{message}"
    );
    assert!(
        message.contains(&dir.path().join("c.toml").display().to_string()),
        "{message}"
    );
    let message = error(&[set(&["bc.stage_budget=lots"])]);
    assert!(
        message.contains("`bc.stage_budget` in the command line"),
        "{message}"
    );
    let message = error(&[set(&["a3c.stop_rule=sometimes"])]);
    assert!(
        message.contains("`a3c.stop_rule`") && message.contains("sometimes"),
        "{message}"
    );
    let message = error(&[set(&["a3c.gamma=1.5"])]);
    assert!(
        message.contains("`a3c.gamma` = 1.5 is out of range"),
        "{message}"
    );
    let message = error(&[set(&["train_profile=foggy"])]);
    assert!(message.contains("unknown profile `foggy`"), "{message}");
    let message = error(&[set(&["a3c=3"])]);
    assert!(message.contains("is a section"), "{message}");
    for owned in ["threads=4", "choreographer=false", "a3c.reward=\"sparse\""] {
        let message = error(&[set(&[owned])]);
        assert!(
            message.contains("is set by the command"),
            "{owned}: {message}"
        );
    }
    let mut layer = Layer::new("the command line");
    assert!(matches!(
        layer.set_assignment("gamma"),
        Err(ConfigError::SetSyntax(_))
    ));
    assert!(matches!(
        layer.set_assignment("a3c.=1"),
        Err(ConfigError::SetSyntax(_))
    ));
    let dir = tempfile::tempdir().expect("tempdir");
    let broken = dir.path().join("broken.toml");
    std::fs::write(&broken, "[a3c\ngamma = ").expect("write");
    let message = Layer::from_file(&broken).expect_err("not TOML").to_string();
    assert!(message.contains("is not valid TOML"), "{message}");
    let missing = Layer::from_file(&dir.path().join("missing.toml"))
        .expect_err("missing")
        .to_string();
    assert!(
        message.contains("broken.toml") && missing.contains("cannot read"),
        "{missing}"
    );
}

/// Every configurable key of the defaults, dotted, with its value (`train_profile` as one
/// key; the command's keys left out).
fn default_leaves() -> Vec<(String, serde_json::Value)> {
    fn walk(value: &serde_json::Value, prefix: &str, out: &mut Vec<(String, serde_json::Value)>) {
        let Some(table) = value.as_object() else {
            return;
        };
        for (key, value) in table {
            let path = match prefix {
                "" => key.clone(),
                _ => format!("{prefix}.{key}"),
            };
            match value {
                serde_json::Value::Object(_) if path != "train_profile" => {
                    walk(value, &path, out);
                }
                _ => out.push((path, value.clone())),
            }
        }
    }
    let mut out = Vec::new();
    walk(&json(&defaults(Reward::Dense)), "", &mut out);
    let owned = ["threads", "choreographer", "behaviours_from", "a3c.reward"];
    out.retain(|(k, _)| !owned.contains(&k.as_str()));
    out
}

#[test]
fn the_configuration_page_lists_every_key_with_its_default() {
    let page = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/configuration.md"),
    )
    .expect("docs/configuration.md");
    let rows: std::collections::HashMap<String, String> = page
        .lines()
        .filter_map(|line| {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            let key = cells.get(1)?.strip_prefix('`')?.strip_suffix('`')?;
            Some((key.to_owned(), cells.get(2)?.to_string()))
        })
        .collect();
    let leaves = default_leaves();
    for (key, value) in &leaves {
        let documented = rows
            .get(key)
            .unwrap_or_else(|| panic!("docs/configuration.md lacks `{key}`"));
        let expected = match (key.as_str(), value) {
            ("train_profile", _) => "`\"ideal\"`".to_owned(),
            (_, serde_json::Value::Null) => "none".to_owned(),
            _ => {
                let toml: toml::Value =
                    serde_json::from_value(value.clone()).expect("a TOML value");
                format!("`{toml}`")
            }
        };
        let documented = documented.trim_end_matches(" †");
        assert_eq!(documented, expected, "the default of `{key}`");
    }
    assert_eq!(rows.len(), leaves.len(), "rows for keys that do not exist");
}
