//! The a-posteriori check of a certificate (P, λ, γ²) in f64, on the caller's own matrices
//! (step 3 of [`super`]): L(P, λ, γ²) is formed with the matrix of absolute values of its
//! terms, whose norm bounds the rounding error, and its largest eigenvalue must lie below
//! that floor; P must be positive semidefinite beyond its own floor and λ ≥ 0. Nothing here
//! depends on how the certificate was found.

use super::{LurieDims, LurieError, LurieSystem};
use crate::core::linalg::{Matrix, frobenius, symmetrised};

/// The a-posteriori check of a certificate (P, λ, γ²) for a system.
#[derive(Clone, Debug, PartialEq)]
pub struct Verification {
    /// Largest eigenvalue of L(P, λ, γ²) as computed in f64 (must be < −`lmi_floor`).
    pub lmi_max_eigenvalue: f64,
    /// Rounding floor of that eigenvalue: 8 (d + n + p) ε ‖|terms|‖_F.
    pub lmi_floor: f64,
    /// Smallest eigenvalue of P (must be ≥ `p_floor`).
    pub p_min_eigenvalue: f64,
    /// 8 n ε ‖P‖_F.
    pub p_floor: f64,
    /// Smallest multiplier (must be ≥ 0).
    pub lambda_min: f64,
    /// All three conditions hold: the exact L of these f64 numbers is negative definite,
    /// P ⪰ 0 and λ ≥ 0, so √γ² bounds the incremental ℓ2 gain.
    pub holds: bool,
}

/// Checks, in f64, that (P, λ, γ²) certifies Σ|Δy|² ≤ γ² Σ|Δu|² for `sys`: L(P, λ, γ²)
/// negative definite beyond its rounding floor, P ⪰ 0 beyond its floor, λ ≥ 0. `p` is
/// symmetrised here (the certificate is its symmetric part).
pub fn verify_certificate(
    sys: &LurieSystem,
    p: &Matrix,
    lambda: &[f64],
    gamma_sq: f64,
) -> Result<Verification, LurieError> {
    let dims = sys.validate()?;
    check_certificate_shape(dims, p, lambda, gamma_sq)?;
    let (n, q) = (dims.states, dims.channels);
    let p = symmetrised(p);
    let (l, abs) = lmi_with_abs(sys, &p, lambda, gamma_sq);
    let eps = f64::EPSILON;
    let d = dims.lmi_size();
    let lmi_floor = 8.0 * (d + n + dims.outputs) as f64 * eps * frobenius(&abs);
    let lmi_max = eigenvalues(&l)?
        .last()
        .copied()
        .unwrap_or(f64::NEG_INFINITY);
    let p_min = eigenvalues(&p)?.first().copied().unwrap_or(f64::INFINITY);
    let p_floor = 8.0 * n as f64 * eps * frobenius(&p);
    let lambda_min = lambda.iter().copied().fold(f64::INFINITY, f64::min);
    let holds = lmi_max < -lmi_floor && p_min >= p_floor && (q == 0 || lambda_min >= 0.0);
    Ok(Verification {
        lmi_max_eigenvalue: lmi_max,
        lmi_floor,
        p_min_eigenvalue: p_min,
        p_floor,
        lambda_min: if q == 0 { 0.0 } else { lambda_min },
        holds,
    })
}

/// P is n × n, one multiplier per channel, every number finite.
fn check_certificate_shape(
    dims: LurieDims,
    p: &Matrix,
    lambda: &[f64],
    gamma_sq: f64,
) -> Result<(), LurieError> {
    let (n, q) = (dims.states, dims.channels);
    if p.shape() != (n, n) {
        return Err(LurieError::InvalidCertificate(format!(
            "P is {:?}, expected ({n}, {n})",
            p.shape()
        )));
    }
    if lambda.len() != q {
        return Err(LurieError::InvalidCertificate(format!(
            "{} multipliers for {q} channels",
            lambda.len()
        )));
    }
    if !gamma_sq.is_finite() || p.as_slice().iter().any(|x| !x.is_finite()) {
        return Err(LurieError::InvalidCertificate(
            "non-finite certificate".into(),
        ));
    }
    Ok(())
}

/// L(P, λ, g) of the module docs (P as given: symmetrise it first), and the matrix of
/// absolute values of its terms that bounds the rounding error of forming it.
fn lmi_with_abs(sys: &LurieSystem, p: &Matrix, lambda: &[f64], g: f64) -> (Matrix, Matrix) {
    let LurieDims {
        states: n,
        inputs: m,
        ..
    } = sys.dims();
    let d = sys.dims().lmi_size();
    let (w, c, z) = sys.stacked();
    let wt = w.transpose();
    let ct = c.transpose();
    // Wᵀ P W + Cᵀ C, and |W|ᵀ |P| |W| + |C|ᵀ |C|.
    let mut l = wt.matmul(&p.matmul(&w));
    l.add_block(0, 0, &ct.matmul(&c));
    let (wa, ca, pa) = (abs_matrix(&w), abs_matrix(&c), abs_matrix(p));
    let mut abs = wa.transpose().matmul(&pa.matmul(&wa));
    abs.add_block(0, 0, &ca.transpose().matmul(&ca));
    // − diag(P, g I_m, 0_q).
    for i in 0..n {
        for j in 0..n {
            l[(i, j)] -= p[(i, j)];
            abs[(i, j)] += pa[(i, j)];
        }
    }
    for i in n..n + m {
        l[(i, i)] -= g;
        abs[(i, i)] += g.abs();
    }
    // Σ_i λ_i [s_i (E_φiᵀ Z_i + Z_iᵀ E_φi) − 2 E_φiᵀ E_φi].
    for (k, (&lam, &s)) in lambda.iter().zip(&sys.slopes).enumerate() {
        let f = n + m + k;
        for j in 0..d {
            let v = lam * s * z[(k, j)];
            l[(f, j)] += v;
            l[(j, f)] += v;
            abs[(f, j)] += v.abs();
            abs[(j, f)] += v.abs();
        }
        l[(f, f)] -= 2.0 * lam;
        abs[(f, f)] += 2.0 * lam.abs();
    }
    (symmetrised(&l), abs)
}

fn abs_matrix(m: &Matrix) -> Matrix {
    Matrix::from_fn(m.rows(), m.cols(), |i, j| m[(i, j)].abs())
}

/// The eigenvalues of a symmetric matrix, ascending (faer's self-adjoint solver).
fn eigenvalues(m: &Matrix) -> Result<Vec<f64>, LurieError> {
    if m.rows() == 0 {
        return Ok(Vec::new());
    }
    m.to_faer()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .map_err(|e| LurieError::Numerical(format!("eigensolver failed: {e:?}")))
}
