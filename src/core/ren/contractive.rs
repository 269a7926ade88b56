//! The contractive REN's direct parametrization (Revay, Wang & Manchester, IEEE TAC 2023,
//! eq. (15) and section 5): free parameters (X, Y, B2, C2, D21, D22, D12) → implicit
//! matrices, and the reverse map of gradients. Any value of the free parameters gives a
//! contracting REN, hence an ℓp-stable operator (what rPB needs from M1).
//!
//! H = XᵀX + εI split into blocks [n | l | n]: E = ½(H11 + ρ·H33 + Y − Yᵀ), F = H31,
//! B1 = H32, P = H33, Λ = ½ diag(H22), D11 = −strict_lower(H22), C1 = −H21 (ρ =
//! `contraction_rate_lb`, ε = `posdef_tol`). The contraction LMI of this parametrization
//! is [`ContractiveRen::lmi`].

use super::{
    CompiledRen, ImplicitGrads, ImplicitModel, OutputConvention, RenDims, check_tensor_shapes,
    dh_from_implicit_grads, sym_sum,
};
use crate::core::linalg::{Matrix, min_eigenvalue};
use crate::core::rng::Rng;
use serde::{Deserialize, Serialize};

/// Free parameters of the direct parametrization. Shapes: X (2n+l)², Y n×n, B2 n×in,
/// C2 out×n, D21 out×l, D22 out×in, D12 l×in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct ContractiveParams {
    pub X: Matrix,
    pub Y: Matrix,
    pub B2: Matrix,
    pub C2: Matrix,
    pub D21: Matrix,
    pub D22: Matrix,
    pub D12: Matrix,
}

impl ContractiveParams {
    pub fn zeros(d: RenDims) -> Self {
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        Self {
            X: Matrix::zeros(2 * n + l, 2 * n + l),
            Y: Matrix::zeros(n, n),
            B2: Matrix::zeros(n, m),
            C2: Matrix::zeros(p, n),
            D21: Matrix::zeros(p, l),
            D22: Matrix::zeros(p, m),
            D12: Matrix::zeros(l, m),
        }
    }

    /// The parameter tensors with their names, in a fixed order (the flattening order).
    pub fn tensors(&self) -> [(&'static str, &Matrix); 7] {
        [
            ("X", &self.X),
            ("Y", &self.Y),
            ("B2", &self.B2),
            ("C2", &self.C2),
            ("D21", &self.D21),
            ("D22", &self.D22),
            ("D12", &self.D12),
        ]
    }

    pub fn tensors_mut(&mut self) -> [&mut Matrix; 7] {
        [
            &mut self.X,
            &mut self.Y,
            &mut self.B2,
            &mut self.C2,
            &mut self.D21,
            &mut self.D22,
            &mut self.D12,
        ]
    }

    /// Checks every tensor against the shapes implied by `d`; the error names the tensor.
    pub fn check_shapes(&self, d: RenDims) -> Result<(), String> {
        check_tensor_shapes("REN", &self.tensors(), &Self::shapes(d))
    }

    /// The shapes of [`Self::tensors`] for dimensions `d`.
    pub(crate) fn shapes(d: RenDims) -> [(usize, usize); 7] {
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        [
            (2 * n + l, 2 * n + l),
            (n, n),
            (n, m),
            (p, n),
            (p, l),
            (p, m),
            (l, m),
        ]
    }
}

/// A contractive REN: free parameters plus the settings of the parametrization.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContractiveRen {
    pub dims: RenDims,
    /// ε in H = XᵀX + εI.
    pub posdef_tol: f64,
    /// ρ in E = ½(H11 + ρ P + Y − Yᵀ) (the reference code's `contraction_rate_lb`).
    pub contraction_rate_lb: f64,
    /// Serialised as `output`, the config's key (checkpoints of version 2 and before wrote
    /// `convention`).
    #[serde(rename = "output", alias = "convention")]
    pub convention: OutputConvention,
    pub params: ContractiveParams,
}

impl ContractiveRen {
    /// Every free parameter drawn from N(0, std²).
    pub fn random(
        dims: RenDims,
        posdef_tol: f64,
        contraction_rate_lb: f64,
        convention: OutputConvention,
        std: f64,
        rng: &mut Rng,
    ) -> Self {
        let mut params = ContractiveParams::zeros(dims);
        for t in params.tensors_mut() {
            t.as_mut_slice()
                .iter_mut()
                .for_each(|v| *v = std * rng.normal());
        }
        Self {
            dims,
            posdef_tol,
            contraction_rate_lb,
            convention,
            params,
        }
    }

    /// H = XᵀX + εI.
    pub(crate) fn h_matrix(&self) -> Matrix {
        let x = &self.params.X;
        let mut h = x.transpose().matmul(x);
        for i in 0..h.rows() {
            h[(i, i)] += self.posdef_tol;
        }
        h
    }

    /// The implicit-form matrices E, F, B1, C1, D11 and Λ of the golden files.
    pub fn implicit(&self) -> Implicit {
        let (n, l) = (self.dims.state, self.dims.nl);
        let h = self.h_matrix();
        let h11 = h.block(0, 0, n, n);
        let h21 = h.block(n, 0, l, n);
        let h22 = h.block(n, n, l, l);
        let h31 = h.block(n + l, 0, n, n);
        let h32 = h.block(n + l, n, n, l);
        let h33 = h.block(n + l, n + l, n, n);
        let y = &self.params.Y;
        let rho = self.contraction_rate_lb;
        let e = Matrix::from_fn(n, n, |i, j| {
            0.5 * (h11[(i, j)] + rho * h33[(i, j)] + y[(i, j)] - y[(j, i)])
        });
        let lambda = (0..l).map(|i| 0.5 * h22[(i, i)]).collect();
        let d11 = Matrix::from_fn(l, l, |i, j| if i > j { -h22[(i, j)] } else { 0.0 });
        let mut c1 = h21;
        c1.scale(-1.0);
        Implicit {
            e,
            f: h31,
            b1: h32,
            c1,
            d11,
            lambda,
            h,
        }
    }

    /// Every implicit matrix (the free B2, C2, D21, D22, D12 included).
    pub(crate) fn implicit_model(&self) -> ImplicitModel {
        let imp = self.implicit();
        let p = &self.params;
        ImplicitModel {
            e: imp.e,
            f: imp.f,
            b1: imp.b1,
            b2: p.B2.clone(),
            lambda: imp.lambda,
            c1: imp.c1,
            d11: imp.d11,
            d12: p.D12.clone(),
            c2: p.C2.clone(),
            d21: p.D21.clone(),
            d22: p.D22.clone(),
        }
    }

    /// The compiled (explicit) model, once per parameter update.
    pub fn compile(&self) -> CompiledRen {
        CompiledRen::from_implicit(self.dims, self.convention, &self.implicit_model())
    }

    pub fn num_params(&self) -> usize {
        self.params
            .tensors()
            .iter()
            .map(|(_, t)| t.as_slice().len())
            .sum()
    }

    /// Pulls implicit-matrix gradients back to the free parameters: dH from the blocks
    /// ([`dh_from_implicit_grads`]), then dX = X (dH + dHᵀ), dY = ½(dE − dEᵀ).
    pub(crate) fn param_grads(&self, ig: &ImplicitGrads) -> ContractiveParams {
        let (n, l) = (self.dims.state, self.dims.nl);
        let dh = dh_from_implicit_grads(ig, n, l, self.contraction_rate_lb);
        let dx = self.params.X.matmul(&sym_sum(&dh));
        let de = &ig.e;
        let dy = Matrix::from_fn(n, n, |i, j| 0.5 * (de[(i, j)] - de[(j, i)]));
        ContractiveParams {
            X: dx,
            Y: dy,
            B2: ig.b2.clone(),
            C2: ig.c2.clone(),
            D21: ig.d21.clone(),
            D22: ig.d22.clone(),
            D12: ig.d12.clone(),
        }
    }

    /// The contraction LMI of the direct parametrization, assembled from the implicit
    /// matrices (not from H), and its smallest eigenvalue:
    ///   [[E + Eᵀ − ρP, −C1ᵀ, Fᵀ], [−C1, 2Λ − D11 − D11ᵀ, B1ᵀ], [F, B1, P]] ≻ 0,
    /// ≥ ε for any parameters, by construction.
    pub fn lmi(&self) -> (Matrix, f64) {
        let (n, l) = (self.dims.state, self.dims.nl);
        let imp = self.implicit();
        let p = imp.h.block(n + l, n + l, n, n);
        let rho = self.contraction_rate_lb;
        let k = 2 * n + l;
        let mut m = Matrix::zeros(k, k);
        for i in 0..n {
            for j in 0..n {
                m[(i, j)] = imp.e[(i, j)] + imp.e[(j, i)] - rho * p[(i, j)];
                m[(n + l + i, n + l + j)] = p[(i, j)];
                m[(n + l + i, j)] = imp.f[(i, j)];
                m[(j, n + l + i)] = imp.f[(i, j)];
            }
            for j in 0..l {
                m[(n + l + i, n + j)] = imp.b1[(i, j)];
                m[(n + j, n + l + i)] = imp.b1[(i, j)];
            }
        }
        for i in 0..l {
            for j in 0..n {
                m[(n + i, j)] = -imp.c1[(i, j)];
                m[(j, n + i)] = -imp.c1[(i, j)];
            }
            for j in 0..l {
                let w = if i == j { 2.0 * imp.lambda[i] } else { 0.0 }
                    - imp.d11[(i, j)]
                    - imp.d11[(j, i)];
                m[(n + i, n + j)] = w;
            }
        }
        let ev = min_eigenvalue(&m);
        (m, ev)
    }
}

/// The implicit-form matrices read off H (and H itself).
#[derive(Clone, Debug)]
pub struct Implicit {
    pub e: Matrix,
    pub f: Matrix,
    pub b1: Matrix,
    pub c1: Matrix,
    pub d11: Matrix,
    pub lambda: Vec<f64>,
    pub h: Matrix,
}

/// Gradient of Σₜ ⟨cotangentₜ, yₜ⟩ over a sequence from ξ = 0, for a contractive REN:
/// (parameter grads, input grads).
pub fn sequence_vjp(
    ren: &ContractiveRen,
    inputs: &[Vec<f64>],
    cotangents: &[Vec<f64>],
) -> (ContractiveParams, Vec<Vec<f64>>) {
    let ex = ren.compile();
    let (g, g_in) = super::compiled::sequence_grads(&ex, inputs, cotangents);
    (ren.param_grads(&ex.implicit_grads(&g)), g_in)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::ren::compiled::simulate;

    fn small(conv: OutputConvention, rho: f64, std: f64, seed: u64) -> ContractiveRen {
        let dims = RenDims {
            input: 3,
            output: 2,
            state: 4,
            nl: 3,
        };
        ContractiveRen::random(dims, 1e-3, rho, conv, std, &mut Rng::seed_from_u64(seed))
    }

    fn objective(ren: &ContractiveRen, u: &[Vec<f64>], c: &[Vec<f64>]) -> f64 {
        let y = simulate(&ren.compile(), u);
        y.iter()
            .zip(c)
            .map(|(a, b)| crate::core::linalg::dot(a, b))
            .sum()
    }

    fn random_seq(len: usize, dim: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
        (0..len)
            .map(|_| (0..dim).map(|_| rng.normal()).collect())
            .collect()
    }

    #[test]
    fn gradients_match_central_differences() {
        for conv in [
            OutputConvention::UpdatedState,
            OutputConvention::CurrentState,
        ] {
            let ren = small(conv, 0.9, 0.5, 3);
            let mut rng = Rng::seed_from_u64(11);
            let u = random_seq(7, 3, &mut rng);
            let c = random_seq(7, 2, &mut rng);
            let (grads, gin) = sequence_vjp(&ren, &u, &c);
            let h = 1e-6;
            for (ti, (name, g)) in grads.tensors().into_iter().enumerate() {
                for idx in 0..g.as_slice().len() {
                    let mut plus = ren.clone();
                    plus.params.tensors_mut()[ti].as_mut_slice()[idx] += h;
                    let mut minus = ren.clone();
                    minus.params.tensors_mut()[ti].as_mut_slice()[idx] -= h;
                    let fd = (objective(&plus, &u, &c) - objective(&minus, &u, &c)) / (2.0 * h);
                    let an = g.as_slice()[idx];
                    assert!(
                        (fd - an).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "{conv:?} {name}[{idx}]: fd {fd} vs analytic {an}"
                    );
                }
            }
            for t in 0..u.len() {
                for j in 0..3 {
                    let mut up = u.clone();
                    up[t][j] += h;
                    let mut um = u.clone();
                    um[t][j] -= h;
                    let fd = (objective(&ren, &up, &c) - objective(&ren, &um, &c)) / (2.0 * h);
                    assert!((fd - gin[t][j]).abs() <= 1e-6 * (1.0 + fd.abs()));
                }
            }
        }
    }

    #[test]
    fn trajectories_from_different_states_converge() {
        // Contraction (ρ ≥ 1): for any parameters, two state trajectories under the same
        // input approach each other exponentially. Large-std parameters, a long random input.
        for seed in 0..20 {
            let ren = small(OutputConvention::CurrentState, 1.0, 2.0, 100 + seed);
            let ex = ren.compile();
            let d = ren.dims;
            let mut rng = Rng::seed_from_u64(seed);
            let mut s1 = vec![0.0; ex.step_len()];
            let mut s2 = vec![0.0; ex.step_len()];
            for v in s2[..d.state].iter_mut() {
                *v = 10.0 * rng.normal();
            }
            let mut n1 = vec![0.0; d.state];
            let mut n2 = vec![0.0; d.state];
            let mut y = vec![0.0; d.output];
            let dist0 = crate::core::linalg::norm2(&s2[..d.state]);
            let mut dist = dist0;
            for _ in 0..2000 {
                for j in 0..d.input {
                    let u = 3.0 * rng.normal();
                    s1[d.state + j] = u;
                    s2[d.state + j] = u;
                }
                ex.step(&mut s1, &mut n1, &mut y);
                ex.step(&mut s2, &mut n2, &mut y);
                s1[..d.state].copy_from_slice(&n1);
                s2[..d.state].copy_from_slice(&n2);
                dist = n1
                    .iter()
                    .zip(&n2)
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>()
                    .sqrt();
            }
            assert!(
                dist < 1e-6 * dist0,
                "seed {seed}: distance {dist} from {dist0}"
            );
        }
    }

    #[test]
    fn contraction_lmi_is_positive_definite_for_any_parameters() {
        for seed in 0..20 {
            let dims = RenDims {
                input: 8,
                output: 4,
                state: 8,
                nl: 8,
            };
            let ren = ContractiveRen::random(
                dims,
                1e-3,
                1.0,
                OutputConvention::UpdatedState,
                3.0,
                &mut Rng::seed_from_u64(seed),
            );
            let (_, ev) = ren.lmi();
            // The LMI matrix equals H = XᵀX + εI, so its smallest eigenvalue is at least ε
            // (up to the rounding of the reconstruction).
            assert!(
                ev >= ren.posdef_tol * (1.0 - 1e-6) - 1e-9 * ren.h_matrix().max_abs(),
                "seed {seed}: {ev}"
            );
        }
    }
}
