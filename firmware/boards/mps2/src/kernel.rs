//! The int8 matrix-vector kernel on the target, for the measurement image: its exactness
//! against the portable kernel (`policy_core::kernels::matvec_i8_generic`, the host's
//! arithmetic) and its instruction count alone.
//!
//! On the M4 and M7 `matvec_i8` is the dual multiply-accumulate kernel; on the M3 and M0
//! it is the generic one, and the check compares it with itself.

use core::hint::black_box;

use policy_core::kernels::{Le32, QuantAct, matvec_i8, matvec_i8_generic};

/// Rows of the widest layer (`FEATURE_DIM`); the timed layer is `TIMED_ROWS × 128`.
pub const TIMED_ROWS: usize = 128;
/// Columns of the timed layer.
pub const TIMED_COLS: usize = 128;
const CHECK_ROWS: usize = 9;

/// Weights with every byte value, -128 (`0x80`) included, in changing positions; row 0 is
/// all -128 and row 1 all 127, the largest products the bound in the kernel allows.
static WEIGHTS: [u8; CHECK_ROWS * 128] = weights();

const fn weights() -> [u8; CHECK_ROWS * 128] {
    let mut w = [0u8; CHECK_ROWS * 128];
    let mut i = 0;
    while i < w.len() {
        let (r, j) = (i / 128, i % 128);
        w[i] = match r {
            0 => 0x80,
            1 => 0x7f,
            _ => ((j * 37 + r * 11) % 256) as u8,
        };
        i += 1;
    }
    w
}

/// Activations: full-scale with alternating signs (`alternate`), or a ramp through zero.
fn activations<const C: usize>(alternate: bool) -> QuantAct<C> {
    let mut q = QuantAct::<C>::ZERO;
    for (j, v) in q.q.iter_mut().enumerate() {
        *v = if alternate {
            if j % 3 == 0 { -32767 } else { 32767 }
        } else {
            ((j as i32 - (C / 2) as i32) * 911).clamp(-32767, 32767) as i16
        };
    }
    q.scale = 1.0 / 32767.0;
    q
}

/// Outputs of the two kernels that differ in any bit, for `rows` rows of width `C`
/// (accumulating into `y` when `ADD`).
#[inline(never)]
fn mismatches_for<const C: usize, const ADD: bool>(rows: usize, alternate: bool) -> u32 {
    let x = activations::<C>(alternate);
    let w = WEIGHTS.get(..rows * C).unwrap_or(&[]);
    let scale: [Le32; CHECK_ROWS] = core::array::from_fn(|r| (0.01 * (r + 1) as f32).to_le_bytes());
    let bias: [Le32; CHECK_ROWS] = core::array::from_fn(|r| (r as f32 - 4.0).to_le_bytes());
    let (s, b) = (
        scale.get(..rows).unwrap_or(&[]),
        bias.get(..rows).unwrap_or(&[]),
    );
    let mut fast = [0.5f32; CHECK_ROWS];
    let mut slow = [0.5f32; CHECK_ROWS];
    let (Some(f), Some(g)) = (fast.get_mut(..rows), slow.get_mut(..rows)) else {
        return 1;
    };
    matvec_i8::<C, ADD>(black_box(w), s, b, black_box(&x), f);
    matvec_i8_generic::<C, ADD>(w, s, b, &x, g);
    fast.iter()
        .zip(&slow)
        .map(|(f, s)| u32::from(f.to_bits() != s.to_bits()))
        .sum()
}

/// Outputs in which the target's `matvec_i8` differs from the generic kernel, for every
/// layer shape of the network (width 28, 32 and 128; accumulating at width 32, as the
/// LSTM's recurrent half does), 1 to 9 rows (every remainder of the row blocking), and
/// extreme and ordinary activations. 0 means bit-identical.
pub fn mismatches() -> u32 {
    let mut bad = 0;
    for rows in 1..=CHECK_ROWS {
        for alternate in [false, true] {
            bad += mismatches_for::<28, false>(rows, alternate);
            bad += mismatches_for::<32, false>(rows, alternate);
            bad += mismatches_for::<32, true>(rows, alternate);
            bad += mismatches_for::<128, false>(rows, alternate);
        }
    }
    bad
}

/// Runs the `TIMED_ROWS × TIMED_COLS` layer once on `w` (any bytes: the kernel's cost does
/// not depend on the values). Out of line so every run is one call, as in a step.
#[inline(never)]
pub fn timed_layer(w: &[u8], x: &QuantAct<TIMED_COLS>, y: &mut [f32; TIMED_ROWS]) {
    const ONE: [Le32; TIMED_ROWS] = [[0, 0, 0x80, 0x3f]; TIMED_ROWS];
    const ZERO: [Le32; TIMED_ROWS] = [[0; 4]; TIMED_ROWS];
    matvec_i8::<TIMED_COLS, false>(black_box(w), &ONE, &ZERO, black_box(x), y);
}

/// Activations for [`timed_layer`].
pub fn timed_input() -> QuantAct<TIMED_COLS> {
    activations::<TIMED_COLS>(false)
}

/// Inputs of [`step_products`]: activations of each width the step's layers read.
pub struct StepInputs {
    obs: QuantAct<28>,
    features: QuantAct<128>,
    hidden: QuantAct<32>,
}

/// Activations for [`step_products`].
pub fn step_inputs() -> StepInputs {
    StepInputs {
        obs: activations(false),
        features: activations(true),
        hidden: activations(false),
    }
}

/// The int8 matrix products of one deterministic deployed step, with the shapes and in the
/// order `Policy::step` runs them (features 28→128 and 128→128, the LSTM's input and
/// recurrent halves, actor, critic, one head's mean), on weights `w` (any bytes, at least
/// 128 × 128). Timing it beside the step splits the step into products and the rest.
#[inline(never)]
pub fn step_products(w: &[u8], x: &StepInputs, y: &mut [f32; TIMED_ROWS]) {
    const S: [Le32; TIMED_ROWS] = [[0, 0, 0x80, 0x3f]; TIMED_ROWS];
    let w = black_box(w);
    let (y128, y64, y5, y3, y1) = (
        &mut y[..],
        &mut [0.0f32; 64],
        &mut [0.0f32; 5],
        &mut [0.0f32; 3],
        &mut [0.0f32; 1],
    );
    matvec_i8::<28, false>(w, &S, &S, black_box(&x.obs), y128);
    matvec_i8::<128, false>(w, &S, &S, black_box(&x.features), y128);
    for _ in 0..2 {
        matvec_i8::<128, false>(w, &S, &S, black_box(&x.features), y64);
        matvec_i8::<32, true>(w, &S, &S, black_box(&x.hidden), y64);
    }
    matvec_i8::<32, false>(w, &S, &S, black_box(&x.hidden), y3);
    matvec_i8::<32, false>(w, &S, &S, black_box(&x.hidden), y1);
    matvec_i8::<128, false>(w, &S, &S, black_box(&x.features), y5);
    black_box((y64, y5, y3, y1));
}
