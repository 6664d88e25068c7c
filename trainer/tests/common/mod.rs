//! Helpers shared by the trainer's integration tests.

// Each test binary that includes this module uses some of its helpers.
#![allow(dead_code)]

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

/// sweep.csv as (header → value) maps, one per record.
pub fn sweep_records(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let mut reader =
        csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<String> = reader
        .headers()
        .expect("a header")
        .iter()
        .map(str::to_owned)
        .collect();
    reader
        .records()
        .map(|record| {
            let record = record.expect("a record");
            header
                .iter()
                .cloned()
                .zip(record.iter().map(str::to_owned))
                .collect()
        })
        .collect()
}

/// sweep.csv's records without what depends on when and how a seed ran (its wall clocks
/// and whether this invocation trained or found it), one map per row.
pub fn sweep_records_without_times(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let timing = ["action", "wall_clock_s", "train_wall_clock_s"];
    let mut records = sweep_records(path);
    for record in &mut records {
        record.retain(|k, _| !timing.contains(&k.as_str()));
    }
    records
}
