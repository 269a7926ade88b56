//! Lockstep kernels: the controller's per-step products for L rollouts side by side.
//!
//! One rollout alone turns every REN and MLP weight into one multiply-add per step: the
//! kernels are matrix–vector products, bound by loading the weights and by the latency of
//! dependent chains (the REN's triangular tanh chain, layer after layer of the MLP). Run L
//! rollouts in lockstep and a step's vectors become L-wide: element i of all L rollouts is one
//! `[f64; L]` ("lanes", structure of arrays: element-major, lane-minor), each weight is loaded
//! once per block and multiplies L values in one SIMD operation, and the L chains run
//! side by side.
//!
//! Lane `q` of every kernel computes exactly what the same kernel computes for a block of one:
//! the same operations in the same order (fused multiply-adds, terms in column order), so a
//! rollout's forward pass and vector–Jacobian products do not depend on the block it runs in
//! (tested bit for bit). Only the parameter-gradient sums Σₜ gₜ aₜᵀ ([`add_gt_a`]) mix the
//! lanes of a block, in a fixed order.
//!
//! Each kernel is compiled once per build of [`Kernels`] (the target's baseline, x86-64-v3,
//! x86-64-v4 with the 512-bit kernels of `avx512` for blocks of 8) and the public functions
//! call the build [`Kernels::active`] names: the same bits in every build ([`kernels`]).

#[cfg(target_arch = "x86_64")]
mod avx512;
pub mod kernels;

pub use kernels::{Kernels, KernelsError};

/// L values of one element, one per rollout of a block.
pub(crate) type Lane<const L: usize> = [f64; L];

/// A flat buffer of `len · L` values as `len` lane vectors.
#[inline]
pub fn lanes<const L: usize>(v: &[f64]) -> &[[f64; L]] {
    let (chunks, rest) = v.as_chunks::<L>();
    debug_assert!(rest.is_empty(), "a lane buffer's length is a multiple of L");
    chunks
}

/// [`lanes`], writable.
#[inline]
pub(crate) fn lanes_mut<const L: usize>(v: &mut [f64]) -> &mut [[f64; L]] {
    let (chunks, rest) = v.as_chunks_mut::<L>();
    debug_assert!(rest.is_empty(), "a lane buffer's length is a multiple of L");
    chunks
}

/// Marks the body of a loop over the elements of lane vectors as one element at a time: call
/// it first in the body.
///
/// Such a loop is meant to run element by element, the L lanes of each element one vector
/// operation (LLVM's straight-line vectoriser does that once the lane loop is unrolled). But
/// LLVM's loop vectoriser, which runs first, sees the unrolled body as L scalar operations
/// on data L apart and, in the AVX-512 builds, vectorises *across elements* with gathers and
/// scatters: 280 of them in the 8-lane block gradient alone, in the REN's chain, M2's
/// backward pass, the offset products. An empty `asm!` block in the body is an
/// instruction it cannot widen, so it leaves the loop alone; the block emits no instruction
/// and touches no memory, stack or flags. The straight-line vectoriser then makes each
/// element's lanes one vector operation, provided they are all read before any is written
/// ([`map2_assign`]); the same operations either way, so the same bits.
///
/// With one lane there is no lane loop to make one vector operation of, so the mark is
/// nothing then and the loop vectoriser may widen a one-rollout loop across its elements
/// (the same operations per element, so the same bits). It could use gathers where a loop
/// reads its elements at strided or listed indices; the binary has none (checked with
/// objdump).
#[inline(always)]
pub(crate) fn per_element<const L: usize>() {
    #[cfg(any(target_arch = "x86_64", target_arch = "x86", target_arch = "aarch64"))]
    if L > 1 {
        // SAFETY: an empty instruction sequence: it reads and writes nothing.
        unsafe {
            std::arch::asm!("", options(nomem, nostack, preserves_flags));
        }
    }
}

/// `x ← f(x, y)` lane by lane for every element: one straight-line lane operation per element
/// ([`per_element`]). Each element's lanes are read before any is written: the stores of x
/// may alias y as far as LLVM knows, and reads and writes interleaved lane by lane would
/// stay scalar.
#[inline(always)]
pub(crate) fn map2_assign<const L: usize>(
    x: &mut [[f64; L]],
    y: &[[f64; L]],
    f: impl Fn(f64, f64) -> f64,
) {
    debug_assert_eq!(x.len(), y.len());
    for (xi, yi) in x.iter_mut().zip(y) {
        per_element::<L>();
        let (xv, yv) = (*xi, *yi);
        *xi = std::array::from_fn(|q| f(xv[q], yv[q]));
    }
}

/// `out ← f(a, b)` lane by lane for every element, as [`map2_assign`].
#[inline(always)]
pub(crate) fn map2<const L: usize>(
    out: &mut [[f64; L]],
    a: &[[f64; L]],
    b: &[[f64; L]],
    f: impl Fn(f64, f64) -> f64,
) {
    debug_assert!(a.len() >= out.len() && b.len() >= out.len());
    for ((o, ai), bi) in out.iter_mut().zip(a).zip(b) {
        per_element::<L>();
        let (av, bv) = (*ai, *bi);
        *o = std::array::from_fn(|q| f(av[q], bv[q]));
    }
}

/// `out ← f(a)` lane by lane for every element, as [`map2_assign`].
#[inline(always)]
pub(crate) fn map1<const L: usize>(out: &mut [[f64; L]], a: &[[f64; L]], f: impl Fn(f64) -> f64) {
    debug_assert!(a.len() >= out.len());
    for (o, ai) in out.iter_mut().zip(a) {
        per_element::<L>();
        let av = *ai;
        *o = std::array::from_fn(|q| f(av[q]));
    }
}

/// What the accumulators of a [`gemv`] start from.
#[derive(Clone, Copy)]
pub(crate) enum Init<'a> {
    /// y itself (y += A x).
    Add,
    /// zero (y = A x).
    Zero,
    /// a bias, the same for every lane (y = b + A x).
    Bias(&'a [f64]),
}

/// `y = init + A x` lane by lane, for `A` stored column-major (`y.len()` rows, `x.len()`
/// columns), or `y = init + Bᵀ x` for `B` stored row-major (the rows of a row-major B are the
/// columns of Bᵀ). Every output sums its terms in column order with fused multiply-adds.
///
/// With one lane, up to 24 rows stay in registers across all columns (one kernel per row
/// count; the additions of a column go to independent accumulators); with more lanes, rows
/// go in register blocks of 8 (L ≤ 4) or 4 (L = 8) rows × L lanes.
#[inline]
pub(crate) fn gemv<const L: usize>(
    y: &mut [[f64; L]],
    init: Init<'_>,
    a_cm: &[f64],
    x: &[[f64; L]],
) {
    debug_assert_eq!(a_cm.len(), y.len() * x.len());
    if let Init::Bias(b) = init {
        debug_assert_eq!(b.len(), y.len());
    }
    dispatch!(gemv::<L>(y, init, a_cm, x))
}

/// Rows `i0 .. i0 + B` of the product into `y` (length B).
#[inline(always)]
fn block<const L: usize, const B: usize>(
    y: &mut [[f64; L]],
    init: Init<'_>,
    a_cm: &[f64],
    rows: usize,
    i0: usize,
    x: &[[f64; L]],
) {
    let mut acc: [[f64; L]; B] = match init {
        Init::Add => (&*y).try_into().expect("block length"),
        Init::Zero => [[0.0; L]; B],
        Init::Bias(b) => std::array::from_fn(|k| [b[i0 + k]; L]),
    };
    for (col, xj) in a_cm.chunks_exact(rows).zip(x) {
        let c: &[f64; B] = col[i0..i0 + B].try_into().expect("block length");
        for k in 0..B {
            for q in 0..L {
                acc[k][q] = c[k].mul_add(xj[q], acc[k][q]);
            }
        }
    }
    y.copy_from_slice(&acc);
}

/// A (steps × width) matrix of lane vectors inside a lane tape whose step `t` starts at lane
/// element `t * stride + offset`.
#[derive(Clone, Copy)]
pub struct LaneView<'a, const L: usize> {
    pub data: &'a [[f64; L]],
    pub steps: usize,
    pub stride: usize,
    pub offset: usize,
    pub width: usize,
}

impl<'a, const L: usize> LaneView<'a, L> {
    /// The whole step vectors of a contiguous lane tape.
    pub fn full(data: &'a [[f64; L]], steps: usize, width: usize) -> Self {
        debug_assert!(steps * width <= data.len());
        Self {
            data,
            steps,
            stride: width,
            offset: 0,
            width,
        }
    }

    /// This view with its lane count spelled out (`L == 8`).
    #[cfg(target_arch = "x86_64")]
    fn as_lanes8(self) -> LaneView<'a, 8> {
        LaneView {
            data: self.data.as_flattened().as_chunks::<8>().0,
            steps: self.steps,
            stride: self.stride,
            offset: self.offset,
            width: self.width,
        }
    }

    /// Columns `offset .. offset + width` of this view.
    pub fn cols(self, offset: usize, width: usize) -> Self {
        debug_assert!(self.offset + offset + width <= self.stride || self.steps == 0);
        Self {
            offset: self.offset + offset,
            width,
            ..self
        }
    }

    #[inline]
    fn row(&self, t: usize) -> &'a [[f64; L]] {
        let s = t * self.stride + self.offset;
        &self.data[s..s + self.width]
    }
}

/// `C += Σₜ Σ_q gₜ,q aₜ,qᵀ` into the columns `col0 .. col0 + a.width` of a row-major `C` with
/// `ldc` columns: the weight gradients of a block's rollouts over a recorded horizon. Each
/// entry sums over t in order in one accumulator per lane, then adds the lanes in order.
/// Register tiles of 2 × 4 entries (eight named L-lane accumulators: named, so that they stay
/// in vector registers), then single entries at the edges.
#[inline]
pub(crate) fn add_gt_a<const L: usize>(
    c: &mut [f64],
    ldc: usize,
    col0: usize,
    g: LaneView<'_, L>,
    a: LaneView<'_, L>,
) {
    debug_assert_eq!(g.steps, a.steps);
    let (r, w) = (g.width, a.width);
    debug_assert!(r == 0 || w == 0 || (r - 1) * ldc + col0 + w <= c.len());
    dispatch!(add_gt_a::<L>(c, ldc, col0, g, a))
}

#[inline(always)]
fn fma_lanes<const L: usize>(acc: &mut [f64; L], x: &[f64; L], y: &[f64; L]) {
    for q in 0..L {
        acc[q] = x[q].mul_add(y[q], acc[q]);
    }
}

/// `out += Σₜ Σ_q gₜ,q` (the bias gradients): per element, over t in order per lane, then the
/// lanes in order.
#[inline]
pub(crate) fn add_col_sums<const L: usize>(out: &mut [f64], g: LaneView<'_, L>) {
    dispatch!(add_col_sums::<L>(out, g))
}

use kernels::dispatch;

// The kernels, once per build (one module each).
kernels::builds! {
    /// With one lane, up to 24 rows in one pass over the columns (one kernel per row count);
    /// with more, register blocks of 8 (L ≤ 4) or 4 (L = 8) rows; with AVX-512 and 8 lanes,
    /// the 512-bit kernels.
    #[inline]
    pub(super) fn gemv<const L: usize>(
        y: &mut [[f64; L]],
        init: Init<'_>,
        a_cm: &[f64],
        x: &[[f64; L]],
    ) {
        let rows = y.len();
        #[cfg(target_arch = "x86_64")]
        if AVX512 && L == 8 {
            let (y8, x8) = (
                y.as_flattened_mut().as_chunks_mut::<8>().0,
                x.as_flattened().as_chunks::<8>().0,
            );
            // SAFETY: this is the AVX-512 build: the CPU has avx512f.
            return unsafe { avx512::gemv(y8, init, a_cm, x8) };
        }
        if L == 1 {
            macro_rules! fixed {
                ($($r:literal)*) => {
                    match rows {
                        0 => {}
                        $($r => rows_kernel::<L, $r>(y, init, a_cm, x),)*
                        _ => blocks::<L, 8>(y, init, a_cm, x),
                    }
                };
            }
            fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24);
        } else if L <= 4 {
            blocks::<L, 8>(y, init, a_cm, x);
        } else {
            blocks::<L, 4>(y, init, a_cm, x);
        }
    }

    #[inline(never)]
    fn rows_kernel<const L: usize, const R: usize>(
        y: &mut [[f64; L]],
        init: Init<'_>,
        a_cm: &[f64],
        x: &[[f64; L]],
    ) {
        block::<L, R>(y, init, a_cm, R, 0, x);
    }

    /// Blocks of `B` rows, then 4, 2, 1.
    #[inline(never)]
    fn blocks<const L: usize, const B: usize>(
        y: &mut [[f64; L]],
        init: Init<'_>,
        a_cm: &[f64],
        x: &[[f64; L]],
    ) {
        let rows = y.len();
        let mut i = 0;
        while i + B <= rows {
            block::<L, B>(&mut y[i..i + B], init, a_cm, rows, i, x);
            i += B;
        }
        if B > 4 && i + 4 <= rows {
            block::<L, 4>(&mut y[i..i + 4], init, a_cm, rows, i, x);
            i += 4;
        }
        if i + 2 <= rows {
            block::<L, 2>(&mut y[i..i + 2], init, a_cm, rows, i, x);
            i += 2;
        }
        if i < rows {
            block::<L, 1>(&mut y[i..i + 1], init, a_cm, rows, i, x);
        }
    }

    /// Register tiles of 2 × 4 entries, then single entries at the edges; with AVX-512 and
    /// 8 lanes, the 512-bit kernel (tiles of up to 4 × 4).
    #[inline]
    pub(super) fn add_gt_a<const L: usize>(
        c: &mut [f64],
        ldc: usize,
        col0: usize,
        g: LaneView<'_, L>,
        a: LaneView<'_, L>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if AVX512 && L == 8 {
            // SAFETY: this is the AVX-512 build: the CPU has avx512f.
            return unsafe { avx512::add_gt_a(c, ldc, col0, g.as_lanes8(), a.as_lanes8()) };
        }
        let (r, w) = (g.width, a.width);
        let mut put = |i: usize, j: usize, lanes: &[f64; L]| {
            let mut s = lanes[0];
            for &v in &lanes[1..] {
                s += v;
            }
            c[i * ldc + col0 + j] += s;
        };
        let (r2, w4) = (r - r % 2, w - w % 4);
        for i in (0..r2).step_by(2) {
            for j in (0..w4).step_by(4) {
                let acc = tile_2x4(g, a, i, j);
                for (k, lanes) in acc.iter().enumerate() {
                    put(i + k / 4, j + k % 4, lanes);
                }
            }
        }
        for i in 0..r {
            let cols = if i < r2 { w4..w } else { 0..w };
            for j in cols {
                put(i, j, &tile_1x1(g, a, i, j));
            }
        }
    }

    #[inline(never)]
    fn tile_2x4<const L: usize>(
        g: LaneView<'_, L>,
        a: LaneView<'_, L>,
        i: usize,
        j: usize,
    ) -> [[f64; L]; 8] {
        let z = [0.0; L];
        let (mut c00, mut c01, mut c02, mut c03) = (z, z, z, z);
        let (mut c10, mut c11, mut c12, mut c13) = (z, z, z, z);
        for t in 0..g.steps {
            let gr: &[[f64; L]; 2] = g.data[t * g.stride + g.offset + i..][..2]
                .try_into()
                .expect("two rows");
            let ar: &[[f64; L]; 4] = a.data[t * a.stride + a.offset + j..][..4]
                .try_into()
                .expect("four columns");
            fma_lanes(&mut c00, &gr[0], &ar[0]);
            fma_lanes(&mut c01, &gr[0], &ar[1]);
            fma_lanes(&mut c02, &gr[0], &ar[2]);
            fma_lanes(&mut c03, &gr[0], &ar[3]);
            fma_lanes(&mut c10, &gr[1], &ar[0]);
            fma_lanes(&mut c11, &gr[1], &ar[1]);
            fma_lanes(&mut c12, &gr[1], &ar[2]);
            fma_lanes(&mut c13, &gr[1], &ar[3]);
        }
        [c00, c01, c02, c03, c10, c11, c12, c13]
    }

    #[inline(never)]
    fn tile_1x1<const L: usize>(
        g: LaneView<'_, L>,
        a: LaneView<'_, L>,
        i: usize,
        j: usize,
    ) -> [f64; L] {
        let mut acc = [0.0; L];
        for t in 0..g.steps {
            fma_lanes(
                &mut acc,
                &g.data[t * g.stride + g.offset + i],
                &a.data[t * a.stride + a.offset + j],
            );
        }
        acc
    }

    #[inline]
    pub(super) fn add_col_sums<const L: usize>(out: &mut [f64], g: LaneView<'_, L>) {
        for (i, o) in out.iter_mut().enumerate() {
            let mut acc = [0.0; L];
            for t in 0..g.steps {
                let v = &g.row(t)[i];
                for q in 0..L {
                    acc[q] += v[q];
                }
            }
            let mut s = acc[0];
            for &v in &acc[1..] {
                s += v;
            }
            *o += s;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::core::rng::Rng;

    fn random(n: usize, rng: &mut Rng) -> Vec<f64> {
        (0..n).map(|_| rng.normal()).collect()
    }

    /// Lane q of an 8-lane product is, bit for bit, the one-lane product of lane q's inputs,
    /// and both equal the naive loop with fused multiply-adds; for every row count that
    /// selects a different kernel.
    #[test]
    fn lanes_are_independent_and_equal_the_naive_product() {
        let mut rng = Rng::seed_from_u64(7);
        for rows in [1, 3, 4, 7, 8, 13, 24, 25, 31] {
            let cols = 5;
            let a = random(rows * cols, &mut rng);
            let b = random(rows, &mut rng);
            let x8 = random(cols * 8, &mut rng);
            let y8_init = random(rows * 8, &mut rng);
            for (which, init) in [Init::Zero, Init::Add, Init::Bias(&b)]
                .into_iter()
                .enumerate()
            {
                let mut y8 = y8_init.clone();
                gemv::<8>(lanes_mut(&mut y8), init, &a, lanes(&x8));
                for q in 0..8 {
                    let x1: Vec<f64> = (0..cols).map(|j| x8[j * 8 + q]).collect();
                    let mut y1: Vec<f64> = (0..rows).map(|i| y8_init[i * 8 + q]).collect();
                    let mut naive = y1.clone();
                    gemv::<1>(lanes_mut(&mut y1), init, &a, lanes(&x1));
                    for (i, n) in naive.iter_mut().enumerate() {
                        let mut s = match which {
                            0 => 0.0,
                            1 => *n,
                            _ => b[i],
                        };
                        for j in 0..cols {
                            s = a[j * rows + i].mul_add(x1[j], s);
                        }
                        *n = s;
                    }
                    for i in 0..rows {
                        assert_eq!(y1[i].to_bits(), y8[i * 8 + q].to_bits(), "rows {rows}");
                        assert_eq!(y1[i].to_bits(), naive[i].to_bits(), "rows {rows}");
                    }
                }
            }
        }
    }

    /// The weight-gradient sums of L lanes for every tile shape and edge (r, w = 1 .. 9):
    /// each entry the bits of "over t in order per lane (fused multiply-adds), then the lanes
    /// in order", whatever kernel (and register tile) computes it.
    fn gradient_sums_in_the_documented_order<const L: usize>(rng: &mut Rng) {
        let (steps, k) = (6, 12);
        for r in 1..=9 {
            for w in 1..=9 {
                let g = random(steps * r * L, rng);
                let a = random(steps * k * L, rng);
                let ldc = w + 2;
                let mut c = random(r * ldc, rng);
                let mut want = c.clone();
                // a's columns 3..3+w, into C's columns 1..1+w.
                let av = LaneView::full(lanes::<L>(&a), steps, k).cols(3, w);
                add_gt_a::<L>(&mut c, ldc, 1, LaneView::full(lanes(&g), steps, r), av);
                for i in 0..r {
                    for j in 0..w {
                        let mut acc = [0.0; L];
                        for t in 0..steps {
                            for q in 0..L {
                                let (gv, aval) =
                                    (g[(t * r + i) * L + q], a[(t * k + 3 + j) * L + q]);
                                acc[q] = gv.mul_add(aval, acc[q]);
                            }
                        }
                        let mut s = acc[0];
                        for &v in &acc[1..] {
                            s += v;
                        }
                        want[i * ldc + 1 + j] += s;
                    }
                }
                for (got, want) in c.iter().zip(&want) {
                    assert_eq!(
                        got.to_bits(),
                        want.to_bits(),
                        "L {L}, {r} × {w}: {got} vs {want}"
                    );
                }
            }
        }
    }

    /// The builds other than the generic one that this CPU runs (stderr names the others).
    pub(crate) fn other_builds(test: &str) -> Vec<Kernels> {
        Kernels::ALL
            .into_iter()
            .filter(|&k| k != Kernels::Generic)
            .filter(|k| {
                if !k.available() {
                    eprintln!(
                        "{test}: the {k} build is not compared: this CPU lacks {}",
                        k.missing().join(", ")
                    );
                }
                k.available()
            })
            .collect()
    }

    /// Random values with signed zeros, subnormals and large magnitudes mixed in.
    fn awkward(n: usize, rng: &mut Rng) -> Vec<f64> {
        let special = [0.0, -0.0, 5e-324, -2.2e-308, 1e300, -1e-300, 1.0, -1.0];
        (0..n)
            .map(|i| {
                if rng.uniform_in(0.0, 1.0) < 0.15 {
                    special[i % special.len()]
                } else {
                    rng.normal()
                }
            })
            .collect()
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
    }

    /// Every build of [`gemv`] against the generic one, bit for bit: every row count up to
    /// 40 (each fixed-row kernel, the register blocks and their edges), L = 1, 2, 4, 8, the
    /// three kinds of [`Init`].
    fn gemv_builds_agree<const L: usize>(builds: &[Kernels], rng: &mut Rng) {
        for rows in 0..=40 {
            for cols in [1, 3, 13] {
                let a = awkward(rows * cols, rng);
                let b = awkward(rows, rng);
                let x = awkward(cols * L, rng);
                let y0 = awkward(rows * L, rng);
                for init in [Init::Zero, Init::Add, Init::Bias(&b)] {
                    let run = |k: Kernels| {
                        let mut y = y0.clone();
                        k.scope(|| gemv::<L>(lanes_mut(&mut y), init, &a, lanes(&x)))
                            .unwrap();
                        y
                    };
                    let want = run(Kernels::Generic);
                    for &k in builds {
                        assert!(same_bits(&run(k), &want), "{k}: L {L}, {rows} × {cols}");
                    }
                }
            }
        }
    }

    /// Every build of [`add_gt_a`] and [`add_col_sums`] against the generic one, bit for bit,
    /// for every tile shape and edge (r, w = 1 .. 11) and L = 1, 2, 4, 8.
    fn gradient_sum_builds_agree<const L: usize>(builds: &[Kernels], rng: &mut Rng) {
        let (steps, k) = (7, 14);
        for r in 1..=11 {
            for w in 1..=11 {
                let g = awkward(steps * r * L, rng);
                let a = awkward(steps * k * L, rng);
                let ldc = w + 2;
                let c0 = awkward(r * ldc, rng);
                let run = |kb: Kernels| {
                    let mut c = c0.clone();
                    let mut sums = c0[..r].to_vec();
                    kb.scope(|| {
                        let gv = LaneView::full(lanes::<L>(&g), steps, r);
                        let av = LaneView::full(lanes::<L>(&a), steps, k).cols(2, w);
                        add_gt_a::<L>(&mut c, ldc, 1, gv, av);
                        add_col_sums::<L>(&mut sums, gv);
                    })
                    .unwrap();
                    (c, sums)
                };
                let (want_c, want_s) = run(Kernels::Generic);
                for &kb in builds {
                    let (c, sums) = run(kb);
                    assert!(same_bits(&c, &want_c), "{kb}: L {L}, {r} × {w}");
                    assert!(same_bits(&sums, &want_s), "{kb}: L {L}, {r} columns");
                }
            }
        }
    }

    #[test]
    fn every_build_gives_the_generic_bits() {
        let builds = other_builds("lanes::every_build_gives_the_generic_bits");
        let mut rng = Rng::seed_from_u64(9);
        gemv_builds_agree::<1>(&builds, &mut rng);
        gemv_builds_agree::<2>(&builds, &mut rng);
        gemv_builds_agree::<4>(&builds, &mut rng);
        gemv_builds_agree::<8>(&builds, &mut rng);
        gradient_sum_builds_agree::<1>(&builds, &mut rng);
        gradient_sum_builds_agree::<2>(&builds, &mut rng);
        gradient_sum_builds_agree::<4>(&builds, &mut rng);
        gradient_sum_builds_agree::<8>(&builds, &mut rng);
    }

    #[test]
    fn gradient_sums_match_the_naive_sums() {
        let mut rng = Rng::seed_from_u64(8);
        gradient_sums_in_the_documented_order::<1>(&mut rng);
        gradient_sums_in_the_documented_order::<2>(&mut rng);
        gradient_sums_in_the_documented_order::<4>(&mut rng);
        gradient_sums_in_the_documented_order::<8>(&mut rng);
        let (steps, r) = (6, 7);
        let g = random(steps * r * 4, &mut rng);
        let mut sums = vec![0.5; r];
        add_col_sums::<4>(&mut sums, LaneView::full(lanes(&g), steps, r));
        for (i, s) in sums.iter().enumerate() {
            let want: f64 = 0.5
                + (0..steps)
                    .flat_map(|t| (0..4).map(move |q| (t, q)))
                    .map(|(t, q)| g[(t * r + i) * 4 + q])
                    .sum::<f64>();
            assert!((s - want).abs() <= 1e-13, "{s} vs {want}");
        }
    }
}
