//! Why a plant specification was refused: one message per problem, meant to become a config
//! error (the config layer adds the file, line and column).

use std::fmt;

/// What kind of problem a [`PlantError`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlantErrorKind {
    /// Matrix or vector sizes that do not fit together.
    Shape,
    /// A NaN or infinite entry.
    NonFinite,
    /// The tracked outputs cannot all follow constant references with zero steady-state error.
    Untrackable,
    /// The base loop is not (Schur) stable.
    Unstable,
    /// A design (LQR, pole placement) that cannot be carried out with these inputs.
    Design,
    /// A bad physical-parameter name or value.
    Parameter,
}

/// A refused plant specification: its kind and a message that says what is wrong and why.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantError {
    pub kind: PlantErrorKind,
    pub message: String,
}

impl PlantError {
    pub fn new(kind: PlantErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

impl fmt::Display for PlantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for PlantError {}

/// A failed eigenvalue computation in a plant's design or check (e.g.
/// [`crate::core::linalg::spectral_radius`]).
impl From<faer::linalg::evd::EvdError> for PlantError {
    fn from(e: faer::linalg::evd::EvdError) -> Self {
        PlantError::new(
            PlantErrorKind::Design,
            format!("the eigenvalue solver did not converge ({e:?})"),
        )
    }
}
