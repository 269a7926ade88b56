//! The eleven double-precision BLAS/LAPACK routines that clarabel's PSD cones call, in Rust.
//!
//! clarabel (feature `sdp`) declares them through the `blas`/`lapack` FFI crates, which
//! expect some crate in the build to define Fortran-ABI symbols (`dgemm_`, `dsyevr_`, …).
//! This crate defines them; rpb links it (`use rpb_lapack as _;`) under its `certify`
//! feature, in place of clarabel's provider features (OpenBLAS, MKL, netlib, R), which need
//! a C/Fortran library. Every
//! argument is a pointer (Fortran ABI, no hidden string lengths in these declarations);
//! matrices are column-major with a leading dimension. The semantics are those of the
//! reference BLAS/LAPACK for the arguments clarabel uses (and the other documented flag
//! values, except where an `info` code says otherwise):
//!
//! | routine  | what it computes                          | how                 |
//! |----------|-------------------------------------------|---------------------|
//! | `dgemm`  | C ← α op(A) op(B) + β C                   | faer matmul         |
//! | `dgemv`  | y ← α op(A) x + β y                       | loops               |
//! | `dsymv`  | y ← α A x + β y, A symmetric (one triangle)| loops              |
//! | `dsyrk`  | C ← α A Aᵀ + β C (or AᵀA), one triangle   | loops               |
//! | `dsyr2k` | C ← α (A Bᵀ + B Aᵀ) + β C, one triangle   | loops               |
//! | `dpotrf` | Cholesky, lower or upper                  | loops               |
//! | `dpotrs` | solve with a Cholesky factor              | loops               |
//! | `dgesv`  | LU with partial pivoting and solve        | loops               |
//! | `dsyevr` | all eigenvalues (and vectors), range 'A'  | faer self-adjoint   |
//! | `dgesdd` | SVD, jobz 'N', 'S' or 'A'                 | faer SVD            |
//! | `dgesvd` | SVD, jobu/jobvt 'N', 'S' or 'A'           | faer SVD            |
//!
//! Workspace queries (`lwork = -1`) answer a small positive size: the work arrays are not used.
//! As in BLAS, β = 0 overwrites the output without reading it. Arguments outside what is
//! implemented (a `range` other than 'A', a job other than 'N', 'S', 'A') return a negative
//! `info`, never a silent result.
//!
//! A wrong result here could only make clarabel fail or return a poor point: rpb never takes
//! a bound from the solver, it verifies every certificate afterwards in f64 with faer
//! directly (`rpb::core::lurie::verify_certificate`), not through these routines.

#![allow(clippy::missing_safety_doc, clippy::too_many_arguments)]

use std::os::raw::{c_char, c_int};

/// Upper-cased flag character.
unsafe fn flag(c: *const c_char) -> u8 {
    unsafe { (*c as u8).to_ascii_uppercase() }
}

unsafe fn int(p: *const c_int) -> usize {
    unsafe { (*p).max(0) as usize }
}

/// Element (i, j) of a column-major matrix with leading dimension `ld`.
#[inline(always)]
unsafe fn at(p: *const f64, ld: usize, i: usize, j: usize) -> f64 {
    unsafe { *p.add(i + j * ld) }
}

#[inline(always)]
unsafe fn at_mut<'a>(p: *mut f64, ld: usize, i: usize, j: usize) -> &'a mut f64 {
    unsafe { &mut *p.add(i + j * ld) }
}

/// Index of element i of a strided vector of length n (BLAS: a negative increment walks back).
#[inline(always)]
fn vidx(i: usize, n: usize, inc: c_int) -> usize {
    if inc >= 0 {
        i * inc as usize
    } else {
        (n - 1 - i) * inc.unsigned_abs() as usize
    }
}

/// An m × n column-major view (copy) as a faer matrix.
unsafe fn to_mat(p: *const f64, m: usize, n: usize, ld: usize) -> faer::Mat<f64> {
    faer::Mat::from_fn(m, n, |i, j| unsafe { at(p, ld, i, j) })
}

/// C ← β C over an m × n block (β = 0 writes zeros).
unsafe fn scale_block(c: *mut f64, ldc: usize, m: usize, n: usize, beta: f64) {
    for j in 0..n {
        for i in 0..m {
            let x = unsafe { at_mut(c, ldc, i, j) };
            *x = if beta == 0.0 { 0.0 } else { beta * *x };
        }
    }
}

/// Whether (i, j) lies in the stored triangle.
#[inline(always)]
fn in_triangle(upper: bool, i: usize, j: usize) -> bool {
    if upper { i <= j } else { i >= j }
}

// ---------------------------------------------------------------------------------------
// BLAS
// ---------------------------------------------------------------------------------------

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dgemm_(
    transa: *const c_char,
    transb: *const c_char,
    m: *const c_int,
    n: *const c_int,
    k: *const c_int,
    alpha: *const f64,
    a: *const f64,
    lda: *const c_int,
    b: *const f64,
    ldb: *const c_int,
    beta: *const f64,
    c: *mut f64,
    ldc: *const c_int,
) {
    unsafe {
        let (ta, tb) = (flag(transa) != b'N', flag(transb) != b'N');
        let (m, n, k) = (int(m), int(n), int(k));
        let (lda, ldb, ldc) = (int(lda), int(ldb), int(ldc));
        let (alpha, beta) = (*alpha, *beta);
        if m == 0 || n == 0 {
            return;
        }
        scale_block(c, ldc, m, n, beta);
        if k == 0 || alpha == 0.0 {
            return;
        }
        let am = if ta {
            to_mat(a, k, m, lda).transpose().to_owned()
        } else {
            to_mat(a, m, k, lda)
        };
        let bm = if tb {
            to_mat(b, n, k, ldb).transpose().to_owned()
        } else {
            to_mat(b, k, n, ldb)
        };
        let mut prod = faer::Mat::<f64>::zeros(m, n);
        faer::linalg::matmul::matmul(
            prod.as_mut(),
            faer::Accum::Replace,
            am.as_ref(),
            bm.as_ref(),
            alpha,
            faer::Par::Seq,
        );
        for j in 0..n {
            for i in 0..m {
                *at_mut(c, ldc, i, j) += prod[(i, j)];
            }
        }
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dgemv_(
    trans: *const c_char,
    m: *const c_int,
    n: *const c_int,
    alpha: *const f64,
    a: *const f64,
    lda: *const c_int,
    x: *const f64,
    incx: *const c_int,
    beta: *const f64,
    y: *mut f64,
    incy: *const c_int,
) {
    unsafe {
        let t = flag(trans) != b'N';
        let (m, n, lda) = (int(m), int(n), int(lda));
        let (alpha, beta, incx, incy) = (*alpha, *beta, *incx, *incy);
        let (lx, ly) = if t { (m, n) } else { (n, m) };
        if ly == 0 {
            return;
        }
        for i in 0..ly {
            let yi = &mut *y.add(vidx(i, ly, incy));
            *yi = if beta == 0.0 { 0.0 } else { beta * *yi };
        }
        if alpha == 0.0 || lx == 0 {
            return;
        }
        for i in 0..ly {
            let mut s = 0.0;
            for l in 0..lx {
                let aij = if t {
                    at(a, lda, l, i)
                } else {
                    at(a, lda, i, l)
                };
                s += aij * *x.add(vidx(l, lx, incx));
            }
            *y.add(vidx(i, ly, incy)) += alpha * s;
        }
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dsymv_(
    uplo: *const c_char,
    n: *const c_int,
    alpha: *const f64,
    a: *const f64,
    lda: *const c_int,
    x: *const f64,
    incx: *const c_int,
    beta: *const f64,
    y: *mut f64,
    incy: *const c_int,
) {
    unsafe {
        let upper = flag(uplo) == b'U';
        let (n, lda) = (int(n), int(lda));
        let (alpha, beta, incx, incy) = (*alpha, *beta, *incx, *incy);
        if n == 0 {
            return;
        }
        for i in 0..n {
            let yi = &mut *y.add(vidx(i, n, incy));
            *yi = if beta == 0.0 { 0.0 } else { beta * *yi };
        }
        if alpha == 0.0 {
            return;
        }
        for i in 0..n {
            let mut s = 0.0;
            for l in 0..n {
                let aij = if in_triangle(upper, i, l) {
                    at(a, lda, i, l)
                } else {
                    at(a, lda, l, i)
                };
                s += aij * *x.add(vidx(l, n, incx));
            }
            *y.add(vidx(i, n, incy)) += alpha * s;
        }
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dsyrk_(
    uplo: *const c_char,
    trans: *const c_char,
    n: *const c_int,
    k: *const c_int,
    alpha: *const f64,
    a: *const f64,
    lda: *const c_int,
    beta: *const f64,
    c: *mut f64,
    ldc: *const c_int,
) {
    unsafe {
        let upper = flag(uplo) == b'U';
        let t = flag(trans) != b'N';
        let (n, k, lda, ldc) = (int(n), int(k), int(lda), int(ldc));
        let (alpha, beta) = (*alpha, *beta);
        // op(A) is n × k: A itself (trans N) or Aᵀ with A k × n.
        let opa = |i: usize, l: usize| {
            if t {
                at(a, lda, l, i)
            } else {
                at(a, lda, i, l)
            }
        };
        for j in 0..n {
            for i in 0..n {
                if !in_triangle(upper, i, j) {
                    continue;
                }
                let mut s = 0.0;
                if alpha != 0.0 {
                    for l in 0..k {
                        s += opa(i, l) * opa(j, l);
                    }
                }
                let cij = at_mut(c, ldc, i, j);
                *cij = alpha * s + if beta == 0.0 { 0.0 } else { beta * *cij };
            }
        }
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dsyr2k_(
    uplo: *const c_char,
    trans: *const c_char,
    n: *const c_int,
    k: *const c_int,
    alpha: *const f64,
    a: *const f64,
    lda: *const c_int,
    b: *const f64,
    ldb: *const c_int,
    beta: *const f64,
    c: *mut f64,
    ldc: *const c_int,
) {
    unsafe {
        let upper = flag(uplo) == b'U';
        let t = flag(trans) != b'N';
        let (n, k, lda, ldb, ldc) = (int(n), int(k), int(lda), int(ldb), int(ldc));
        let (alpha, beta) = (*alpha, *beta);
        let opa = |i: usize, l: usize| {
            if t {
                at(a, lda, l, i)
            } else {
                at(a, lda, i, l)
            }
        };
        let opb = |i: usize, l: usize| {
            if t {
                at(b, ldb, l, i)
            } else {
                at(b, ldb, i, l)
            }
        };
        for j in 0..n {
            for i in 0..n {
                if !in_triangle(upper, i, j) {
                    continue;
                }
                let mut s = 0.0;
                if alpha != 0.0 {
                    for l in 0..k {
                        s += opa(i, l) * opb(j, l) + opb(i, l) * opa(j, l);
                    }
                }
                let cij = at_mut(c, ldc, i, j);
                *cij = alpha * s + if beta == 0.0 { 0.0 } else { beta * *cij };
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// LAPACK: Cholesky and LU
// ---------------------------------------------------------------------------------------

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dpotrf_(
    uplo: *const c_char,
    n: *const c_int,
    a: *mut f64,
    lda: *const c_int,
    info: *mut c_int,
) {
    unsafe {
        let upper = flag(uplo) == b'U';
        let (n, lda) = (int(n), int(lda));
        *info = 0;
        // Element (i, j), i ≥ j, of the lower factor L (upper: U = Lᵀ, stored at (j, i)).
        let get = |i: usize, j: usize| {
            if upper {
                at(a, lda, j, i)
            } else {
                at(a, lda, i, j)
            }
        };
        let set = |i: usize, j: usize, v: f64| {
            if upper {
                *at_mut(a, lda, j, i) = v
            } else {
                *at_mut(a, lda, i, j) = v
            }
        };
        for j in 0..n {
            let mut d = get(j, j);
            for l in 0..j {
                d -= get(j, l) * get(j, l);
            }
            // Not positive (or NaN): the leading minor of order j + 1 is not positive definite.
            if d.is_nan() || d <= 0.0 || d.is_infinite() {
                set(j, j, d);
                *info = (j + 1) as c_int;
                return;
            }
            let ljj = d.sqrt();
            set(j, j, ljj);
            for i in j + 1..n {
                let mut s = get(i, j);
                for l in 0..j {
                    s -= get(i, l) * get(j, l);
                }
                set(i, j, s / ljj);
            }
        }
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dpotrs_(
    uplo: *const c_char,
    n: *const c_int,
    nrhs: *const c_int,
    a: *const f64,
    lda: *const c_int,
    b: *mut f64,
    ldb: *const c_int,
    info: *mut c_int,
) {
    unsafe {
        let upper = flag(uplo) == b'U';
        let (n, nrhs, lda, ldb) = (int(n), int(nrhs), int(lda), int(ldb));
        *info = 0;
        // L(i, j) for i ≥ j.
        let l = |i: usize, j: usize| {
            if upper {
                at(a, lda, j, i)
            } else {
                at(a, lda, i, j)
            }
        };
        for r in 0..nrhs {
            // L y = b
            for i in 0..n {
                let mut s = at(b, ldb, i, r);
                for j in 0..i {
                    s -= l(i, j) * at(b, ldb, j, r);
                }
                *at_mut(b, ldb, i, r) = s / l(i, i);
            }
            // Lᵀ x = y
            for i in (0..n).rev() {
                let mut s = at(b, ldb, i, r);
                for j in i + 1..n {
                    s -= l(j, i) * at(b, ldb, j, r);
                }
                *at_mut(b, ldb, i, r) = s / l(i, i);
            }
        }
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dgesv_(
    n: *const c_int,
    nrhs: *const c_int,
    a: *mut f64,
    lda: *const c_int,
    ipiv: *mut c_int,
    b: *mut f64,
    ldb: *const c_int,
    info: *mut c_int,
) {
    unsafe {
        let (n, nrhs, lda, ldb) = (int(n), int(nrhs), int(lda), int(ldb));
        *info = 0;
        // A = P L U in place (unit lower L below the diagonal), ipiv 1-based.
        for j in 0..n {
            let mut p = j;
            let mut best = at(a, lda, j, j).abs();
            for i in j + 1..n {
                let v = at(a, lda, i, j).abs();
                if v > best {
                    best = v;
                    p = i;
                }
            }
            *ipiv.add(j) = (p + 1) as c_int;
            if p != j {
                for c in 0..n {
                    let (x, y) = (at(a, lda, j, c), at(a, lda, p, c));
                    *at_mut(a, lda, j, c) = y;
                    *at_mut(a, lda, p, c) = x;
                }
            }
            let piv = at(a, lda, j, j);
            if piv == 0.0 {
                if *info == 0 {
                    *info = (j + 1) as c_int;
                }
                continue;
            }
            for i in j + 1..n {
                let f = at(a, lda, i, j) / piv;
                *at_mut(a, lda, i, j) = f;
                for c in j + 1..n {
                    *at_mut(a, lda, i, c) -= f * at(a, lda, j, c);
                }
            }
        }
        if *info != 0 {
            return;
        }
        for r in 0..nrhs {
            for j in 0..n {
                let p = (*ipiv.add(j) - 1) as usize;
                if p != j {
                    let (x, y) = (at(b, ldb, j, r), at(b, ldb, p, r));
                    *at_mut(b, ldb, j, r) = y;
                    *at_mut(b, ldb, p, r) = x;
                }
            }
            for i in 0..n {
                let mut s = at(b, ldb, i, r);
                for j in 0..i {
                    s -= at(a, lda, i, j) * at(b, ldb, j, r);
                }
                *at_mut(b, ldb, i, r) = s;
            }
            for i in (0..n).rev() {
                let mut s = at(b, ldb, i, r);
                for j in i + 1..n {
                    s -= at(a, lda, i, j) * at(b, ldb, j, r);
                }
                *at_mut(b, ldb, i, r) = s / at(a, lda, i, i);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// LAPACK: symmetric eigenvalues and SVD (faer)
// ---------------------------------------------------------------------------------------

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dsyevr_(
    jobz: *const c_char,
    range: *const c_char,
    uplo: *const c_char,
    n: *const c_int,
    a: *mut f64,
    lda: *const c_int,
    _vl: *const f64,
    _vu: *const f64,
    _il: *const c_int,
    _iu: *const c_int,
    _abstol: *const f64,
    m: *mut c_int,
    w: *mut f64,
    z: *mut f64,
    ldz: *const c_int,
    isuppz: *mut c_int,
    work: *mut f64,
    lwork: *const c_int,
    iwork: *mut c_int,
    liwork: *const c_int,
    info: *mut c_int,
) {
    unsafe {
        let vectors = flag(jobz) == b'V';
        let upper = flag(uplo) == b'U';
        let (nn, lda) = (int(n), int(lda));
        *info = 0;
        if *lwork == -1 || *liwork == -1 {
            *work = (26 * nn).max(1) as f64;
            *iwork = (10 * nn).max(1) as c_int;
            return;
        }
        if flag(range) != b'A' {
            *info = -2;
            return;
        }
        *m = nn as c_int;
        if nn == 0 {
            return;
        }
        let sym = faer::Mat::from_fn(nn, nn, |i, j| {
            if in_triangle(upper, i, j) {
                at(a, lda, i, j)
            } else {
                at(a, lda, j, i)
            }
        });
        if vectors {
            let ldz = int(ldz);
            match sym.self_adjoint_eigen(faer::Side::Lower) {
                Ok(evd) => {
                    let (s, u) = (evd.S(), evd.U());
                    for j in 0..nn {
                        *w.add(j) = s[j];
                        for i in 0..nn {
                            *at_mut(z, ldz, i, j) = u[(i, j)];
                        }
                        *isuppz.add(2 * j) = 1;
                        *isuppz.add(2 * j + 1) = nn as c_int;
                    }
                }
                Err(_) => *info = 1,
            }
        } else {
            match sym.self_adjoint_eigenvalues(faer::Side::Lower) {
                Ok(vals) => {
                    for (j, v) in vals.into_iter().enumerate() {
                        *w.add(j) = v;
                    }
                }
                Err(_) => *info = 1,
            }
        }
    }
}

/// The SVD of an m × n column-major A into LAPACK's outputs. `ju`/`jvt` are 'N', 'S' or 'A'.
unsafe fn svd_into(
    ju: u8,
    jvt: u8,
    m: usize,
    n: usize,
    a: *const f64,
    lda: usize,
    s: *mut f64,
    u: *mut f64,
    ldu: usize,
    vt: *mut f64,
    ldvt: usize,
) -> c_int {
    unsafe {
        let k = m.min(n);
        if k == 0 {
            return 0;
        }
        let am = to_mat(a, m, n, lda);
        if ju == b'N' && jvt == b'N' {
            return match am.singular_values() {
                Ok(vals) => {
                    for (i, v) in vals.into_iter().enumerate() {
                        *s.add(i) = v;
                    }
                    0
                }
                Err(_) => 1,
            };
        }
        let full = ju == b'A' || jvt == b'A';
        let svd = if full { am.svd() } else { am.thin_svd() };
        let Ok(svd) = svd else { return 1 };
        let (uu, ss, vv) = (svd.U(), svd.S(), svd.V());
        for i in 0..k {
            *s.add(i) = ss[i];
        }
        let ucols = if ju == b'A' { m } else { k };
        if ju != b'N' {
            for j in 0..ucols {
                for i in 0..m {
                    *at_mut(u, ldu, i, j) = uu[(i, j)];
                }
            }
        }
        let vrows = if jvt == b'A' { n } else { k };
        if jvt != b'N' {
            for i in 0..vrows {
                for j in 0..n {
                    *at_mut(vt, ldvt, i, j) = vv[(j, i)];
                }
            }
        }
        0
    }
}

fn svd_work_size(m: usize, n: usize) -> f64 {
    let (lo, hi) = (m.min(n), m.max(n));
    (4 * lo * lo + 7 * lo + hi).max(1) as f64
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dgesdd_(
    jobz: *const c_char,
    m: *const c_int,
    n: *const c_int,
    a: *mut f64,
    lda: *const c_int,
    s: *mut f64,
    u: *mut f64,
    ldu: *const c_int,
    vt: *mut f64,
    ldvt: *const c_int,
    work: *mut f64,
    lwork: *const c_int,
    _iwork: *mut c_int,
    info: *mut c_int,
) {
    unsafe {
        let job = flag(jobz);
        let (m, n) = (int(m), int(n));
        *info = 0;
        if *lwork == -1 {
            *work = svd_work_size(m, n);
            return;
        }
        if !matches!(job, b'N' | b'S' | b'A') {
            *info = -1;
            return;
        }
        *info = svd_into(job, job, m, n, a, int(lda), s, u, int(ldu), vt, int(ldvt));
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn dgesvd_(
    jobu: *const c_char,
    jobvt: *const c_char,
    m: *const c_int,
    n: *const c_int,
    a: *mut f64,
    lda: *const c_int,
    s: *mut f64,
    u: *mut f64,
    ldu: *const c_int,
    vt: *mut f64,
    ldvt: *const c_int,
    work: *mut f64,
    lwork: *const c_int,
    info: *mut c_int,
) {
    unsafe {
        let (ju, jvt) = (flag(jobu), flag(jobvt));
        let (m, n) = (int(m), int(n));
        *info = 0;
        if *lwork == -1 {
            *work = svd_work_size(m, n);
            return;
        }
        if !matches!(ju, b'N' | b'S' | b'A') {
            *info = -1;
            return;
        }
        if !matches!(jvt, b'N' | b'S' | b'A') {
            *info = -2;
            return;
        }
        *info = svd_into(ju, jvt, m, n, a, int(lda), s, u, int(ldu), vt, int(ldvt));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random column-major matrix.
    fn mat(m: usize, n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..m * n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    }

    fn get(a: &[f64], ld: usize, i: usize, j: usize) -> f64 {
        a[i + j * ld]
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn gemm_matches_naive_for_every_transpose() {
        let (m, n, k) = (5, 4, 3);
        for (ta, tb) in [(b'N', b'N'), (b'T', b'N'), (b'N', b'T'), (b'T', b'T')] {
            let (ar, ac) = if ta == b'N' { (m, k) } else { (k, m) };
            let (br, bc) = if tb == b'N' { (k, n) } else { (n, k) };
            let (lda, ldb, ldc) = (ar + 1, br + 2, m + 1);
            let a = mat(lda, ac, 1);
            let b = mat(ldb, bc, 2);
            let c0 = mat(ldc, n, 3);
            let mut c = c0.clone();
            let (alpha, beta) = (0.7, -1.3);
            let (mi, ni, ki) = (m as c_int, n as c_int, k as c_int);
            let (ldai, ldbi, ldci) = (lda as c_int, ldb as c_int, ldc as c_int);
            unsafe {
                dgemm_(
                    &(ta as c_char),
                    &(tb as c_char),
                    &mi,
                    &ni,
                    &ki,
                    &alpha,
                    a.as_ptr(),
                    &ldai,
                    b.as_ptr(),
                    &ldbi,
                    &beta,
                    c.as_mut_ptr(),
                    &ldci,
                );
            }
            for i in 0..m {
                for j in 0..n {
                    let mut s = 0.0;
                    for l in 0..k {
                        let x = if ta == b'N' {
                            get(&a, lda, i, l)
                        } else {
                            get(&a, lda, l, i)
                        };
                        let y = if tb == b'N' {
                            get(&b, ldb, l, j)
                        } else {
                            get(&b, ldb, j, l)
                        };
                        s += x * y;
                    }
                    assert!(close(
                        get(&c, ldc, i, j),
                        alpha * s + beta * get(&c0, ldc, i, j)
                    ));
                }
                // Padding rows are untouched.
                assert_eq!(
                    get(&c, ldc, m, i.min(n - 1)),
                    get(&c0, ldc, m, i.min(n - 1))
                );
            }
        }
    }

    #[test]
    fn syrk_syr2k_gemv_symv_match_naive() {
        let (n, k) = (4, 3);
        for uplo in [b'U', b'L'] {
            for tr in [b'N', b'T'] {
                let (ar, ac) = if tr == b'N' { (n, k) } else { (k, n) };
                let a = mat(ar, ac, 4);
                let b = mat(ar, ac, 5);
                let c0 = mat(n, n, 6);
                let (mut c1, mut c2) = (c0.clone(), c0.clone());
                let (alpha, beta) = (1.1, 0.4);
                let (ni, ki, ld) = (n as c_int, k as c_int, ar as c_int);
                unsafe {
                    dsyrk_(
                        &(uplo as c_char),
                        &(tr as c_char),
                        &ni,
                        &ki,
                        &alpha,
                        a.as_ptr(),
                        &ld,
                        &beta,
                        c1.as_mut_ptr(),
                        &ni,
                    );
                    dsyr2k_(
                        &(uplo as c_char),
                        &(tr as c_char),
                        &ni,
                        &ki,
                        &alpha,
                        a.as_ptr(),
                        &ld,
                        b.as_ptr(),
                        &ld,
                        &beta,
                        c2.as_mut_ptr(),
                        &ni,
                    );
                }
                let op = |x: &[f64], i: usize, l: usize| {
                    if tr == b'N' {
                        get(x, ar, i, l)
                    } else {
                        get(x, ar, l, i)
                    }
                };
                for i in 0..n {
                    for j in 0..n {
                        let (mut s1, mut s2) = (0.0, 0.0);
                        for l in 0..k {
                            s1 += op(&a, i, l) * op(&a, j, l);
                            s2 += op(&a, i, l) * op(&b, j, l) + op(&b, i, l) * op(&a, j, l);
                        }
                        let c = get(&c0, n, i, j);
                        if in_triangle(uplo == b'U', i, j) {
                            assert!(close(get(&c1, n, i, j), alpha * s1 + beta * c));
                            assert!(close(get(&c2, n, i, j), alpha * s2 + beta * c));
                        } else {
                            assert_eq!(get(&c1, n, i, j), c);
                            assert_eq!(get(&c2, n, i, j), c);
                        }
                    }
                }
                // symv reads one triangle only.
                let x = mat(n, 1, 7);
                let y0 = mat(n, 1, 8);
                let mut y = y0.clone();
                let one = 1 as c_int;
                unsafe {
                    dsymv_(
                        &(uplo as c_char),
                        &ni,
                        &alpha,
                        c0.as_ptr(),
                        &ni,
                        x.as_ptr(),
                        &one,
                        &beta,
                        y.as_mut_ptr(),
                        &one,
                    );
                }
                for i in 0..n {
                    let s: f64 = (0..n)
                        .map(|l| {
                            let v = if in_triangle(uplo == b'U', i, l) {
                                get(&c0, n, i, l)
                            } else {
                                get(&c0, n, l, i)
                            };
                            v * x[l]
                        })
                        .sum();
                    assert!(close(y[i], alpha * s + beta * y0[i]));
                }
            }
        }
        // gemv, both transposes.
        let (m, n) = (3, 5);
        let a = mat(m, n, 9);
        for tr in [b'N', b'T'] {
            let (lx, ly) = if tr == b'N' { (n, m) } else { (m, n) };
            let x = mat(lx, 1, 10);
            let y0 = mat(ly, 1, 11);
            let mut y = y0.clone();
            let (mi, ni, one) = (m as c_int, n as c_int, 1 as c_int);
            unsafe {
                dgemv_(
                    &(tr as c_char),
                    &mi,
                    &ni,
                    &2.0,
                    a.as_ptr(),
                    &mi,
                    x.as_ptr(),
                    &one,
                    &0.5,
                    y.as_mut_ptr(),
                    &one,
                );
            }
            for i in 0..ly {
                let s: f64 = (0..lx)
                    .map(|l| if tr == b'N' { get(&a, m, i, l) } else { get(&a, m, l, i) } * x[l])
                    .sum();
                assert!(close(y[i], 2.0 * s + 0.5 * y0[i]));
            }
        }
    }

    fn spd(n: usize) -> Vec<f64> {
        let b = mat(n, n, 12);
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i + j * n] = (0..n).map(|l| b[i + l * n] * b[j + l * n]).sum::<f64>()
                    + if i == j { 0.5 } else { 0.0 };
            }
        }
        a
    }

    #[test]
    fn cholesky_lu_and_solves_invert() {
        let n = 5;
        let a = spd(n);
        let rhs = mat(n, 2, 13);
        let ni = n as c_int;
        let two = 2 as c_int;
        for uplo in [b'L', b'U'] {
            let mut f = a.clone();
            let mut x = rhs.clone();
            let mut info = 0;
            unsafe {
                dpotrf_(&(uplo as c_char), &ni, f.as_mut_ptr(), &ni, &mut info);
                assert_eq!(info, 0);
                dpotrs_(
                    &(uplo as c_char),
                    &ni,
                    &two,
                    f.as_ptr(),
                    &ni,
                    x.as_mut_ptr(),
                    &ni,
                    &mut info,
                );
            }
            for r in 0..2 {
                for i in 0..n {
                    let ax: f64 = (0..n).map(|l| a[i + l * n] * x[l + r * n]).sum();
                    assert!((ax - rhs[i + r * n]).abs() < 1e-10);
                }
            }
        }
        // Not positive definite: info names the failing minor.
        let mut f = a.clone();
        f[2 + 2 * n] = -100.0;
        let mut info = 0;
        unsafe { dpotrf_(&(b'L' as c_char), &ni, f.as_mut_ptr(), &ni, &mut info) };
        assert_eq!(info, 3);
        // LU on a general matrix.
        let g = mat(n, n, 14);
        let mut f = g.clone();
        let mut x = rhs.clone();
        let mut ipiv = vec![0; n];
        unsafe {
            dgesv_(
                &ni,
                &two,
                f.as_mut_ptr(),
                &ni,
                ipiv.as_mut_ptr(),
                x.as_mut_ptr(),
                &ni,
                &mut info,
            )
        };
        assert_eq!(info, 0);
        for r in 0..2 {
            for i in 0..n {
                let gx: f64 = (0..n).map(|l| g[i + l * n] * x[l + r * n]).sum();
                assert!((gx - rhs[i + r * n]).abs() < 1e-10);
            }
        }
    }

    #[test]
    fn eigen_and_svd_reconstruct() {
        let n = 6;
        let a = spd(n);
        let mut w = vec![0.0; n];
        let mut z = vec![0.0; n * n];
        let mut isuppz = vec![0; 2 * n];
        let (mut work, mut iwork) = (vec![0.0; 1], vec![0; 1]);
        let (ni, m1, zero) = (n as c_int, -1 as c_int, 0 as c_int);
        let (mut m, mut info) = (0, 0);
        let mut f = a.clone();
        unsafe {
            dsyevr_(
                &(b'V' as c_char),
                &(b'A' as c_char),
                &(b'U' as c_char),
                &ni,
                f.as_mut_ptr(),
                &ni,
                &0.0,
                &0.0,
                &zero,
                &zero,
                &-1.0,
                &mut m,
                w.as_mut_ptr(),
                z.as_mut_ptr(),
                &ni,
                isuppz.as_mut_ptr(),
                work.as_mut_ptr(),
                &m1,
                iwork.as_mut_ptr(),
                &m1,
                &mut info,
            );
            assert!(info == 0 && work[0] >= 1.0 && iwork[0] >= 1);
            let (lw, liw) = (work[0] as c_int, iwork[0]);
            work.resize(lw as usize, 0.0);
            iwork.resize(liw as usize, 0);
            dsyevr_(
                &(b'V' as c_char),
                &(b'A' as c_char),
                &(b'U' as c_char),
                &ni,
                f.as_mut_ptr(),
                &ni,
                &0.0,
                &0.0,
                &zero,
                &zero,
                &-1.0,
                &mut m,
                w.as_mut_ptr(),
                z.as_mut_ptr(),
                &ni,
                isuppz.as_mut_ptr(),
                work.as_mut_ptr(),
                &lw,
                iwork.as_mut_ptr(),
                &liw,
                &mut info,
            );
        }
        assert_eq!((info, m), (0, n as c_int));
        assert!(w.windows(2).all(|p| p[0] <= p[1]));
        for i in 0..n {
            for j in 0..n {
                let r: f64 = (0..n).map(|l| z[i + l * n] * w[l] * z[j + l * n]).sum();
                assert!((r - a[i + j * n]).abs() < 1e-10);
            }
        }
        // SVD of a 4 × 6 and a 6 × 4 matrix, thin.
        for (m, n) in [(4usize, 6usize), (6, 4)] {
            let g = mat(m, n, 15);
            let k = m.min(n);
            for algo in 0..2 {
                let mut f = g.clone();
                let mut s = vec![0.0; k];
                let mut u = vec![0.0; m * k];
                let mut vt = vec![0.0; k * n];
                let mut work = vec![0.0; 1];
                let mut iwork = vec![0; 8 * k];
                let (mi, ni, ki, lw) = (m as c_int, n as c_int, k as c_int, -1 as c_int);
                let job = b'S' as c_char;
                let mut info = 0;
                unsafe {
                    if algo == 0 {
                        dgesdd_(
                            &job,
                            &mi,
                            &ni,
                            f.as_mut_ptr(),
                            &mi,
                            s.as_mut_ptr(),
                            u.as_mut_ptr(),
                            &mi,
                            vt.as_mut_ptr(),
                            &ki,
                            work.as_mut_ptr(),
                            &lw,
                            iwork.as_mut_ptr(),
                            &mut info,
                        );
                        let lw = work[0] as c_int;
                        work.resize(lw as usize, 0.0);
                        dgesdd_(
                            &job,
                            &mi,
                            &ni,
                            f.as_mut_ptr(),
                            &mi,
                            s.as_mut_ptr(),
                            u.as_mut_ptr(),
                            &mi,
                            vt.as_mut_ptr(),
                            &ki,
                            work.as_mut_ptr(),
                            &lw,
                            iwork.as_mut_ptr(),
                            &mut info,
                        );
                    } else {
                        dgesvd_(
                            &job,
                            &job,
                            &mi,
                            &ni,
                            f.as_mut_ptr(),
                            &mi,
                            s.as_mut_ptr(),
                            u.as_mut_ptr(),
                            &mi,
                            vt.as_mut_ptr(),
                            &ki,
                            work.as_mut_ptr(),
                            &lw,
                            &mut info,
                        );
                        let lw = work[0] as c_int;
                        work.resize(lw as usize, 0.0);
                        dgesvd_(
                            &job,
                            &job,
                            &mi,
                            &ni,
                            f.as_mut_ptr(),
                            &mi,
                            s.as_mut_ptr(),
                            u.as_mut_ptr(),
                            &mi,
                            vt.as_mut_ptr(),
                            &ki,
                            work.as_mut_ptr(),
                            &lw,
                            &mut info,
                        );
                    }
                }
                assert_eq!(info, 0);
                assert!(s.windows(2).all(|p| p[0] >= p[1]));
                for i in 0..m {
                    for j in 0..n {
                        let r: f64 = (0..k).map(|l| u[i + l * m] * s[l] * vt[l + j * k]).sum();
                        assert!((r - g[i + j * m]).abs() < 1e-10);
                    }
                }
            }
        }
    }
}
