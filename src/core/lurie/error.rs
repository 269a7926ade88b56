//! Why a Lur'e system, or a certificate of its gain, was refused, or why no certified bound
//! was found: one variant per cause, each with the message that says what went wrong.

use std::fmt;

#[derive(Clone, Debug, PartialEq)]
pub enum LurieError {
    /// A matrix of the wrong shape or with a non-finite entry, or a bad slope bound.
    InvalidSystem(String),
    /// A certificate (P, λ, γ²) that does not fit the system, or is not finite.
    InvalidCertificate(String),
    /// A is not Schur stable, so no certificate exists (see [`super`]).
    NotSchurStable { spectral_radius: f64 },
    /// A dense eigen- or linear solve failed, or gave a singular state transform.
    Numerical(String),
    /// The SDP solver ended without a point worth verifying (infeasible, or no solution).
    Solver(String),
    /// No candidate certificate passed the f64 verification.
    NotVerified(String),
}

impl fmt::Display for LurieError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LurieError::InvalidSystem(what)
            | LurieError::InvalidCertificate(what)
            | LurieError::Numerical(what)
            | LurieError::Solver(what)
            | LurieError::NotVerified(what) => f.write_str(what),
            LurieError::NotSchurStable { spectral_radius } => write!(
                f,
                "A is not Schur stable (spectral radius {spectral_radius:e}): φ ≡ 0 is an admissible \
                 nonlinearity, and L ≺ 0 with P ⪰ 0 requires AᵀPA − P ≺ 0, which has no solution"
            ),
        }
    }
}

impl std::error::Error for LurieError {}
