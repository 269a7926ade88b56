//! The linear algebra of designing and checking a linear plant's integral base controller:
//! the augmented model, the closed-loop matrix as simulated (its spectral radius is
//! [`crate::core::linalg::spectral_radius`]'s), the
//! trackability rank test, the discrete algebraic Riccati equation (LQR) and Ackermann's
//! formula (pole placement for one input). See [`super`] for the conventions.

use super::{check_finite, err};
use crate::core::linalg::{Matrix, frobenius, spectral_radius, symmetrised};
use crate::core::plant::error::{PlantError, PlantErrorKind};
use faer::c64;
use faer::linalg::solvers::Solve;

pub(crate) const RANK_TOL: f64 = 1e-10;

/// Numerical rank (singular values above [`RANK_TOL`] · the largest) and the singular values.
fn rank(m: &Matrix) -> Result<(usize, Vec<f64>), PlantError> {
    let s = m.to_faer().singular_values().map_err(|e| {
        err(
            PlantErrorKind::Design,
            format!("the singular value decomposition did not converge ({e:?})"),
        )
    })?;
    let top = s.first().copied().unwrap_or(0.0);
    Ok((s.iter().filter(|&&x| x > RANK_TOL * top).count(), s))
}

/// Refuses a C that cannot track every constant reference with zero steady-state error:
/// rank [[A − I, B], [C, 0]] must be n + p (an equilibrium (x, u) with x = A x + B u and
/// C x = r exists for every r, and it is the equilibrium of any stable integral loop).
pub(crate) fn check_trackable(a: &Matrix, b: &Matrix, c: &Matrix) -> Result<(), PlantError> {
    let (n, m, p) = (a.rows(), b.cols(), c.rows());
    if m < p {
        return Err(err(
            PlantErrorKind::Untrackable,
            format!(
                "C is not trackable: p = {p} tracked outputs but only m = {m} inputs, so \
                 rank [[A − I, B], [C, 0]] < n + p and not every constant reference can be held \
                 with zero steady-state error"
            ),
        ));
    }
    let mut big = Matrix::zeros(n + p, n + m);
    for i in 0..n {
        for j in 0..n {
            big[(i, j)] = a[(i, j)] - if i == j { 1.0 } else { 0.0 };
        }
        for j in 0..m {
            big[(i, n + j)] = b[(i, j)];
        }
    }
    for i in 0..p {
        for j in 0..n {
            big[(n + i, j)] = c[(i, j)];
        }
    }
    let (r, s) = rank(&big)?;
    if r < n + p {
        return Err(err(
            PlantErrorKind::Untrackable,
            format!(
                "C is not trackable: rank [[A − I, B], [C, 0]] = {r} < n + p = {} (singular \
                 value {:.3e} of {:.3e}), so some constant references cannot be held with zero \
                 steady-state error: the plant has a transmission zero at z = 1 from u to C x \
                 (e.g. an output that is a difference of states that u cannot hold apart), or \
                 the rows of C are dependent",
                n + p,
                s[n + p - 1],
                s[0]
            ),
        ));
    }
    Ok(())
}

/// The augmented design model of the loop with the current integrator:
/// A_aug = [[A, 0], [−C, I]] ((n + p) × (n + p)), B_aug = [B; 0] ((n + p) × m).
pub(crate) fn augmented_model(a: &Matrix, b: &Matrix, c: &Matrix) -> (Matrix, Matrix) {
    let (n, m, p) = (a.rows(), b.cols(), c.rows());
    let a_aug = Matrix::from_fn(n + p, n + p, |i, j| match (i < n, j < n) {
        (true, true) => a[(i, j)],
        (true, false) => 0.0,
        (false, true) => -c[(i - n, j)],
        (false, false) => {
            if i == j {
                1.0
            } else {
                0.0
            }
        }
    });
    let b_aug = Matrix::from_fn(n + p, m, |i, j| if i < n { b[(i, j)] } else { 0.0 });
    (a_aug, b_aug)
}

/// The simulated gains (K, K_i) from a feedback u = −K_aug (x, v) on the augmented model
/// (K_aug = [K_x K_v], m × (n + p)): K = K_x + K_v C, K_i = K_v.
pub(crate) fn gains_from_augmented(k_aug: &Matrix, c: &Matrix) -> (Matrix, Matrix) {
    let (m, p, n) = (k_aug.rows(), c.rows(), c.cols());
    assert_eq!(k_aug.cols(), n + p, "K_aug shape");
    let k_v = k_aug.block(0, n, m, p);
    let mut k = k_aug.block(0, 0, m, n);
    k.add_block(0, 0, &k_v.matmul(c));
    (k, k_v)
}

/// The closed-loop matrix of (x, v) as simulated:
/// M = [[A − B K + B K_i C, −B K_i], [−C, I]].
pub(crate) fn closed_loop_matrix(
    a: &Matrix,
    b: &Matrix,
    c: &Matrix,
    k: &Matrix,
    k_i: &Matrix,
) -> Matrix {
    let (n, p) = (a.rows(), c.rows());
    let bk = b.matmul(k);
    let bki = b.matmul(k_i);
    let bkic = bki.matmul(c);
    Matrix::from_fn(n + p, n + p, |i, j| match (i < n, j < n) {
        (true, true) => a[(i, j)] - bk[(i, j)] + bkic[(i, j)],
        (true, false) => -bki[(i, j - n)],
        (false, true) => -c[(i - n, j)],
        (false, false) => {
            if i == j {
                1.0
            } else {
                0.0
            }
        }
    })
}

pub(super) fn lin(a: &Matrix, sa: f64, b: &Matrix, sb: f64) -> Matrix {
    Matrix::from_fn(a.rows(), a.cols(), |i, j| sa * a[(i, j)] + sb * b[(i, j)])
}

/// `lu⁻¹ · rhs` for a factorisation of a square matrix.
fn lu_solve(lu: &faer::linalg::solvers::PartialPivLu<f64>, rhs: &Matrix) -> Matrix {
    Matrix::from_faer(lu.solve(rhs.to_faer()).as_ref())
}

/// The stabilising solution of a discrete algebraic Riccati equation and its gain.
#[derive(Clone, Debug, PartialEq)]
pub struct DareSolution {
    /// X = Aᵀ X A − Aᵀ X B (R + Bᵀ X B)⁻¹ Bᵀ X A + Q (symmetric positive semi-definite).
    pub x: Matrix,
    /// The LQR gain (R + Bᵀ X B)⁻¹ Bᵀ X A (u = −gain · state).
    pub gain: Matrix,
    /// [`dare_residual`] of `x`.
    pub residual: f64,
    /// Doubling steps taken.
    pub iterations: usize,
}

/// Relative residual of X in the DARE: ‖Aᵀ X A − X − Aᵀ X B (R + Bᵀ X B)⁻¹ Bᵀ X A + Q‖_F
/// / max(‖X‖_F, ‖Q‖_F).
pub(crate) fn dare_residual(a: &Matrix, b: &Matrix, q: &Matrix, r: &Matrix, x: &Matrix) -> f64 {
    let at = a.transpose();
    let xa = x.matmul(a);
    let xb = x.matmul(b);
    let s = lin(r, 1.0, &b.transpose().matmul(&xb), 1.0);
    let bxa = b.transpose().matmul(&xa);
    let lu = s.to_faer().partial_piv_lu();
    // Aᵀ X B (R + Bᵀ X B)⁻¹ Bᵀ X A
    let term = at.matmul(&xb).matmul(&lu_solve(&lu, &bxa));
    let atxa = at.matmul(&xa);
    let res = Matrix::from_fn(x.rows(), x.cols(), |i, j| {
        atxa[(i, j)] - x[(i, j)] - term[(i, j)] + q[(i, j)]
    });
    frobenius(&res) / frobenius(x).max(frobenius(q)).max(f64::MIN_POSITIVE)
}

/// Accepted relative DARE residual.
pub(crate) const DARE_TOL: f64 = 1e-10;

/// Solves the DARE X = Aᵀ X A − Aᵀ X B (R + Bᵀ X B)⁻¹ Bᵀ X A + Q for its stabilising solution
/// by the structured doubling algorithm (SDA; Chu, Fan, Lin & Wang, Int. J. Control 77, 2004):
/// with A₀ = A, G₀ = B R⁻¹ Bᵀ, H₀ = Q,
///   A₊ = A (I + G H)⁻¹ A,   G₊ = G + A (I + G H)⁻¹ G Aᵀ,   H₊ = H + Aᵀ H (I + G H)⁻¹ A,
/// Hₖ → X quadratically when (A, B) is stabilisable and (A, Q) detectable. No stabilising
/// start is needed. The result is refused unless its residual ([`dare_residual`]) is at most
/// [`DARE_TOL`] and A − B·gain is Schur stable.
pub(crate) fn solve_dare(
    a: &Matrix,
    b: &Matrix,
    q: &Matrix,
    r: &Matrix,
) -> Result<DareSolution, PlantError> {
    check_dare_weights(q, r, a.rows(), b.cols())?;
    let r_llt = r.to_faer().llt(faer::Side::Lower).map_err(|_| {
        err(
            PlantErrorKind::Design,
            "R must be positive definite (its Cholesky factorisation failed)",
        )
    })?;
    let bt = b.transpose();
    let r_inv_bt = Matrix::from_faer(r_llt.solve(bt.to_faer()).as_ref());
    let g = symmetrised(&b.matmul(&r_inv_bt));
    let (x, iterations) = doubling(a, g, q)?;
    let xb = x.matmul(b);
    let s = lin(r, 1.0, &bt.matmul(&xb), 1.0);
    let gain = lu_solve(&s.to_faer().partial_piv_lu(), &bt.matmul(&x.matmul(a)));
    let residual = dare_residual(a, b, q, r, &x);
    if residual.is_nan() || residual > DARE_TOL {
        return Err(err(
            PlantErrorKind::Design,
            format!(
                "the DARE solution has relative residual {residual:.3e} > {DARE_TOL:.0e} after \
                 {iterations} doubling steps: is the augmented pair (A_aug, B_aug) stabilisable \
                 and (A_aug, Q) detectable?"
            ),
        ));
    }
    let cl = lin(a, 1.0, &b.matmul(&gain), -1.0);
    let (radius, _) = spectral_radius(&cl)?;
    if radius.is_nan() || radius >= 1.0 {
        return Err(err(
            PlantErrorKind::Design,
            format!(
                "the DARE solution is not stabilising (spectral radius {radius:.6}): is the \
                 augmented pair (A_aug, B_aug) stabilisable and (A_aug, Q) detectable?"
            ),
        ));
    }
    Ok(DareSolution {
        x,
        gain,
        residual,
        iterations,
    })
}

/// Q is nn × nn, R is m × m, both finite and symmetric, Q positive semi-definite.
fn check_dare_weights(q: &Matrix, r: &Matrix, nn: usize, m: usize) -> Result<(), PlantError> {
    if q.shape() != (nn, nn) {
        return Err(err(
            PlantErrorKind::Shape,
            format!(
                "Q is {} × {} but must be {nn} × {nn} (the augmented state (x, v) has n + p = {nn} \
                 components)",
                q.rows(),
                q.cols()
            ),
        ));
    }
    if r.shape() != (m, m) {
        return Err(err(
            PlantErrorKind::Shape,
            format!(
                "R is {} × {} but must be m × m = {m} × {m}",
                r.rows(),
                r.cols()
            ),
        ));
    }
    check_finite("Q", q)?;
    check_finite("R", r)?;
    for (name, s) in [("Q", q), ("R", r)] {
        let scale = s.max_abs();
        for i in 0..s.rows() {
            for j in 0..i {
                if (s[(i, j)] - s[(j, i)]).abs() > 1e-12 * scale {
                    return Err(err(
                        PlantErrorKind::Design,
                        format!("{name} must be symmetric: {name}[{i}][{j}] ≠ {name}[{j}][{i}]"),
                    ));
                }
            }
        }
    }
    let qmin = q
        .to_faer()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN);
    if qmin.is_nan() || qmin < -1e-12 * q.max_abs() {
        return Err(err(
            PlantErrorKind::Design,
            format!("Q must be positive semi-definite (smallest eigenvalue {qmin:.3e})"),
        ));
    }
    Ok(())
}

/// The structured doubling iteration from A₀ = A, G₀ = G = B R⁻¹ Bᵀ, H₀ = Q until Hₖ stops
/// changing (relative 1e-15) or Aₖ vanishes, at most 100 steps: (Hₖ, the steps taken).
fn doubling(a: &Matrix, mut g: Matrix, q: &Matrix) -> Result<(Matrix, usize), PlantError> {
    let mut ak = a.clone();
    let mut h = q.clone();
    let eye = Matrix::identity(a.rows());
    let mut iterations = 0;
    const MAX_ITERATIONS: usize = 100;
    while iterations < MAX_ITERATIONS {
        iterations += 1;
        let w = lin(&eye, 1.0, &g.matmul(&h), 1.0);
        let lu = w.to_faer().partial_piv_lu();
        let s1 = lu_solve(&lu, &ak);
        let s2 = lu_solve(&lu, &g);
        let akt = ak.transpose();
        let h_next = symmetrised(&lin(&h, 1.0, &akt.matmul(&h).matmul(&s1), 1.0));
        let g_next = symmetrised(&lin(&g, 1.0, &ak.matmul(&s2).matmul(&akt), 1.0));
        let a_next = ak.matmul(&s1);
        let change = frobenius(&lin(&h_next, 1.0, &h, -1.0));
        let size = frobenius(&h_next);
        if !size.is_finite() || !frobenius(&g_next).is_finite() || !frobenius(&a_next).is_finite() {
            return Err(err(
                PlantErrorKind::Design,
                "the DARE iteration diverged: is the augmented pair (A_aug, B_aug) stabilisable \
                 and (A_aug, Q) detectable?",
            ));
        }
        h = h_next;
        g = g_next;
        ak = a_next;
        if change <= 1e-15 * size || frobenius(&ak) <= 1e-300 {
            break;
        }
    }
    Ok((h, iterations))
}

/// Coefficients c₀ … c_N (c_N = 1) of Π (z − λᵢ); refused unless the poles are closed under
/// conjugation (the imaginary parts of the coefficients vanish).
pub(crate) fn poly_from_roots(poles: &[c64]) -> Result<Vec<f64>, PlantError> {
    let mut c = vec![c64::new(1.0, 0.0)];
    for &l in poles {
        if !(l.re.is_finite() && l.im.is_finite()) {
            return Err(err(
                PlantErrorKind::NonFinite,
                format!("pole {l} is not finite"),
            ));
        }
        let mut next = vec![c64::new(0.0, 0.0); c.len() + 1];
        for (k, &ck) in c.iter().enumerate() {
            next[k + 1] += ck;
            next[k] -= ck * l;
        }
        c = next;
    }
    let scale = c.iter().fold(1.0f64, |s, z| s.max(z.norm()));
    if c.iter().any(|z| z.im.abs() > 1e-9 * scale) {
        return Err(err(
            PlantErrorKind::Design,
            "the poles must be real or come in complex-conjugate pairs",
        ));
    }
    Ok(c.iter().map(|z| z.re).collect())
}

/// Ackermann's formula: the gain k (length N) with eig(A − b kᵀ) = `poles` for a single-input
/// pair (A (N × N), b), k = e_Nᵀ 𝒞⁻¹ φ(A), 𝒞 = [b, A b, …, A^{N−1} b], φ the desired
/// characteristic polynomial. Refused if (A, b) is not controllable.
pub(crate) fn ackermann(a: &Matrix, b: &[f64], poles: &[c64]) -> Result<Vec<f64>, PlantError> {
    let nn = a.rows();
    assert_eq!(b.len(), nn, "b length");
    if poles.len() != nn {
        return Err(err(
            PlantErrorKind::Design,
            format!("{nn} poles are needed, got {}", poles.len()),
        ));
    }
    let coeffs = poly_from_roots(poles)?;
    // 𝒞 column by column.
    let mut ctrb = Matrix::zeros(nn, nn);
    let mut col = b.to_vec();
    for j in 0..nn {
        for i in 0..nn {
            ctrb[(i, j)] = col[i];
        }
        col = (0..nn)
            .map(|i| (0..nn).map(|l| a[(i, l)] * col[l]).sum())
            .collect();
    }
    let (r, s) = rank(&ctrb)?;
    if r < nn {
        return Err(err(
            PlantErrorKind::Design,
            format!(
                "the augmented pair (A_aug, B_aug) is not controllable (controllability matrix \
                 rank {r} < {nn}, singular value {:.3e} of {:.3e}): its poles cannot all be placed",
                s[nn - 1],
                s[0]
            ),
        ));
    }
    // φ(A) by Horner.
    let mut phi = Matrix::identity(nn);
    phi.scale(coeffs[nn]);
    for k in (0..nn).rev() {
        phi = phi.matmul(a);
        for i in 0..nn {
            phi[(i, i)] += coeffs[k];
        }
    }
    // z = 𝒞⁻ᵀ e_N, k = φ(A)ᵀ z.
    let e_n = Matrix::from_fn(nn, 1, |i, _| if i + 1 == nn { 1.0 } else { 0.0 });
    let z = lu_solve(&ctrb.transpose().to_faer().partial_piv_lu(), &e_n);
    Ok((0..nn)
        .map(|j| (0..nn).map(|i| z[(i, 0)] * phi[(i, j)]).sum())
        .collect())
}
