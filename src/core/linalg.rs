//! Dense matrices and the few kernels the per-step hot path needs.
//!
//! `Matrix` is the storage type of every parameter: row-major, `f64`, serialised as a nested
//! list of rows (the layout of the golden files and of PyTorch's `weight`, which is out × in).
//! The hot path does not go through `Matrix` methods: models precompute column-major copies of
//! their matrices once per parameter update and call [`gemv_cm`] (with its overwriting forms
//! [`gemv_cm_set`], [`gemv_cm_from`]), [`gemv_rm_t`] and [`ger_rm`], plain loops over
//! contiguous slices that the compiler vectorises, and move short vectors with
//! [`copy_small`] / [`zero_small`] rather than calls to `memmove` / `memset`. The
//! once-per-update linear algebra (LU solves, eigenvalues) goes through faer via
//! [`Matrix::to_faer`] / [`Matrix::from_faer`]; small products are plain loops.

use crate::core::lanes::kernels::{self, dispatch};
use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A dense row-major matrix of `f64`.
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Matrix {
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    pub fn identity(n: usize) -> Self {
        let mut m = Self::zeros(n, n);
        for i in 0..n {
            m[(i, i)] = 1.0;
        }
        m
    }

    /// Builds a matrix from row-major data. Panics if the length does not match: callers
    /// construct shapes they have already validated.
    pub(crate) fn from_row_major(rows: usize, cols: usize, data: Vec<f64>) -> Self {
        assert_eq!(data.len(), rows * cols, "matrix data length");
        Self { rows, cols, data }
    }

    pub fn from_fn(rows: usize, cols: usize, mut f: impl FnMut(usize, usize) -> f64) -> Self {
        // Called row by row, left to right (what a closure that draws numbers relies on).
        let mut data = vec![0.0; rows * cols];
        if cols > 0 {
            for (i, row) in data.chunks_exact_mut(cols).enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = f(i, j);
                }
            }
        }
        Self { rows, cols, data }
    }

    /// Builds a matrix from nested rows; `None` if the rows are ragged.
    pub fn from_rows(rows: &[Vec<f64>]) -> Option<Self> {
        let cols = rows.first().map_or(0, Vec::len);
        if rows.iter().any(|r| r.len() != cols) {
            return None;
        }
        Some(Self {
            rows: rows.len(),
            cols,
            data: rows.iter().flatten().copied().collect(),
        })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub(crate) fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.data
    }

    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub(crate) fn transpose(&self) -> Self {
        let mut data = vec![0.0; self.data.len()];
        if self.cols > 0 {
            for (i, row) in self.data.chunks_exact(self.cols).enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    data[j * self.rows + i] = v;
                }
            }
        }
        Self {
            rows: self.cols,
            cols: self.rows,
            data,
        }
    }

    /// The column-major copy of the data (= the row-major data of the transpose).
    pub(crate) fn col_major(&self) -> Vec<f64> {
        self.transpose().data
    }

    /// A copy of the block `rows r0..r0+nr`, `cols c0..c0+nc`.
    pub fn block(&self, r0: usize, c0: usize, nr: usize, nc: usize) -> Self {
        let fits =
            |start: usize, len: usize, end: usize| start.checked_add(len).is_some_and(|e| e <= end);
        assert!(
            fits(r0, nr, self.rows) && fits(c0, nc, self.cols),
            "block out of range"
        );
        let mut data = Vec::with_capacity(nr * nc);
        for i in r0..r0 + nr {
            data.extend_from_slice(&self.data[i * self.cols + c0..][..nc]);
        }
        Self {
            rows: nr,
            cols: nc,
            data,
        }
    }

    /// Adds `m` into the block starting at (`r0`, `c0`).
    pub(crate) fn add_block(&mut self, r0: usize, c0: usize, m: &Matrix) {
        for i in 0..m.rows {
            for j in 0..m.cols {
                self[(r0 + i, c0 + j)] += m[(i, j)];
            }
        }
    }

    pub fn scale(&mut self, a: f64) {
        self.data.iter_mut().for_each(|x| *x *= a);
    }

    pub(crate) fn max_abs(&self) -> f64 {
        self.data.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    pub(crate) fn to_nested(&self) -> Vec<Vec<f64>> {
        self.data
            .chunks(self.cols.max(1))
            .map(<[f64]>::to_vec)
            .collect()
    }

    pub(crate) fn to_faer(&self) -> faer::Mat<f64> {
        faer::Mat::from_fn(self.rows, self.cols, |i, j| self[(i, j)])
    }

    pub(crate) fn from_faer(m: faer::MatRef<'_, f64>) -> Self {
        Self::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
    }

    /// `self · other` (once-per-update sizes). Row i of the product is Σₖ aᵢₖ · (row k of
    /// `other`) = otherᵀ aᵢ, one [`gemv_rm_t_set`] per row, whose accumulators stay in
    /// registers. At the sizes here (at most 24 × 24) this is several times faster than a
    /// call into faer, whose conversions and dispatch dominate.
    pub(crate) fn matmul(&self, other: &Matrix) -> Matrix {
        assert_eq!(self.cols, other.rows, "matmul shapes");
        let (n, p) = (self.rows, other.cols);
        let mut data = vec![0.0; n * p];
        if p > 0 && self.cols > 0 {
            for (ci, ai) in data
                .chunks_exact_mut(p)
                .zip(self.data.chunks_exact(self.cols))
            {
                gemv_rm_t_set(ci, &other.data, ai);
            }
        }
        Self {
            rows: n,
            cols: p,
            data,
        }
    }
}

// The sum of a step's serial part ([`axpy_wide`]: the blocks' gradients added into the
// batch's), once per build of the kernels: only the vector width differs, so the bits are
// the same in every build.
kernels::builds! {
    /// [`axpy`], inlined into this build.
    #[inline(never)]
    pub(super) fn axpy_all(y: &mut [f64], a: f64, x: &[f64]) {
        axpy(y, a, x);
    }
}

impl std::ops::Index<(usize, usize)> for Matrix {
    type Output = f64;
    #[inline]
    fn index(&self, (i, j): (usize, usize)) -> &f64 {
        debug_assert!(i < self.rows && j < self.cols);
        &self.data[i * self.cols + j]
    }
}

impl std::ops::IndexMut<(usize, usize)> for Matrix {
    #[inline]
    fn index_mut(&mut self, (i, j): (usize, usize)) -> &mut f64 {
        debug_assert!(i < self.rows && j < self.cols);
        &mut self.data[i * self.cols + j]
    }
}

impl Serialize for Matrix {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        // An empty matrix still needs its column count to round-trip; all models here have
        // non-empty matrices, so nested rows suffice.
        self.to_nested().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Matrix {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let rows = Vec::<Vec<f64>>::deserialize(d)?;
        Matrix::from_rows(&rows)
            .ok_or_else(|| D::Error::custom("matrix rows have different lengths"))
    }
}

/// `y += A x` for `A` stored column-major with `y.len()` rows and `x.len()` columns.
///
/// Up to 24 rows (every matrix of the paper-sized problem) all outputs stay in registers
/// across all columns, in a kernel specialised for the row count: each output is loaded and
/// stored once, and each column is a few 256-bit multiply-adds whose additions go to
/// independent accumulators (a fixed block of rows would leave the latency of each block's
/// accumulator chain exposed, column after column). Taller matrices go in blocks of 8, 4, 2,
/// 1 rows. Every output accumulates its terms in column order either way, so the result is
/// the naive loop's, bit for bit.
#[inline]
pub(crate) fn gemv_cm(y: &mut [f64], a_cm: &[f64], x: &[f64]) {
    gemv_dispatch(y, Init::Add, a_cm, x);
}

/// `y = A x`: the same bits as `y.fill(0.0)` then [`gemv_cm`], without a pass over `y` (for
/// the hot path's short vectors, a fill is a call to `memset`).
#[inline]
pub(crate) fn gemv_cm_set(y: &mut [f64], a_cm: &[f64], x: &[f64]) {
    gemv_dispatch(y, Init::Zero, a_cm, x);
}

/// `y = b + A x`: the same bits as `y.copy_from_slice(b)` then [`gemv_cm`].
#[inline]
pub fn gemv_cm_from(y: &mut [f64], b: &[f64], a_cm: &[f64], x: &[f64]) {
    debug_assert_eq!(b.len(), y.len());
    gemv_dispatch(y, Init::From(b), a_cm, x);
}

/// What the accumulators of a gemv start from.
#[derive(Clone, Copy)]
enum Init<'a> {
    /// y itself (y += A x).
    Add,
    /// zero (y = A x).
    Zero,
    /// the given vector (y = b + A x).
    From(&'a [f64]),
}

#[inline(always)]
fn gemv_dispatch(y: &mut [f64], init: Init<'_>, a_cm: &[f64], x: &[f64]) {
    let rows = y.len();
    debug_assert_eq!(a_cm.len(), rows * x.len());
    macro_rules! fixed {
        ($($r:literal)*) => {
            match rows {
                0 => {}
                $($r => gemv_rows::<$r>(y, init, a_cm, x),)*
                _ => gemv_blocks(y, init, a_cm, x),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24);
}

/// All `R` rows at once (one kernel per row count, called out of line).
#[inline(never)]
fn gemv_rows<const R: usize>(y: &mut [f64], init: Init<'_>, a_cm: &[f64], x: &[f64]) {
    gemv_block::<R>(y, init, a_cm, R, 0, x);
}

#[inline(never)]
fn gemv_blocks(y: &mut [f64], init: Init<'_>, a_cm: &[f64], x: &[f64]) {
    let rows = y.len();
    let sub = |i: usize, len: usize| match init {
        Init::From(b) => Init::From(&b[i..i + len]),
        other => other,
    };
    let mut i = 0;
    while i + 8 <= rows {
        gemv_block::<8>(&mut y[i..i + 8], sub(i, 8), a_cm, rows, i, x);
        i += 8;
    }
    if i + 4 <= rows {
        gemv_block::<4>(&mut y[i..i + 4], sub(i, 4), a_cm, rows, i, x);
        i += 4;
    }
    if i + 2 <= rows {
        gemv_block::<2>(&mut y[i..i + 2], sub(i, 2), a_cm, rows, i, x);
        i += 2;
    }
    if i < rows {
        gemv_block::<1>(&mut y[i..i + 1], sub(i, 1), a_cm, rows, i, x);
    }
}

/// Rows `i0 .. i0 + B` of the product, into `y` (length B), accumulators starting from `init`.
#[inline(always)]
fn gemv_block<const B: usize>(
    y: &mut [f64],
    init: Init<'_>,
    a_cm: &[f64],
    rows: usize,
    i0: usize,
    x: &[f64],
) {
    let mut acc: [f64; B] = match init {
        Init::Add => (&*y).try_into().expect("block length"),
        Init::Zero => [0.0; B],
        Init::From(b) => b.try_into().expect("block length"),
    };
    for (col, &xj) in a_cm.chunks_exact(rows).zip(x) {
        let c: &[f64; B] = col[i0..i0 + B].try_into().expect("block length");
        for k in 0..B {
            acc[k] += c[k] * xj;
        }
    }
    y.copy_from_slice(&acc);
}

/// `y += Aᵀ x` for `A` stored row-major with `x.len()` rows and `y.len()` columns.
///
/// Same loop as [`gemv_cm`]: the rows of a row-major `A` are the columns of `Aᵀ`.
#[inline]
pub(crate) fn gemv_rm_t(y: &mut [f64], a_rm: &[f64], x: &[f64]) {
    gemv_cm(y, a_rm, x);
}

/// `y = Aᵀ x` (see [`gemv_cm_set`]).
#[inline]
pub(crate) fn gemv_rm_t_set(y: &mut [f64], a_rm: &[f64], x: &[f64]) {
    gemv_cm_set(y, a_rm, x);
}

/// `C += Gᵀ A` summed over time: `G` is a (T × r) and `A` a (T × c) strided view into a
/// tape (rows `t * stride + offset ..`), `C` is r × c row-major. This is how the gradients
/// of the weight matrices, Σₜ gₜ aₜᵀ, are accumulated once per rollout (faer's small-matrix
/// kernels) instead of one outer product per step.
pub(crate) fn add_gt_a(c: &mut [f64], g: TapeView<'_>, a: TapeView<'_>) {
    debug_assert_eq!(c.len(), g.width * a.width);
    add_gt_a_block(c, a.width, 0, g, a);
}

/// As [`add_gt_a`], into the columns `col0 .. col0 + a.width` of a row-major `C` with
/// `ldc` columns.
pub(crate) fn add_gt_a_block(
    c: &mut [f64],
    ldc: usize,
    col0: usize,
    g: TapeView<'_>,
    a: TapeView<'_>,
) {
    debug_assert_eq!(g.steps, a.steps);
    if g.steps == 0 || g.width == 0 || a.width == 0 {
        return;
    }
    debug_assert!(col0 + a.width <= ldc && c.len() >= (g.width - 1) * ldc + col0 + a.width);
    let gm = g.as_faer();
    let am = a.as_faer();
    let end = (g.width - 1) * ldc + col0 + a.width;
    // Not `MatMut::from_row_major_slice_with_stride_mut`: in faer 0.24.4 it swaps the strides
    // (it builds a column-major view while checking bounds as row-major) and writes out of
    // bounds. A column-major view of Cᵀ, transposed, is the row-major C.
    let cm = faer::MatMut::from_column_major_slice_with_stride_mut(
        &mut c[col0..end],
        a.width,
        g.width,
        ldc,
    )
    .transpose_mut();
    faer::linalg::matmul::matmul(
        cm,
        faer::Accum::Add,
        gm.transpose(),
        am,
        1.0,
        faer::Par::Seq,
    );
}

/// Column sums of a strided (T × w) tape view, added into `out`.
pub(crate) fn add_col_sums(out: &mut [f64], g: TapeView<'_>) {
    for t in 0..g.steps {
        axpy(out, 1.0, g.row(t));
    }
}

/// A (steps × width) matrix inside a tape whose step `t` starts at `t * stride + offset`.
#[derive(Clone, Copy)]
pub struct TapeView<'a> {
    pub data: &'a [f64],
    pub steps: usize,
    pub stride: usize,
    pub offset: usize,
    pub width: usize,
}

impl<'a> TapeView<'a> {
    pub fn new(data: &'a [f64], steps: usize, stride: usize, offset: usize, width: usize) -> Self {
        debug_assert!(offset + width <= stride || steps == 0);
        debug_assert!(steps == 0 || (steps - 1) * stride + offset + width <= data.len());
        Self {
            data,
            steps,
            stride,
            offset,
            width,
        }
    }

    /// The whole step vectors of a contiguous tape.
    pub fn full(data: &'a [f64], steps: usize, width: usize) -> Self {
        Self::new(data, steps, width, 0, width)
    }

    /// Columns `offset .. offset + width` of this view.
    pub fn cols(self, offset: usize, width: usize) -> Self {
        Self::new(
            self.data,
            self.steps,
            self.stride,
            self.offset + offset,
            width,
        )
    }

    pub fn row(&self, t: usize) -> &'a [f64] {
        let s = t * self.stride + self.offset;
        &self.data[s..s + self.width]
    }

    fn as_faer(&self) -> faer::MatRef<'a, f64> {
        let start = self.offset;
        let end = (self.steps - 1) * self.stride + self.offset + self.width;
        faer::MatRef::from_row_major_slice_with_stride(
            &self.data[start..end],
            self.steps,
            self.width,
            self.stride,
        )
    }
}

/// `A += x yᵀ` for `A` stored row-major with `x.len()` rows and `y.len()` columns.
#[inline]
pub fn ger_rm(a_rm: &mut [f64], x: &[f64], y: &[f64]) {
    let cols = y.len();
    debug_assert_eq!(a_rm.len(), x.len() * cols);
    for (row, &xi) in a_rm.chunks_exact_mut(cols).zip(x) {
        if xi != 0.0 {
            for (aij, &yj) in row.iter_mut().zip(y) {
                *aij += xi * yj;
            }
        }
    }
}

/// `dst.copy_from_slice(src)` for the hot path's short vectors: lengths up to 16 are
/// fixed-size moves inlined at the call site (a plain copy of a runtime length is a call to
/// `memmove`, which costs more than the copy itself).
#[inline(always)]
pub fn copy_small(dst: &mut [f64], src: &[f64]) {
    debug_assert_eq!(dst.len(), src.len());
    macro_rules! fixed {
        ($($n:literal)*) => {
            match dst.len() {
                $($n => {
                    let d: &mut [f64; $n] = dst.try_into().expect("length");
                    *d = *<&[f64; $n]>::try_from(src).expect("same length");
                })*
                _ => dst.copy_from_slice(src),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
}

/// `dst.fill(0.0)` for short vectors, as [`copy_small`].
#[inline(always)]
pub fn zero_small(dst: &mut [f64]) {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match dst.len() {
                $($n => *<&mut [f64; $n]>::try_from(dst).expect("length") = [0.0; $n],)*
                _ => dst.fill(0.0),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
}

#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `y += a x`.
#[inline]
pub fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    debug_assert_eq!(x.len(), y.len());
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// [`axpy`] in the vector width of the active build of the kernels: the same bits, for the
/// long vectors of a step's serial part (a block gradient added into the batch's sum). The
/// choice of build costs a call that cannot be inlined, so short vectors in a loop keep
/// [`axpy`].
pub(crate) fn axpy_wide(y: &mut [f64], a: f64, x: &[f64]) {
    debug_assert_eq!(x.len(), y.len());
    dispatch!(axpy_all(y, a, x));
}

/// Euclidean norm.
pub fn norm2(x: &[f64]) -> f64 {
    dot(x, x).sqrt()
}

/// y = M x.
pub(crate) fn mat_vec(m: &Matrix, x: &[f64]) -> Vec<f64> {
    debug_assert_eq!(m.cols(), x.len());
    (0..m.rows()).map(|i| dot(m.row(i), x)).collect()
}

/// The Frobenius norm ‖M‖_F = (Σᵢⱼ mᵢⱼ²)^½.
pub(crate) fn frobenius(m: &Matrix) -> f64 {
    norm2(m.as_slice())
}

/// The symmetric part ½(M + Mᵀ) of a square matrix (the diagonal is kept as it is, which
/// ½(mᵢᵢ + mᵢᵢ) equals but for an overflow).
pub(crate) fn symmetrised(m: &Matrix) -> Matrix {
    debug_assert_eq!(m.rows(), m.cols(), "a square matrix");
    Matrix::from_fn(m.rows(), m.cols(), |i, j| {
        if i == j {
            m[(i, i)]
        } else {
            0.5 * (m[(i, j)] + m[(j, i)])
        }
    })
}

/// The blocks side by side, [B₁ B₂ …]: each has `rows` rows.
pub fn hcat(rows: usize, blocks: &[&Matrix]) -> Matrix {
    let cols = blocks.iter().map(|b| b.cols()).sum();
    let mut m = Matrix::zeros(rows, cols);
    let mut c0 = 0;
    for b in blocks {
        m.add_block(0, c0, b);
        c0 += b.cols();
    }
    m
}

/// Spectral radius of a square matrix, and an eigenvalue of that modulus (the first found;
/// a NaN modulus wins, so that a failed computation is never mistaken for a small radius).
/// 0 for an empty matrix.
pub(crate) fn spectral_radius(m: &Matrix) -> Result<(f64, faer::c64), faer::linalg::evd::EvdError> {
    let zero = faer::c64::new(0.0, 0.0);
    if m.rows() == 0 {
        return Ok((0.0, zero));
    }
    let ev = m.to_faer().eigenvalues()?;
    Ok(ev.iter().fold((0.0, zero), |(r, w), &z| {
        if z.norm() > r || z.norm().is_nan() {
            (z.norm(), z)
        } else {
            (r, w)
        }
    }))
}

/// Smallest eigenvalue of the symmetric part ½(M + Mᵀ) (faer's self-adjoint eigensolver);
/// NaN if the solver fails.
pub(crate) fn min_eigenvalue(m: &Matrix) -> f64 {
    symmetrised(m)
        .to_faer()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN)
}

/// Largest singular value (faer's SVD); 0 for an empty matrix, NaN if the solver fails.
pub fn spectral_norm(m: &Matrix) -> f64 {
    if m.rows() == 0 || m.cols() == 0 {
        return 0.0;
    }
    m.to_faer()
        .singular_values()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN)
}

/// Inverse of a small nonsingular matrix by LU (once per parameter update, never per step).
pub(crate) fn inverse(a: &Matrix) -> Matrix {
    use faer::linalg::solvers::Solve;
    let lu = a.to_faer().partial_piv_lu();
    Matrix::from_faer(lu.solve(Matrix::identity(a.rows()).to_faer()).as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_agree_with_naive_products() {
        let a = Matrix::from_fn(3, 4, |i, j| (i * 4 + j) as f64 * 0.5 - 1.0);
        let x = [1.0, -2.0, 0.5, 3.0];
        let mut y = vec![1.0; 3];
        gemv_cm(&mut y, &a.col_major(), &x);
        for i in 0..3 {
            let want = 1.0 + (0..4).map(|j| a[(i, j)] * x[j]).sum::<f64>();
            assert!((y[i] - want).abs() < 1e-14);
        }
        let z = [0.3, -1.0, 2.0];
        let mut w = vec![0.0; 4];
        gemv_rm_t(&mut w, a.as_slice(), &z);
        for j in 0..4 {
            let want: f64 = (0..3).map(|i| a[(i, j)] * z[i]).sum();
            assert!((w[j] - want).abs() < 1e-14);
        }
        let mut g = Matrix::zeros(3, 4);
        ger_rm(g.as_mut_slice(), &z, &x);
        assert_eq!(g[(2, 3)], z[2] * x[3]);
        assert_eq!(g[(1, 0)], z[1] * x[0]);
    }

    #[test]
    fn gemv_is_the_naive_loop_bit_for_bit() {
        for rows in [1, 3, 4, 7, 8, 13, 15, 20, 24, 25, 31, 40] {
            for cols in [1, 5, 16] {
                let a = Matrix::from_fn(rows, cols, |i, j| ((i * 7 + j * 3) as f64 * 0.31).sin());
                let x: Vec<f64> = (0..cols).map(|j| (j as f64 * 1.7).cos()).collect();
                let y0: Vec<f64> = (0..rows).map(|i| i as f64 * 0.01).collect();
                let a_cm = a.col_major();
                let mut y = y0.clone();
                gemv_cm(&mut y, &a_cm, &x);
                let mut y_set = vec![f64::NAN; rows];
                gemv_cm_set(&mut y_set, &a_cm, &x);
                let mut y_from = vec![f64::NAN; rows];
                gemv_cm_from(&mut y_from, &y0, &a_cm, &x);
                for i in 0..rows {
                    let (mut want, mut want_set) = (y0[i], 0.0);
                    for j in 0..cols {
                        want += a[(i, j)] * x[j];
                        want_set += a[(i, j)] * x[j];
                    }
                    assert_eq!(y[i].to_bits(), want.to_bits(), "{rows}x{cols} row {i}");
                    assert_eq!(y_from[i].to_bits(), want.to_bits(), "{rows}x{cols} row {i}");
                    assert_eq!(
                        y_set[i].to_bits(),
                        want_set.to_bits(),
                        "{rows}x{cols} row {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn small_copies_and_fills() {
        for len in 0..40 {
            let src: Vec<f64> = (0..len).map(|i| i as f64 + 0.5).collect();
            let mut dst = vec![f64::NAN; len];
            copy_small(&mut dst, &src);
            assert_eq!(dst, src);
            zero_small(&mut dst);
            assert!(dst.iter().all(|&v| v == 0.0));
        }
    }

    #[test]
    fn matrix_serde_round_trip_is_exact() {
        let a = Matrix::from_fn(2, 3, |i, j| (i as f64 + 0.1) / (j as f64 + 3.0));
        let s = serde_json::to_string(&a).unwrap();
        let b: Matrix = serde_json::from_str(&s).unwrap();
        assert_eq!(a, b);
        assert!(serde_json::from_str::<Matrix>("[[1.0],[1.0,2.0]]").is_err());
    }

    #[test]
    fn faer_matmul_matches_naive() {
        let a = Matrix::from_fn(3, 2, |i, j| (i + 2 * j) as f64);
        let b = Matrix::from_fn(2, 4, |i, j| (i as f64) - (j as f64));
        let c = a.matmul(&b);
        for i in 0..3 {
            for j in 0..4 {
                let want: f64 = (0..2).map(|k| a[(i, k)] * b[(k, j)]).sum();
                assert_eq!(c[(i, j)], want);
            }
        }
    }
}

#[cfg(test)]
mod tape_tests {
    use super::*;

    #[test]
    fn add_gt_a_matches_naive_sums() {
        // Tape with stride 7: g in cols 1..4 (3 wide), a in cols 4..6 (2 wide), 5 steps.
        let steps = 5;
        let data: Vec<f64> = (0..steps * 7).map(|i| (i as f64 * 0.37).sin()).collect();
        let g = TapeView::new(&data, steps, 7, 1, 3);
        let a = TapeView::new(&data, steps, 7, 4, 2);
        let mut c = vec![1.0; 6];
        add_gt_a(&mut c, g, a);
        for i in 0..3 {
            for j in 0..2 {
                let want: f64 = 1.0
                    + (0..steps)
                        .map(|t| data[t * 7 + 1 + i] * data[t * 7 + 4 + j])
                        .sum::<f64>();
                assert!(
                    (c[i * 2 + j] - want).abs() < 1e-14,
                    "{i},{j}: {} vs {want}",
                    c[i * 2 + j]
                );
            }
        }
        let mut wide = vec![0.0; 3 * 5];
        add_gt_a_block(&mut wide, 5, 2, g, a);
        for i in 0..3 {
            assert_eq!(wide[i * 5], 0.0);
            assert!((wide[i * 5 + 2] + 1.0 - c[i * 2]).abs() < 1e-14);
        }
    }
}
