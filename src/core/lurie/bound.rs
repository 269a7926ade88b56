//! The certified bound (step 4 of [`super`]): condition the system, solve the SDP, and
//! verify its point in f64 at γ² raised step by step over the solver's optimum, with the
//! margin-maximising SDP as a second chance; only a verified γ² is returned.

use super::conditioning::Conditioned;
use super::sdp::{Objective, SdpSolution, solve_sdp};
use super::verify::{Verification, verify_certificate};
use super::{LurieError, LurieSystem};
use crate::core::linalg::{Matrix, spectral_radius};
use std::time::Instant;

/// A verified bound and its certificate.
#[derive(Clone, Debug, PartialEq)]
pub struct GainBound {
    /// The verified upper bound on the incremental ℓ2 gain: √`gamma_sq`.
    pub gamma: f64,
    /// The verified γ² (the certificate's).
    pub gamma_sq: f64,
    /// √ of the optimal γ² the first SDP reported (not itself verified).
    pub solver_gamma: f64,
    /// Largest eigenvalue of the verified LMI (< 0).
    pub verified_margin: f64,
    /// Its rounding floor (`verified_margin` < −`rounding_floor`).
    pub rounding_floor: f64,
    /// The relative raise of γ² over the solver's value that the check needed.
    pub gamma_sq_raise: f64,
    /// Whether the margin-maximising second SDP was needed.
    pub margin_sdp_used: bool,
    /// clarabel's status for the SDP whose point was verified (e.g. "Solved"; any status
    /// with a finite point is verified, so this is informative only).
    pub solver_status: String,
    /// The certificate: V(ξ) = ξᵀPξ (symmetric, n × n) and the multipliers λ (≥ 0).
    pub p: Matrix,
    pub lambda: Vec<f64>,
    /// Interior-point iterations over all SDP solves.
    pub iterations: u32,
    /// Number of SDP solves.
    pub solves: u32,
    /// clarabel's solve time over all solves, and the wall time of the whole call (s).
    pub solver_seconds: f64,
    pub total_seconds: f64,
    /// The output scale c the SDP was solved with (y/c).
    pub output_scale: f64,
}

/// Relative raises of γ² over the first SDP's optimum, tried in this order.
const RAISES: [f64; 11] = [
    0.0, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1,
];
/// From this raise on, a raise that the first SDP's (P, λ) does not pass is also tried with
/// the margin-maximising SDP at that γ².
const MARGIN_FROM: f64 = 1e-6;

/// A certified upper bound on the incremental ℓ2 gain of `sys` from ξ_0 = 0 (see the module
/// docs for the LMI, the proof and the verification). `Err` says why no certificate was
/// found (A not Schur stable, the SDP infeasible, or no verified point).
pub fn incremental_gain_bound(sys: &LurieSystem) -> Result<GainBound, LurieError> {
    let start = Instant::now();
    let dims = sys.validate()?;
    check_schur_stable(&sys.a)?;
    let conditioned = Conditioned::new(sys, dims)?;
    let mut tally = SolverTally::default();
    let first = tally.count(solve_sdp(&conditioned.system, Objective::MinGammaSq)?);
    let g_star = first.g * conditioned.gamma_sq_scale();
    let (p1, lam1) = conditioned.unscale(&first.p, &first.lambda);
    let finish = |found: Verified, tally: &SolverTally| GainBound {
        gamma: found.gamma_sq.sqrt(),
        gamma_sq: found.gamma_sq,
        solver_gamma: g_star.sqrt(),
        verified_margin: found.verification.lmi_max_eigenvalue,
        rounding_floor: found.verification.lmi_floor,
        gamma_sq_raise: found.raise,
        margin_sdp_used: found.margin_sdp_used,
        solver_status: found.solver_status,
        p: found.p,
        lambda: found.lambda,
        iterations: tally.iterations,
        solves: tally.solves,
        solver_seconds: tally.seconds,
        total_seconds: start.elapsed().as_secs_f64(),
        output_scale: conditioned.output_scale,
    };
    let mut last = String::new();
    // Raises in increasing order: the first verified one gives the smallest γ² found.
    for raise in RAISES {
        let g = g_star * (1.0 + raise);
        let v = verify_certificate(sys, &p1, &lam1, g)?;
        if v.holds {
            let found = Verified {
                p: p1,
                lambda: lam1,
                gamma_sq: g,
                verification: v,
                raise,
                margin_sdp_used: false,
                solver_status: first.status,
            };
            return Ok(finish(found, &tally));
        }
        if raise < MARGIN_FROM {
            continue;
        }
        match margin_attempt(sys, &conditioned, g, raise, &mut tally)? {
            Ok(found) => return Ok(finish(found, &tally)),
            Err(why) => last = why,
        }
    }
    Err(LurieError::NotVerified(format!(
        "no verified certificate up to γ² = (1 + {:e}) × the solver's optimum {g_star:.6e}; last: {last}",
        RAISES[RAISES.len() - 1]
    )))
}

/// Refuses an A that is not Schur stable (or whose spectral radius is NaN: an overflow in
/// the eigensolver).
fn check_schur_stable(a: &Matrix) -> Result<(), LurieError> {
    let (rho, _) = spectral_radius(a)
        .map_err(|e| LurieError::Numerical(format!("eigenvalues failed: {e:?}")))?;
    if rho.is_nan() || rho >= 1.0 {
        return Err(LurieError::NotSchurStable {
            spectral_radius: rho,
        });
    }
    Ok(())
}

/// The margin-maximising SDP at γ² = `g` and the check of its point: the verified
/// certificate, or (inner `Err`) why it failed, for the final message.
fn margin_attempt(
    sys: &LurieSystem,
    conditioned: &Conditioned,
    g: f64,
    raise: f64,
    tally: &mut SolverTally,
) -> Result<Result<Verified, String>, LurieError> {
    let objective = Objective::MaxMargin {
        gamma_sq: g / conditioned.gamma_sq_scale(),
    };
    let sol = match solve_sdp(&conditioned.system, objective) {
        Ok(s) => tally.count(s),
        Err(e) => return Ok(Err(e.to_string())),
    };
    let (p2, lam2) = conditioned.unscale(&sol.p, &sol.lambda);
    let v = verify_certificate(sys, &p2, &lam2, g)?;
    if v.holds {
        return Ok(Ok(Verified {
            p: p2,
            lambda: lam2,
            gamma_sq: g,
            verification: v,
            raise,
            margin_sdp_used: true,
            solver_status: sol.status,
        }));
    }
    Ok(Err(format!(
        "at γ² = {g:.12e}: λ_max(L) = {:.3e} (floor {:.3e}), λ_min(P) = {:.3e}",
        v.lmi_max_eigenvalue, v.lmi_floor, v.p_min_eigenvalue
    )))
}

/// Iterations, solves and solver time over every SDP solve of one bound.
#[derive(Default)]
struct SolverTally {
    iterations: u32,
    solves: u32,
    seconds: f64,
}

impl SolverTally {
    fn count(&mut self, sol: SdpSolution) -> SdpSolution {
        self.iterations += sol.iterations;
        self.solves += 1;
        self.seconds += sol.seconds;
        sol
    }
}

/// A certificate that passed the check, in the caller's coordinates.
struct Verified {
    p: Matrix,
    lambda: Vec<f64>,
    gamma_sq: f64,
    verification: Verification,
    raise: f64,
    margin_sdp_used: bool,
    solver_status: String,
}
