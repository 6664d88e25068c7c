//! The export library and CLI: checkpoint validation and round trips, atomic writes,
//! crafted bad blobs (every decoder error the encoder can be made to produce), the
//! quantisation report, calibration files.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use export::{
    Calibration, Checkpoint, ExportError, Meta, Precision, RawTensor, Tensor, assemble, encode,
    inspect, quant_report, stored_tensors, write_blob,
};
use policy_core::blob::DType;
use policy_core::{BlobError, Head, ModelKind, Policy};

fn tensors(ck: &Checkpoint) -> BTreeMap<String, Tensor> {
    ck.tensors()
        .map(|(n, t)| (n.to_string(), t.clone()))
        .collect()
}

#[test]
fn random_checkpoints_pass_validation_and_round_trip_through_files() {
    let dir = tempfile::tempdir().unwrap();
    for kind in ModelKind::ALL {
        let ck = Checkpoint::random(kind, 9);
        let again = Checkpoint::new(ck.meta().clone(), tensors(&ck)).unwrap();
        assert_eq!(again.kind(), kind);
        let (st, meta) = (dir.path().join("c.safetensors"), dir.path().join("c.json"));
        ck.save(&st, &meta).unwrap();
        let loaded = Checkpoint::load(&st, &meta).unwrap();
        assert_eq!(loaded.kind(), kind);
        assert!(loaded.tensors().eq(ck.tensors()));
        assert_eq!(loaded.meta().model_kind.as_deref(), Some(kind.name()));
    }
}

#[test]
fn metadata_keeps_unknown_fields() {
    let json = r#"{"task":"gym-v4","object":"bar","normalizer_clip":5.0,"seeds":{"a":1},"run":"r7","episodes":8000}"#;
    let meta: Meta = serde_json::from_str(json).unwrap();
    assert_eq!(meta.extra["run"], "r7");
    let ck = Checkpoint::new(meta, tensors(&Checkpoint::random(ModelKind::EndToEnd, 1))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (st, mp) = (dir.path().join("c.safetensors"), dir.path().join("c.json"));
    ck.save(&st, &mp).unwrap();
    let back: serde_json::Value = serde_json::from_slice(&std::fs::read(&mp).unwrap()).unwrap();
    assert_eq!(
        (back["run"].as_str(), back["episodes"].as_u64()),
        (Some("r7"), Some(8000))
    );
    assert_eq!(back["model_kind"], "end_to_end");
}

#[test]
fn checkpoint_validation_names_the_problem() {
    let base = Checkpoint::random(ModelKind::Deployed, 1);
    let meta = base.meta().clone();
    let edit = |f: &dyn Fn(&mut BTreeMap<String, Tensor>)| {
        let mut t = tensors(&base);
        f(&mut t);
        Checkpoint::new(meta.clone(), t).unwrap_err()
    };
    assert!(matches!(
        edit(&|t| {
            t.remove("arbiter.actor.bias");
        }),
        ExportError::MissingTensor("arbiter.actor.bias")
    ));
    assert!(matches!(
        edit(&|t| { t.insert("extra.weight".into(), Tensor { shape: vec![1], data: vec![0.0] }); }),
        ExportError::UnexpectedTensor(n) if n == "extra.weight"
    ));
    assert!(matches!(
        edit(&|t| t.get_mut("features.0.weight").unwrap().shape = vec![28, 128]),
        ExportError::ShapeMismatch {
            name: "features.0.weight",
            ..
        }
    ));
    assert!(matches!(
        edit(&|t| t.get_mut("heads.grasp.mean.bias").unwrap().data[2] = f32::NAN),
        ExportError::NonFinite {
            name: "heads.grasp.mean.bias",
            index: 2
        }
    ));
    assert!(matches!(
        edit(&|t| t.get_mut("normalizer.std").unwrap().data[4] = 0.0),
        ExportError::BadNormalizer { index: 4 }
    ));
    let mut wrong = meta.clone();
    wrong.model_kind = Some("end_to_end".into());
    assert!(matches!(
        Checkpoint::new(wrong, tensors(&base)).unwrap_err(),
        ExportError::KindMismatch {
            meta: ModelKind::EndToEnd,
            tensors: ModelKind::Deployed
        }
    ));
    let mut clip = meta;
    clip.normalizer_clip = -1.0;
    assert!(matches!(
        Checkpoint::new(clip, tensors(&base)).unwrap_err(),
        ExportError::BadClip(_)
    ));
}

fn no_stray_files(dir: &Path, want: usize) {
    let names = atomic_file::listing(dir).unwrap();
    assert_eq!(names.len(), want, "{names:?}");
}

#[test]
fn writes_are_atomic_and_failed_writes_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.blob");
    let ck = Checkpoint::random(ModelKind::EndToEnd, 4);
    let blob = write_blob(&ck, Precision::Int8, &out).unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), blob);
    no_stray_files(dir.path(), 1);
    // Overwrite in place: readers see old or new, and no temp file remains.
    write_blob(&ck, Precision::F32, &out).unwrap();
    assert!(
        Policy::from_blob(&std::fs::read(&out).unwrap())
            .unwrap()
            .precision()
            == Precision::F32
    );
    no_stray_files(dir.path(), 1);
    // Target directory missing: error, nothing created anywhere.
    let bad = dir.path().join("missing/p.blob");
    assert!(matches!(
        write_blob(&ck, Precision::Int8, &bad),
        Err(ExportError::Io { .. })
    ));
    no_stray_files(dir.path(), 1);
}

/// Blobs built by hand from the checkpoint's stored tensors, each broken one way.
#[test]
fn crafted_blobs_hit_each_structural_error() {
    let ck = Checkpoint::random(ModelKind::EndToEnd, 2);
    let good = stored_tensors(&ck, Precision::Int8).unwrap();
    let build = |f: &dyn Fn(&mut Vec<RawTensor>)| {
        let mut t = good.clone();
        f(&mut t);
        Policy::from_blob(&assemble(ModelKind::EndToEnd, Precision::Int8, 5.0, &t).unwrap())
            .map(|_| ())
    };
    assert_eq!(build(&|_| {}), Ok(()));
    assert_eq!(
        build(&|t| {
            t.pop();
        }),
        Err(BlobError::MissingTensor {
            name: "heads.end_to_end.log_std.bias"
        })
    );
    assert_eq!(
        build(&|t| t.push(RawTensor {
            name: "x".into(),
            shape: vec![1],
            dtype: DType::F32,
            bytes: vec![0; 4]
        })),
        Err(BlobError::UnexpectedTensor { index: 14 })
    );
    assert_eq!(
        build(&|t| t.swap(0, 1)),
        Err(BlobError::TensorOutOfOrder { index: 0 })
    );
    assert_eq!(
        build(&|t| t[2].shape = vec![28, 128]),
        Err(BlobError::ShapeMismatch {
            name: "features.0.weight"
        })
    );
    assert_eq!(
        build(&|t| {
            t[2].dtype = DType::F32;
            t[2].bytes.resize(128 * 28 * 4, 0);
        }),
        Err(BlobError::DTypeMismatch {
            name: "features.0.weight"
        })
    );
    assert_eq!(
        build(&|t| {
            t[0].bytes.pop();
        }),
        Err(BlobError::BadLength {
            name: "normalizer.mean"
        })
    );
    assert_eq!(
        build(&|t| t[3].bytes[8..12].copy_from_slice(&(-1.0f32).to_le_bytes())),
        Err(BlobError::BadScale {
            name: "features.0.weight_scale",
            index: 2
        })
    );
    assert_eq!(
        build(&|t| t[4].bytes[0..4].copy_from_slice(&f32::INFINITY.to_le_bytes())),
        Err(BlobError::NonFiniteWeight {
            name: "features.0.bias",
            index: 0
        })
    );
    // Header-level: clip, kind/table disagreement, trailing data, offsets.
    let blob = |clip, kind| {
        Policy::from_blob(&assemble(kind, Precision::Int8, clip, &good).unwrap()).map(|_| ())
    };
    assert_eq!(blob(f32::NAN, ModelKind::EndToEnd), Err(BlobError::BadClip));
    assert_eq!(
        blob(5.0, ModelKind::Behaviours),
        Err(BlobError::UnexpectedTensor { index: 8 })
    );
    let mut trailing = assemble(ModelKind::EndToEnd, Precision::Int8, 5.0, &good).unwrap();
    trailing.truncate(trailing.len() - 4);
    trailing.push(0);
    let crc = export::crc32(&trailing);
    trailing.extend(crc.to_le_bytes());
    assert_eq!(
        Policy::from_blob(&trailing).map(|_| ()),
        Err(BlobError::TrailingData)
    );
}

#[test]
fn quantisation_report_respects_the_per_layer_bound() {
    let ck = Checkpoint::random(ModelKind::Deployed, 1);
    let blob = encode(&ck, Precision::Int8).unwrap();
    let cal = Calibration::synthetic(&ck, 500, 3);
    let r = quant_report(&ck, &blob, &cal).unwrap();
    assert_eq!(r.layers.len(), 12);
    for l in &r.layers {
        assert!(
            l.max_abs <= l.max_scale / 2.0 * 1.0001 && l.max_abs > 0.0,
            "{}: {} vs {}",
            l.name,
            l.max_abs,
            l.max_scale
        );
        assert!(l.mean_abs < l.max_abs);
    }
    assert_eq!(r.heads.len(), 3);
    assert!(
        r.max_action_error() > 0.0 && r.max_action_error() < 1.5e-2,
        "{}",
        r.max_action_error()
    );
    assert!(r.step.behaviour_agreement >= 0.99 && r.step.steps == 500);
    // An f32 blob reproduces the checkpoint exactly.
    let exact = quant_report(&ck, &encode(&ck, Precision::F32).unwrap(), &cal).unwrap();
    assert!(exact.layers.iter().all(|l| l.max_abs == 0.0));
    assert_eq!(exact.max_action_error(), 0.0);
    assert!(r.to_string().contains("arbiter.lstm.weight_ih"));
}

#[test]
fn log_std_is_clamped_to_the_architecture_bounds() {
    let base = Checkpoint::random(ModelKind::EndToEnd, 5);
    let mut t = tensors(&base);
    t.get_mut("heads.end_to_end.log_std.bias").unwrap().data = vec![-40.0, 40.0, 0.0, -40.0, 40.0];
    let ck = Checkpoint::new(base.meta().clone(), t).unwrap();
    let blob = encode(&ck, Precision::F32).unwrap();
    let p = Policy::from_blob(&blob).unwrap();
    let h = p
        .head_action(Head::EndToEnd, &[0.0; 28], Some(&[1.0; 5]))
        .unwrap();
    assert_eq!(
        [h.log_std[0], h.log_std[1], h.log_std[3], h.log_std[4]],
        [-5.0, 2.0, -5.0, 2.0]
    );
}

#[test]
fn calibration_files_in_both_layouts() {
    let dir = tempfile::tempdir().unwrap();
    let arr = dir.path().join("a.json");
    std::fs::write(
        &arr,
        serde_json::to_string(&vec![vec![0.5f32; 28]; 3]).unwrap(),
    )
    .unwrap();
    assert_eq!(
        Calibration::load(&arr).unwrap().observations,
        vec![[0.5f32; 28]; 3]
    );
    let lines = dir.path().join("replay.jsonl");
    let obs: Vec<f64> = (0..25).map(f64::from).collect();
    let line = serde_json::json!({"t": 1, "observation": obs, "achieved_goal": [0, 0, 0], "desired_goal": [25, 26, 27]});
    std::fs::write(
        &lines,
        format!("{}\n{}\n", serde_json::json!(vec![1.0; 28]), line),
    )
    .unwrap();
    let c = Calibration::load(&lines).unwrap();
    assert_eq!(c.observations.len(), 2);
    assert_eq!(c.observations[1][27], 27.0);
    std::fs::write(&lines, "[1, 2, 3]\n").unwrap();
    assert!(
        matches!(Calibration::load(&lines), Err(ExportError::Calibration(m)) if m.contains(":1:"))
    );
}

fn cli(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_export"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn cli_quantize_and_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    let (code, _, err) = cli(&[
        "random-checkpoint",
        "--seed",
        "1",
        "--checkpoint",
        &p("c.safetensors"),
        "--meta",
        &p("c.json"),
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = cli(&[
        "quantize",
        "--checkpoint",
        &p("c.safetensors"),
        "--meta",
        &p("c.json"),
        "--precision",
        "int8",
        "--out",
        &p("p.blob"),
        "--synthetic",
        "200",
        "--report",
        &p("r.json"),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("deployed int8") && out.contains("features.2.weight"),
        "{out}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(p("r.json")).unwrap()).unwrap();
    assert_eq!(report["layers"].as_array().unwrap().len(), 12);
    // The CLI wrote what the library encodes.
    assert_eq!(
        std::fs::read(p("p.blob")).unwrap(),
        encode(&Checkpoint::random(ModelKind::Deployed, 1), Precision::Int8).unwrap()
    );

    let (code, out, _) = cli(&[
        "inspect",
        &p("p.blob"),
        "--checkpoint",
        &p("c.safetensors"),
        "--meta",
        &p("c.json"),
    ]);
    assert_eq!(code, 0);
    assert!(
        out.contains("crc")
            && out.contains("(ok,")
            && out.contains("valid:")
            && out.contains("max|dw|"),
        "{out}"
    );
    let info = inspect(&std::fs::read(p("p.blob")).unwrap()).unwrap();
    assert_eq!((info.tensors.len(), info.valid()), (38, true));

    // A damaged blob: inspect shows it, says why, exits 1.
    let mut bad = std::fs::read(p("p.blob")).unwrap();
    let n = bad.len();
    bad[n - 100] ^= 1;
    std::fs::write(p("bad.blob"), &bad).unwrap();
    let (code, out, _) = cli(&["inspect", &p("bad.blob")]);
    assert_eq!(code, 1);
    assert!(
        out.contains("MISMATCH") && out.contains("INVALID: CRC mismatch"),
        "{out}"
    );
    // Not a blob at all, and a missing checkpoint: exit 2 with a message, no output file.
    std::fs::write(p("junk.blob"), b"hello").unwrap();
    let (code, _, err) = cli(&["inspect", &p("junk.blob")]);
    assert_eq!((code, err.contains("bad magic")), (2, true), "{err}");
    let (code, _, err) = cli(&[
        "quantize",
        "--checkpoint",
        &p("nope"),
        "--meta",
        &p("c.json"),
        "--precision",
        "f32",
        "--out",
        &p("o.blob"),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("nope") && !dir.path().join("o.blob").exists());
}
