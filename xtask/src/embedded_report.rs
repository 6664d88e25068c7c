//! `cargo xtask embedded`: builds every board image and prints the figures measured on the
//! target (see `embedded` for how each is measured).

use std::collections::BTreeMap;
use std::path::Path;

use crate::embedded::{self, BOARDS, Board, Image};

const INT8_BLOB: &str = "policy-core/tests/data/deployed-int8.blob";
const F32_BLOB: &str = "policy-core/tests/data/deployed-f32.blob";
/// Multiply-accumulates in one step of the deployed model (`policy_core::arch::MACS_PER_STEP`).
const MACS_PER_STEP: f64 = 41_216.0;
/// Clock of the figure labelled derived (a Cortex-M4 part such as an STM32F4).
const DERIVED_MHZ: f64 = 168.0;

/// Instructions per unit of `key`_ticks, from the image's own calibration loop.
fn instructions(m: &BTreeMap<String, u64>, ticks_key: &str, per: f64) -> Option<f64> {
    let ratio = *m.get("calibration_instructions")? as f64 / *m.get("calibration_ticks")? as f64;
    Some(*m.get(ticks_key)? as f64 * ratio / per)
}

fn kib(bytes: u64) -> String {
    format!("{bytes} B ({:.1} KiB)", bytes as f64 / 1024.0)
}

/// What the ELF section headers of one image say: its file name, its sections, its flash
/// (vector table, code, read-only data, initialised data) and its static RAM. One value
/// per image, so that the plain image and the one behind the estimator are read alike.
struct Footprint {
    file: String,
    sections: BTreeMap<String, u64>,
    flash: u64,
    ram: u64,
}

impl Footprint {
    /// The bytes of section `name` (0 when the image has none).
    fn section(&self, name: &str) -> u64 {
        self.sections.get(name).copied().unwrap_or(0)
    }
}

/// The footprint of the ELF image `elf`.
fn footprint(elf: &Path) -> Result<Footprint, String> {
    let s = embedded::sections(elf)?;
    let size = |names: &[&str]| names.iter().map(|n| s.get(*n).copied().unwrap_or(0)).sum();
    let flash: u64 = size(&[".vector_table", ".text", ".rodata", ".data"]);
    let ram: u64 = size(&[".data", ".bss", ".uninit"]);
    Ok(Footprint {
        file: elf
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("?")
            .to_string(),
        sections: s,
        flash,
        ram,
    })
}

/// Everything measured of one board: the figures its measurement images reported (int8,
/// int8 behind the state estimator, f32) and the footprints of its int8 images (the link
/// image where the board has a link, else the measurement image), plain and behind the
/// estimator.
struct Measured {
    int8: BTreeMap<String, u64>,
    est: BTreeMap<String, u64>,
    f32: BTreeMap<String, u64>,
    image: Footprint,
    est_image: Footprint,
}

impl Measured {
    /// Steps in each timed window of the measurement images (the int8 image's count).
    fn steps(&self) -> f64 {
        self.int8.get("steps").copied().unwrap_or(1) as f64
    }
}

/// Builds the link and measurement images of `board` — int8, int8 behind the state
/// estimator, f32 — and measures them: the slow part (board builds, QEMU runs), apart from
/// the table, whose rows are then a function of the figures alone ([`board_rows`]).
fn measure(root: &Path, board: &Board) -> Result<Measured, String> {
    embedded::build(root, board, Path::new(INT8_BLOB), "", Image::Int8)?;
    let int8 = embedded::measure(board, &embedded::image(root, board.name, "", true))?;
    let est_tag = "-estimator";
    embedded::build(root, board, Path::new(INT8_BLOB), est_tag, Image::Estimator)?;
    let est = embedded::measure(board, &embedded::image(root, board.name, est_tag, true))?;
    embedded::build(root, board, Path::new(F32_BLOB), "-f32", Image::F32)?;
    let f32 = embedded::measure(board, &embedded::image(root, board.name, "-f32", true))?;
    let image = footprint(&embedded::image(root, board.name, "", !board.link))?;
    let est_image = footprint(&embedded::image(root, board.name, est_tag, !board.link))?;
    Ok(Measured {
        int8,
        est,
        f32,
        image,
        est_image,
    })
}

/// Figure `key` of a measurement image's report (0 when it did not report it). This and
/// the next two read the plain and the estimator image the same way.
fn figure(m: &BTreeMap<String, u64>, key: &str) -> u64 {
    m.get(key).copied().unwrap_or(0)
}

/// Figure `key`, a peak stack from reset, less the caller's frame (`main_frame_bytes`):
/// what the call alone used.
fn alone(m: &BTreeMap<String, u64>, key: &str) -> u64 {
    figure(m, key).saturating_sub(figure(m, "main_frame_bytes"))
}

/// The peak stack from reset of a measurement image: the deepest of from_blob, the step
/// loop and the frame handler.
fn peak_stack(m: &BTreeMap<String, u64>) -> u64 {
    figure(m, "from_blob_stack_bytes")
        .max(figure(m, "step_stack_bytes"))
        .max(figure(m, "frame_stack_bytes"))
}

/// Instructions per step of a timed loop (`key`), its observation generation subtracted.
fn per_step(m: &BTreeMap<String, u64>, key: &str, steps: f64) -> Option<f64> {
    let all = instructions(m, key, steps)?;
    Some(all - instructions(m, "observations_ticks", steps)?)
}

/// `v` to `d` decimals (`?` when it could not be measured).
fn fixed(v: Option<f64>, d: usize) -> String {
    v.map_or("?".into(), |v| format!("{v:.d$}"))
}

/// The table rows of one board, in order: the int8 image, the image behind the estimator,
/// the figures derived from them (one function per group, each short enough to read).
fn board_rows(board: &Board, m: &Measured) -> Vec<String> {
    let mut rows = int8_rows(board, m);
    rows.extend(estimator_rows(m));
    rows.extend(derived_rows(m));
    rows
}

/// The rows of the plain int8 image: footprint, stack, RAM, and the instruction counts of
/// the step (with the f32 step beside it), the kernel and the frame handler.
fn int8_rows(board: &Board, m: &Measured) -> Vec<String> {
    let (int8, steps) = (&m.int8, m.steps());
    let (i8s, f32s) = (
        per_step(int8, "steps_ticks", steps),
        per_step(&m.f32, "steps_ticks", steps),
    );
    vec![
        format!(
            "| {} ({}) | image | {} |",
            board.name, board.cpu, m.image.file
        ),
        format!(
            "| | flash: .text / .rodata / total | {} / {} / {} |",
            m.image.section(".text"),
            m.image.section(".rodata"),
            kib(m.image.flash)
        ),
        format!(
            "| | static RAM (.data + .bss + .uninit) | {} B |",
            m.image.ram
        ),
        format!(
            "| | peak stack from reset: from_blob / step / frame (measurement image) | {} / {} / {} B |",
            figure(int8, "from_blob_stack_bytes"),
            figure(int8, "step_stack_bytes"),
            figure(int8, "frame_stack_bytes")
        ),
        format!(
            "| | of which the caller's frame / from_blob / step / frame alone | {} / {} / {} / {} B |",
            figure(int8, "main_frame_bytes"),
            alone(int8, "from_blob_stack_bytes"),
            alone(int8, "step_stack_bytes"),
            alone(int8, "frame_stack_bytes")
        ),
        format!(
            "| | RAM: static + peak stack | {} |",
            kib(m.image.ram + peak_stack(int8))
        ),
        format!(
            "| | instructions per step: int8 / f32 | {} / {} |",
            fixed(i8s, 0),
            fixed(f32s, 0)
        ),
        format!(
            "| | instructions per MAC: int8 / f32 | {} / {} |",
            fixed(i8s.map(|v| v / MACS_PER_STEP), 2),
            fixed(f32s.map(|v| v / MACS_PER_STEP), 2)
        ),
        format!(
            "| | instructions per MAC, int8 kernel alone (128×128 layer) | {} |",
            fixed(
                int8.get("kernel_macs")
                    .and_then(|&n| instructions(int8, "kernel_ticks", n as f64)),
                2
            )
        ),
        format!(
            "| | int8 step: instructions in its matrix products (timed alone) / elsewhere | {} / {} |",
            fixed(instructions(int8, "products_ticks", steps), 0),
            fixed(
                i8s.zip(instructions(int8, "products_ticks", steps))
                    .map(|(all, products)| all - products),
                0
            )
        ),
        format!(
            "| | int8 kernel vs the portable kernel: outputs that differ | {} |",
            int8.get("kernel_mismatches")
                .map_or("?".into(), |n| n.to_string())
        ),
        format!(
            "| | instructions per frame handled (int8 step + decode/encode) | {} |",
            fixed(instructions(int8, "frames_ticks", steps), 0)
        ),
    ]
}

/// The rows of the int8 image behind the state estimator, each beside the plain image's
/// figure where the difference is the estimator's cost.
fn estimator_rows(m: &Measured) -> Vec<String> {
    let (est, steps) = (&m.est, m.steps());
    let est_step = per_step(est, "steps_ticks", steps);
    let i8s = per_step(&m.int8, "steps_ticks", steps);
    vec![
        format!(
            "| | behind the estimator ({}): flash .text / .rodata / total | {} / {} / {} (+{} B) |",
            m.est_image.file,
            m.est_image.section(".text"),
            m.est_image.section(".rodata"),
            kib(m.est_image.flash),
            m.est_image.flash.saturating_sub(m.image.flash)
        ),
        format!(
            "| | behind the estimator: int8 instructions per step, estimate + step + commanded | {} (+{}) |",
            fixed(est_step, 0),
            fixed(est_step.zip(i8s).map(|(e, p)| e - p), 0)
        ),
        format!(
            "| | behind the estimator: the estimator alone, estimate + commanded | {} |",
            fixed(per_step(est, "estimator_ticks", steps), 0)
        ),
        format!(
            "| | behind the estimator: instructions per frame handled (`Firmware::with_estimator`) | {} |",
            fixed(instructions(est, "frames_ticks", steps), 0)
        ),
        format!(
            "| | behind the estimator: peak stack from reset, from_blob / step loop / frame | {} / {} / {} B |",
            figure(est, "from_blob_stack_bytes"),
            figure(est, "step_stack_bytes"),
            figure(est, "frame_stack_bytes")
        ),
        format!(
            "| | of which the caller's frame / step loop / frame alone; the estimator's state | {} / {} / {} B; {} B |",
            figure(est, "main_frame_bytes"),
            alone(est, "step_stack_bytes"),
            alone(est, "frame_stack_bytes"),
            figure(est, "estimator_state_bytes")
        ),
        format!(
            "| | behind the estimator: RAM, static + peak stack | {} |",
            kib(m.est_image.ram + peak_stack(est))
        ),
    ]
}

/// The rows derived from the counts (microseconds at [`DERIVED_MHZ`]) and the SysTick
/// calibration they rest on.
fn derived_rows(m: &Measured) -> Vec<String> {
    let (int8, steps) = (&m.int8, m.steps());
    let est_step = per_step(&m.est, "steps_ticks", steps);
    let (i8s, f32s) = (
        per_step(int8, "steps_ticks", steps),
        per_step(&m.f32, "steps_ticks", steps),
    );
    vec![
        format!(
            "| | derived: int8 step behind the estimator at {DERIVED_MHZ} MHz | {} µs |",
            fixed(est_step.map(|v| v / DERIVED_MHZ), 0)
        ),
        format!(
            "| | derived: int8 / f32 step at {DERIVED_MHZ} MHz, 1 instruction per cycle | {} / {} µs |",
            fixed(i8s.map(|v| v / DERIVED_MHZ), 0),
            fixed(f32s.map(|v| v / DERIVED_MHZ), 0)
        ),
        format!(
            "| | SysTick calibration: instructions per tick | {} |",
            fixed(
                instructions(int8, "calibration_ticks", 1.0).map(|v| v / int8
                    .get("calibration_ticks")
                    .copied()
                    .unwrap_or(1)
                    as f64),
                2
            )
        ),
    ]
}

/// Builds and measures `boards` (all when empty) and prints the table.
///
/// # Errors
/// A build or a measurement failed.
pub fn run(root: &Path, boards: &[String]) -> Result<(), String> {
    embedded::setup(root)?;
    let mut rows = vec![
        "| board | figure | value |".to_string(),
        "|---|---|---|".to_string(),
    ];
    for board in BOARDS
        .iter()
        .filter(|b| boards.is_empty() || boards.iter().any(|n| n == b.name))
    {
        rows.extend(board_rows(board, &measure(root, board)?));
    }
    println!();
    for r in rows {
        println!("{r}");
    }
    println!(
        "\nInstruction counts: QEMU -icount shift=0 and SysTick (one tick per 40 instructions, \
         measured by the calibration loop), {} steps per window; MACs per step {MACS_PER_STEP}.",
        50
    );
    Ok(())
}
