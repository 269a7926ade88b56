//! Lipschitz (γ-) REN: the direct parametrization of Revay, Wang & Manchester, "Recurrent
//! equilibrium networks: flexible dynamic models with guaranteed stability and robustness",
//! IEEE TAC 2023, for the incremental IQC with (Q, S, R) = (−γ⁻¹I, 0, γI), i.e. an
//! incremental ℓ2 gain ≤ γ for *any* value of the free parameters; with its exact pull-back.
//!
//! This module owns only the parametrization: free parameters → [`ImplicitModel`]
//! ([`LipschitzRen::implicit_model`]) and the reverse map of gradients
//! ([`LipschitzRen::param_grads`]). Time stepping, its VJP and the pull-back to the implicit
//! matrices are those of [`CompiledRen`], with
//! [`OutputConvention::CurrentState`]: the γ bound is for y = C2 ξ + D21 w + D22 u.
//!
//! **Model** (implicit form, as in [`super`]):
//!   E ξ⁺ = F ξ + B1 w + B2 u,  v = C1 ξ + D11 w + D12 u,  w = tanh(Λ⁻¹ v),
//!   y = C2 ξ + D21 w + D22 u,
//! D11 strictly lower triangular. This is the paper's implicit REN exactly: its "Λ v" is our
//! v and its σ(v) our tanh(Λ⁻¹ v) (the reference package, too, scales C1, D11, D12 by
//! Λ⁻¹ = 2/diag H22), so no rescaling is needed between the two.
//!
//! **Why the bound holds.** tanh has slope in [0, 1], so Δw(Λ⁻¹Δv − Δw) ≥ 0 per unit and
//! 2Δwᵀ(C1Δξ + D11Δw + D12Δu) − 2ΔwᵀΛΔw ≥ 0. With the storage V(Δξ) = ΔξᵀEᵀP⁻¹EΔξ and
//! EᵀP⁻¹E ⪰ E + Eᵀ − P, the S-procedure and two Schur complements show that the LMI
//! ([`LipschitzRen::lmi`]), in the coordinates [ξ, w, ξ⁺, u, y],
//!
//!   L = ⎡E+Eᵀ−P     −C1ᵀ        Fᵀ    0     C2ᵀ ⎤
//!       ⎢ −C1   2Λ−D11−D11ᵀ   B1ᵀ  −D12   D21ᵀ⎥
//!       ⎢  F        B1         P    B2     0  ⎥ ≻ 0
//!       ⎢  0      −D12ᵀ       B2ᵀ   γI   D22ᵀ ⎥
//!       ⎣  C2      D21         0    D22   γI  ⎦
//!
//! gives, per step, V(Δξ⁺) − V(Δξ) ≤ γ|Δu|² − γ⁻¹|Δy|², hence for two trajectories
//!   Σₜ|Δyₜ|² ≤ γ² Σₜ|Δuₜ|² + γ V(Δξ₀)                                            (★)
//! (incremental ℓ2 gain ≤ γ from equal initial states) and, with Δu = 0, contraction.
//! This is the Lipschitz case of the paper's IQC condition with contraction-rate bound
//! ᾱ = 1 (the package's default; E + Eᵀ − P/ᾱ² becomes E + Eᵀ − P).
//!
//! **Direct parametrization** (eqs. (28) and (31)–(33) of the TAC paper, as the reference
//! package `RobustNeuralNetworks.jl`, `lipschitz_ren.jl`, numbers them). With d = min(in, out)
//! and ε = `posdef_tol`:
//! - D22 = γN, a Cayley-type map with ‖N‖₂ < 1:
//!   M = X3ᵀX3 + Y3 − Y3ᵀ + Z3ᵀZ3 + εI (d×d), K = (I + M)⁻¹, and
//!   out ≥ in: N = [(I−M)K; −2Z3K] = 2[I; −Z3]K − [I; 0],
//!   out < in: N = [K(I−M), −2KZ3ᵀ] = 2K[I, −Z3ᵀ] − [I, 0].
//!   (NᵀN ≺ I ⟺ 4Z3ᵀZ3 ≺ 2(M + Mᵀ) = 4(X3ᵀX3 + Z3ᵀZ3 + εI).) So R = γI − γ⁻¹D22ᵀD22 ≻ 0.
//! - H = XᵀX + εI + γ⁻¹CᵀC + U R⁻¹ Uᵀ, with C = [C2 D21 0] (out × (2n+l)) and
//!   U = [0; −D12; B2] − γ⁻¹CᵀD22 = [−γ⁻¹C2ᵀD22; −γ⁻¹D21ᵀD22 − D12; B2].
//!   Then H − γ⁻¹CᵀC − U R⁻¹ Uᵀ = XᵀX + εI ≻ 0 is exactly the double Schur complement of L
//!   (the y block, then the u block), whose leading (2n+l) block is H itself.
//! - Read off H in blocks [n | l | n] (as for the contractive REN, with ρ = 1/ᾱ² = 1):
//!   E = ½(H11 + H33 + Y − Yᵀ), P = H33, F = H31, B1 = H32, C1 = −H21, Λ = ½ diag H22,
//!   D11 = −strict_lower(H22). B2, D12, C2, D21 are free and used as they are. E is
//!   nonsingular because E + Eᵀ = H11 + H33 ≻ 0.
//!
//! Differences from the package, all deliberate: H's first term is XᵀX + εI (not its
//! "polar" variant ρ²XᵀX/‖X‖² + εI), there are no bias vectors, γ is a fixed setting, and the
//! same ε = `posdef_tol` is used in H and in M.
//!
//! **Pull-back** ([`LipschitzRen::param_grads`]). dH is assembled from the implicit-matrix
//! gradients as for the contractive REN; with S = dH + dHᵀ, V = U R⁻¹ and dU₁, dU₂, dU₃ the
//! row blocks [n | l | n] of dU: dX = XS, dU = SV, dR = −½VᵀSV, dC += γ⁻¹CS − γ⁻¹D22 dUᵀ,
//! dD22 += γ⁻¹D22VᵀdU − γ⁻¹C dU (the first from R = γI − γ⁻¹D22ᵀD22), dB2 += dU₃,
//! dD12 −= dU₂; then dN = γ dD22 and, through K (dK = −K dM K), dM = −Kᵀ dK Kᵀ,
//! dX3 = X3(dM + dMᵀ), dY3 = dM − dMᵀ, dZ3 = Z3(dM + dMᵀ) + (the direct Z3 term of N).
//!
//! Shapes follow the reference package: Z3 is |out − in| × d. When out = in, Z3 is empty and
//! a serde round trip stores it as 0 × 0; [`LipschitzParams::check_shapes`] accepts that.

use super::{
    CompiledRen, ImplicitGrads, ImplicitModel, OutputConvention, RenDims, check_tensor_shapes,
    dh_from_implicit_grads, sym_sum,
};
use crate::core::linalg::{Matrix, axpy, inverse, min_eigenvalue};
use crate::core::rng::Rng;
use serde::{Deserialize, Serialize};

/// Free parameters of the γ-REN. Shapes (d = min(in, out)): X (2n+l)², Y n×n, X3 d×d,
/// Y3 d×d, Z3 |out−in|×d, B2 n×in, C2 out×n, D21 out×l, D12 l×in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct LipschitzParams {
    pub X: Matrix,
    pub Y: Matrix,
    pub X3: Matrix,
    pub Y3: Matrix,
    pub Z3: Matrix,
    pub B2: Matrix,
    pub C2: Matrix,
    pub D21: Matrix,
    pub D12: Matrix,
}

impl LipschitzParams {
    pub fn zeros(d: RenDims) -> Self {
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let k = m.min(p);
        Self {
            X: Matrix::zeros(2 * n + l, 2 * n + l),
            Y: Matrix::zeros(n, n),
            X3: Matrix::zeros(k, k),
            Y3: Matrix::zeros(k, k),
            Z3: Matrix::zeros(m.abs_diff(p), k),
            B2: Matrix::zeros(n, m),
            C2: Matrix::zeros(p, n),
            D21: Matrix::zeros(p, l),
            D12: Matrix::zeros(l, m),
        }
    }

    /// The parameter tensors with their names, in a fixed order (the flattening order).
    pub fn tensors(&self) -> Vec<(&'static str, &Matrix)> {
        vec![
            ("X", &self.X),
            ("Y", &self.Y),
            ("X3", &self.X3),
            ("Y3", &self.Y3),
            ("Z3", &self.Z3),
            ("B2", &self.B2),
            ("C2", &self.C2),
            ("D21", &self.D21),
            ("D12", &self.D12),
        ]
    }

    /// As [`Self::tensors`], mutable, same order.
    pub fn tensors_mut(&mut self) -> Vec<&mut Matrix> {
        vec![
            &mut self.X,
            &mut self.Y,
            &mut self.X3,
            &mut self.Y3,
            &mut self.Z3,
            &mut self.B2,
            &mut self.C2,
            &mut self.D21,
            &mut self.D12,
        ]
    }

    /// Checks every tensor against the shapes implied by `d`; the error names the tensor. An
    /// empty tensor matches any empty shape (an empty matrix deserialises as 0 × 0).
    pub fn check_shapes(&self, d: RenDims) -> Result<(), String> {
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let k = m.min(p);
        let shapes = [
            (2 * n + l, 2 * n + l),
            (n, n),
            (k, k),
            (k, k),
            (m.abs_diff(p), k),
            (n, m),
            (p, n),
            (p, l),
            (l, m),
        ];
        check_tensor_shapes("Lipschitz REN", &self.tensors(), &shapes)
    }
}

/// A REN with incremental ℓ2 gain ≤ `gamma` for any value of `params`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LipschitzRen {
    pub dims: RenDims,
    /// The certified incremental ℓ2 gain γ > 0 (a setting, not trained).
    pub gamma: f64,
    /// ε in H = XᵀX + εI + … and in M = X3ᵀX3 + … + εI.
    pub posdef_tol: f64,
    pub params: LipschitzParams,
}

/// Intermediate products of the parametrization, shared by the forward map and the pull-back.
struct Parts {
    /// K = (I + M)⁻¹ (d × d).
    k: Matrix,
    /// D22 = γN.
    d22: Matrix,
    /// C = [C2 D21 0], out × (2n+l).
    c: Matrix,
    /// U = [0; −D12; B2] − γ⁻¹CᵀD22, (2n+l) × in.
    u: Matrix,
    /// R⁻¹ = (γI − γ⁻¹D22ᵀD22)⁻¹.
    r_inv: Matrix,
    /// H = XᵀX + εI + γ⁻¹CᵀC + U R⁻¹ Uᵀ.
    h: Matrix,
}

/// `a += s · b`.
fn add_scaled(a: &mut Matrix, s: f64, b: &Matrix) {
    assert_eq!(a.shape(), b.shape(), "add_scaled shapes");
    axpy(a.as_mut_slice(), s, b.as_slice());
}

impl LipschitzRen {
    /// Every free parameter drawn from N(0, std²).
    pub fn random(dims: RenDims, gamma: f64, posdef_tol: f64, std: f64, rng: &mut Rng) -> Self {
        let mut params = LipschitzParams::zeros(dims);
        for t in params.tensors_mut() {
            t.as_mut_slice()
                .iter_mut()
                .for_each(|v| *v = std * rng.normal());
        }
        Self {
            dims,
            gamma,
            posdef_tol,
            params,
        }
    }

    pub fn num_params(&self) -> usize {
        self.params
            .tensors()
            .iter()
            .map(|(_, t)| t.as_slice().len())
            .sum()
    }

    /// Z3 with its nominal shape (it may have been deserialised as 0 × 0 when empty).
    fn z3(&self) -> Matrix {
        let (m, p) = (self.dims.input, self.dims.output);
        if self.params.Z3.as_slice().is_empty() {
            Matrix::zeros(m.abs_diff(p), m.min(p))
        } else {
            self.params.Z3.clone()
        }
    }

    /// [I; −Z3] (out ≥ in) or [I, −Z3ᵀ] (out < in), out × in: N = 2·this·K − [I 0] or
    /// N = 2K·this − [I 0].
    fn n_factor(&self, z3: &Matrix) -> Matrix {
        let (m, p) = (self.dims.input, self.dims.output);
        Matrix::from_fn(p, m, |i, j| {
            if i < m && j < p {
                if i == j { 1.0 } else { 0.0 }
            } else if p >= m {
                -z3[(i - m, j)]
            } else {
                -z3[(j - p, i)]
            }
        })
    }

    fn parts(&self) -> Parts {
        let d = self.dims;
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let (g, eps, q) = (self.gamma, self.posdef_tol, &self.params);
        let z3 = self.z3();
        // I + M = I + X3ᵀX3 + Y3 − Y3ᵀ + Z3ᵀZ3 + εI.
        let mut ipm = q.X3.transpose().matmul(&q.X3);
        add_scaled(&mut ipm, 1.0, &z3.transpose().matmul(&z3));
        add_scaled(&mut ipm, 1.0, &q.Y3);
        add_scaled(&mut ipm, -1.0, &q.Y3.transpose());
        for i in 0..ipm.rows() {
            ipm[(i, i)] += 1.0 + eps;
        }
        let k = inverse(&ipm);
        let a = self.n_factor(&z3);
        let mut d22 = if p >= m { a.matmul(&k) } else { k.matmul(&a) };
        d22.scale(2.0);
        for i in 0..m.min(p) {
            d22[(i, i)] -= 1.0;
        }
        d22.scale(g);

        let mut c = Matrix::zeros(p, 2 * n + l);
        c.add_block(0, 0, &q.C2);
        c.add_block(0, n, &q.D21);
        let mut u = c.transpose().matmul(&d22);
        u.scale(-1.0 / g);
        let mut neg_d12 = q.D12.clone();
        neg_d12.scale(-1.0);
        u.add_block(n, 0, &neg_d12);
        u.add_block(n + l, 0, &q.B2);
        let mut r = d22.transpose().matmul(&d22);
        r.scale(-1.0 / g);
        for i in 0..m {
            r[(i, i)] += g;
        }
        let r_inv = inverse(&r);

        let mut h = q.X.transpose().matmul(&q.X);
        for i in 0..h.rows() {
            h[(i, i)] += eps;
        }
        add_scaled(&mut h, 1.0 / g, &c.transpose().matmul(&c));
        add_scaled(&mut h, 1.0, &u.matmul(&r_inv).matmul(&u.transpose()));
        // Symmetric up to rounding; make it exactly so (E, P and the LMI read both triangles).
        let h = Matrix::from_fn(h.rows(), h.cols(), |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
        Parts {
            k,
            d22,
            c,
            u,
            r_inv,
            h,
        }
    }

    /// H = XᵀX + εI + γ⁻¹CᵀC + U R⁻¹ Uᵀ.
    pub fn h_matrix(&self) -> Matrix {
        self.parts().h
    }

    /// Every implicit matrix, read off H (ᾱ = 1) plus the free B2, D12, C2, D21 and D22 = γN.
    pub(crate) fn implicit_model(&self) -> ImplicitModel {
        let (n, l) = (self.dims.state, self.dims.nl);
        let Parts { h, d22, .. } = self.parts();
        let q = &self.params;
        let e = Matrix::from_fn(n, n, |i, j| {
            0.5 * (h[(i, j)] + h[(n + l + i, n + l + j)] + q.Y[(i, j)] - q.Y[(j, i)])
        });
        let h22 = h.block(n, n, l, l);
        let mut c1 = h.block(n, 0, l, n);
        c1.scale(-1.0);
        ImplicitModel {
            e,
            f: h.block(n + l, 0, n, n),
            b1: h.block(n + l, n, n, l),
            b2: q.B2.clone(),
            lambda: (0..l).map(|i| 0.5 * h22[(i, i)]).collect(),
            c1,
            d11: Matrix::from_fn(l, l, |i, j| if i > j { -h22[(i, j)] } else { 0.0 }),
            d12: q.D12.clone(),
            c2: q.C2.clone(),
            d21: q.D21.clone(),
            d22,
        }
    }

    /// The compiled (explicit) model, once per parameter update; standard output
    /// y = C2 ξ + ….
    pub fn compile(&self) -> CompiledRen {
        CompiledRen::from_implicit(
            self.dims,
            OutputConvention::CurrentState,
            &self.implicit_model(),
        )
    }

    /// EᵀP⁻¹E: the incremental storage V(Δξ) = ΔξᵀEᵀP⁻¹EΔξ of the bound (★).
    pub fn storage_matrix(&self) -> Matrix {
        let (n, l) = (self.dims.state, self.dims.nl);
        let p = self.parts().h.block(n + l, n + l, n, n);
        let e = self.implicit_model().e;
        e.transpose().matmul(&inverse(&p)).matmul(&e)
    }

    /// The dissipation LMI L of the module doc, assembled from the implicit matrices, P = H33
    /// and γ (order [ξ, w, ξ⁺, u, y]), and its smallest eigenvalue (> 0 for any parameters).
    pub fn lmi(&self) -> (Matrix, f64) {
        let d = self.dims;
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let imp = self.implicit_model();
        let pm = self.parts().h.block(n + l, n + l, n, n);
        let (ow, ox, ou, oy) = (n, n + l, 2 * n + l, 2 * n + l + m);
        let size = oy + p;
        let mut lm = Matrix::zeros(size, size);
        // Lower triangle by blocks, then mirrored.
        let mut put = |r0: usize, c0: usize, b: &Matrix, s: f64| {
            for i in 0..b.rows() {
                for j in 0..b.cols() {
                    lm[(r0 + i, c0 + j)] += s * b[(i, j)];
                }
            }
        };
        let ete = sym_sum(&imp.e);
        put(0, 0, &ete, 0.5);
        put(0, 0, &pm, -0.5);
        put(ow, 0, &imp.c1, -1.0);
        let w = Matrix::from_fn(l, l, |i, j| {
            let diag = if i == j { 2.0 * imp.lambda[i] } else { 0.0 };
            0.5 * (diag - imp.d11[(i, j)] - imp.d11[(j, i)])
        });
        put(ow, ow, &w, 1.0);
        put(ox, 0, &imp.f, 1.0);
        put(ox, ow, &imp.b1, 1.0);
        put(ox, ox, &pm, 0.5);
        put(ou, ow, &imp.d12.transpose(), -1.0);
        put(ou, ox, &imp.b2.transpose(), 1.0);
        put(ou, ou, &Matrix::identity(m), 0.5 * self.gamma);
        put(oy, 0, &imp.c2, 1.0);
        put(oy, ow, &imp.d21, 1.0);
        put(oy, ou, &imp.d22, 1.0);
        put(oy, oy, &Matrix::identity(p), 0.5 * self.gamma);
        // Diagonal blocks were entered at half weight, so L = lower + lowerᵀ.
        let lm = sym_sum(&lm);
        let ev = min_eigenvalue(&lm);
        (lm, ev)
    }

    /// Pulls implicit-matrix gradients (from [`CompiledRen::implicit_grads`]) back to the
    /// free parameters; the formulas are in the module doc.
    pub(crate) fn param_grads(&self, ig: &ImplicitGrads) -> LipschitzParams {
        let d = self.dims;
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let g = self.gamma;
        let q = &self.params;
        let parts = self.parts();

        // dH from the blocks E, P, F, B1, C1, D11, Λ are read from (ρ = 1).
        let dh = dh_from_implicit_grads(ig, n, l, 1.0);
        // H is a symmetric function of the parameters: only S = dH + dHᵀ matters.
        let s = sym_sum(&dh);
        let dx = q.X.matmul(&s);

        // U R⁻¹ Uᵀ: with V = U R⁻¹, dU = S V and dR = −½ Vᵀ S V.
        let v = parts.u.matmul(&parts.r_inv);
        let du = s.matmul(&v);
        // γ⁻¹CᵀC and U = G − γ⁻¹CᵀD22.
        let mut dc = parts.c.matmul(&s);
        dc.scale(1.0 / g);
        add_scaled(&mut dc, -1.0 / g, &parts.d22.matmul(&du.transpose()));
        // D22: direct, through R = γI − γ⁻¹D22ᵀD22 (−2γ⁻¹D22 dR) and through U.
        let mut dd22 = ig.d22.clone();
        add_scaled(
            &mut dd22,
            1.0 / g,
            &parts.d22.matmul(&v.transpose().matmul(&du)),
        );
        add_scaled(&mut dd22, -1.0 / g, &parts.c.matmul(&du));

        let mut db2 = ig.b2.clone();
        add_scaled(&mut db2, 1.0, &du.block(n + l, 0, n, m));
        let mut dd12 = ig.d12.clone();
        add_scaled(&mut dd12, -1.0, &du.block(n, 0, l, m));
        let mut dc2 = ig.c2.clone();
        add_scaled(&mut dc2, 1.0, &dc.block(0, 0, p, n));
        let mut dd21 = ig.d21.clone();
        add_scaled(&mut dd21, 1.0, &dc.block(0, n, p, l));

        // D22 = γN, N = 2AK − J (out ≥ in) or 2KA − J (out < in), A = `n_factor`.
        let mut dn = dd22;
        dn.scale(g);
        let k = &parts.k;
        let z3 = self.z3();
        let a = self.n_factor(&z3);
        let (mut da, mut dk) = if p >= m {
            (dn.matmul(&k.transpose()), a.transpose().matmul(&dn))
        } else {
            (k.transpose().matmul(&dn), dn.matmul(&a.transpose()))
        };
        da.scale(2.0);
        dk.scale(2.0);
        let mut dm = k.transpose().matmul(&dk).matmul(&k.transpose());
        dm.scale(-1.0);
        // A's off-identity block is −Z3 (rows m.. when out ≥ in) or −Z3ᵀ (columns p..).
        let mut dz3 = Matrix::from_fn(z3.rows(), z3.cols(), |i, j| {
            if p >= m {
                -da[(m + i, j)]
            } else {
                -da[(j, p + i)]
            }
        });
        let dms = sym_sum(&dm);
        add_scaled(&mut dz3, 1.0, &z3.matmul(&dms));
        let dx3 = q.X3.matmul(&dms);
        let dy3 = Matrix::from_fn(dm.rows(), dm.cols(), |i, j| dm[(i, j)] - dm[(j, i)]);

        let de = &ig.e;
        LipschitzParams {
            X: dx,
            Y: Matrix::from_fn(n, n, |i, j| 0.5 * (de[(i, j)] - de[(j, i)])),
            X3: dx3,
            Y3: dy3,
            Z3: dz3,
            B2: db2,
            C2: dc2,
            D21: dd21,
            D12: dd12,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::gain::{SequenceMap, empirical_gain};
    use crate::core::linalg::dot;
    use crate::core::ren::compiled::{sequence_grads, simulate};

    /// Sizes with out > in, out < in and out = in (the three shapes of the D22 map).
    const DIMS: [RenDims; 3] = [
        RenDims {
            input: 2,
            output: 3,
            state: 4,
            nl: 3,
        },
        RenDims {
            input: 3,
            output: 2,
            state: 3,
            nl: 4,
        },
        RenDims {
            input: 2,
            output: 2,
            state: 2,
            nl: 2,
        },
    ];
    const GAMMAS: [f64; 3] = [0.1, 1.0, 5.0];

    fn random_seq(len: usize, dim: usize, amp: f64, rng: &mut Rng) -> Vec<Vec<f64>> {
        (0..len)
            .map(|_| (0..dim).map(|_| amp * rng.normal()).collect())
            .collect()
    }

    /// Outputs from the initial state `xi0`.
    fn run_from(ex: &CompiledRen, xi0: &[f64], inputs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let d = ex.dims();
        let mut s = vec![0.0; ex.step_len()];
        s[..d.state].copy_from_slice(xi0);
        let mut next = vec![0.0; d.state];
        inputs
            .iter()
            .map(|u| {
                s[d.state..d.state + d.input].copy_from_slice(u);
                let mut y = vec![0.0; d.output];
                ex.step(&mut s, &mut next, &mut y);
                s[..d.state].copy_from_slice(&next);
                y
            })
            .collect()
    }

    fn sq_dist(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f64>())
            .sum()
    }

    #[test]
    fn gradients_match_central_differences() {
        let mut worst = 0.0f64;
        for (di, &dims) in DIMS.iter().enumerate() {
            for (gi, &gamma) in GAMMAS.iter().enumerate() {
                let seed = (10 * di + gi) as u64;
                let ren =
                    LipschitzRen::random(dims, gamma, 1e-3, 0.5, &mut Rng::seed_from_u64(seed));
                let mut rng = Rng::seed_from_u64(100 + seed);
                let u = random_seq(6, dims.input, 1.0, &mut rng);
                let c = random_seq(6, dims.output, 1.0, &mut rng);
                let objective = |r: &LipschitzRen| -> f64 {
                    let y = simulate(&r.compile(), &u);
                    y.iter().zip(&c).map(|(a, b)| dot(a, b)).sum()
                };
                let ex = ren.compile();
                let grads = ren.param_grads(&ex.implicit_grads(&sequence_grads(&ex, &u, &c).0));
                assert!(grads.check_shapes(dims).is_ok());
                let h = 1e-6;
                for (ti, (name, g)) in grads.tensors().into_iter().enumerate() {
                    for idx in 0..g.as_slice().len() {
                        let mut plus = ren.clone();
                        plus.params.tensors_mut()[ti].as_mut_slice()[idx] += h;
                        let mut minus = ren.clone();
                        minus.params.tensors_mut()[ti].as_mut_slice()[idx] -= h;
                        let fd = (objective(&plus) - objective(&minus)) / (2.0 * h);
                        let an = g.as_slice()[idx];
                        let err = (fd - an).abs() / (1.0 + fd.abs());
                        worst = worst.max(err);
                        assert!(
                            err <= 1e-6,
                            "{dims:?} γ={gamma} {name}[{idx}]: fd {fd} vs analytic {an}"
                        );
                    }
                }
            }
        }
        eprintln!("worst relative FD error {worst:.3e}");
    }

    #[test]
    fn incremental_l2_gain_is_at_most_gamma() {
        // (★) with Δξ₀ = 0: Σ|Δy|² ≤ γ² Σ|Δu|², and with Δξ₀ ≠ 0:
        // Σ|Δy|² ≤ γ² Σ|Δu|² + γ Δξ₀ᵀEᵀP⁻¹EΔξ₀. Only rounding slack is allowed.
        let mut worst = 0.0f64;
        let mut worst_lyap = 0.0f64;
        for (di, &dims) in DIMS.iter().enumerate() {
            for &gamma in &GAMMAS {
                for draw in 0..30 {
                    let std = [1.0, 2.0, 3.0][draw % 3];
                    let seed = 1000 * di as u64 + draw as u64 + (gamma * 10.0) as u64 * 100_000;
                    let mut rng = Rng::seed_from_u64(seed);
                    let ren = LipschitzRen::random(dims, gamma, 1e-3, std, &mut rng);
                    let ex = ren.compile();
                    let zero = vec![0.0; dims.state];
                    for (amp, rel) in [(0.01, 1.0), (1.0, 1.0), (1.0, 0.01), (10.0, 0.1)] {
                        // A second input either independent (rel = 1) or nearby.
                        let u1 = random_seq(500, dims.input, amp, &mut rng);
                        let u2: Vec<Vec<f64>> = u1
                            .iter()
                            .map(|r| r.iter().map(|x| x + rel * amp * rng.normal()).collect())
                            .collect();
                        let du2 = sq_dist(&u1, &u2);
                        let dy2 = sq_dist(&run_from(&ex, &zero, &u1), &run_from(&ex, &zero, &u2));
                        let ratio = dy2 / (gamma * gamma * du2);
                        worst = worst.max(ratio);
                        assert!(
                            ratio <= 1.0 + 1e-9,
                            "{dims:?} γ={gamma} draw {draw}: ratio {ratio}"
                        );

                        let xi0: Vec<f64> = (0..dims.state).map(|_| amp * rng.normal()).collect();
                        let v0 = {
                            let ep = ren.storage_matrix();
                            let ex0: Vec<f64> =
                                (0..dims.state).map(|i| dot(ep.row(i), &xi0)).collect();
                            dot(&xi0, &ex0)
                        };
                        let dy2 = sq_dist(&run_from(&ex, &xi0, &u1), &run_from(&ex, &zero, &u2));
                        let bound = gamma * gamma * du2 + gamma * v0;
                        worst_lyap = worst_lyap.max(dy2 / bound);
                        assert!(
                            dy2 <= bound * (1.0 + 1e-9),
                            "{dims:?} γ={gamma} draw {draw}: {dy2} > {bound} (Δξ₀ ≠ 0)"
                        );
                    }
                }
            }
        }
        eprintln!("worst Σ|Δy|²/(γ²Σ|Δu|²) {worst:.6}; with Δξ₀ ≠ 0 {worst_lyap:.6}");
    }

    /// The γ-REN as a sequence map, for the adversarial gain search of [`crate::core::gain`].
    struct Seq(CompiledRen);

    impl SequenceMap for Seq {
        fn input_dim(&self) -> usize {
            self.0.dims().input
        }
        fn output_dim(&self) -> usize {
            self.0.dims().output
        }
        fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
            simulate(&self.0, u)
        }
        fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
            sequence_grads(&self.0, u, c).1
        }
    }

    /// The smallest fraction of γ the search must reach for every size and γ (best of 3).
    /// (Measured: at least 0.91 γ on every case; with the output scaled by 0.1, 0.09 γ.)
    const REACHED: f64 = 0.75;

    #[test]
    fn adversarial_gain_search_stays_below_gamma() {
        // Gradient ascent on ‖Δy‖/‖Δu‖ over input pairs: a far sharper probe than random
        // pairs; it must still never exceed γ. It must also come close to γ (the bound is
        // not vacuous: a map that outputs zero, or a γ scaled down, fails).
        let mut worst = 0.0f64;
        let mut least_reached = f64::INFINITY;
        for (di, &dims) in DIMS.iter().enumerate() {
            for &gamma in &GAMMAS {
                let mut reached = 0.0f64;
                for seed in 0..3 {
                    let mut rng = Rng::seed_from_u64(7000 + 10 * di as u64 + seed);
                    let ren = LipschitzRen::random(dims, gamma, 1e-3, 1.0, &mut rng);
                    let est = empirical_gain(&Seq(ren.compile()), 40, 4, 150, &mut rng);
                    let ratio = est.ratio / gamma;
                    worst = worst.max(ratio);
                    reached = reached.max(ratio);
                    assert!(
                        ratio <= 1.0 + 1e-9,
                        "{dims:?} γ={gamma}: gain {}",
                        est.ratio
                    );
                }
                least_reached = least_reached.min(reached);
                assert!(
                    reached >= REACHED,
                    "{dims:?} γ={gamma}: the search reached only {reached:.4} γ"
                );
            }
        }
        eprintln!(
            "worst adversarial gain / γ {worst:.6}; least best-of-3 gain / γ {least_reached:.6}"
        );
    }

    #[test]
    fn lmi_is_positive_definite_and_reduces_to_xtx() {
        for (di, &dims) in DIMS.iter().enumerate() {
            for &gamma in &GAMMAS {
                for seed in 0..10 {
                    let mut rng = Rng::seed_from_u64(500 + 20 * di as u64 + seed);
                    let ren = LipschitzRen::random(dims, gamma, 1e-3, 2.0, &mut rng);
                    let (lm, ev) = ren.lmi();
                    assert!(ev > 0.0, "{dims:?} γ={gamma} seed {seed}: λmin {ev}");
                    // The Schur complement of L w.r.t. its [u, y] block is, exactly,
                    // XᵀX + εI (the parametrization's construction).
                    let k = 2 * dims.state + dims.nl;
                    let r = dims.input + dims.output;
                    let l22 = lm.block(k, k, r, r);
                    let l21 = lm.block(k, 0, r, k);
                    let schur = {
                        let mut s = lm.block(0, 0, k, k);
                        add_scaled(
                            &mut s,
                            -1.0,
                            &l21.transpose().matmul(&inverse(&l22)).matmul(&l21),
                        );
                        s
                    };
                    let mut want = ren.params.X.transpose().matmul(&ren.params.X);
                    for i in 0..k {
                        want[(i, i)] += ren.posdef_tol;
                    }
                    let mut diff = schur;
                    add_scaled(&mut diff, -1.0, &want);
                    let scale = ren.h_matrix().max_abs();
                    assert!(
                        diff.max_abs() <= 1e-9 * scale,
                        "{dims:?} γ={gamma} seed {seed}: Schur complement off by {}",
                        diff.max_abs()
                    );
                    // ‖D22‖ < γ.
                    let d22 = ren.implicit_model().d22;
                    assert!(crate::core::linalg::spectral_norm(&d22) < gamma);
                }
            }
        }
    }

    #[test]
    fn trajectories_from_different_states_converge() {
        for (di, &dims) in DIMS.iter().enumerate() {
            for seed in 0..10 {
                let mut rng = Rng::seed_from_u64(900 + 20 * di as u64 + seed);
                let ren = LipschitzRen::random(dims, 1.0, 1e-3, 1.0, &mut rng);
                let ex = ren.compile();
                let u = random_seq(2000, dims.input, 3.0, &mut rng);
                let xi0: Vec<f64> = (0..dims.state).map(|_| 10.0 * rng.normal()).collect();
                // Same input, states from 0 and from ξ₀: |ξ¹ₜ − ξ²ₜ| must vanish.
                let mut s1 = vec![0.0; ex.step_len()];
                let mut s2 = vec![0.0; ex.step_len()];
                s2[..dims.state].copy_from_slice(&xi0);
                let (mut n1, mut n2) = (vec![0.0; dims.state], vec![0.0; dims.state]);
                let mut y = vec![0.0; dims.output];
                for ut in &u {
                    s1[dims.state..dims.state + dims.input].copy_from_slice(ut);
                    s2[dims.state..dims.state + dims.input].copy_from_slice(ut);
                    ex.step(&mut s1, &mut n1, &mut y);
                    ex.step(&mut s2, &mut n2, &mut y);
                    s1[..dims.state].copy_from_slice(&n1);
                    s2[..dims.state].copy_from_slice(&n2);
                }
                let dist: f64 = n1.iter().zip(&n2).map(|(a, b)| (a - b).powi(2)).sum();
                let dist0: f64 = xi0.iter().map(|a| a * a).sum();
                assert!(
                    dist.sqrt() < 1e-6 * dist0.sqrt(),
                    "{dims:?} seed {seed}: distance {} from {}",
                    dist.sqrt(),
                    dist0.sqrt()
                );
            }
        }
    }

    #[test]
    fn serde_round_trip_and_shapes() {
        let dims = DIMS[0];
        let ren = LipschitzRen::random(dims, 2.0, 1e-3, 0.5, &mut Rng::seed_from_u64(1));
        let json = serde_json::to_string(&ren).unwrap();
        let back: LipschitzRen = serde_json::from_str(&json).unwrap();
        assert_eq!(back, ren);
        assert!(ren.params.check_shapes(dims).is_ok());
        assert!(ren.params.check_shapes(DIMS[1]).is_err());
        // out = in: Z3 is empty and comes back as 0 × 0, which must still work.
        let sq = LipschitzRen::random(DIMS[2], 2.0, 1e-3, 0.5, &mut Rng::seed_from_u64(2));
        let back: LipschitzRen =
            serde_json::from_str(&serde_json::to_string(&sq).unwrap()).unwrap();
        assert!(back.params.check_shapes(DIMS[2]).is_ok());
        assert_eq!(back.implicit_model(), sq.implicit_model());
        let n = ren.num_params();
        let (s, l, m, p) = (dims.state, dims.nl, dims.input, dims.output);
        let d = m.min(p);
        let want = (2 * s + l).pow(2)
            + s * s
            + 2 * d * d
            + m.abs_diff(p) * d
            + s * m
            + p * s
            + p * l
            + l * m;
        assert_eq!(n, want);
    }
}
