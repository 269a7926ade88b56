//! The conditioning of the SDP (step 1 of [`super`]): an equivalent system whose numbers
//! suit the solver — the output divided by a lower estimate c of the gain, the state in
//! balanced coordinates ξ = T ξ̃, each channel rescaled — and the map of the solver's
//! certificate back to the caller's coordinates. None of it changes the problem: the
//! certificate is verified on the caller's own matrices.

use super::frequency::hinf_norm_sweep;
use super::{LurieDims, LurieError, LurieSystem};
use crate::core::linalg::{Matrix, hcat, inverse, symmetrised};

/// The system the solver sees, and what maps its certificate back.
pub(super) struct Conditioned {
    /// (y/c, ξ̃ = T⁻¹ ξ, ζ_i = β_i z_i, φ̃_i = φ_i/α_i).
    pub system: LurieSystem,
    /// c.
    pub output_scale: f64,
    /// T⁻¹.
    t_inv: Matrix,
    /// α_i.
    channel_scales: Vec<f64>,
}

impl Conditioned {
    pub fn new(sys: &LurieSystem, dims: LurieDims) -> Result<Conditioned, LurieError> {
        let scale = output_scale(sys, dims);
        let mut scaled = sys.clone();
        for mat in [&mut scaled.c_y, &mut scaled.d_yu, &mut scaled.d_yphi] {
            mat.scale(1.0 / scale);
        }
        // Balanced state coordinates ξ = T ξ̃ for the solver: V = ξ̃ᵀ P̃ ξ̃ = ξᵀ T⁻ᵀ P̃ T⁻¹ ξ.
        let (t, t_inv) = balancing_transform(&scaled)?;
        let mut system = transform_states(&scaled, &t, &t_inv);
        // Channel scaling φ̃_i(ζ) = φ_i(ζ/β_i)/α_i with ζ = β_i z_i (slope s_i/(α_i β_i)), so
        // that the columns of [B_φ; D_yφ] and the rows of [C_z D_zu] have unit norm; the
        // sector term becomes (1/α_i²)·λ̃_i·(…), i.e. λ_i = λ̃_i/α_i².
        let channel_scales = normalise_channels(&mut system);
        Ok(Conditioned {
            system,
            output_scale: scale,
            t_inv,
            channel_scales,
        })
    }

    /// c²: the solver's γ² times c² is the caller's.
    pub(crate) fn gamma_sq_scale(&self) -> f64 {
        self.output_scale * self.output_scale
    }

    /// The solver's (P̃, λ̃) in the caller's coordinates: P = c² T⁻ᵀ P̃ T⁻¹ (symmetrised),
    /// λ_i = c² λ̃_i / α_i² (clamped at 0).
    pub(crate) fn unscale(&self, p: &Matrix, lambda: &[f64]) -> (Matrix, Vec<f64>) {
        let c2 = self.gamma_sq_scale();
        let t_inv_t = self.t_inv.transpose();
        let mut p = symmetrised(&t_inv_t.matmul(&symmetrised(p)).matmul(&self.t_inv));
        p.scale(c2);
        let lam = lambda
            .iter()
            .zip(&self.channel_scales)
            .map(|(l, a)| (l * c2 / (a * a)).max(0.0))
            .collect();
        (p, lam)
    }
}

/// c: a lower estimate of the gain (the H∞ norm of the mid-slope linearisation, itself an
/// admissible nonlinearity), so that the solver's γ²/c² ≈ 1; 1 where there is none.
fn output_scale(sys: &LurieSystem, dims: LurieDims) -> f64 {
    let mid: Vec<f64> = sys.slopes.iter().map(|s| 0.5 * s).collect();
    let (al, bl, cl, dl) = sys.linearised(&mid);
    if dims.outputs == 0 || dims.inputs == 0 {
        1.0
    } else {
        let (g, _) = hinf_norm_sweep(&al, &bl, &cl, &dl, 400);
        if g.is_finite() && g > 1e-12 { g } else { 1.0 }
    }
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
fn sym_eigen(m: &Matrix) -> Result<(Vec<f64>, Matrix), LurieError> {
    let evd = symmetrised(m)
        .to_faer()
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|e| LurieError::Numerical(format!("eigensolver failed: {e:?}")))?;
    let s = evd.S();
    let vals = (0..m.rows()).map(|i| s[i]).collect();
    Ok((vals, Matrix::from_faer(evd.U())))
}

/// The balancing transform (T, T⁻¹) of (A, [B_u B_φ], [C_y; C_z]): in ξ̃ = T⁻¹ξ both
/// Gramians equal diag(σ) (Hankel singular values, floored at 1e-8 σ_max, and Gramians
/// regularised by 1e-12 of their norm, so that a nearly uncontrollable or unobservable mode
/// does not blow T up). Only the conditioning of the SDP depends on it: the certificate is
/// mapped back and verified in the caller's coordinates.
fn balancing_transform(sys: &LurieSystem) -> Result<(Matrix, Matrix), LurieError> {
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
    let t_inv = inverse(&t);
    if !t_inv.as_slice().iter().all(|x| x.is_finite()) {
        return Err(LurieError::Numerical("singular state transform".into()));
    }
    Ok((t, t_inv))
}

/// Rescales every channel (see [`Conditioned::new`]) and returns the α_i.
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
