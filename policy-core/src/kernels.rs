//! Matrix-vector products and activations, written so LLVM vectorises them.
//!
//! Weights are read straight from the blob: f32 as little-endian 4-byte groups (one
//! unaligned load each on little-endian targets, so zero copy costs nothing there), int8 as
//! bytes. Dot products keep 16 independent lane accumulators: integer sums may be reordered
//! freely, and for f32 the fixed lane order makes the result deterministic and
//! vectorisable without fast-math. No function here can panic: every loop is a `zip` over
//! chunks, so a short slice only shortens the loop.

/// A little-endian f32 as stored in a blob.
pub type Le32 = [u8; 4];

const LANES: usize = 16;

#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
mod dsp;

/// Scale of the i16 activation grid: `x ≈ q · max|x| / ACT_Q_MAX`.
pub const ACT_Q_MAX: f32 = 32767.0;

#[inline(always)]
pub(crate) fn le(b: &Le32) -> f32 {
    f32::from_le_bytes(*b)
}

/// Dot product of a row of little-endian f32 weights with `x`.
///
/// Out of line on purpose: inlined into the row loop, LLVM vectorises across rows with
/// broadcast inputs spilled to an 800-byte stack frame, which is both slower and too big.
#[inline(never)]
pub fn dot_f32(row: &[Le32], x: &[f32]) -> f32 {
    let (rc, rt) = row.as_chunks::<LANES>();
    let (xc, xt) = x.as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for (w, v) in rc.iter().zip(xc) {
        for k in 0..LANES {
            acc[k] += le(&w[k]) * v[k];
        }
    }
    let mut tail = 0.0f32;
    for (w, v) in rt.iter().zip(xt) {
        tail += le(w) * v;
    }
    sum_lanes(acc) + tail
}

#[inline(always)]
fn sum_lanes(a: [f32; LANES]) -> f32 {
    // Pairwise, fixed order: vectorises and rounds the same on every target.
    let mut h = [0.0f32; 8];
    for k in 0..8 {
        h[k] = a[k] + a[k + 8];
    }
    let q = [h[0] + h[4], h[1] + h[5], h[2] + h[6], h[3] + h[7]];
    (q[0] + q[2]) + (q[1] + q[3])
}

/// Dot product of a row of int8 weights with i16 activations, exact in i32.
///
/// Full 16-column chunks first; a partial last chunk (28 = 16 + 12) is done as one more
/// full chunk over the row's last 16 bytes against `last`, which holds the matching
/// activations with the already-counted columns zeroed. Every row is then whole vectors,
/// no scalar tail. |w| ≤ 128 and |q| ≤ 32767 bound each product by 2²², so rows of up to
/// 512 columns cannot overflow; the wrapping operations only keep debug builds free of
/// overflow checks.
#[inline(always)]
pub fn dot_i8(row: &[u8], x: &[i16], last: &[i16; LANES]) -> i32 {
    let (rc, _) = row.as_chunks::<LANES>();
    let (xc, _) = x.as_chunks::<LANES>();
    let mut acc = [0i32; LANES];
    for (w, v) in rc.iter().zip(xc) {
        for k in 0..LANES {
            acc[k] = acc[k].wrapping_add((w[k] as i8 as i32).wrapping_mul(v[k] as i32));
        }
    }
    if !row.len().is_multiple_of(LANES)
        && let Some(w) = row.last_chunk::<LANES>()
    {
        for k in 0..LANES {
            acc[k] = acc[k].wrapping_add((w[k] as i8 as i32).wrapping_mul(last[k] as i32));
        }
    }
    acc.iter().fold(0i32, |a, &b| a.wrapping_add(b))
}

/// The activations `dot_i8` pairs with a row's last 16 bytes when `C` is not a multiple
/// of 16: the last 16 of `x`, with the ones already covered by full chunks set to 0.
#[inline(always)]
pub fn last_window<const C: usize>(x: &[i16; C]) -> [i16; LANES] {
    let tail = C % LANES;
    let mut last = [0i16; LANES];
    if let Some(xl) = x.last_chunk::<LANES>() {
        for (k, (d, s)) in last.iter_mut().zip(xl).enumerate() {
            *d = if k >= LANES - tail { *s } else { 0 };
        }
    }
    last
}

/// Activations quantised to i16 with one scale for the whole vector.
#[derive(Clone, Copy, Debug)]
pub struct QuantAct<const C: usize> {
    /// `round(x / scale)`, in `[-32767, 32767]`.
    pub q: [i16; C],
    /// Step of the grid (`max|x| / 32767`); 0 when `x` is all zeros.
    pub scale: f32,
}

impl<const C: usize> QuantAct<C> {
    /// All zeros; what the f32 path passes where it needs no quantised input.
    pub const ZERO: Self = QuantAct {
        q: [0; C],
        scale: 0.0,
    };

    /// Quantises finite `x` symmetrically to 16 bits. The relative error of each element is
    /// at most `1 / 65534` of `max|x|`, far below the int8 weight error.
    #[inline(always)]
    pub fn new(x: &[f32; C]) -> Self {
        let mut a = Self::ZERO;
        a.set(x);
        a
    }

    /// [`QuantAct::new`] in place.
    #[inline(always)]
    pub fn set(&mut self, x: &[f32; C]) {
        let m = max_abs(x);
        if m <= 0.0 || !m.is_finite() {
            *self = Self::ZERO;
            return;
        }
        let inv = ACT_Q_MAX / m;
        // Four at a time, written out: `opt-level = "s"` (the board image) unrolls nothing,
        // and the loop would cost as much as the arithmetic.
        let (dq, dr) = self.q.as_chunks_mut::<4>();
        let (xq, xr) = x.as_chunks::<4>();
        for ([d0, d1, d2, d3], [x0, x1, x2, x3]) in dq.iter_mut().zip(xq) {
            (*d0, *d1) = (quantise(*x0, inv), quantise(*x1, inv));
            (*d2, *d3) = (quantise(*x2, inv), quantise(*x3, inv));
        }
        for (d, &v) in dr.iter_mut().zip(xr) {
            *d = quantise(v, inv);
        }
        self.scale = m / ACT_Q_MAX;
    }
}

/// `max |x|` over `x`, from 0: the fold `m = if |v| > m { |v| } else { m }` in element
/// order, four elements per iteration (the same comparisons in the same order).
///
/// `a > m` rather than `f32::max`: the same result (a NaN never compares greater, and `max`
/// ignores NaN too), without `max`'s NaN handling, which costs Cortex-M4 FPUs (no VMAXNM)
/// several instructions per element.
#[inline(always)]
fn max_abs<const C: usize>(x: &[f32; C]) -> f32 {
    let up = |m: f32, v: f32| {
        let a = v.abs();
        if a > m { a } else { m }
    };
    let (xq, xr) = x.as_chunks::<4>();
    let m = xq
        .iter()
        .fold(0.0f32, |m, &[a, b, c, d]| up(up(up(up(m, a), b), c), d));
    xr.iter().fold(m, |m, &v| up(m, v))
}

/// One activation on the i16 grid: `v · inv` rounded half away from zero, saturated to
/// the i16 range (NaN to 0).
///
/// `(r as i32).clamp(-32768, 32767) as i16` is `r as i16` for every f32 `r`: both round
/// toward zero and saturate (a NaN gives 0), and clamping the i32 to the i16 range after
/// saturating to the i32 range is saturating to the i16 range (checked for all 2³² values
/// by `tests/quantiser.rs`). It is written so because on Cortex-M `as i32` is one `VCVT`
/// (which saturates and maps NaN to 0 itself) and the clamp one `SSAT`, where `as i16`
/// costs three compares.
#[inline(always)]
pub fn quantise(v: f32, inv: f32) -> i16 {
    let t = v * inv;
    let r = t + 0.5f32.copysign(t);
    (r as i32).clamp(i16::MIN as i32, i16::MAX as i32) as i16
}

/// Whether every element is finite: `x.iter().all(|v| v.is_finite())`, without a compare
/// and branch per element.
///
/// A float is infinite or NaN exactly when its exponent field `e = bits & 0x7f80_0000` is
/// all ones, and `e + 2²³` reaches bit 31 exactly then (`e ≤ 0x7f80_0000`), so the OR of
/// `e + 2²³` over `x` has bit 31 set exactly when some element is not finite (checked
/// for all 2³² values by `tests/quantiser.rs`).
#[inline(always)]
pub fn all_finite(x: &[f32]) -> bool {
    const EXP: u32 = 0x7f80_0000;
    let flag = |v: &f32| (v.to_bits() & EXP) + (1 << 23);
    let (xq, xr) = x.as_chunks::<4>();
    let any = xq.iter().fold(0, |a, [p, q, r, s]| {
        a | flag(p) | flag(q) | flag(r) | flag(s)
    });
    let any = xr.iter().fold(any, |a, v| a | flag(v));
    any & (1 << 31) == 0
}

/// `y = W x + b` (or `y += W x + b` when `ADD`) with f32 weights, `W` row-major `[y.len()][C]`.
#[inline(always)]
pub fn matvec_f32<const C: usize, const ADD: bool>(
    w: &[Le32],
    b: &[Le32],
    x: &[f32; C],
    y: &mut [f32],
) {
    const { assert!(C > 0) };
    for ((yr, row), br) in y.iter_mut().zip(w.chunks_exact(C)).zip(b) {
        let v = le(br) + dot_f32(row, x);
        *yr = if ADD { *yr + v } else { v };
    }
}

/// `y = W x + b` (or `y += …` when `ADD`) with int8 weights and one f32 scale per row.
///
/// The integer dot product is exact; the scales of the row and of `x` are applied once per
/// row, so the only rounding is the int8 weight grid and the i16 activation grid. On Arm
/// cores with the DSP extension (Cortex-M4, M7) the dot products use the dual
/// multiply-accumulate kernel (`dsp`); everywhere else [`matvec_i8_generic`]. Both give
/// the same bits.
///
/// Kept out of line: inlined next to the quantiser, LLVM forwards the activations as i32
/// and loses the i16×i16→i32 multiply-add pattern (`pmaddwd`), costing 4× the instructions.
#[inline(never)]
pub fn matvec_i8<const C: usize, const ADD: bool>(
    w: &[u8],
    scale: &[Le32],
    b: &[Le32],
    x: &QuantAct<C>,
    y: &mut [f32],
) {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    dsp::matvec_i8::<C, ADD>(w, scale, b, x, y);
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    matvec_i8_generic::<C, ADD>(w, scale, b, x, y);
}

/// [`matvec_i8`] in portable Rust (16 lane accumulators, vectorised by LLVM): the host's
/// kernel, and the reference the DSP kernel is checked against on the target.
#[inline(always)]
pub fn matvec_i8_generic<const C: usize, const ADD: bool>(
    w: &[u8],
    scale: &[Le32],
    b: &[Le32],
    x: &QuantAct<C>,
    y: &mut [f32],
) {
    const { assert!(C >= LANES) };
    let last = last_window(&x.q);
    for (((yr, row), sr), br) in y.iter_mut().zip(w.chunks_exact(C)).zip(scale).zip(b) {
        finish_row::<ADD>(dot_i8(row, &x.q, &last), sr, br, x.scale, yr);
    }
}

/// One output of an int8 layer from its exact integer dot product: the row's bias plus
/// row scale × activation scale × `acc`. Every int8 kernel ends here, so they round alike.
#[inline(always)]
fn finish_row<const ADD: bool>(acc: i32, sr: &Le32, br: &Le32, x_scale: f32, yr: &mut f32) {
    let v = le(br) + (le(sr) * x_scale) * acc as f32;
    *yr = if ADD { *yr + v } else { v };
}

/// ELU with α = 1 (PyTorch's default), via `expm1` for accuracy near zero.
#[inline(always)]
pub fn elu(x: f32) -> f32 {
    if x > 0.0 { x } else { libm::expm1f(x) }
}

/// Logistic sigmoid; saturates to exactly 0 or 1 instead of overflowing.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// Hyperbolic tangent.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    libm::tanhf(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le_row(v: &[f32]) -> [[u8; 4]; 40] {
        let mut out = [[0u8; 4]; 40];
        for (o, x) in out.iter_mut().zip(v) {
            *o = x.to_le_bytes();
        }
        out
    }

    #[test]
    fn dot_f32_matches_naive_sum_for_all_tail_lengths() {
        let mut w = [0.0f32; 40];
        let mut x = [0.0f32; 40];
        for i in 0..40 {
            w[i] = (i as f32 * 0.37).sin();
            x[i] = (i as f32 * 0.91).cos();
        }
        let rows = le_row(&w);
        for n in 0..=40 {
            let naive: f32 = w[..n].iter().zip(&x[..n]).map(|(a, b)| a * b).sum();
            let got = dot_f32(&rows[..n], &x[..n]);
            assert!((got - naive).abs() < 1e-5, "n={n}: {got} vs {naive}");
        }
    }

    #[test]
    fn matvec_i8_is_exact_for_every_supported_width() {
        fn check<const C: usize>() {
            let rows = 3;
            let mut w = [0u8; 3 * 40];
            let mut x = [0i16; C];
            for (i, v) in w.iter_mut().enumerate() {
                *v = (i as u8).wrapping_mul(37).wrapping_add(128);
            }
            w[0] = 0x80; // -128, the one value symmetric quantisation never writes
            for (i, v) in x.iter_mut().enumerate() {
                *v = if i.is_multiple_of(3) {
                    i16::MAX
                } else {
                    -(i as i16) * 800
                };
            }
            let q = QuantAct { q: x, scale: 1.0 };
            let one = [1.0f32.to_le_bytes(); 3];
            let zero = [0.0f32.to_le_bytes(); 3];
            let mut y = [0.0f32; 3];
            matvec_i8::<C, false>(&w[..rows * C], &one, &zero, &q, &mut y);
            for r in 0..rows {
                let naive: i64 = (0..C)
                    .map(|j| (w[r * C + j] as i8 as i64) * x[j] as i64)
                    .sum();
                let rel = (y[r] as f64 - naive as f64).abs() / (naive as f64).abs().max(1.0);
                assert!(rel < 1e-6, "C={C} row {r}: {} vs {naive}", y[r]);
                let exact = dot_i8(&w[r * C..(r + 1) * C], &x, &last_window(&x));
                assert_eq!(exact as i64, naive, "C={C} row {r}");
            }
        }
        check::<16>();
        check::<17>();
        check::<28>();
        check::<32>();
        check::<40>();
    }

    #[test]
    fn activation_quantisation_error_is_within_half_a_step() {
        let mut x = [0.0f32; 28];
        for (i, v) in x.iter_mut().enumerate() {
            *v = (i as f32 - 13.5) * 0.173;
        }
        let q = QuantAct::new(&x);
        // `a > m` rather than `f32::max`: the same result (a NaN never compares greater,
        // and `max` ignores NaN too), without `max`'s NaN handling, which costs Cortex-M4
        // FPUs (no VMAXNM) several instructions per element.
        let m = x.iter().fold(0.0f32, |m, v| {
            let a = v.abs();
            if a > m { a } else { m }
        });
        assert_eq!(q.scale, m / ACT_Q_MAX);
        for (v, &qi) in x.iter().zip(&q.q) {
            assert!((qi as f32 * q.scale - v).abs() <= 0.5 * q.scale * 1.0001);
        }
        assert_eq!(q.q[0], -32767);
        assert_eq!(QuantAct::new(&[0.0f32; 4]).scale, 0.0);
    }

    #[test]
    fn matvec_i8_applies_row_and_activation_scales() {
        // Two rows of 16: [1,1,...] scale 0.5 and [-2,...] scale 0.25, bias 1 and -1.
        let mut w = [0u8; 32];
        w[..16].fill(1);
        w[16..].fill((-2i8) as u8);
        let scale = [0.5f32.to_le_bytes(), 0.25f32.to_le_bytes()];
        let b = [1.0f32.to_le_bytes(), (-1.0f32).to_le_bytes()];
        let x = QuantAct::new(&[1.0f32; 16]);
        let mut y = [0.0f32; 2];
        matvec_i8::<16, false>(&w, &scale, &b, &x, &mut y);
        assert!((y[0] - (1.0 + 0.5 * 16.0)).abs() < 1e-4);
        assert!((y[1] - (-1.0 - 0.25 * 2.0 * 16.0)).abs() < 1e-4);
        matvec_i8::<16, true>(&w, &scale, &b, &x, &mut y);
        assert!((y[0] - 18.0).abs() < 1e-4);
    }

    #[test]
    fn activations_match_reference_values() {
        // (x, elu, sigmoid, tanh) from the closed forms evaluated in f64.
        let table = [
            (0.0f32, 0.0f32, 0.5f32, 0.0f32),
            (1.0, 1.0, 0.731_058_6, 0.761_594_2),
            (-1.0, -0.632_120_56, 0.268_941_43, -0.761_594_2),
            (-20.0, -0.999_999_998, 2.061_153_6e-9, -1.0),
        ];
        for (x, e, s, t) in table {
            assert!((elu(x) - e).abs() < 1e-7, "elu({x})");
            assert!((sigmoid(x) - s).abs() < 1e-7, "sigmoid({x})");
            assert!((tanh(x) - t).abs() < 1e-7, "tanh({x})");
        }
        assert_eq!(sigmoid(-200.0), 0.0);
        assert_eq!(sigmoid(200.0), 1.0);
    }
}
