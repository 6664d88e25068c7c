//! Framed links in process: loopback equals inproc, a silent firmware costs exactly the
//! deadline and yields the safe action, injected corruption never reaches the policy, and
//! controller specs parse.

use std::time::{Duration, Instant};

use firmware::frame::{self, Payload};
use policy_core::{ModelKind, Policy, Precision};
use sim_harness::link::{
    ControllerSpec, FramedLink, LinkOptions, LoopbackTransport, Outcome, PolicyLink, Recv,
    Transport,
};
use sim_harness::linked::{self, Faults, LinkedController, RunConfig};
use sim_harness::rollout::Controller;
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, RunError, Task};

use sim_harness::rollout::Conditions;

mod common;

fn blob() -> Vec<u8> {
    export::encode(
        &export::Checkpoint::random(ModelKind::Deployed, 31),
        Precision::Int8,
    )
    .unwrap()
}

/// Answers control frames through a real firmware but swallows observations, like a
/// board that hangs mid-episode.
struct Silent<'a> {
    inner: LoopbackTransport<'a>,
    /// Observations still answered before the firmware goes quiet.
    answer: usize,
}

impl Transport for Silent<'_> {
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let is_obs = bytes.split(|&b| b == 0).filter(|f| !f.is_empty()).any(|f| {
            matches!(
                frame::decode(f),
                Ok(frame::Frame {
                    payload: Payload::Observation(_),
                    ..
                })
            )
        });
        if is_obs && self.answer == 0 {
            return Ok(());
        }
        self.answer = self.answer.saturating_sub(usize::from(is_obs));
        self.inner.send(bytes)
    }

    fn recv(&mut self, deadline: Instant) -> Recv {
        match self.inner.recv(deadline) {
            Recv::Timeout => {
                std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
                Recv::Timeout
            }
            r => r,
        }
    }
}

#[test]
fn loopback_equals_inproc_bit_for_bit() {
    let blob = blob();
    let scene = common::scene(Object::Cube);
    let seeds = harness_episode_seeds(4, 4);
    let run = |controller: &ControllerSpec| {
        let cfg = RunConfig {
            scene,
            task: Task::Rotated,
            blob: &blob,
            controller,
            link: LinkOptions::default(),
            conditions: &Conditions::ideal(Object::Cube),
            faults: Faults::default(),
            fault_seed: 0,
            threads: 2,
        };
        linked::run_linked(&cfg, &seeds).unwrap()
    };
    let a = run(&ControllerSpec::Inproc);
    let b = run(&ControllerSpec::Loopback);
    assert_eq!(a.episodes, b.episodes);
    assert_eq!(b.link.ok, 200);
    assert_eq!(b.firmware.unwrap().steps, 200);
}

#[test]
fn a_silent_firmware_costs_the_deadline_and_yields_the_safe_action() {
    let blob = blob();
    let policy = Policy::from_blob(&blob).unwrap();
    let opts = LinkOptions {
        deadline: Duration::from_millis(30),
        ..LinkOptions::default()
    };
    let link = FramedLink::connect(
        Silent {
            inner: LoopbackTransport::new(policy),
            answer: 0,
        },
        &opts,
        Some(policy.crc()),
    )
    .unwrap();
    let mut ctl = LinkedController::new(Box::new(link));
    ctl.reset();
    for _ in 0..3 {
        let t0 = Instant::now();
        let a = ctl.act(&[0.2; 28]);
        assert!(t0.elapsed() >= Duration::from_millis(30));
        assert_eq!(a, policy_core::SAFE_ACTION);
    }
    let s = ctl.link_mut().stats().clone();
    assert_eq!((s.steps, s.timeouts, s.harness_safe, s.ok), (3, 3, 3, 0));
    assert!(
        ctl.take_error().is_none(),
        "a timeout is a fault, not an error"
    );
}

#[test]
fn the_harness_safe_action_keeps_the_last_gripper_command() {
    let blob = blob();
    let policy = Policy::from_blob(&blob).unwrap();
    let mut direct = sim_harness::link::InprocLink::new(policy);
    direct.begin_episode(0).unwrap();
    let first = direct.step(&[0.1; 28]).action.unwrap();
    let opts = LinkOptions {
        deadline: Duration::from_millis(10),
        ..LinkOptions::default()
    };
    let flaky = Silent {
        inner: LoopbackTransport::new(policy),
        answer: 1,
    };
    let link = FramedLink::connect(flaky, &opts, None).unwrap();
    let mut ctl = LinkedController::new(Box::new(link));
    ctl.reset();
    assert_eq!(ctl.act(&[0.1; 28]), first);
    assert_ne!(first[4], 0.0);
    // The firmware hangs: hold position, keep the gripper command.
    for _ in 0..2 {
        assert_eq!(ctl.act(&[0.1; 28]), [0.0, 0.0, 0.0, 0.0, first[4]]);
    }
}

/// Latency is the condition profile's `delay_steps` now (see `linked_conditions.rs`); the
/// link itself adds none.
#[test]
fn a_dropped_frame_is_reported_as_dropped() {
    let blob = blob();
    let policy = Policy::from_blob(&blob).unwrap();
    let inputs: Vec<[f32; 28]> = (0..6).map(|i| [0.05 * i as f32; 28]).collect();
    // Dropped frames: every step yields the harness's safe action.
    let lossy = LinkOptions {
        drop_prob: 1.0,
        ..LinkOptions::default()
    };
    let mut link = FramedLink::connect(LoopbackTransport::new(policy), &lossy, None).unwrap();
    link.begin_episode(1).unwrap();
    assert_eq!(link.step(&inputs[0]).outcome, Outcome::Dropped);
    assert_eq!(link.stats().dropped_tx + link.stats().dropped_rx, 1);
}

#[test]
fn a_handshake_needs_a_live_firmware_of_the_right_blob() {
    let blob = blob();
    let other = export::encode(
        &export::Checkpoint::random(ModelKind::Deployed, 32),
        Precision::Int8,
    )
    .unwrap();
    let policy = Policy::from_blob(&other).unwrap();
    let err = FramedLink::connect(
        LoopbackTransport::new(policy),
        &LinkOptions::default(),
        Some(Policy::from_blob(&blob).unwrap().crc()),
    );
    assert!(err.is_err());
    let opts = LinkOptions {
        connect_timeout: Duration::from_millis(50),
        ..LinkOptions::default()
    };
    let silent = Silent {
        inner: LoopbackTransport::new(policy),
        answer: 0,
    };
    // The silent transport still answers Hello; a dead process does not.
    assert!(FramedLink::connect(silent, &opts, None).is_ok());
    let err = ControllerSpec::Exec("sleep 5".into())
        .connect(&blob, &opts)
        .err()
        .unwrap();
    assert!(err.to_string().contains("HelloAck"), "{err}");
    let err = ControllerSpec::Exec("/nonexistent/firmware".into())
        .connect(&blob, &opts)
        .err()
        .unwrap();
    assert!(err.to_string().contains("cannot start"), "{err}");
    let err = ControllerSpec::Exec("true".into())
        .connect(&blob, &opts)
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("went away") || err.to_string().contains("HelloAck"),
        "{err}"
    );
}

#[test]
fn controller_specs_parse() {
    assert_eq!(
        "inproc".parse::<ControllerSpec>().unwrap(),
        ControllerSpec::Inproc
    );
    assert_eq!(
        "loopback".parse::<ControllerSpec>().unwrap(),
        ControllerSpec::Loopback
    );
    assert_eq!(
        "exec:fw a.blob".parse::<ControllerSpec>().unwrap(),
        ControllerSpec::Exec("fw a.blob".into())
    );
    assert_eq!(
        "serial:/dev/ttyACM0".parse::<ControllerSpec>().unwrap(),
        ControllerSpec::Serial("/dev/ttyACM0".into())
    );
    for bad in ["", "exec:", "serial:", "tcp:1.2.3.4", "inproc2"] {
        assert!(bad.parse::<ControllerSpec>().is_err(), "{bad}");
    }
}

#[test]
fn drops_and_corruption_need_a_framed_controller() {
    let blob = blob();
    let cfg = RunConfig {
        scene: common::scene(Object::Cube),
        task: Task::Rotated,
        blob: &blob,
        controller: &ControllerSpec::Inproc,
        link: LinkOptions::default(),
        conditions: &Conditions::ideal(Object::Cube),
        faults: Faults {
            drop_prob: 0.1,
            ..Faults::default()
        },
        fault_seed: 0,
        threads: 1,
    };
    let err = linked::run_linked(&cfg, &[1]).err();
    assert!(
        matches!(
            &err,
            Some(RunError::FaultsNeedFramedController {
                controller: ControllerSpec::Inproc
            })
        ),
        "{err:?}"
    );
    let message = err.map(|e| e.to_string()).unwrap_or_default();
    assert!(
        message.contains("need a framed controller") && message.contains("not `inproc`"),
        "{message}"
    );
}

#[test]
fn injected_corruption_never_reaches_the_policy_and_is_always_detected() {
    let blob = blob();
    let policy = Policy::from_blob(&blob).unwrap();
    let opts = LinkOptions {
        corrupt_prob: 0.3,
        ..LinkOptions::default()
    };
    let mut link = FramedLink::connect(LoopbackTransport::new(policy), &opts, None).unwrap();
    link.begin_episode(5).unwrap();
    let (mut corrupted_tx, n) = (0, 400);
    for i in 0..n {
        let reply = link.step(&[0.01 * (i % 50) as f32; 28]);
        corrupted_tx += u64::from(reply.outcome == Outcome::CorruptedTx);
        let answered = matches!(reply.outcome, Outcome::Ok | Outcome::FirmwareSafe(_));
        assert_eq!(reply.action.is_some(), answered, "{reply:?}");
    }
    let s = link.stats().clone();
    let fw = link.transport().counters();
    assert_eq!(s.corrupted_tx, corrupted_tx);
    assert!(s.corrupted_tx > 60 && s.corrupted_rx > 30, "{s:?}");
    // The firmware ran the policy on exactly the observations that arrived intact...
    assert_eq!(u64::from(fw.steps), s.steps - s.corrupted_tx);
    // ...and refused every corrupted one (a flip to 0x00 splits one frame into two).
    assert!(u64::from(fw.rejected()) >= s.corrupted_tx, "{fw:?}");
    assert_eq!((s.undetected_tx, s.undetected_rx), (0, 0));
    assert!(s.rx_rejected >= s.corrupted_rx);
    assert_eq!(s.ok + s.firmware_safe + s.harness_safe, s.steps);
    // The observation after a refused one is a gap: answered with the firmware's safe action.
    assert!(fw.gaps > 0 && s.firmware_safe > 0, "{fw:?}");
}
