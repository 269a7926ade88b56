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

use crate::core::linalg::Matrix;
use std::time::Instant;

/// A discrete-time Lur'e system (see the module docs). Shapes: A n×n, B_u n×m, B_φ n×q,
/// C_z q×n, D_zu q×m, C_y p×n, D_yu p×m, D_yφ p×q; `slopes` has q entries s_i ≥ 0.
#[derive(Clone, Debug, PartialEq)]
pub struct LurieSystem {
    pub a: Matrix,
    pub b_u: Matrix,
    pub b_phi: Matrix,
    pub c_z: Matrix,
    pub d_zu: Matrix,
    pub c_y: Matrix,
    pub d_yu: Matrix,
    pub d_yphi: Matrix,
    pub slopes: Vec<f64>,
}

/// The dimensions (n states, m inputs, p outputs, q nonlinearity channels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LurieDims {
    pub states: usize,
    pub inputs: usize,
    pub outputs: usize,
    pub channels: usize,
}

impl LurieSystem {
    /// A linear system (no nonlinearity channel).
    pub fn linear(a: Matrix, b: Matrix, c: Matrix, d: Matrix) -> Self {
        let (n, m, p) = (a.rows(), b.cols(), c.rows());
        Self {
            a,
            b_u: b,
            b_phi: Matrix::zeros(n, 0),
            c_z: Matrix::zeros(0, n),
            d_zu: Matrix::zeros(0, m),
            c_y: c,
            d_yu: d,
            d_yphi: Matrix::zeros(p, 0),
            slopes: Vec::new(),
        }
    }

    pub fn dims(&self) -> LurieDims {
        LurieDims {
            states: self.a.rows(),
            inputs: self.b_u.cols(),
            outputs: self.c_y.rows(),
            channels: self.slopes.len(),
        }
    }

    /// Checks every shape, finiteness and s_i ≥ 0.
    pub fn validate(&self) -> Result<LurieDims, String> {
        let d = self.dims();
        let (n, m, p, q) = (d.states, d.inputs, d.outputs, d.channels);
        let shapes = [
            ("A", &self.a, (n, n)),
            ("B_u", &self.b_u, (n, m)),
            ("B_phi", &self.b_phi, (n, q)),
            ("C_z", &self.c_z, (q, n)),
            ("D_zu", &self.d_zu, (q, m)),
            ("C_y", &self.c_y, (p, n)),
            ("D_yu", &self.d_yu, (p, m)),
            ("D_yphi", &self.d_yphi, (p, q)),
        ];
        for (name, mat, shape) in shapes {
            if mat.shape() != shape {
                return Err(format!(
                    "{name} is {:?}, expected {shape:?} (n={n}, m={m}, p={p}, q={q})",
                    mat.shape()
                ));
            }
            if mat.as_slice().iter().any(|x| !x.is_finite()) {
                return Err(format!("{name} has a non-finite entry"));
            }
        }
        if let Some(s) = self.slopes.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
            return Err(format!("slope {s} is not a finite number ≥ 0"));
        }
        Ok(d)
    }

    /// The linear system obtained with φ_i(z) = σ_i z (an admissible nonlinearity for
    /// σ_i ∈ [0, s_i]): (A + B_φ Σ C_z, B_u + B_φ Σ D_zu, C_y + D_yφ Σ C_z, D_yu + D_yφ Σ D_zu).
    pub fn linearised(&self, sigma: &[f64]) -> (Matrix, Matrix, Matrix, Matrix) {
        assert_eq!(sigma.len(), self.slopes.len(), "one slope per channel");
        let mut bs = self.b_phi.clone();
        let mut ds = self.d_yphi.clone();
        for (j, &s) in sigma.iter().enumerate() {
            for i in 0..bs.rows() {
                bs[(i, j)] *= s;
            }
            for i in 0..ds.rows() {
                ds[(i, j)] *= s;
            }
        }
        let add = |x: &Matrix, y: Matrix| {
            let mut r = x.clone();
            r.add_block(0, 0, &y);
            r
        };
        (
            add(&self.a, bs.matmul(&self.c_z)),
            add(&self.b_u, bs.matmul(&self.d_zu)),
            add(&self.c_y, ds.matmul(&self.c_z)),
            add(&self.d_yu, ds.matmul(&self.d_zu)),
        )
    }

    /// The output sequence for the input sequence `u` from ξ_0 = 0, with φ_i(z) = `phi(i, z)`.
    pub fn simulate(&self, u: &[Vec<f64>], phi: impl Fn(usize, f64) -> f64) -> Vec<Vec<f64>> {
        let LurieDims {
            states: n,
            outputs: p,
            channels: q,
            ..
        } = self.dims();
        let mut xi = vec![0.0; n];
        let mut out = Vec::with_capacity(u.len());
        for ut in u {
            let z = add(&mat_vec(&self.c_z, &xi), &mat_vec(&self.d_zu, ut));
            let ph: Vec<f64> = (0..q).map(|i| phi(i, z[i])).collect();
            let mut y = add(&mat_vec(&self.c_y, &xi), &mat_vec(&self.d_yu, ut));
            y = add(&y, &mat_vec(&self.d_yphi, &ph));
            debug_assert_eq!(y.len(), p);
            let mut next = add(&mat_vec(&self.a, &xi), &mat_vec(&self.b_u, ut));
            next = add(&next, &mat_vec(&self.b_phi, &ph));
            xi = next;
            out.push(y);
        }
        out
    }
}

fn mat_vec(m: &Matrix, x: &[f64]) -> Vec<f64> {
    (0..m.rows())
        .map(|i| m.row(i).iter().zip(x).map(|(a, b)| a * b).sum())
        .collect()
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

/// Horizontal concatenation of matrices with the same number of rows.
pub(crate) fn hcat(rows: usize, blocks: &[&Matrix]) -> Matrix {
    let cols = blocks.iter().map(|b| b.cols()).sum();
    let mut m = Matrix::zeros(rows, cols);
    let mut c0 = 0;
    for b in blocks {
        m.add_block(0, c0, b);
        c0 += b.cols();
    }
    m
}

/// W = [A B_u B_φ], C = [C_y D_yu D_yφ], Z = [C_z D_zu 0].
fn stacked(sys: &LurieSystem) -> (Matrix, Matrix, Matrix) {
    let LurieDims {
        states: n,
        outputs: p,
        channels: q,
        ..
    } = sys.dims();
    let w = hcat(n, &[&sys.a, &sys.b_u, &sys.b_phi]);
    let c = hcat(p, &[&sys.c_y, &sys.d_yu, &sys.d_yphi]);
    let z = hcat(q, &[&sys.c_z, &sys.d_zu, &Matrix::zeros(q, q)]);
    (w, c, z)
}

fn abs_matrix(m: &Matrix) -> Matrix {
    Matrix::from_fn(m.rows(), m.cols(), |i, j| m[(i, j)].abs())
}

fn frobenius(m: &Matrix) -> f64 {
    m.as_slice().iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn symmetrised(m: &Matrix) -> Matrix {
    Matrix::from_fn(m.rows(), m.cols(), |i, j| 0.5 * (m[(i, j)] + m[(j, i)]))
}

fn eigenvalues(m: &Matrix) -> Result<Vec<f64>, String> {
    if m.rows() == 0 {
        return Ok(Vec::new());
    }
    m.to_faer()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .map_err(|e| format!("eigensolver failed: {e:?}"))
}

/// L(P, λ, g) of the module docs (P as given: symmetrise it first), and the matrix of
/// absolute values of its terms that bounds the rounding error of forming it.
pub fn lmi_matrix(sys: &LurieSystem, p: &Matrix, lambda: &[f64], gamma_sq: f64) -> Matrix {
    lmi_with_abs(sys, p, lambda, gamma_sq).0
}

fn lmi_with_abs(sys: &LurieSystem, p: &Matrix, lambda: &[f64], g: f64) -> (Matrix, Matrix) {
    let LurieDims {
        states: n,
        inputs: m,
        channels: q,
        ..
    } = sys.dims();
    let d = n + m + q;
    let (w, c, z) = stacked(sys);
    let wt = w.transpose();
    let ct = c.transpose();
    let mut l = wt.matmul(&p.matmul(&w));
    l.add_block(0, 0, &ct.matmul(&c));
    let (wa, ca, pa) = (abs_matrix(&w), abs_matrix(&c), abs_matrix(p));
    let mut abs = wa.transpose().matmul(&pa.matmul(&wa));
    abs.add_block(0, 0, &ca.transpose().matmul(&ca));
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
) -> Result<Verification, String> {
    let dims = sys.validate()?;
    let (n, m, q, out) = (dims.states, dims.inputs, dims.channels, dims.outputs);
    if p.shape() != (n, n) {
        return Err(format!("P is {:?}, expected ({n}, {n})", p.shape()));
    }
    if lambda.len() != q {
        return Err(format!("{} multipliers for {q} channels", lambda.len()));
    }
    if !gamma_sq.is_finite() || p.as_slice().iter().any(|x| !x.is_finite()) {
        return Err("non-finite certificate".into());
    }
    let p = symmetrised(p);
    let (l, abs) = lmi_with_abs(sys, &p, lambda, gamma_sq);
    let eps = f64::EPSILON;
    let d = n + m + q;
    let lmi_floor = 8.0 * (d + n + out) as f64 * eps * frobenius(&abs);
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

/// Largest modulus of the eigenvalues of a square matrix (faer's general eigensolver).
pub fn spectral_radius(a: &Matrix) -> Result<f64, String> {
    if a.rows() == 0 {
        return Ok(0.0);
    }
    let ev = a
        .to_faer()
        .eigenvalues()
        .map_err(|e| format!("eigenvalues failed: {e:?}"))?;
    Ok(ev.iter().map(|z| z.norm()).fold(0.0, f64::max))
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
pub fn incremental_gain_bound(sys: &LurieSystem) -> Result<GainBound, String> {
    let start = Instant::now();
    let dims = sys.validate()?;
    let rho = spectral_radius(&sys.a)?;
    // A NaN radius (an overflow in the eigensolver) is refused too.
    if rho.is_nan() || rho >= 1.0 {
        return Err(format!(
            "A is not Schur stable (spectral radius {rho:e}): φ ≡ 0 is an admissible \
             nonlinearity, and L ≺ 0 with P ⪰ 0 requires AᵀPA − P ≺ 0, which has no solution"
        ));
    }
    // Output scale: a lower estimate of the gain (mid-slope linearisation), so γ²/c² ≈ 1.
    let mid: Vec<f64> = sys.slopes.iter().map(|s| 0.5 * s).collect();
    let (al, bl, cl, dl) = sys.linearised(&mid);
    let scale = if dims.outputs == 0 || dims.inputs == 0 {
        1.0
    } else {
        let (g, _) = hinf_norm_sweep(&al, &bl, &cl, &dl, 400);
        if g.is_finite() && g > 1e-12 { g } else { 1.0 }
    };
    let mut scaled = sys.clone();
    for mat in [&mut scaled.c_y, &mut scaled.d_yu, &mut scaled.d_yphi] {
        mat.scale(1.0 / scale);
    }
    // Balanced state coordinates ξ = T ξ̃ for the solver: V = ξ̃ᵀ P̃ ξ̃ = ξᵀ T⁻ᵀ P̃ T⁻¹ ξ.
    let (t, t_inv) = balancing_transform(&scaled)?;
    let mut scaled = transform_states(&scaled, &t, &t_inv);
    // Channel scaling φ̃_i(ζ) = φ_i(ζ/β_i)/α_i with ζ = β_i z_i (slope s_i/(α_i β_i)), so
    // that the columns of [B_φ; D_yφ] and the rows of [C_z D_zu] have unit norm; the sector
    // term becomes (1/α_i²)·λ̃_i·(…), i.e. λ_i = λ̃_i/α_i².
    let alpha = normalise_channels(&mut scaled);
    let c2 = scale * scale;
    let mut iterations = 0;
    let mut solves = 0;
    let mut solver_seconds = 0.0;

    let first = solve_sdp(&scaled, Objective::MinGammaSq)?;
    iterations += first.iterations;
    solves += 1;
    solver_seconds += first.seconds;
    let g_star = first.g * c2;
    let unscale = |sol: &SdpSolution| -> (Matrix, Vec<f64>) {
        let t_inv_t = t_inv.transpose();
        let mut p = symmetrised(&t_inv_t.matmul(&symmetrised(&sol.p)).matmul(&t_inv));
        p.scale(c2);
        let lam = sol
            .lambda
            .iter()
            .zip(&alpha)
            .map(|(l, a)| (l * c2 / (a * a)).max(0.0))
            .collect();
        (p, lam)
    };
    let finish =
        |p: Matrix,
         lambda: Vec<f64>,
         g: f64,
         v: Verification,
         raise: f64,
         margin_sdp_used: bool,
         solver_status: &str,
         (iterations, solves, solver_seconds): (u32, u32, f64)| GainBound {
            gamma: g.sqrt(),
            gamma_sq: g,
            solver_gamma: g_star.sqrt(),
            verified_margin: v.lmi_max_eigenvalue,
            rounding_floor: v.lmi_floor,
            gamma_sq_raise: raise,
            margin_sdp_used,
            solver_status: solver_status.to_string(),
            p,
            lambda,
            iterations,
            solves,
            solver_seconds,
            total_seconds: start.elapsed().as_secs_f64(),
            output_scale: scale,
        };
    let (p1, lam1) = unscale(&first);
    let mut last = String::new();
    // Raises in increasing order: the first verified one gives the smallest γ² found.
    for raise in RAISES {
        let g = g_star * (1.0 + raise);
        let v = verify_certificate(sys, &p1, &lam1, g)?;
        if v.holds {
            let counts = (iterations, solves, solver_seconds);
            return Ok(finish(p1, lam1, g, v, raise, false, &first.status, counts));
        }
        if raise < MARGIN_FROM {
            continue;
        }
        let sol = match solve_sdp(&scaled, Objective::MaxMargin { gamma_sq: g / c2 }) {
            Ok(s) => s,
            Err(e) => {
                last = e;
                continue;
            }
        };
        iterations += sol.iterations;
        solves += 1;
        solver_seconds += sol.seconds;
        let (p2, lam2) = unscale(&sol);
        let v = verify_certificate(sys, &p2, &lam2, g)?;
        if v.holds {
            let counts = (iterations, solves, solver_seconds);
            return Ok(finish(p2, lam2, g, v, raise, true, &sol.status, counts));
        }
        last = format!(
            "at γ² = {g:.12e}: λ_max(L) = {:.3e} (floor {:.3e}), λ_min(P) = {:.3e}",
            v.lmi_max_eigenvalue, v.lmi_floor, v.p_min_eigenvalue
        );
    }
    Err(format!(
        "no verified certificate up to γ² = (1 + {:e}) × the solver's optimum {g_star:.6e}; last: {last}",
        RAISES[RAISES.len() - 1]
    ))
}

/// X = Σ_k A^k Q (Aᵀ)^k (the Gramian, A Schur stable) by doubling:
/// X ← X + A_k X A_kᵀ, A_k ← A_k².
fn gramian(a: &Matrix, q: &Matrix) -> Matrix {
    let mut x = q.clone();
    let mut ak = a.clone();
    for _ in 0..64 {
        if ak.max_abs() < 1e-18 {
            break;
        }
        let t = ak.matmul(&x).matmul(&ak.transpose());
        x.add_block(0, 0, &t);
        x = symmetrised(&x);
        ak = ak.matmul(&ak);
    }
    x
}

/// Symmetric eigendecomposition (values ascending, vectors as columns).
fn sym_eigen(m: &Matrix) -> Result<(Vec<f64>, Matrix), String> {
    let evd = symmetrised(m)
        .to_faer()
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|e| format!("eigensolver failed: {e:?}"))?;
    let s = evd.S();
    let vals = (0..m.rows()).map(|i| s[i]).collect();
    Ok((vals, Matrix::from_faer(evd.U())))
}

/// The balancing transform (T, T⁻¹) of (A, [B_u B_φ], [C_y; C_z]): in ξ̃ = T⁻¹ξ both
/// Gramians equal diag(σ) (Hankel singular values, floored at 1e-8 σ_max, and Gramians
/// regularised by 1e-12 of their norm, so that a nearly uncontrollable or unobservable mode
/// does not blow T up). Only the conditioning of the SDP depends on it: the certificate is
/// mapped back and verified in the caller's coordinates.
fn balancing_transform(sys: &LurieSystem) -> Result<(Matrix, Matrix), String> {
    let n = sys.a.rows();
    if n == 0 {
        return Ok((Matrix::zeros(0, 0), Matrix::zeros(0, 0)));
    }
    let b = hcat(n, &[&sys.b_u, &sys.b_phi]);
    let c = hcat(n, &[&sys.c_y.transpose(), &sys.c_z.transpose()]).transpose();
    let reg = |mut w: Matrix| {
        let delta = 1e-12 * w.max_abs().max(1e-300);
        for i in 0..n {
            w[(i, i)] += delta;
        }
        w
    };
    let wc = reg(gramian(&sys.a, &b.matmul(&b.transpose())));
    let wo = reg(gramian(&sys.a.transpose(), &c.transpose().matmul(&c)));
    let (w, v) = sym_eigen(&wc)?;
    let r = Matrix::from_fn(n, n, |i, j| v[(i, j)] * w[j].max(0.0).sqrt());
    let (s2, u) = sym_eigen(&r.transpose().matmul(&wo).matmul(&r))?;
    let smax = s2.iter().copied().fold(0.0, f64::max).sqrt();
    if !(smax.is_finite() && smax > 0.0) {
        return Ok((Matrix::identity(n), Matrix::identity(n)));
    }
    let sig: Vec<f64> = s2
        .iter()
        .map(|x| x.max(0.0).sqrt().max(1e-8 * smax))
        .collect();
    let ru = r.matmul(&u);
    let t = Matrix::from_fn(n, n, |i, j| ru[(i, j)] / sig[j].sqrt());
    let t_inv = inverse(&t)?;
    Ok((t, t_inv))
}

fn inverse(m: &Matrix) -> Result<Matrix, String> {
    use faer::linalg::solvers::Solve;
    let n = m.rows();
    let inv = m
        .to_faer()
        .partial_piv_lu()
        .solve(Matrix::identity(n).to_faer());
    let inv = Matrix::from_faer(inv.as_ref());
    if inv.as_slice().iter().all(|x| x.is_finite()) {
        Ok(inv)
    } else {
        Err("singular state transform".into())
    }
}

/// Rescales every channel (see `incremental_gain_bound`) and returns the α_i.
fn normalise_channels(sys: &mut LurieSystem) -> Vec<f64> {
    let (n, p) = (sys.a.rows(), sys.c_y.rows());
    let m = sys.b_u.cols();
    let q = sys.slopes.len();
    let mut alphas = Vec::with_capacity(q);
    for i in 0..q {
        let col: f64 = (0..n).map(|r| sys.b_phi[(r, i)].powi(2)).sum::<f64>()
            + (0..p).map(|r| sys.d_yphi[(r, i)].powi(2)).sum::<f64>();
        let row: f64 = (0..n).map(|c| sys.c_z[(i, c)].powi(2)).sum::<f64>()
            + (0..m).map(|c| sys.d_zu[(i, c)].powi(2)).sum::<f64>();
        let alpha = if col > 0.0 { 1.0 / col.sqrt() } else { 1.0 };
        let beta = if row > 0.0 { 1.0 / row.sqrt() } else { 1.0 };
        for r in 0..n {
            sys.b_phi[(r, i)] *= alpha;
        }
        for r in 0..p {
            sys.d_yphi[(r, i)] *= alpha;
        }
        for c in 0..n {
            sys.c_z[(i, c)] *= beta;
        }
        for c in 0..m {
            sys.d_zu[(i, c)] *= beta;
        }
        sys.slopes[i] /= alpha * beta;
        alphas.push(alpha);
    }
    alphas
}

/// The system in coordinates ξ̃ = T⁻¹ ξ.
fn transform_states(sys: &LurieSystem, t: &Matrix, t_inv: &Matrix) -> LurieSystem {
    LurieSystem {
        a: t_inv.matmul(&sys.a).matmul(t),
        b_u: t_inv.matmul(&sys.b_u),
        b_phi: t_inv.matmul(&sys.b_phi),
        c_z: sys.c_z.matmul(t),
        d_zu: sys.d_zu.clone(),
        c_y: sys.c_y.matmul(t),
        d_yu: sys.d_yu.clone(),
        d_yphi: sys.d_yphi.clone(),
        slopes: sys.slopes.clone(),
    }
}

// ---------------------------------------------------------------------------------------
// The SDP (clarabel)
// ---------------------------------------------------------------------------------------

enum Objective {
    /// min g s.t. L(P, λ, g) ⪯ 0, P ⪰ 0, λ ≥ 0.
    MinGammaSq,
    /// min t s.t. L(P, λ, γ²) ⪯ t I, P ⪰ 0, λ ≥ 0 (γ² fixed), t ≥ −(γ² + 1).
    MaxMargin { gamma_sq: f64 },
}

struct SdpSolution {
    status: String,
    p: Matrix,
    lambda: Vec<f64>,
    /// g (first objective) or the fixed γ² (second).
    g: f64,
    iterations: u32,
    seconds: f64,
}

/// Index of (i, j), i ≤ j, in the column-wise upper triangle.
#[inline]
fn tri(i: usize, j: usize) -> usize {
    debug_assert!(i <= j);
    j * (j + 1) / 2 + i
}

/// Appends svec(M) (clarabel's scaled upper triangle: off-diagonal × √2) times `sign` as
/// column `col` of A, at rows `row0 + tri(i, j)`.
fn push_svec(
    m: &Matrix,
    sign: f64,
    row0: usize,
    col: usize,
    trip: &mut (Vec<usize>, Vec<usize>, Vec<f64>),
) {
    let s2 = std::f64::consts::SQRT_2;
    for j in 0..m.cols() {
        for i in 0..=j {
            let v = m[(i, j)];
            if v != 0.0 {
                trip.0.push(row0 + tri(i, j));
                trip.1.push(col);
                trip.2.push(sign * if i == j { v } else { s2 * v });
            }
        }
    }
}

fn svec(m: &Matrix) -> Vec<f64> {
    let s2 = std::f64::consts::SQRT_2;
    let mut out = vec![0.0; m.rows() * (m.rows() + 1) / 2];
    for j in 0..m.cols() {
        for i in 0..=j {
            out[tri(i, j)] = if i == j { m[(i, j)] } else { s2 * m[(i, j)] };
        }
    }
    out
}

fn solve_sdp(sys: &LurieSystem, objective: Objective) -> Result<SdpSolution, String> {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
    };

    let LurieDims {
        states: n,
        inputs: m,
        channels: q,
        ..
    } = sys.dims();
    let d = n + m + q;
    let (w, c, z) = stacked(sys);
    let np = n * (n + 1) / 2;
    // Variables: P's upper triangle, λ, then g (first objective) or t (second).
    let nx = np + q + 1;
    let last = np + q;
    let lmi_rows = d * (d + 1) / 2;
    let mut trip = (Vec::new(), Vec::new(), Vec::new());
    // Rows 0..lmi_rows: s = svec(−L(x)) = −svec(L0) − Σ x_k svec(L_k) ⇒ A_k = svec(L_k).
    for j in 0..n {
        for i in 0..=j {
            let mut lk = Matrix::zeros(d, d);
            for a in 0..d {
                for b in 0..d {
                    lk[(a, b)] =
                        w[(i, a)] * w[(j, b)] + if i != j { w[(j, a)] * w[(i, b)] } else { 0.0 };
                }
            }
            lk[(i, j)] -= 1.0;
            if i != j {
                lk[(j, i)] -= 1.0;
            }
            push_svec(&lk, 1.0, 0, tri(i, j), &mut trip);
        }
    }
    for k in 0..q {
        let f = n + m + k;
        let mut lk = Matrix::zeros(d, d);
        for j in 0..d {
            let v = sys.slopes[k] * z[(k, j)];
            lk[(f, j)] += v;
            lk[(j, f)] += v;
        }
        lk[(f, f)] -= 2.0;
        push_svec(&lk, 1.0, 0, np + k, &mut trip);
    }
    let mut l0 = c.transpose().matmul(&c);
    let mut b = vec![0.0; lmi_rows];
    match objective {
        Objective::MinGammaSq => {
            for i in n..n + m {
                trip.0.push(tri(i, i));
                trip.1.push(last);
                trip.2.push(-1.0);
            }
        }
        Objective::MaxMargin { gamma_sq } => {
            for i in n..n + m {
                l0[(i, i)] -= gamma_sq;
            }
            for i in 0..d {
                trip.0.push(tri(i, i));
                trip.1.push(last);
                trip.2.push(-1.0);
            }
        }
    }
    for (bi, v) in b.iter_mut().zip(svec(&l0)) {
        *bi = -v;
    }
    let mut cones = vec![SupportedConeT::PSDTriangleConeT(d)];
    // P ⪰ 0: s = svec(P) = −A x.
    let mut row = lmi_rows;
    if n > 0 {
        let s2 = std::f64::consts::SQRT_2;
        for j in 0..n {
            for i in 0..=j {
                trip.0.push(row + tri(i, j));
                trip.1.push(tri(i, j));
                trip.2.push(if i == j { -1.0 } else { -s2 });
            }
        }
        b.extend(std::iter::repeat_n(0.0, np));
        row += np;
        cones.push(SupportedConeT::PSDTriangleConeT(n));
    }
    // λ ≥ 0 and g ≥ 0 (or t ≥ −(γ² + 1)).
    for k in 0..q {
        trip.0.push(row + k);
        trip.1.push(np + k);
        trip.2.push(-1.0);
    }
    trip.0.push(row + q);
    trip.1.push(last);
    trip.2.push(-1.0);
    b.extend(std::iter::repeat_n(0.0, q));
    b.push(match objective {
        Objective::MinGammaSq => 0.0,
        Objective::MaxMargin { gamma_sq } => gamma_sq + 1.0,
    });
    row += q + 1;
    cones.push(SupportedConeT::NonnegativeConeT(q + 1));

    let a = CscMatrix::new_from_triplets(row, nx, trip.0, trip.1, trip.2);
    let p_obj = CscMatrix::zeros((nx, nx));
    let mut cost = vec![0.0; nx];
    cost[last] = 1.0;
    let settings = DefaultSettings::<f64> {
        verbose: false,
        max_iter: 400,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p_obj, &cost, &a, &b, &cones, settings)
        .map_err(|e| format!("clarabel setup: {e:?}"))?;
    solver.solve();
    let sol = &solver.solution;
    // Any finite point is worth verifying (the check, not the status, decides); only an
    // infeasibility certificate or a callback stop ends the search here.
    match sol.status {
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            return Err(format!(
                "clarabel: {:?}: no P ⪰ 0, λ ≥ 0, γ² satisfy the dissipation LMI (the \
                 S-procedure with a diagonal multiplier cannot certify this system)",
                sol.status
            ));
        }
        SolverStatus::DualInfeasible
        | SolverStatus::AlmostDualInfeasible
        | SolverStatus::Unsolved
        | SolverStatus::CallbackTerminated => {
            return Err(format!("clarabel: {:?}", sol.status));
        }
        _ => {}
    }
    if sol.x.iter().any(|x| !x.is_finite()) {
        return Err(format!(
            "clarabel: {:?} with a non-finite point",
            sol.status
        ));
    }
    let mut p = Matrix::zeros(n, n);
    for j in 0..n {
        for i in 0..=j {
            p[(i, j)] = sol.x[tri(i, j)];
            p[(j, i)] = sol.x[tri(i, j)];
        }
    }
    Ok(SdpSolution {
        status: format!("{:?}", sol.status),
        p,
        lambda: sol.x[np..np + q].to_vec(),
        g: match objective {
            Objective::MinGammaSq => sol.x[last],
            Objective::MaxMargin { gamma_sq } => gamma_sq,
        },
        iterations: sol.iterations,
        seconds: sol.solve_time,
    })
}

// ---------------------------------------------------------------------------------------
// Frequency sweep
// ---------------------------------------------------------------------------------------

/// The input a linearisation amplifies most in steady state: with slopes `sigma`
/// ([`LurieSystem::linearised`]), ω the frequency of its largest gain ([`hinf_norm_sweep`])
/// and v = v_r + i v_i the top right-singular vector of G(e^{iω}) (unit norm),
/// u_t = a (v_r cos ωt − v_i sin ωt) for t < `steps`. Returns (ω, the gain there, u); `None`
/// for a system without inputs or outputs, or a singular pencil.
pub fn peak_sinusoid(
    sys: &LurieSystem,
    sigma: &[f64],
    steps: usize,
    amplitude: f64,
) -> Option<(f64, f64, Vec<Vec<f64>>)> {
    let (a, b, c, d) = sys.linearised(sigma);
    let m = b.cols();
    if m == 0 || c.rows() == 0 {
        return None;
    }
    let (gain, omega) = hinf_norm_sweep(&a, &b, &c, &d, 2000);
    let (_, emb) = frequency_response(&a, &b, &c, &d, omega)?;
    let svd = emb.to_faer().thin_svd().ok()?;
    let v = svd.V();
    let u = (0..steps)
        .map(|t| {
            let (co, si) = ((omega * t as f64).cos(), (omega * t as f64).sin());
            (0..m)
                .map(|j| amplitude * (v[(j, 0)] * co - v[(m + j, 0)] * si))
                .collect()
        })
        .collect();
    Some((omega, gain, u))
}

/// σ_max(C (e^{iω} I − A)⁻¹ B + D), through the real embedding of the complex solve:
/// [[cI − A, −sI], [sI, cI − A]] [X_r; X_i] = [B; 0] (c = cos ω, s = sin ω), and
/// σ_max(G) = σ_max([[G_r, −G_i], [G_i, G_r]]). ∞ if the pencil is singular.
pub fn frequency_gain(a: &Matrix, b: &Matrix, c: &Matrix, d: &Matrix, omega: f64) -> f64 {
    frequency_response(a, b, c, d, omega).map_or(f64::INFINITY, |(g, _)| g)
}

/// σ_max at ω and the real embedding [[G_r, −G_i], [G_i, G_r]] (it maps [x_r; x_i] to the
/// real and imaginary parts of G (x_r + i x_i)); `None` if the pencil is singular.
pub fn frequency_response(
    a: &Matrix,
    b: &Matrix,
    c: &Matrix,
    d: &Matrix,
    omega: f64,
) -> Option<(f64, Matrix)> {
    use faer::linalg::solvers::Solve;
    let (n, m, p) = (a.rows(), b.cols(), c.rows());
    if m == 0 || p == 0 {
        return Some((0.0, Matrix::zeros(2 * p, 2 * m)));
    }
    let (co, si) = (omega.cos(), omega.sin());
    let (gr, gi) = if n == 0 {
        (d.clone(), Matrix::zeros(p, m))
    } else {
        let mut big = faer::Mat::<f64>::zeros(2 * n, 2 * n);
        for i in 0..n {
            for j in 0..n {
                big[(i, j)] = -a[(i, j)];
                big[(n + i, n + j)] = -a[(i, j)];
            }
            big[(i, i)] += co;
            big[(n + i, n + i)] += co;
            big[(i, n + i)] = -si;
            big[(n + i, i)] = si;
        }
        let rhs = faer::Mat::from_fn(2 * n, m, |i, j| if i < n { b[(i, j)] } else { 0.0 });
        let x = big.partial_piv_lu().solve(rhs);
        if x.col_iter().any(|col| col.iter().any(|v| !v.is_finite())) {
            return None;
        }
        let xr = Matrix::from_fn(n, m, |i, j| x[(i, j)]);
        let xi = Matrix::from_fn(n, m, |i, j| x[(n + i, j)]);
        let mut gr = c.matmul(&xr);
        gr.add_block(0, 0, d);
        (gr, c.matmul(&xi))
    };
    let emb = Matrix::from_fn(2 * p, 2 * m, |i, j| {
        let (bi, bj) = (i / p, j / m);
        let (ii, jj) = (i % p, j % m);
        match (bi, bj) {
            (0, 0) | (1, 1) => gr[(ii, jj)],
            (0, 1) => -gi[(ii, jj)],
            _ => gi[(ii, jj)],
        }
    });
    let s = emb.to_faer().singular_values().ok()?;
    let g = s.first().copied().unwrap_or(0.0);
    g.is_finite().then_some((g, emb))
}

/// The largest singular value of C (e^{iω} I − A)⁻¹ B + D over ω ∈ [0, π], and the ω where
/// it is attained: a grid of `points` frequencies (half uniform, half logarithmic from
/// 1e-5) refined by golden-section search around the five best local maxima. A lower bound
/// on the H∞ norm (up to rounding) that converges to it for a stable A; ∞ if A has an
/// eigenvalue on the unit circle at a grid point.
pub fn hinf_norm_sweep(
    a: &Matrix,
    b: &Matrix,
    c: &Matrix,
    d: &Matrix,
    points: usize,
) -> (f64, f64) {
    let points = points.max(8);
    let pi = std::f64::consts::PI;
    let half = points / 2;
    let mut grid: Vec<f64> = (0..half)
        .map(|k| pi * k as f64 / (half - 1) as f64)
        .chain((0..points - half).map(|k| {
            let t = k as f64 / (points - half - 1) as f64;
            1e-5 * (pi / 1e-5).powf(t)
        }))
        .collect();
    grid.sort_by(|x, y| x.total_cmp(y));
    grid.dedup();
    let f = |w: f64| frequency_gain(a, b, c, d, w);
    let vals: Vec<f64> = grid.iter().map(|&w| f(w)).collect();
    let mut best = (f64::NEG_INFINITY, 0.0);
    for (&w, &v) in grid.iter().zip(&vals) {
        if v > best.0 {
            best = (v, w);
        }
    }
    if !best.0.is_finite() {
        return best;
    }
    // Local maxima of the grid, best first.
    let mut peaks: Vec<usize> = (0..grid.len())
        .filter(|&k| {
            (k == 0 || vals[k] >= vals[k - 1]) && (k + 1 == grid.len() || vals[k] >= vals[k + 1])
        })
        .collect();
    peaks.sort_by(|&x, &y| vals[y].total_cmp(&vals[x]));
    let gr = 0.5 * (5f64.sqrt() - 1.0);
    for &k in peaks.iter().take(5) {
        let (mut lo, mut hi) = (grid[k.saturating_sub(1)], grid[(k + 1).min(grid.len() - 1)]);
        let mut x1 = hi - gr * (hi - lo);
        let mut x2 = lo + gr * (hi - lo);
        let (mut f1, mut f2) = (f(x1), f(x2));
        for _ in 0..80 {
            if hi - lo <= 1e-15 * hi.max(1e-300) {
                break;
            }
            if f1 >= f2 {
                hi = x2;
                x2 = x1;
                f2 = f1;
                x1 = hi - gr * (hi - lo);
                f1 = f(x1);
            } else {
                lo = x1;
                x1 = x2;
                f1 = f2;
                x2 = lo + gr * (hi - lo);
                f2 = f(x2);
            }
        }
        for (v, w) in [(f1, x1), (f2, x2)] {
            if v > best.0 {
                best = (v, w);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::plant::{RobotPhysics, Robots};
    use crate::core::rng::Rng;

    fn paper_map(b2: f64) -> LurieSystem {
        Robots::paper(2)
            .with_physics(RobotPhysics {
                b2,
                ..RobotPhysics::PAPER
            })
            .lurie_plant_map()
    }

    fn sweep(sys: &LurieSystem, sigma: f64) -> (f64, f64) {
        let s = vec![sigma; sys.slopes.len()];
        let (a, b, c, d) = sys.linearised(&s);
        hinf_norm_sweep(&a, &b, &c, &d, 2000)
    }

    #[test]
    fn scalar_system_bound_is_its_hinf_norm() {
        // x⁺ = 0.5 x + u, y = x: |G(e^{iω})| = 1 / |e^{iω} − 0.5|, largest at ω = 0: 2.
        let one = |v: f64| Matrix::from_row_major(1, 1, vec![v]);
        let sys = LurieSystem::linear(one(0.5), one(1.0), one(1.0), one(0.0));
        let (peak, w) = hinf_norm_sweep(&sys.a, &sys.b_u, &sys.c_y, &sys.d_yu, 200);
        assert!(
            (peak - 2.0).abs() < 1e-12 && w.abs() < 1e-9,
            "{peak} at {w}"
        );
        let bound = incremental_gain_bound(&sys).unwrap();
        assert!(
            bound.gamma >= 2.0 && bound.gamma < 2.0 * (1.0 + 1e-6),
            "{bound:?}"
        );
    }

    #[test]
    fn linear_robots_bound_matches_the_hinf_norm() {
        let sys = paper_map(0.0);
        assert_eq!(sys.slopes.len(), 0);
        let (peak, w) = hinf_norm_sweep(&sys.a, &sys.b_u, &sys.c_y, &sys.d_yu, 4000);
        let bound = incremental_gain_bound(&sys).unwrap();
        eprintln!(
            "b2 = 0: H∞ sweep {peak:.9} at ω = {w:.6}; certified {:.9} (solver {:.9}, raise {:e}, margin {:.3e}, floor {:.3e}, {} its, {:.3} s)",
            bound.gamma,
            bound.solver_gamma,
            bound.gamma_sq_raise,
            bound.verified_margin,
            bound.rounding_floor,
            bound.iterations,
            bound.total_seconds
        );
        let rel = (bound.gamma - peak) / peak;
        assert!(rel >= -1e-9, "bound below the sweep: {rel:e}");
        assert!(rel <= 1e-5, "bound above the sweep by {rel:e}");
    }

    /// ‖Δy‖/‖Δu‖ of the nonlinear map for u¹ = 0 and u² a small sinusoid at ω along the
    /// top right-singular vector of the slope-1 linearisation there.
    fn empirical_ratio(sys: &LurieSystem, amplitude: f64, steps: usize) -> f64 {
        let ones = vec![1.0; sys.slopes.len()];
        let (_, _, u2) = peak_sinusoid(sys, &ones, steps, amplitude).unwrap();
        let m = sys.b_u.cols();
        let u1 = vec![vec![0.0; m]; steps];
        let (y1, y2) = (
            sys.simulate(&u1, |_, z| z.tanh()),
            sys.simulate(&u2, |_, z| z.tanh()),
        );
        let num: f64 = y1
            .iter()
            .zip(&y2)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)))
            .sum();
        let den: f64 = u2.iter().flatten().map(|x| x * x).sum();
        (num / den).sqrt()
    }

    #[test]
    fn nonlinear_robots_bound_dominates_linearisations_and_simulation() {
        for b2 in [0.1, 0.13] {
            let sys = paper_map(b2);
            let bound = incremental_gain_bound(&sys).unwrap();
            let sweeps: Vec<(f64, f64)> = [0.0, 0.5, 1.0].iter().map(|&s| sweep(&sys, s)).collect();
            // Small inputs see tanh' ≈ 1; large ones saturate it (slope → 0).
            let ratio = empirical_ratio(&sys, 1e-3, 8000);
            let ratio_large = empirical_ratio(&sys, 3.0, 8000);
            eprintln!(
                "b2 = {b2}: certified {:.6} (solver {:.6}, raise {:e}, margin SDP {}, margin {:.3e}, floor {:.3e}, {} its in {} solves, solver {:.3} s, total {:.3} s); sweeps σ=0 {:.6}@{:.4}, σ=0.5 {:.6}@{:.4}, σ=1 {:.6}@{:.4}; simulated {ratio:.6} (amplitude 1e-3), {ratio_large:.6} (amplitude 3); status {}; λ = {:?}",
                bound.gamma,
                bound.solver_gamma,
                bound.gamma_sq_raise,
                bound.margin_sdp_used,
                bound.verified_margin,
                bound.rounding_floor,
                bound.iterations,
                bound.solves,
                bound.solver_seconds,
                bound.total_seconds,
                sweeps[0].0,
                sweeps[0].1,
                sweeps[1].0,
                sweeps[1].1,
                sweeps[2].0,
                sweeps[2].1,
                bound.solver_status,
                bound.lambda
            );
            for (s, (g, _)) in [0.0, 0.5, 1.0].iter().zip(&sweeps) {
                assert!(
                    bound.gamma >= *g,
                    "b2 {b2}: bound {} < sweep {g} at slope {s}",
                    bound.gamma
                );
            }
            assert!(
                bound.gamma >= ratio,
                "b2 {b2}: bound {} < simulated {ratio}",
                bound.gamma
            );
            assert!(
                bound.gamma <= 27.95,
                "b2 {b2}: bound {} looser than expected",
                bound.gamma
            );
        }
    }

    fn random_stable(rng: &mut Rng, n: usize, m: usize, p: usize, q: usize) -> LurieSystem {
        let mut r =
            |rows: usize, cols: usize, s: f64| Matrix::from_fn(rows, cols, |_, _| s * rng.normal());
        let mut a = r(n, n, 1.0);
        let rho = spectral_radius(&a).unwrap();
        a.scale(0.8 / rho);
        LurieSystem {
            a,
            b_u: r(n, m, 1.0),
            b_phi: r(n, q, 0.1),
            c_z: r(q, n, 1.0),
            d_zu: r(q, m, 0.2),
            c_y: r(p, n, 1.0),
            d_yu: r(p, m, 0.3),
            d_yphi: r(p, q, 0.3),
            slopes: (0..q).map(|i| 0.5 + 0.5 * i as f64).collect(),
        }
    }

    #[test]
    fn random_stable_lurie_bound_dominates_the_sweeps() {
        let mut rng = Rng::seed_from_u64(11);
        for trial in 0..3 {
            let sys = random_stable(&mut rng, 4, 2, 2, 2);
            let bound =
                incremental_gain_bound(&sys).unwrap_or_else(|e| panic!("trial {trial}: {e}"));
            for s in [0.0, 0.5, 1.0] {
                let sigma: Vec<f64> = sys.slopes.iter().map(|x| s * x).collect();
                let (a, b, c, d) = sys.linearised(&sigma);
                let (g, _) = hinf_norm_sweep(&a, &b, &c, &d, 1000);
                assert!(
                    bound.gamma >= g,
                    "trial {trial}: {} < {g} at {s}",
                    bound.gamma
                );
            }
            let v = verify_certificate(&sys, &bound.p, &bound.lambda, bound.gamma_sq).unwrap();
            assert!(v.holds, "{v:?}");
        }
    }

    #[test]
    fn dead_channels_give_the_linear_bound() {
        // b2 = 0 but the four tanh channels kept, with zero weight: the multipliers must go
        // to ~0 and the bound to the H∞ norm of the linear map.
        let mut sys = paper_map(1e-300);
        sys.b_phi.scale(0.0);
        sys.d_yphi.scale(0.0);
        let lin = paper_map(0.0);
        let (peak, _) = hinf_norm_sweep(&lin.a, &lin.b_u, &lin.c_y, &lin.d_yu, 4000);
        let bound = incremental_gain_bound(&sys).unwrap();
        let rel = (bound.gamma - peak) / peak;
        assert!(
            (-1e-9..=1e-5).contains(&rel),
            "{} vs {peak}: {rel:e}",
            bound.gamma
        );
    }

    #[test]
    fn unstable_a_is_refused() {
        let mut rng = Rng::seed_from_u64(3);
        let mut sys = random_stable(&mut rng, 3, 1, 1, 1);
        sys.a.scale(1.3 / 0.8);
        let err = incremental_gain_bound(&sys).unwrap_err();
        assert!(err.contains("not Schur stable"), "{err}");
    }

    #[test]
    fn verification_rejects_a_too_small_gamma() {
        let sys = paper_map(0.1);
        let bound = incremental_gain_bound(&sys).unwrap();
        let ok = verify_certificate(&sys, &bound.p, &bound.lambda, bound.gamma_sq).unwrap();
        assert!(ok.holds, "{ok:?}");
        let bad = verify_certificate(&sys, &bound.p, &bound.lambda, 0.9 * bound.gamma_sq).unwrap();
        assert!(!bad.holds, "{bad:?}");
        // A negative multiplier is refused too.
        let mut lam = bound.lambda.clone();
        lam[0] = -1e-3;
        assert!(
            !verify_certificate(&sys, &bound.p, &lam, bound.gamma_sq)
                .unwrap()
                .holds
        );
    }
}
