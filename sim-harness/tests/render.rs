//! Rendering: real MuJoCo frames offscreen (EGL + Mesa), real encoders read back by a real
//! decoder, and the guarantee that rendering does not change a rollout.
#![cfg(feature = "render")]

use std::path::Path;
use std::process::Command;

use policy_core::Policy;
use sim_harness::render::encode;
use sim_harness::render::{RenderOptions, Sequenced, View, frames_per_episode, render_episodes};
use sim_harness::rollout::{self, PolicyController, Sequencing};
use sim_harness::{FetchEnv, InitialConditions, Object, RewardKind, Scene, Task};

const BLOB: &[u8] = include_bytes!("../../policy-core/tests/data/deployed-int8.blob");

fn conditions(x: f64, y: f64) -> InitialConditions {
    InitialConditions {
        object_xy: [x, y],
        object_yaw: 0.3,
        goal: [1.30, 0.95, 0.70],
    }
}

/// Centroid (column, row) of the pixels where `a` is much darker than `b`: the dark block
/// present in `a` but not at that place in `b`.
fn darker_centroid(a: &[u8], b: &[u8], width: usize) -> Option<(f64, f64)> {
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (i, (p, q)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
        let lum = |c: &[u8]| c.iter().map(|&v| f64::from(v)).sum::<f64>() / 3.0;
        if lum(q) - lum(p) > 40.0 {
            n += 1.0;
            sx += (i % width) as f64;
            sy += (i / width) as f64;
        }
    }
    (n >= 20.0).then(|| (sx / n, sy / n))
}

#[test]
fn a_frame_is_not_blank_and_the_block_pixels_move_with_the_block() {
    let scene = Scene::load(Object::Cube).expect("scene");
    let (w, h) = (320, 240);
    let mut view = View::new(&scene, w, h).expect("offscreen rendering (run cargo xtask setup)");
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse).expect("env");
    env.reset_to(&conditions(1.22, 0.62)).expect("reset");
    let a = view.frame(&mut env).expect("frame").to_vec();
    assert_eq!(a.len(), 3 * w * h);
    let distinct: std::collections::HashSet<&[u8]> = a.chunks_exact(3).collect();
    assert!(
        distinct.len() > 200,
        "only {} colours: blank frame",
        distinct.len()
    );
    let again = view.frame(&mut env).expect("frame").to_vec();
    assert_eq!(a, again, "the same state renders the same frame");

    env.reset_to(&conditions(1.40, 0.88)).expect("reset");
    let b = view.frame(&mut env).expect("frame").to_vec();
    let changed = a
        .chunks_exact(3)
        .zip(b.chunks_exact(3))
        .filter(|(p, q)| p != q)
        .count();
    assert!(changed > 0, "moving the block changed no pixel");
    assert!(
        changed < w * h / 10,
        "{changed} pixels changed: more than the block"
    );
    let at_a = darker_centroid(&a, &b, w).expect("block pixels in the first frame");
    let at_b = darker_centroid(&b, &a, w).expect("block pixels in the second frame");
    let moved = ((at_a.0 - at_b.0).powi(2) + (at_a.1 - at_b.1).powi(2)).sqrt();
    assert!(
        moved > 15.0,
        "block moved 18 cm x 26 cm but its pixels only {moved:.1} px: {at_a:?} {at_b:?}"
    );
}

#[test]
fn a_gif_decodes_with_the_expected_frame_count_and_size() {
    let scene = Scene::load(Object::Cube).expect("scene");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("episodes.gif");
    let options = RenderOptions {
        width: 160,
        height: 120,
        title: "test".into(),
    };
    let policy = Policy::from_blob(BLOB).expect("blob");
    let mut controller = Sequenced::new(policy, Sequencing::Arbiter);
    let report = render_episodes(
        &scene,
        Task::Rotated,
        &[5, 6],
        &mut controller,
        &out,
        &options,
    )
    .expect("render");
    let expected: usize = report
        .episodes
        .iter()
        .map(|e| frames_per_episode(e.actions.len()))
        .sum();
    assert_eq!(report.frames, expected);

    let mut decoder = gif::DecodeOptions::new();
    decoder.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = decoder
        .read_info(std::fs::File::open(&out).expect("gif file"))
        .expect("gif header");
    assert_eq!((decoder.width(), decoder.height()), (160, 120));
    let mut frames = 0;
    while let Some(frame) = decoder.read_next_frame().expect("gif frame") {
        assert!(frame.left + frame.width <= 160 && frame.top + frame.height <= 120);
        assert_eq!(frame.delay, 4, "25 frames per second");
        frames += 1;
    }
    assert_eq!(frames, expected);
}

#[test]
fn rendering_does_not_change_the_rollout() {
    let scene = Scene::load(Object::Cube).expect("scene");
    let seeds = sim_harness::seeds::harness_episode_seeds(3, 3);
    let policy = Policy::from_blob(BLOB).expect("blob");
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse).expect("env");
    let mut plain = Vec::new();
    for &seed in &seeds {
        let mut inner = PolicyController::new(policy, Sequencing::Arbiter);
        let mut actions = Vec::new();
        let mut controller = |input: &[f32; 28]| {
            let a = inner.step(input).action;
            actions.push(a);
            a
        };
        let result = rollout::run_episode(&mut env, &mut controller, seed).expect("episode");
        plain.push((result, actions));
    }
    let batch = rollout::run_episodes(&scene, Task::Rotated, &seeds, 2, || {
        PolicyController::new(policy, Sequencing::Arbiter)
    })
    .expect("episodes");

    let dir = tempfile::tempdir().expect("tempdir");
    let options = tiny_options();
    let mut controller = Sequenced::new(policy, Sequencing::Arbiter);
    let out = dir.path().join("r.gif");
    let report = render_episodes(
        &scene,
        Task::Rotated,
        &seeds,
        &mut controller,
        &out,
        &options,
    )
    .expect("render");
    assert_eq!(report.episodes.len(), seeds.len());
    for ((rendered, (result, actions)), batch) in report.episodes.iter().zip(&plain).zip(&batch) {
        assert_eq!(&rendered.result, result, "seed {}", result.seed);
        assert_eq!(&rendered.result, batch, "seed {}", result.seed);
        assert_eq!(&rendered.actions, actions, "seed {}", result.seed);
        assert!(
            rendered
                .decisions
                .iter()
                .all(|d| d.behaviour.is_some() && d.probability.is_some())
        );
    }
}

#[test]
fn an_unfinished_sink_leaves_nothing_behind() {
    let dir = tempfile::tempdir().expect("tempdir");
    let frame: Vec<u8> = (0..3 * 32 * 24).map(|i| (i % 251) as u8).collect();
    for name in ["x.gif", "frames"] {
        let out = dir.path().join(name);
        let mut sink = encode::open(&out, 32, 24).expect("sink");
        for _ in 0..3 {
            sink.push(&frame).expect("push");
        }
        drop(sink);
        let left: Vec<_> = std::fs::read_dir(dir.path()).expect("dir").collect();
        assert!(left.is_empty(), "{name}: {left:?} left behind");
    }
    // And a finished one is complete: the PNG directory holds every frame.
    let out = dir.path().join("frames");
    let mut sink = encode::open(&out, 32, 24).expect("sink");
    sink.push(&frame).expect("push");
    sink.push(&frame).expect("push");
    sink.finish().expect("finish");
    assert_eq!(std::fs::read_dir(&out).expect("frames").count(), 2);
}

fn harness(args: &[&str], envs: &[(&str, &str)]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sim-harness"))
        .arg("render")
        .args(args)
        .envs(envs.iter().copied())
        .output()
        .expect("run sim-harness")
}

fn blob_path() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../policy-core/tests/data/deployed-int8.blob")
        .to_string_lossy()
        .into_owned()
}

/// `render` of one episode to `out` under `envs`, which must fail with exit code 1: its
/// stderr (the two typed failures of the command line share everything but the cause).
fn failed_render(out: &Path, envs: &[(&str, &str)]) -> String {
    let output = harness(
        &[
            "--blob",
            &blob_path(),
            "--episodes",
            "1",
            "--out",
            &out.to_string_lossy(),
        ],
        envs,
    );
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    stderr
}

#[test]
fn missing_egl_is_a_typed_error_and_writes_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("x.gif");
    // glvnd's libEGL finds no vendor library: EGL is there but cannot open a display.
    let stderr = failed_render(
        &out,
        &[(
            "__EGL_VENDOR_LIBRARY_FILENAMES",
            "/nonexistent/egl-vendor.json",
        )],
    );
    assert!(
        stderr.contains("offscreen rendering is unavailable"),
        "{stderr}"
    );
    assert!(stderr.contains("apt-get install"), "{stderr}");
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
}

#[test]
fn mp4_without_ffmpeg_is_a_typed_error_and_writes_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("x.mp4");
    let empty = tempfile::tempdir().expect("empty PATH dir");
    let stderr = failed_render(&out, &[("PATH", &empty.path().to_string_lossy())]);
    assert!(
        stderr.contains("needs an `ffmpeg` binary on PATH"),
        "{stderr}"
    );
    assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
}

/// Recorded under a profile (noise, delay, dynamics, knock-length episodes), the replay
/// reproduces every sensed input (it fails on any difference) and the results equal those
/// of the plain rollout under the same conditions.
#[test]
fn rendering_under_conditions_does_not_change_the_rollout() {
    use sim_harness::conditions::{Perturbation, Profile};
    let scene = Scene::load(Object::Cube).expect("scene");
    let seeds = sim_harness::seeds::harness_episode_seeds(4, 2);
    let policy = Policy::from_blob(BLOB).expect("blob");
    let conditions = rollout::Conditions::new(Profile::harsh(), Perturbation::Knock, Object::Cube);
    let batch = rollout::run_episodes_in(
        &scene,
        Task::Rotated,
        &seeds,
        1,
        || PolicyController::new(policy, Sequencing::Arbiter),
        &conditions,
    )
    .expect("episodes");
    let dir = tempfile::tempdir().expect("tempdir");
    let options = tiny_options();
    let mut controller = Sequenced::new(policy, Sequencing::Arbiter);
    let out = dir.path().join("r.gif");
    let report = sim_harness::render::render_episodes_in(
        &scene,
        Task::Rotated,
        &seeds,
        &mut controller,
        &out,
        &options,
        &conditions,
    )
    .expect("render");
    let results: Vec<_> = report.episodes.iter().map(|e| e.result.clone()).collect();
    assert_eq!(results, batch);
    assert!(report.episodes.iter().all(|e| e.actions.len() == 100));
    assert_eq!(report.frames, 2 * frames_per_episode(100));
}

/// The smallest frames the replay checks need.
fn tiny_options() -> RenderOptions {
    RenderOptions {
        width: 64,
        height: 48,
        title: String::new(),
    }
}

#[test]
fn no_episodes_is_a_typed_error_and_writes_nothing() {
    let scene = Scene::load(Object::Cube).expect("scene");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("r.gif");
    let policy = Policy::from_blob(BLOB).expect("blob");
    let mut controller = Sequenced::new(policy, Sequencing::Arbiter);
    let err = render_episodes(
        &scene,
        Task::Rotated,
        &[],
        &mut controller,
        &out,
        &tiny_options(),
    )
    .err();
    assert!(
        matches!(err, Some(sim_harness::render::RenderError::NoEpisodes)),
        "{err:?}"
    );
    assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
}
