//! Milliseconds per 640×480 frame: MuJoCo's offscreen render (scene update, draw,
//! read-back), the overlay, and GIF and PNG encoding, on the states of one real episode
//! (a fixed sweep of actions). Pin it to one core to measure one core, llvmpipe included:
//! `taskset -c 0 cargo bench -p sim-harness --bench render`.

use std::time::Instant;

use sim_harness::render::encode::{self, FrameSink};
use sim_harness::render::overlay::{self, Canvas, Status};
use sim_harness::render::view::{MAX_HEIGHT, MAX_WIDTH};
use sim_harness::render::View;
use sim_harness::{FetchEnv, Object, RewardKind, Scene, Task};

const EPISODES: usize = 4;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let scene = Scene::load(Object::Cube)?;
    let (w, h) = (MAX_WIDTH, MAX_HEIGHT);
    let mut view = View::new(&scene, w, h)?;
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse)?;
    let dir = std::env::temp_dir().join(format!("subsume-render-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut gif = encode::open(&dir.join("bench.gif"), w, h)?;
    let (mut render_s, mut overlay_s, mut gif_s, mut png_s, mut frames) = (0.0, 0.0, 0.0, 0.0, 0);
    let mut frame = vec![0u8; 3 * w * h];
    for episode in 0..EPISODES {
        env.reset_seeded(episode as u64);
        for k in 0..=50 {
            let t = Instant::now();
            frame.copy_from_slice(view.frame(&mut env)?);
            render_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let status = Status {
                episode: (episode + 1, EPISODES),
                step: (k, 50),
                behaviour: Some(("approach", Some(0.9))),
                success: false,
            };
            overlay::status_bar(&mut Canvas { rgb: &mut frame, width: w, height: h }, &status);
            overlay_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            gif.push(&frame)?;
            gif_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            std::hint::black_box(encode::encode_png(&frame, w, h)?);
            png_s += t.elapsed().as_secs_f64();
            frames += 1;
            if k < 50 {
                let phase = k as f64 / 8.0;
                env.step(&[phase.sin(), phase.cos(), -0.3, 0.2, (phase * 0.5).sin()])?;
            }
        }
    }
    let t = Instant::now();
    gif.finish()?;
    gif_s += t.elapsed().as_secs_f64();
    let gif_bytes = std::fs::metadata(dir.join("bench.gif"))?.len();
    std::fs::remove_dir_all(&dir)?;
    let ms = |s: f64| 1e3 * s / f64::from(frames);
    println!("render bench: {frames} frames of {w}x{h}");
    println!("| stage | ms per frame |");
    println!("|---|---|");
    println!("| MuJoCo offscreen render (update, draw, read-back) | {:.2} |", ms(render_s));
    println!("| overlay | {:.2} |", ms(overlay_s));
    println!("| GIF encode (palette map, changed rectangle, LZW) | {:.2} |", ms(gif_s));
    println!("| PNG encode (fast) | {:.2} |", ms(png_s));
    println!(
        "| render + overlay + GIF | {:.2} |",
        ms(render_s + overlay_s + gif_s)
    );
    println!("GIF: {gif_bytes} bytes ({:.1} kB per frame)", gif_bytes as f64 / 1e3 / f64::from(frames));
    Ok(())
}
