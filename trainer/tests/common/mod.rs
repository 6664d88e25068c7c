//! Helpers shared by the trainer's integration tests.

use std::path::Path;

/// A run's summary.json without the fields that measure time (each must be present).
pub fn summary_without_times(dir: &Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("summary parses");
    let map = json.as_object_mut().expect("an object");
    for key in [
        "wall_clock_s",
        "train_wall_clock_s",
        "env_time_s",
        "train_env_time_s",
        "eval_wall_s",
    ] {
        assert!(map.remove(key).is_some(), "summary lacks {key}");
    }
    json
}
