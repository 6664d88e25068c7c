//! The int8 matrix-vector product for Arm cores with the DSP extension (Cortex-M4, M7):
//! two multiply-accumulates per instruction (`SMLAD`), bit-identical to the generic kernel.
//!
//! A word of four int8 weights `w0 w1 w2 w3` is split into two words of 16-bit lanes by
//! `SXTB16` (`w0, w2`) and `SXTB16 … ROR #8` (`w1, w3`); each is multiplied lane by lane
//! with a word of two i16 activations and both products are added to the accumulator by
//! one `SMLAD`. The activations are packed to match once per call (`x0, x2` and `x1, x3`
//! per group of four, [`pack`]), and four rows share each packed activation load.
//! Per four columns and four rows: 4 weight loads, 1 activation load pair, 8 `SXTB16`,
//! 8 `SMLAD`, and nothing else: the groups of a row are written out, not looped over
//! ([`dot4`]), so there is no index or loop test, and every load has a constant offset.
//! Each width of the network (28, 32, 128) is its own instance with its exact number of
//! groups.
//!
//! Why `asm!`, and so why this one module allows `unsafe`: stable Rust has no `SXTB16` or
//! `SMLAD` intrinsic (`core::arch::arm`'s DSP intrinsics are unstable and lack `SXTB16`),
//! and LLVM's parallel-DSP pass only forms `SMLAD` from pairs of sign-extended 16-bit
//! loads, never from int8 weights. The one `asm!` ([`mac4`]) is four register-to-register
//! instructions: no memory access, no stack, no control flow; loads and the loop stay in
//! Rust, where the compiler checks them.
//!
//! The activations stay on the host's i16 grid (`QuantAct`): quantising them to int8 would
//! let `SMLAD`-style kernels pack four per word, but would change the result, and the
//! target must compute exactly what the host computes. They are only re-ordered.
//!
//! Exactness: every product is an int8 weight (|w| ≤ 128) times an i16 activation
//! (|x| ≤ 32768; `QuantAct` writes at most 32767), so |w·x| ≤ 2²²; a row has at most
//! [`MAX_COLS`] = 128 columns (`arch`: the widest input is `FEATURE_DIM`; wider inputs
//! take the generic kernel), so every partial sum, and the sum, is at most
//! 128 · 2²² = 2²⁹ < 2³¹ in magnitude. `SMLAD` therefore never
//! wraps (nor sets the Q flag), the generic kernel's wrapping sums never wrap either, and
//! both compute the same exact integer; the f32 epilogue is the same function
//! ([`super::finish_row`]), so the outputs are bit-identical.
#![allow(unsafe_code)]

use core::arch::asm;
use core::sync::atomic::{Ordering, compiler_fence};

use super::{Le32, QuantAct, finish_row};

/// Widest input the kernel takes (`arch::FEATURE_DIM`).
pub const MAX_COLS: usize = 128;
/// Rows computed together, sharing each activation load.
const ROWS: usize = 4;

/// Four multiply-accumulates: `acc + w0·x0 + w1·x1 + w2·x2 + w3·x3` for the int8 weights
/// `w0..w3` of `w` (little-endian) and the activations packed by [`pack`] (`even` holds
/// `x0, x2`, `odd` holds `x1, x3`, as 16-bit lanes).
///
/// `SXTB16 t, w` sign-extends bytes 0 and 2 of `w` to the 16-bit lanes of `t`, `SXTB16
/// w, w, ROR #8` bytes 1 and 3; `SMLAD acc, t, even, acc` adds both lane products.
#[inline(always)]
fn mac4(acc: i32, w: u32, even: u32, odd: u32) -> i32 {
    let mut acc = acc;
    // SAFETY: four register-only instructions on the operands below (`w` and `t` are
    // scratch); no memory, no stack. `SMLAD` may set the sticky Q flag on overflow, so
    // flags are not declared preserved; the bound in the module doc rules overflow out.
    unsafe {
        asm!(
            "sxtb16 {t}, {w}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {acc}, {t}, {even}, {acc}",
            "smlad {acc}, {w}, {odd}, {acc}",
            acc = inout(reg) acc,
            w = inout(reg) w => _,
            t = out(reg) _,
            even = in(reg) even,
            odd = in(reg) odd,
            options(pure, nomem, nostack),
        );
    }
    acc
}

/// Activations of each group of four columns as the two words `SMLAD` pairs with the
/// `SXTB16` halves of a weight word: `[x0 | x2 << 16, x1 | x3 << 16]`, for the `G` groups
/// of a row (`G = C / 4`; groups past the input are zero, which the callers rule out).
#[inline(always)]
fn pack<const C: usize, const G: usize>(q: &[i16; C]) -> [[u32; 2]; G] {
    let lane = |v: i16| u32::from(v as u16);
    let groups = q.as_chunks::<4>().0;
    core::array::from_fn(|g| {
        groups.get(g).map_or([0; 2], |x| {
            [lane(x[0]) | lane(x[2]) << 16, lane(x[1]) | lane(x[3]) << 16]
        })
    })
}

/// Exact integer dot products of four rows with the packed activations, one group of four
/// columns of the four rows per step, every step written out: with no loop there is no
/// index, each load has a constant offset from the rows' address or the stack pointer, and
/// the accumulators stay in registers at every optimisation level, `opt-level = "s"`
/// included (which unrolls nothing itself).
#[inline(always)]
fn dot4<const C: usize, const G: usize>(rows: &[[u8; C]; ROWS], xp: &[[u32; 2]; G]) -> [i32; ROWS] {
    let mut acc = [0; ROWS];
    macro_rules! steps {
        ($($g:literal)*) => {$(
            if $g < G {
                // Emits nothing: keeps the compiler from hoisting the loads of later groups
                // above this one (to hide load latency), which runs out of registers and
                // spills accumulators.
                compiler_fence(Ordering::SeqCst);
                acc = group4(acc, column(rows, $g), packed(xp, $g));
            }
        )*};
    }
    steps!(0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24 25 26 27 28 29 30 31);
    const { assert!(MAX_COLS / 4 <= 32) };
    acc
}

/// The exact integer dot product of one row with the packed activations.
#[inline(always)]
fn dot1<const C: usize, const G: usize>(row: &[u8; C], xp: &[[u32; 2]; G]) -> i32 {
    let mut acc = 0;
    let mut g = 0;
    while g < G {
        let [even, odd] = packed(xp, g);
        acc = mac4(acc, word(row, g), even, odd);
        g += 1;
    }
    acc
}

/// One group of four columns of four rows.
#[inline(always)]
fn group4(acc: [i32; ROWS], w: [u32; ROWS], [even, odd]: [u32; 2]) -> [i32; ROWS] {
    let ([a0, a1, a2, a3], [w0, w1, w2, w3]) = (acc, w);
    [
        mac4(a0, w0, even, odd),
        mac4(a1, w1, even, odd),
        mac4(a2, w2, even, odd),
        mac4(a3, w3, even, odd),
    ]
}

/// Weight word `g` (columns `4g..4g + 4`) of each of the four rows.
#[inline(always)]
fn column<const C: usize>(rows: &[[u8; C]; ROWS], g: usize) -> [u32; ROWS] {
    let [r0, r1, r2, r3] = rows;
    [word(r0, g), word(r1, g), word(r2, g), word(r3, g)]
}

/// Weight word `g` of `row`, little-endian (0 past the row's end, which the callers'
/// loop bounds rule out, so the check compiles away).
#[inline(always)]
fn word<const C: usize>(row: &[u8; C], g: usize) -> u32 {
    row.as_chunks::<4>()
        .0
        .get(g)
        .map_or(0, |w| u32::from_le_bytes(*w))
}

/// Packed activation words of group `g` (zeros past the end, ruled out as in [`word`]).
#[inline(always)]
fn packed<const G: usize>(xp: &[[u32; 2]; G], g: usize) -> [u32; 2] {
    xp.get(g).copied().unwrap_or([0; 2])
}

/// [`super::matvec_i8`] with dual multiply-accumulates. The widths of the network (`arch`:
/// 28, 32 and 128 inputs) each get their exact group count, so the packed activations and
/// every loop have the size of the layer; any other width takes the generic kernel.
#[inline(always)]
pub fn matvec_i8<const C: usize, const ADD: bool>(
    w: &[u8],
    scale: &[Le32],
    b: &[Le32],
    x: &QuantAct<C>,
    y: &mut [f32],
) {
    match C {
        28 => layer::<C, 7, ADD>(w, scale, b, x, y),
        32 => layer::<C, 8, ADD>(w, scale, b, x, y),
        MAX_COLS => layer::<C, { MAX_COLS / 4 }, ADD>(w, scale, b, x, y),
        _ => super::matvec_i8_generic::<C, ADD>(w, scale, b, x, y),
    }
}

/// [`matvec_i8`] for a width of `G` groups of four (`C = 4 G`, or the generic kernel).
#[inline(always)]
fn layer<const C: usize, const G: usize, const ADD: bool>(
    w: &[u8],
    scale: &[Le32],
    b: &[Le32],
    x: &QuantAct<C>,
    y: &mut [f32],
) {
    if G * 4 != C || C > MAX_COLS {
        super::matvec_i8_generic::<C, ADD>(w, scale, b, x, y);
        return;
    }
    let xp = pack::<C, G>(&x.q);
    let rows = w.as_chunks::<C>().0;
    let n = rows.len().min(scale.len()).min(b.len()).min(y.len());
    let (Some(rows), Some(scale), Some(b), Some(y)) =
        (rows.get(..n), scale.get(..n), b.get(..n), y.get_mut(..n))
    else {
        return;
    };
    let (rq, rr) = rows.as_chunks::<ROWS>();
    let (sq, sr) = scale.as_chunks::<ROWS>();
    let (bq, br) = b.as_chunks::<ROWS>();
    let (yq, yr) = y.as_chunks_mut::<ROWS>();
    for (((r, s), b), y) in rq.iter().zip(sq).zip(bq).zip(yq) {
        // By name, not by a loop over the four: at "s" such a loop is not unrolled and the
        // accumulators would go through the stack.
        let [a0, a1, a2, a3] = dot4::<C, G>(r, &xp);
        let ([s0, s1, s2, s3], [b0, b1, b2, b3], [y0, y1, y2, y3]) = (s, b, y);
        finish_row::<ADD>(a0, s0, b0, x.scale, y0);
        finish_row::<ADD>(a1, s1, b1, x.scale, y1);
        finish_row::<ADD>(a2, s2, b2, x.scale, y2);
        finish_row::<ADD>(a3, s3, b3, x.scale, y3);
    }
    for (((r, s), b), y) in rr.iter().zip(sr).zip(br).zip(yr) {
        let acc = dot1::<C, G>(r, &xp);
        finish_row::<ADD>(acc, s, b, x.scale, y);
    }
}
