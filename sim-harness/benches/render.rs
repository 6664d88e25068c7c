//! Milliseconds per 640×480 frame: MuJoCo's offscreen render (scene update, draw,
//! read-back), the overlay, and GIF and PNG encoding, on the states of one real episode
//! (a fixed sweep of actions). Pin it to one core to measure one core, llvmpipe included:
//! `taskset -c 0 cargo bench -p sim-harness --bench render`. Besides wall time it reports
//! the process's CPU time (all threads, llvmpipe's included), which a busy machine does not
//! inflate the way it inflates wall time.

use std::time::Instant;

use sim_harness::render::View;
use sim_harness::render::encode;
use sim_harness::render::overlay::{self, Canvas, Status};
use sim_harness::render::view::{MAX_HEIGHT, MAX_WIDTH};
use sim_harness::{FetchEnv, Object, RewardKind, Scene, Task};

const EPISODES: usize = 4;

/// CPU seconds of the whole process (every thread).
fn cpu_s() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: FFI; `t` is a valid timespec to write.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

/// Wall and CPU seconds since a start.
struct Timer(Instant, f64);
impl Timer {
    fn start() -> Timer {
        Timer(Instant::now(), cpu_s())
    }
    fn add_to(&self, acc: &mut [f64; 2]) {
        acc[0] += self.0.elapsed().as_secs_f64();
        acc[1] += cpu_s() - self.1;
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let scene = Scene::load(Object::Cube)?;
    let (w, h) = (MAX_WIDTH, MAX_HEIGHT);
    let mut view = View::new(&scene, w, h)?;
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse)?;
    let dir = std::env::temp_dir().join(format!("subsume-render-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut gif = encode::open(&dir.join("bench.gif"), w, h)?;
    let (mut render_s, mut overlay_s, mut gif_s, mut png_s) =
        ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2]);
    let mut frames = 0u32;
    let mut frame = vec![0u8; 3 * w * h];
    for episode in 0..EPISODES {
        env.reset_seeded(episode as u64);
        for k in 0..=50 {
            let t = Timer::start();
            frame.copy_from_slice(view.frame(&mut env)?);
            t.add_to(&mut render_s);
            let t = Timer::start();
            let status = Status {
                episode: (episode + 1, EPISODES),
                step: (k, 50),
                behaviour: Some(("approach", Some(0.9))),
                success: false,
            };
            overlay::status_bar(
                &mut Canvas {
                    rgb: &mut frame,
                    width: w,
                    height: h,
                },
                &status,
            );
            t.add_to(&mut overlay_s);
            let t = Timer::start();
            gif.push(&frame)?;
            t.add_to(&mut gif_s);
            let t = Timer::start();
            std::hint::black_box(encode::encode_png(&frame, w, h)?);
            t.add_to(&mut png_s);
            frames += 1;
            if k < 50 {
                let phase = k as f64 / 8.0;
                env.step(&[phase.sin(), phase.cos(), -0.3, 0.2, (phase * 0.5).sin()])?;
            }
        }
    }
    let t = Timer::start();
    gif.finish()?;
    t.add_to(&mut gif_s);
    let gif_bytes = std::fs::metadata(dir.join("bench.gif"))?.len();
    std::fs::remove_dir_all(&dir)?;
    let ms = |s: [f64; 2]| {
        let n = f64::from(frames);
        format!("{:.2} | {:.2}", 1e3 * s[0] / n, 1e3 * s[1] / n)
    };
    let total = [0, 1].map(|k| render_s[k] + overlay_s[k] + gif_s[k]);
    println!("render bench: {frames} frames of {w}x{h}");
    println!("| stage | wall ms per frame | CPU ms per frame |");
    println!("|---|---|---|");
    println!(
        "| MuJoCo offscreen render (update, draw, read-back) | {} |",
        ms(render_s)
    );
    println!("| overlay | {} |", ms(overlay_s));
    println!(
        "| GIF encode (palette map, changed rectangle, LZW) | {} |",
        ms(gif_s)
    );
    println!("| PNG encode (fast) | {} |", ms(png_s));
    println!("| render + overlay + GIF | {} |", ms(total));
    println!(
        "GIF: {gif_bytes} bytes ({:.1} kB per frame)",
        gif_bytes as f64 / 1e3 / f64::from(frames)
    );
    Ok(())
}
