//! The shipped models (`models/`): each card is what its committed files generate
//! (`cargo xtask results`; `SUBSUME_BLESS=1` rewrites it), each blob decodes, and a fresh
//! evaluation of each blob on the card's episodes gives the card's figure exactly.

use std::path::Path;

use sim_harness::conditions::{Perturbation, Profile};
use trainer::evaluate::{Evaluation, Sequencing};
use trainer::results::{model_card, model_names};

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("JSON")
}

#[test]
fn every_shipped_model_has_a_current_card_and_evaluates_as_it_says() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let names = model_names(&models).expect("models/");
    assert!(!names.is_empty(), "no model is shipped");
    for name in names {
        let card = model_card(&models, &name).expect("card");
        let path = models.join(format!("{name}.md"));
        if std::env::var_os("SUBSUME_BLESS").is_some() {
            std::fs::write(&path, &card).expect("write the card");
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == card,
            "{} is stale: run `cargo xtask results` and commit it",
            path.display()
        );
        let summary = read_json(&models.join(format!("{name}.summary.json")));
        let seed = summary["seed"].as_u64().expect("seed");
        let task: sim_harness::Task = summary["task"]
            .as_str()
            .expect("task")
            .parse()
            .expect("task");
        let object: sim_harness::Object = summary["object"]
            .as_str()
            .expect("object")
            .parse()
            .expect("object");
        let scene = sim_harness::Scene::load(object).expect("provisioned scene");
        for (precision, in_summary) in [
            ("f32", "eval_success_rate"),
            ("int8", "eval_success_rate_int8"),
        ] {
            let bytes =
                std::fs::read(models.join(format!("{name}-{precision}.blob"))).expect("blob");
            policy_core::Policy::from_blob(&bytes).expect("the shipped blob decodes");
            let report = Evaluation {
                scene: &scene,
                task,
                sequencing: Sequencing::Arbiter,
                seed,
                episodes: 1000,
                offset: 0,
                threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
                profile: Profile::ideal(),
                perturbation: Perturbation::None,
            }
            .report(&bytes)
            .expect("evaluation");
            let card_figure = read_json(&models.join(format!("{name}-{precision}.ideal.json")));
            assert_eq!(
                Some(report.success_rate),
                card_figure["success_rate"].as_f64(),
                "{name}-{precision}: a fresh evaluation against the card"
            );
            assert_eq!(
                Some(report.success_rate),
                summary[in_summary].as_f64(),
                "{name}-{precision}: against the run that made it"
            );
        }
    }
}
