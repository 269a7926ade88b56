//! A certified upper bound on the incremental ℓ2 gain of a discrete-time Lur'e system, by an
//! SDP (clarabel, PSD cones) whose solution is checked afterwards in f64.
//!
//! # The system
//!
//! At each step t, with state ξ, input u, output y and nonlinearity outputs φ:
//!
//! ```text
//!   ξ_{t+1} = A ξ_t + B_u u_t + B_φ φ_t,      z_t = C_z ξ_t + D_zu u_t,
//!   y_t     = C_y ξ_t + D_yu u_t + D_yφ φ_t,  φ_{t,i} = φ_i(z_{t,i}),      ξ_0 = 0,
//! ```
//!
//! where each scalar φ_i is incrementally slope-restricted in [0, s_i]:
//! 0 ≤ (φ_i(a) − φ_i(b)) / (a − b) ≤ s_i for a ≠ b (tanh: s = 1). There may be no
//! channel at all; the problem is then the bounded-real lemma of (A, B_u, C_y, D_yu).
//!
//! # The certificate
//!
//! Take two input sequences u¹, u² and their trajectories, both from ξ_0 = 0, and write
//! Δξ = ξ¹ − ξ², Δu, Δz, Δφ, Δy likewise. The increments obey the linear equations above
//! (the dynamics are linear in (ξ, u, φ); a constant input such as a held reference drops out)
//! with Δξ_0 = 0, and each channel satisfies the incremental sector condition
//!
//! ```text
//!   Δφ_i (s_i Δz_i − Δφ_i) ≥ 0.                                                     (S)
//! ```
//!
//! Proof of (S): if Δz_i = 0 then Δφ_i = 0 (φ_i is a function); otherwise
//! Δφ_i = σ Δz_i with σ ∈ [0, s_i], and Δφ_i (s_i Δz_i − Δφ_i) = σ (s_i − σ) Δz_i² ≥ 0.
//!
//! Let v = (Δξ, Δu, Δφ) ∈ ℝ^d, d = n + m + q, and write the rows of the system as
//! Δξ⁺ = W v, Δy = C v, Δz = Z v with W = [A B_u B_φ], C = [C_y D_yu D_yφ],
//! Z = [C_z D_zu 0]; let E_φi v = Δφ_i. Given P = Pᵀ ⪰ 0, λ ∈ ℝ^q with λ ≥ 0, and g = γ²,
//! define the symmetric d × d matrix
//!
//! ```text
//!   L(P, λ, g) = Wᵀ P W − diag(P, g I_m, 0_q) + Cᵀ C
//!                + Σ_i λ_i [ s_i (E_φiᵀ Z_i + Z_iᵀ E_φi) − 2 E_φiᵀ E_φi ].
//! ```
//!
//! By construction, for every v,
//!
//! ```text
//!   vᵀ L v = V(Δξ⁺) − V(Δξ) + |Δy|² − g |Δu|² + 2 Σ_i λ_i Δφ_i (s_i Δz_i − Δφ_i),
//! ```
//!
//! with V(ξ) = ξᵀ P ξ. L is affine in (P, λ, g): Cᵀ C is a constant matrix, so the output
//! term needs no Schur complement when g = γ² (not γ) is the variable; the Schur form
//! [[·, Cᵀ], [C, −γ I]] is only needed to make the LMI linear in γ itself, and it would
//! enlarge the PSD block from d to d + p. If L ⪯ 0, then along any pair of trajectories, by
//! (S) and λ ≥ 0 (the S-procedure),
//!
//! ```text
//!   V(Δξ_{t+1}) − V(Δξ_t) + |Δy_t|² − g |Δu_t|² ≤ −2 Σ_i λ_i Δφ_{t,i} (s_i Δz_{t,i} − Δφ_{t,i}) ≤ 0.
//! ```
//!
//! Summing over t = 0, …, T − 1 telescopes V:
//! V(Δξ_T) − V(Δξ_0) + Σ_{t<T} |Δy_t|² ≤ g Σ_{t<T} |Δu_t|². Here V(Δξ_0) = 0 because both
//! trajectories start at ξ_0 = 0, and V(Δξ_T) ≥ 0 because P ⪰ 0, so
//!
//! ```text
//!   Σ_{t<T} |Δy_t|² ≤ γ² Σ_{t<T} |Δu_t|²    for every horizon T and every input pair,
//! ```
//!
//! which is the incremental ℓ2 gain bound γ (for ℓ2 inputs let T → ∞; the partial sums are
//! monotone). Without ξ_0 = 0 (or P ⪰ 0) the telescoped V terms would not drop. A strict
//! L ≺ 0 with P ⪰ 0 also forces AᵀPA − P ≺ 0 (the ξ-block), so A must be Schur stable:
//! an unstable A is refused before any solve.
//!
//! # Computing and verifying it
//!
//! 1. Conditioning (none of it changes the problem, only the numbers the solver sees):
//!    the output is divided by c, a cheap lower estimate of the gain (the H∞ norm of the
//!    linearisation at mid slopes s_i/2, itself an admissible nonlinearity), so that the
//!    solver's γ² is ≈ 1; the state is put in balanced coordinates ξ = T ξ̃ of
//!    (A, [B_u B_φ], [C_y; C_z]) (P = T⁻ᵀ P̃ T⁻¹); each channel is rescaled,
//!    φ̃_i(ζ) = φ_i(ζ/β_i)/α_i with ζ = β_i z_i (slope bound s_i/(α_i β_i), multiplier
//!    λ_i = λ̃_i/α_i²), so that its columns of [B_φ; D_yφ] and row of [C_z D_zu] have unit
//!    norm. Without the balancing, clarabel stalls with a numerical error on the robots.
//! 2. clarabel solves min g s.t. L(P, λ, g) ⪯ 0, P ⪰ 0, λ ≥ 0 (variables: the upper
//!    triangle of P, λ, g; the PSD constraints in clarabel's scaled upper-triangular "svec"
//!    form, column by column, off-diagonal entries times √2).
//! 3. Verification ([`verify_certificate`]), in f64 on the caller's own matrices: P is
//!    mapped back and symmetrised, λ clamped at 0, L is formed and its largest eigenvalue
//!    computed by faer's self-adjoint solver. The certificate holds if λ_max(L) < −floor and
//!    λ_min(P) ≥ floor_P, with floor = 8 (d + n + p) ε ‖|W|ᵀ|P||W| + |C|ᵀ|C| + |the other
//!    terms|‖_F and floor_P = 8 n ε ‖P‖_F: bounds on the rounding error of forming L in f64
//!    plus the backward error of the eigensolver, under the usual error model (this is not
//!    interval arithmetic). Then the exact L of these f64 numbers is negative definite, P is
//!    positive semidefinite, and the proof above applies to the system as given.
//! 4. The solver's g lies on the boundary of the feasible set (up to its tolerances), so the
//!    check is repeated with g raised by a relative 0, 1e-10, 1e-9, …, 1e-1, the first pass
//!    winning. From a raise of 1e-6 on, a raise that the first (P, λ) does not pass is also
//!    tried with a second SDP that fixes g and maximises the margin (min t s.t. L ⪯ t I,
//!    P ⪰ 0, λ ≥ 0): it helps where the tight direction is one that g does not reach (e.g.
//!    a channel whose multiplier went to 0). Only a verified g is returned, as γ = √g;
//!    `Err` if none passes.
//!
//! Cost: the LMI block is d × d with d = n + m + q (28 for two robots), and clarabel's KKT
//! system has a dense block of size d(d+1)/2 per PSD cone, so the solve grows like d⁶;
//! d up to ~50 is a matter of seconds, d ≈ 100 is not practical this way.

mod bound;
mod conditioning;
mod error;
mod frequency;
mod sdp;
mod system;
mod verify;

pub use bound::{GainBound, incremental_gain_bound};
pub use error::LurieError;
pub use frequency::{frequency_gain, frequency_response, hinf_norm_sweep, peak_sinusoid};
pub use system::{LurieDims, LurieSystem};
pub use verify::{Verification, verify_certificate};

#[cfg(test)]
mod tests;
