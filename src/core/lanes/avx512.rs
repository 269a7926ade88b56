//! The 8-lane kernels with AVX-512: one lane vector is one 512-bit register, so an 8-lane
//! block runs on half as many vector instructions as with 256-bit ones (LLVM's default width
//! for this CPU), and the 32 registers hold larger tiles.
//!
//! Bit for bit the kernels of the parent module: each lane computes `c.mul_add(x, acc)` —
//! one fused multiply-add, the same rounding — with terms in the same order, and the gradient
//! sums add the lanes in order at the end. Only the register tiling differs, and a tile's
//! entries do not interact.

use super::{Init, LaneView};
use std::arch::x86_64::{
    __m512d, _mm512_fmadd_pd, _mm512_loadu_pd, _mm512_set1_pd, _mm512_setzero_pd, _mm512_storeu_pd,
};

// Every function has `#[target_feature(enable = "avx512f")]`; the entry points ([`gemv`],
// [`add_gt_a`]) are `unsafe` for that reason alone, and are called only by the AVX-512 build
// of the parent module's kernels, which runs only where the CPU has avx512f
// ([`super::Kernels::active`]).
//
// SAFETY (every `unsafe` block below): the loads and stores go through references to
// exactly 8 f64.

#[target_feature(enable = "avx512f")]
#[inline]
fn zero() -> __m512d {
    _mm512_setzero_pd()
}

#[target_feature(enable = "avx512f")]
#[inline]
fn splat(x: f64) -> __m512d {
    _mm512_set1_pd(x)
}

/// a · b + c per lane, rounded once (f64::mul_add).
#[target_feature(enable = "avx512f")]
#[inline]
fn fma(a: __m512d, b: __m512d, c: __m512d) -> __m512d {
    _mm512_fmadd_pd(a, b, c)
}

#[target_feature(enable = "avx512f")]
#[inline]
fn load(v: &[f64; 8]) -> __m512d {
    unsafe { _mm512_loadu_pd(v.as_ptr()) }
}

#[target_feature(enable = "avx512f")]
#[inline]
fn store(dst: &mut [f64; 8], v: __m512d) {
    unsafe { _mm512_storeu_pd(dst.as_mut_ptr(), v) }
}

/// [`super::gemv`] for 8 lanes: up to 24 rows in one pass over the columns (one kernel per
/// row count), more in blocks of 16, 8, 4, 2, 1.
///
/// # Safety
/// The CPU must have avx512f.
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn gemv(y: &mut [[f64; 8]], init: Init<'_>, a_cm: &[f64], x: &[[f64; 8]]) {
    let rows = y.len();
    macro_rules! fixed {
        ($($r:literal)*) => {
            match rows {
                0 => {}
                $($r => rows_kernel::<$r>(y, init, a_cm, x),)*
                _ => blocks(y, init, a_cm, x),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24);
}

#[target_feature(enable = "avx512f")]
#[inline(never)]
fn rows_kernel<const R: usize>(y: &mut [[f64; 8]], init: Init<'_>, a_cm: &[f64], x: &[[f64; 8]]) {
    block::<R>(y, init, a_cm, R, 0, x);
}

#[target_feature(enable = "avx512f")]
#[inline(never)]
fn blocks(y: &mut [[f64; 8]], init: Init<'_>, a_cm: &[f64], x: &[[f64; 8]]) {
    let rows = y.len();
    let mut i = 0;
    while i + 16 <= rows {
        block::<16>(&mut y[i..i + 16], init, a_cm, rows, i, x);
        i += 16;
    }
    for b in [8, 4, 2, 1] {
        if i + b <= rows {
            match b {
                8 => block::<8>(&mut y[i..i + 8], init, a_cm, rows, i, x),
                4 => block::<4>(&mut y[i..i + 4], init, a_cm, rows, i, x),
                2 => block::<2>(&mut y[i..i + 2], init, a_cm, rows, i, x),
                _ => block::<1>(&mut y[i..i + 1], init, a_cm, rows, i, x),
            }
            i += b;
        }
    }
}

/// Rows `i0 .. i0 + B` of the product into `y` (length B).
#[target_feature(enable = "avx512f")]
#[inline]
fn block<const B: usize>(
    y: &mut [[f64; 8]],
    init: Init<'_>,
    a_cm: &[f64],
    rows: usize,
    i0: usize,
    x: &[[f64; 8]],
) {
    let y: &mut [[f64; 8]; B] = y.try_into().expect("block length");
    let mut acc: [__m512d; B] = match init {
        Init::Add => std::array::from_fn(|k| load(&y[k])),
        Init::Zero => [zero(); B],
        Init::Bias(b) => std::array::from_fn(|k| splat(b[i0 + k])),
    };
    for (col, xj) in a_cm.chunks_exact(rows).zip(x) {
        let c: &[f64; B] = col[i0..i0 + B].try_into().expect("block length");
        let xv = load(xj);
        for k in 0..B {
            acc[k] = fma(splat(c[k]), xv, acc[k]);
        }
    }
    for k in 0..B {
        store(&mut y[k], acc[k]);
    }
}

/// [`super::add_gt_a`] for 8 lanes, in register tiles of up to 4 × 4 entries (16
/// accumulators, 8 loads per step).
///
/// # Safety
/// The CPU must have avx512f.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn add_gt_a(
    c: &mut [f64],
    ldc: usize,
    col0: usize,
    g: LaneView<'_, 8>,
    a: LaneView<'_, 8>,
) {
    let (r, w) = (g.width, a.width);
    for i in (0..r).step_by(4) {
        for j in (0..w).step_by(4) {
            macro_rules! tiles {
                ($(($ri:literal, $cj:literal))*) => {
                    match ((r - i).min(4), (w - j).min(4)) {
                        $(($ri, $cj) => tile::<$ri, $cj>(c, ldc, col0, g, a, i, j),)*
                        _ => unreachable!("tiles are 1 to 4 wide"),
                    }
                };
            }
            tiles!(
                (4, 4)(4, 3)(4, 2)(4, 1)(3, 4)(3, 3)(3, 2)(3, 1)(2, 4)(2, 3)(2, 2)(2, 1)(1, 4)(
                    1, 3
                )(1, 2)(1, 1)
            );
        }
    }
}

/// Entries (i .. i + R) × (j .. j + C): Σₜ per lane in one accumulator each, then the lanes
/// in order into C.
#[target_feature(enable = "avx512f")]
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn tile<const R: usize, const C: usize>(
    c: &mut [f64],
    ldc: usize,
    col0: usize,
    g: LaneView<'_, 8>,
    a: LaneView<'_, 8>,
    i: usize,
    j: usize,
) {
    let mut acc = [[zero(); C]; R];
    for t in 0..g.steps {
        let gr: &[[f64; 8]; R] = g.data[t * g.stride + g.offset + i..][..R]
            .try_into()
            .expect("R rows");
        let ar: &[[f64; 8]; C] = a.data[t * a.stride + a.offset + j..][..C]
            .try_into()
            .expect("C columns");
        let av: [__m512d; C] = std::array::from_fn(|m| load(&ar[m]));
        for k in 0..R {
            let gv = load(&gr[k]);
            for m in 0..C {
                acc[k][m] = fma(gv, av[m], acc[k][m]);
            }
        }
    }
    for (k, row) in acc.iter().enumerate() {
        for (m, v) in row.iter().enumerate() {
            let mut lanes = [0.0; 8];
            store(&mut lanes, *v);
            let mut s = lanes[0];
            for &x in &lanes[1..] {
                s += x;
            }
            c[(i + k) * ldc + col0 + j + m] += s;
        }
    }
}
