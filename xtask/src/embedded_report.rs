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

/// Flash (vector table, code, read-only data, initialised data) and static RAM of an ELF
/// image, with its sections.
fn footprint(elf: &Path) -> Result<(BTreeMap<String, u64>, u64, u64), String> {
    let s = embedded::sections(elf)?;
    let size = |names: &[&str]| names.iter().map(|n| s.get(*n).copied().unwrap_or(0)).sum();
    let flash: u64 = size(&[".vector_table", ".text", ".rodata", ".data"]);
    let ram: u64 = size(&[".data", ".bss", ".uninit"]);
    Ok((s, flash, ram))
}

/// Builds the link and measurement images of `board` — int8, int8 behind the state
/// estimator, f32 — and measures them.
fn measure(root: &Path, board: &Board) -> Result<Vec<String>, String> {
    embedded::build(root, board, Path::new(INT8_BLOB), "", Image::Int8)?;
    let int8 = embedded::measure(board, &embedded::image(root, board.name, "", true))?;
    let est_tag = "-estimator";
    embedded::build(root, board, Path::new(INT8_BLOB), est_tag, Image::Estimator)?;
    let est = embedded::measure(board, &embedded::image(root, board.name, est_tag, true))?;
    embedded::build(root, board, Path::new(F32_BLOB), "-f32", Image::F32)?;
    let f32 = embedded::measure(board, &embedded::image(root, board.name, "-f32", true))?;
    let elf = embedded::image(root, board.name, "", !board.link);
    let (s, flash, ram) = footprint(&elf)?;
    let est_elf = embedded::image(root, board.name, est_tag, !board.link);
    let (es, est_flash, est_ram) = footprint(&est_elf)?;
    let steps = int8.get("steps").copied().unwrap_or(1) as f64;
    // A timed loop's instructions per step, its observation generation subtracted.
    let per_step_of = |m: &BTreeMap<String, u64>, key: &str| {
        let all = instructions(m, key, steps)?;
        Some(all - instructions(m, "observations_ticks", steps)?)
    };
    let per_step = |m: &BTreeMap<String, u64>| per_step_of(m, "steps_ticks");
    let frame = instructions(&int8, "frames_ticks", steps);
    let fmt = |v: Option<f64>, d: usize| v.map_or("?".into(), |v| format!("{v:.d$}"));
    let peak = |k: &str| int8.get(k).copied().unwrap_or(0);
    let stack = peak("from_blob_stack_bytes")
        .max(peak("step_stack_bytes"))
        .max(peak("frame_stack_bytes"));
    let (i8s, f32s) = (per_step(&int8), per_step(&f32));
    let est_step = per_step(&est);
    let est_peak = |k: &str| est.get(k).copied().unwrap_or(0);
    let est_stack = est_peak("from_blob_stack_bytes")
        .max(est_peak("step_stack_bytes"))
        .max(est_peak("frame_stack_bytes"));
    Ok(vec![
        format!(
            "| {} ({}) | image | {} |",
            board.name,
            board.cpu,
            elf.file_name().and_then(|n| n.to_str()).unwrap_or("?")
        ),
        format!(
            "| | flash: .text / .rodata / total | {} / {} / {} |",
            s.get(".text").copied().unwrap_or(0),
            s.get(".rodata").copied().unwrap_or(0),
            kib(flash)
        ),
        format!("| | static RAM (.data + .bss + .uninit) | {ram} B |"),
        format!(
            "| | peak stack from reset: from_blob / step / frame (measurement image) | {} / {} / {} B |",
            peak("from_blob_stack_bytes"),
            peak("step_stack_bytes"),
            peak("frame_stack_bytes")
        ),
        format!(
            "| | of which the caller's frame / from_blob / step / frame alone | {} / {} / {} / {} B |",
            peak("main_frame_bytes"),
            peak("from_blob_stack_bytes").saturating_sub(peak("main_frame_bytes")),
            peak("step_stack_bytes").saturating_sub(peak("main_frame_bytes")),
            peak("frame_stack_bytes").saturating_sub(peak("main_frame_bytes"))
        ),
        format!("| | RAM: static + peak stack | {} |", kib(ram + stack)),
        format!(
            "| | instructions per step: int8 / f32 | {} / {} |",
            fmt(i8s, 0),
            fmt(f32s, 0)
        ),
        format!(
            "| | instructions per MAC: int8 / f32 | {} / {} |",
            fmt(i8s.map(|v| v / MACS_PER_STEP), 2),
            fmt(f32s.map(|v| v / MACS_PER_STEP), 2)
        ),
        format!(
            "| | instructions per MAC, int8 kernel alone (128×128 layer) | {} |",
            fmt(
                int8.get("kernel_macs").and_then(|&n| instructions(
                    &int8,
                    "kernel_ticks",
                    n as f64
                )),
                2
            )
        ),
        format!(
            "| | int8 step: instructions in its matrix products (timed alone) / elsewhere | {} / {} |",
            fmt(instructions(&int8, "products_ticks", steps), 0),
            fmt(
                i8s.zip(instructions(&int8, "products_ticks", steps))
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
            fmt(frame, 0)
        ),
        format!(
            "| | behind the estimator ({}): flash .text / .rodata / total | {} / {} / {} (+{} B) |",
            est_elf.file_name().and_then(|n| n.to_str()).unwrap_or("?"),
            es.get(".text").copied().unwrap_or(0),
            es.get(".rodata").copied().unwrap_or(0),
            kib(est_flash),
            est_flash.saturating_sub(flash)
        ),
        format!(
            "| | behind the estimator: int8 instructions per step, estimate + step + commanded | {} (+{}) |",
            fmt(est_step, 0),
            fmt(est_step.zip(i8s).map(|(e, p)| e - p), 0)
        ),
        format!(
            "| | behind the estimator: the estimator alone, estimate + commanded | {} |",
            fmt(per_step_of(&est, "estimator_ticks"), 0)
        ),
        format!(
            "| | behind the estimator: instructions per frame handled (`Firmware::with_estimator`) | {} |",
            fmt(instructions(&est, "frames_ticks", steps), 0)
        ),
        format!(
            "| | behind the estimator: peak stack from reset, from_blob / step loop / frame | {} / {} / {} B |",
            est_peak("from_blob_stack_bytes"),
            est_peak("step_stack_bytes"),
            est_peak("frame_stack_bytes")
        ),
        format!(
            "| | of which the caller's frame / step loop / frame alone; the estimator's state | {} / {} / {} B; {} B |",
            est_peak("main_frame_bytes"),
            est_peak("step_stack_bytes").saturating_sub(est_peak("main_frame_bytes")),
            est_peak("frame_stack_bytes").saturating_sub(est_peak("main_frame_bytes")),
            est_peak("estimator_state_bytes")
        ),
        format!(
            "| | behind the estimator: RAM, static + peak stack | {} |",
            kib(est_ram + est_stack)
        ),
        format!(
            "| | derived: int8 step behind the estimator at {DERIVED_MHZ} MHz | {} µs |",
            fmt(est_step.map(|v| v / DERIVED_MHZ), 0)
        ),
        format!(
            "| | derived: int8 / f32 step at {DERIVED_MHZ} MHz, 1 instruction per cycle | {} / {} µs |",
            fmt(i8s.map(|v| v / DERIVED_MHZ), 0),
            fmt(f32s.map(|v| v / DERIVED_MHZ), 0)
        ),
        format!(
            "| | SysTick calibration: instructions per tick | {} |",
            fmt(
                instructions(&int8, "calibration_ticks", 1.0).map(|v| v / int8
                    .get("calibration_ticks")
                    .copied()
                    .unwrap_or(1)
                    as f64),
                2
            )
        ),
    ])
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
        rows.extend(measure(root, board)?);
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
