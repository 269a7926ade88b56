//! Contractive, acyclic Recurrent Equilibrium Network (Revay, Wang & Manchester, "Recurrent
//! equilibrium networks", IEEE TAC 2023, direct parametrization, eq. (15) of that paper and
//! section 5), with its exact reverse-mode derivative.
//!
//! This module owns three things:
//! - [`ContractiveRen`]: the free parameters (X, Y, B2, C2, D21, D22, D12) and settings. Any
//!   value of the free parameters gives a contracting REN, hence an ℓp-stable operator;
//! - [`RenExplicit`]: the explicit model derived from them, computed **once per parameter
//!   update**: H = XᵀX + εI split into blocks [n | l | n],
//!   E = ½(H11 + ρ·H33 + Y − Yᵀ), F = H31, B1 = H32, Λ = ½ diag(H22), D11 = −strict_lower(H22),
//!   C1 = −H21 (ρ = `contraction_rate_lb`, ε = `posdef_tol`). E is solved once (LU) and the
//!   model keeps E⁻¹F, E⁻¹B1, E⁻¹B2 and Λ⁻¹C1, Λ⁻¹D11, Λ⁻¹D12, so a time step is three
//!   matrix–vector products and a row-by-row tanh;
//! - the backward pass: [`RenExplicit::step_vjp`] is the vector–Jacobian product of one step
//!   (it propagates cotangents and records, per step, those of the pre-activations and of ξ⁺);
//!   [`RenExplicit::accumulate`] then *adds* the gradients of the explicit matrices,
//!   Σₜ gₜ aₜᵀ over the whole horizon, into [`RenGrads`] as a few small matrix products; and
//!   [`RenExplicit::param_grads`] pulls those back to the free parameters once per batch.
//!
//! One step, with the state ξ and input u (the acyclic equilibrium is explicit because D11 is
//! strictly lower triangular):
//!   wᵢ = tanh((C1ᵢ ξ + D11ᵢ w + D12ᵢ u) / Λᵢ),  i = 1..l in order,
//!   ξ⁺ = E⁻¹(F ξ + B1 w + B2 u),
//!   y  = C2 ξ⁺ + D21 w + D22 u   ([`OutputConvention::UpdatedState`], the paper code's), or
//!   y  = C2 ξ  + D21 w + D22 u   ([`OutputConvention::CurrentState`], the standard REN).

use crate::linalg::{
    Matrix, TapeView, add_gt_a, add_gt_a_block, axpy, gemv_cm, gemv_cm_set, gemv_rm_t,
    gemv_rm_t_set, zero_small,
};
use crate::rng::Rng;
use faer::linalg::solvers::{PartialPivLu, Solve};
use serde::{Deserialize, Serialize};

/// Sizes of a REN: input u, output y, internal state ξ (n) and equilibrium layer w (l).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RenDims {
    pub input: usize,
    pub output: usize,
    pub state: usize,
    pub nl: usize,
}

/// Which state the output map reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OutputConvention {
    /// y = C2 ξ⁺ + D21 w + D22 u: the paper's reference code (and the golden files).
    #[default]
    UpdatedState,
    /// y = C2 ξ + D21 w + D22 u: the REN of Revay et al.
    CurrentState,
}

/// Free parameters of the direct parametrization. Shapes: X (2n+l)², Y n×n, B2 n×in,
/// C2 out×n, D21 out×l, D22 out×in, D12 l×in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct RenParams {
    pub X: Matrix,
    pub Y: Matrix,
    pub B2: Matrix,
    pub C2: Matrix,
    pub D21: Matrix,
    pub D22: Matrix,
    pub D12: Matrix,
}

impl RenParams {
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
        check_tensor_shapes("REN", &self.tensors(), &Self::zeros(d).tensors())
    }
}

/// Compares named parameter tensors with the expected ones (of a zero REN of the wanted
/// dimensions); empty tensors match whatever their nominal shape. `what` names the REN kind
/// in the message.
pub(crate) fn check_tensor_shapes(
    what: &str,
    have: &[(&'static str, &Matrix)],
    want: &[(&'static str, &Matrix)],
) -> Result<(), String> {
    for ((name, have), (_, want)) in have.iter().zip(want) {
        let both_empty = have.as_slice().is_empty() && want.as_slice().is_empty();
        if have.shape() != want.shape() && !both_empty {
            return Err(format!(
                "{what} parameter {name} is {}x{}, expected {}x{}",
                have.rows(),
                have.cols(),
                want.rows(),
                want.cols()
            ));
        }
    }
    Ok(())
}

/// A contractive REN: free parameters plus the settings of the parametrization.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContractiveRen {
    pub dims: RenDims,
    /// ε in H = XᵀX + εI.
    pub posdef_tol: f64,
    /// ρ in E = ½(H11 + ρ P + Y − Yᵀ) (the reference code's `contraction_rate_lb`).
    pub contraction_rate_lb: f64,
    pub convention: OutputConvention,
    pub params: RenParams,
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
        let mut params = RenParams::zeros(dims);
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
    pub fn h_matrix(&self) -> Matrix {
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
    pub fn implicit_model(&self) -> ImplicitModel {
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

    /// Derives the explicit model (once per parameter update).
    pub fn explicit(&self) -> RenExplicit {
        RenExplicit::from_implicit(self.dims, self.convention, &self.implicit_model())
    }

    pub fn num_params(&self) -> usize {
        self.params
            .tensors()
            .iter()
            .map(|(_, t)| t.as_slice().len())
            .sum()
    }
}

/// The implicit-form matrices (and H itself).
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

/// Every matrix of a REN in implicit form, whatever its parametrization:
///   E ξ⁺ = F ξ + B1 w + B2 u,   v = C1 ξ + D11 w + D12 u,   w = tanh(Λ⁻¹ v),
///   y = C2 ξ(⁺) + D21 w + D22 u.
/// The contractive REN ([`ContractiveRen::implicit_model`]) and the Lipschitz REN
/// (`crate::lren`) differ only in how these are built from their free parameters; the time
/// stepping, its VJP and the pull-back to these matrices ([`RenExplicit::implicit_grads`]) are
/// shared.
#[derive(Clone, Debug, PartialEq)]
pub struct ImplicitModel {
    pub e: Matrix,
    pub f: Matrix,
    pub b1: Matrix,
    pub b2: Matrix,
    pub lambda: Vec<f64>,
    pub c1: Matrix,
    pub d11: Matrix,
    pub d12: Matrix,
    pub c2: Matrix,
    pub d21: Matrix,
    pub d22: Matrix,
}

/// Gradients with respect to the matrices of an [`ImplicitModel`] (same shapes; only the
/// strictly lower part of `d11` is meaningful).
pub type ImplicitGrads = ImplicitModel;

/// The explicit REN, ready for time stepping. Vector layout of one step:
/// s = [ξ; u; w] (length n + in + l).
pub struct RenExplicit {
    dims: RenDims,
    convention: OutputConvention,
    /// [Λ⁻¹C1 | Λ⁻¹D12], l × (n+in): column-major (forward) and row-major (backward).
    pre_cm: Vec<f64>,
    pre_rm: Vec<f64>,
    /// Λ⁻¹D11 (strictly lower), l × l, row-major (backward) and column-major (forward).
    d11: Vec<f64>,
    d11_cm: Vec<f64>,
    /// [E⁻¹F | E⁻¹B2 | E⁻¹B1], n × (n+in+l).
    state_cm: Vec<f64>,
    state_rm: Vec<f64>,
    /// [C2 | D22 | D21], out × (n+in+l).
    out_cm: Vec<f64>,
    out_rm: Vec<f64>,
    /// Kept for the pull-back to the implicit matrices.
    lu: PartialPivLu<f64>,
    lambda: Vec<f64>,
}

/// What [`RenExplicit::accumulate`] reads: the forward records and the recorded cotangents.
pub struct RenTape<'a> {
    pub s: TapeView<'a>,
    pub xi_next: TapeView<'a>,
    pub gy: TapeView<'a>,
    pub g_xi: TapeView<'a>,
    pub gz: TapeView<'a>,
}

/// Gradients of the explicit matrices (row-major, same blocks as [`RenExplicit`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RenGrads {
    pub pre: Vec<f64>,
    pub d11: Vec<f64>,
    pub state: Vec<f64>,
    pub out: Vec<f64>,
}

impl RenGrads {
    pub fn zeros(d: RenDims) -> Self {
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        Self {
            pre: vec![0.0; l * (n + m)],
            d11: vec![0.0; l * l],
            state: vec![0.0; n * (n + m + l)],
            out: vec![0.0; p * (n + m + l)],
        }
    }

    pub fn fill_zero(&mut self) {
        for v in [&mut self.pre, &mut self.d11, &mut self.state, &mut self.out] {
            v.fill(0.0);
        }
    }

    /// `self += other` (used to reduce per-rollout gradients in a fixed order).
    pub fn add(&mut self, other: &RenGrads) {
        for (a, b) in [
            (&mut self.pre, &other.pre),
            (&mut self.d11, &other.d11),
            (&mut self.state, &other.state),
            (&mut self.out, &other.out),
        ] {
            axpy(a, 1.0, b);
        }
    }
}

impl RenExplicit {
    /// Derives the explicit model from implicit matrices (solves with E once).
    pub fn from_implicit(dims: RenDims, convention: OutputConvention, imp: &ImplicitModel) -> Self {
        let d = dims;
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let lu = imp.e.to_faer().partial_piv_lu();
        // [F | B2 | B1] solved with E in one go.
        let rhs = Matrix::from_fn(n, n + m + l, |i, j| {
            if j < n {
                imp.f[(i, j)]
            } else if j < n + m {
                imp.b2[(i, j - n)]
            } else {
                imp.b1[(i, j - n - m)]
            }
        });
        let state = Matrix::from_faer(lu.solve(rhs.to_faer()).as_ref());
        let pre = Matrix::from_fn(l, n + m, |i, j| {
            let v = if j < n {
                imp.c1[(i, j)]
            } else {
                imp.d12[(i, j - n)]
            };
            v / imp.lambda[i]
        });
        let d11 = Matrix::from_fn(l, l, |i, j| {
            if i > j {
                imp.d11[(i, j)] / imp.lambda[i]
            } else {
                0.0
            }
        });
        let out = Matrix::from_fn(p, n + m + l, |i, j| {
            if j < n {
                imp.c2[(i, j)]
            } else if j < n + m {
                imp.d22[(i, j - n)]
            } else {
                imp.d21[(i, j - n - m)]
            }
        });
        Self {
            dims: d,
            convention,
            pre_cm: pre.col_major(),
            pre_rm: pre.as_slice().to_vec(),
            d11: d11.as_slice().to_vec(),
            d11_cm: d11.col_major(),
            state_cm: state.col_major(),
            state_rm: state.as_slice().to_vec(),
            out_cm: out.col_major(),
            out_rm: out.as_slice().to_vec(),
            lu,
            lambda: imp.lambda.clone(),
        }
    }

    pub fn dims(&self) -> RenDims {
        self.dims
    }

    /// Length of the step vector s = [ξ; u; w].
    pub fn step_len(&self) -> usize {
        self.dims.state + self.dims.input + self.dims.nl
    }

    /// One step. `s` holds [ξ; u; ·] on entry; the w block is filled in. Writes ξ⁺ and y.
    #[inline]
    pub fn step(&self, s: &mut [f64], xi_next: &mut [f64], y: &mut [f64]) {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            ..
        } = self.dims;
        debug_assert_eq!(s.len(), n + m + l);
        let (xu, w) = s.split_at_mut(n + m);
        // z = Λ⁻¹(C1 ξ + D12 u), then the triangular part: as soon as wⱼ is known it is added
        // into every later row (column j of D11), so consecutive tanh's are separated by a
        // single multiply-add. Each zᵢ still sums its terms in the order j = 0, 1, …
        gemv_cm_set(w, &self.pre_cm, xu);
        for j in 0..l {
            let wj = crate::fastmath::tanh_split(w[j]);
            w[j] = wj;
            let col = &self.d11_cm[j * l + j + 1..(j + 1) * l];
            for (wi, dij) in w[j + 1..].iter_mut().zip(col) {
                *wi += dij * wj;
            }
        }
        gemv_cm_set(xi_next, &self.state_cm, s);
        match self.convention {
            OutputConvention::CurrentState => gemv_cm_set(y, &self.out_cm, s),
            OutputConvention::UpdatedState => {
                gemv_cm_set(y, &self.out_cm[..y.len() * n], xi_next);
                gemv_cm(y, &self.out_cm[y.len() * n..], &s[n..]);
            }
        }
    }

    /// Vector–Jacobian product of one step (cotangent propagation).
    ///
    /// Inputs: `s` as left by [`Self::step`]; the output cotangent `gy`; in
    /// `g_xi_next`, the cotangent of ξ⁺ coming from later steps. On return `g_xi_next` holds the
    /// *total* cotangent of ξ⁺ (later steps plus this step's output), `gz` that of the
    /// pre-activations z = Λ⁻¹(C1 ξ + D11 w + D12 u), and `g_s[..n]`, `g_s[n..n+in]` those of
    /// ξ and u (`g_s` is overwritten). Record `gy`, `g_xi_next` and `gz` for [`Self::accumulate`].
    pub fn step_vjp(
        &self,
        s: &[f64],
        gy: &[f64],
        g_xi_next: &mut [f64],
        gz: &mut [f64],
        g_s: &mut [f64],
    ) {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            ..
        } = self.dims;
        debug_assert_eq!(g_s.len(), n + m + l);
        // Output map: g_s' = [C2 D22 D21]ᵀ gy, where s' = s or [ξ⁺; u; w].
        gemv_rm_t_set(g_s, &self.out_rm, gy);
        if self.convention == OutputConvention::UpdatedState {
            axpy(g_xi_next, 1.0, &g_s[..n]);
            zero_small(&mut g_s[..n]);
        }
        // State update ξ⁺ = [A B2 B1] s.
        gemv_rm_t(g_s, &self.state_rm, g_xi_next);
        // Equilibrium layer, back-substitution with (I − J Λ⁻¹D11)ᵀ, J = diag(1 − w²).
        let (g_xu, g_w) = g_s.split_at_mut(n + m);
        let w = &s[n + m..];
        for i in (0..l).rev() {
            let gzi = g_w[i] * (1.0 - w[i] * w[i]);
            gz[i] = gzi;
            let row = &self.d11[i * l..i * l + i];
            for (gwj, dij) in g_w[..i].iter_mut().zip(row) {
                *gwj += dij * gzi;
            }
        }
        gemv_rm_t(g_xu, &self.pre_rm, gz);
    }

    /// Adds Σₜ of the explicit-matrix gradients over a recorded horizon: `s` (T × (n+in+l)),
    /// `xi_next` (T × n), and the cotangents `gy` (T × out), `g_xi` (T × n, totals as left by
    /// [`Self::step_vjp`]) and `gz` (T × l).
    pub fn accumulate(&self, grads: &mut RenGrads, tape: &RenTape<'_>) {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            ..
        } = self.dims;
        let k = n + m + l;
        match self.convention {
            OutputConvention::CurrentState => add_gt_a(&mut grads.out, tape.gy, tape.s),
            OutputConvention::UpdatedState => {
                add_gt_a_block(&mut grads.out, k, 0, tape.gy, tape.xi_next);
                add_gt_a_block(&mut grads.out, k, n, tape.gy, tape.s.cols(n, m + l));
            }
        }
        add_gt_a(&mut grads.state, tape.g_xi, tape.s);
        add_gt_a(&mut grads.pre, tape.gz, tape.s.cols(0, n + m));
        // D11 is strictly lower triangular: only those entries are parameters.
        let mut full = vec![0.0; l * l];
        add_gt_a(&mut full, tape.gz, tape.s.cols(n + m, l));
        for i in 0..l {
            for j in 0..i {
                grads.d11[i * l + j] += full[i * l + j];
            }
        }
    }

    /// Pulls the explicit-matrix gradients back to the implicit matrices.
    ///
    /// With G = E⁻ᵀ [dA | dB2 | dB1]: dF = G_A, dB2 = G_B2, dB1 = G_B1 and
    /// dE = −G [A B2 B1]ᵀ (from d(E⁻¹) = −E⁻ᵀ (·) E⁻ᵀ). The Λ scaling gives
    /// dΛᵢ = −Σⱼ (dM̃ᵢⱼ M̃ᵢⱼ)/Λᵢ over M̃ ∈ {Λ⁻¹C1, Λ⁻¹D11, Λ⁻¹D12}.
    pub fn implicit_grads(&self, g: &RenGrads) -> ImplicitGrads {
        let d = self.dims;
        let (n, l, m, p) = (d.state, d.nl, d.input, d.output);
        let k = n + m + l;
        let dstate = Matrix::from_row_major(n, k, g.state.clone());
        let gmat = Matrix::from_faer(self.lu.solve_transpose(dstate.to_faer()).as_ref());
        let state = Matrix::from_row_major(n, k, self.state_rm.clone());
        let mut de = gmat.matmul(&state.transpose());
        de.scale(-1.0);

        let mut dlambda = vec![0.0; l];
        let mut dc1 = Matrix::zeros(l, n);
        let mut dd12 = Matrix::zeros(l, m);
        let mut dd11 = Matrix::zeros(l, l);
        for i in 0..l {
            let inv = 1.0 / self.lambda[i];
            let mut acc = 0.0;
            for j in 0..n + m {
                let gij = g.pre[i * (n + m) + j];
                acc += gij * self.pre_rm[i * (n + m) + j];
                if j < n {
                    dc1[(i, j)] = gij * inv;
                } else {
                    dd12[(i, j - n)] = gij * inv;
                }
            }
            for j in 0..i {
                let gij = g.d11[i * l + j];
                acc += gij * self.d11[i * l + j];
                dd11[(i, j)] = gij * inv;
            }
            dlambda[i] = -acc * inv;
        }
        let dout = Matrix::from_row_major(p, k, g.out.clone());
        ImplicitGrads {
            e: de,
            f: gmat.block(0, 0, n, n),
            b1: gmat.block(0, n + m, n, l),
            b2: gmat.block(0, n, n, m),
            lambda: dlambda,
            c1: dc1,
            d11: dd11,
            d12: dd12,
            c2: dout.block(0, 0, p, n),
            d21: dout.block(0, n + m, p, l),
            d22: dout.block(0, n, p, m),
        }
    }
}

impl ContractiveRen {
    /// Pulls implicit-matrix gradients back to the free parameters: the blocks of dH are
    /// assembled (E = ½(H11 + ρH33 + Y − Yᵀ), F = H31, B1 = H32, Λ = ½diag H22,
    /// D11 = −strict_lower(H22), C1 = −H21) and dX = X (dH + dHᵀ), dY = ½(dE − dEᵀ).
    pub fn param_grads(&self, ig: &ImplicitGrads) -> RenParams {
        let (n, l) = (self.dims.state, self.dims.nl);
        let mut dh = Matrix::zeros(2 * n + l, 2 * n + l);
        let mut half_de = ig.e.clone();
        half_de.scale(0.5);
        dh.add_block(0, 0, &half_de);
        half_de.scale(self.contraction_rate_lb);
        dh.add_block(n + l, n + l, &half_de);
        dh.add_block(n + l, 0, &ig.f);
        dh.add_block(n + l, n, &ig.b1);
        for i in 0..l {
            for j in 0..n {
                dh[(n + i, j)] -= ig.c1[(i, j)];
            }
            for j in 0..i {
                dh[(n + i, n + j)] -= ig.d11[(i, j)];
            }
            dh[(n + i, n + i)] += 0.5 * ig.lambda[i];
        }
        let sym = Matrix::from_fn(dh.rows(), dh.cols(), |i, j| dh[(i, j)] + dh[(j, i)]);
        let dx = self.params.X.matmul(&sym);
        let de = &ig.e;
        let dy = Matrix::from_fn(n, n, |i, j| 0.5 * (de[(i, j)] - de[(j, i)]));
        RenParams {
            X: dx,
            Y: dy,
            B2: ig.b2.clone(),
            C2: ig.c2.clone(),
            D21: ig.d21.clone(),
            D22: ig.d22.clone(),
            D12: ig.d12.clone(),
        }
    }
}

/// Runs a REN over an input sequence from ξ = 0 (no tape): returns the outputs, row per step.
pub fn simulate(ren: &RenExplicit, inputs: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let d = ren.dims();
    let mut s = vec![0.0; ren.step_len()];
    let mut xi_next = vec![0.0; d.state];
    let mut out = Vec::with_capacity(inputs.len());
    for u in inputs {
        s[d.state..d.state + d.input].copy_from_slice(u);
        let mut y = vec![0.0; d.output];
        ren.step(&mut s, &mut xi_next, &mut y);
        s[..d.state].copy_from_slice(&xi_next);
        out.push(y);
    }
    out
}

/// Gradient of Σₜ ⟨cotangentₜ, yₜ⟩ over a sequence from ξ = 0, for a contractive REN:
/// (parameter grads, input grads).
pub fn sequence_vjp(
    ren: &ContractiveRen,
    inputs: &[Vec<f64>],
    cotangents: &[Vec<f64>],
) -> (RenParams, Vec<Vec<f64>>) {
    let ex = ren.explicit();
    let (g, g_in) = sequence_grads(&ex, inputs, cotangents);
    (ren.param_grads(&ex.implicit_grads(&g)), g_in)
}

/// As [`sequence_vjp`] for any explicit REN: (explicit-matrix grads, input grads).
pub fn sequence_grads(
    ren: &RenExplicit,
    inputs: &[Vec<f64>],
    cotangents: &[Vec<f64>],
) -> (RenGrads, Vec<Vec<f64>>) {
    let d = ren.dims();
    let (n, m, l, p) = (d.state, d.input, d.nl, d.output);
    let k = ren.step_len();
    let t_len = inputs.len();
    let mut tape_s = vec![0.0; t_len * k];
    let mut tape_next = vec![0.0; t_len * n];
    let mut s = vec![0.0; k];
    let mut y = vec![0.0; p];
    for (t, u) in inputs.iter().enumerate() {
        s[n..n + m].copy_from_slice(u);
        let (xs, xn) = (
            &mut tape_s[t * k..(t + 1) * k],
            &mut tape_next[t * n..(t + 1) * n],
        );
        xs.copy_from_slice(&s);
        ren.step(xs, xn, &mut y);
        s.copy_from_slice(xs);
        s[..n].copy_from_slice(xn);
    }
    let gy: Vec<f64> = cotangents.iter().flatten().copied().collect();
    let mut g_xi_tape = vec![0.0; t_len * n];
    let mut gz_tape = vec![0.0; t_len * l];
    let mut g_next = vec![0.0; n];
    let mut g_s = vec![0.0; k];
    let mut g_in = vec![vec![0.0; m]; t_len];
    for t in (0..t_len).rev() {
        ren.step_vjp(
            &tape_s[t * k..(t + 1) * k],
            &gy[t * p..(t + 1) * p],
            &mut g_next,
            &mut gz_tape[t * l..(t + 1) * l],
            &mut g_s,
        );
        g_xi_tape[t * n..(t + 1) * n].copy_from_slice(&g_next);
        g_in[t].copy_from_slice(&g_s[n..n + m]);
        g_next.copy_from_slice(&g_s[..n]);
    }
    let mut grads = RenGrads::zeros(d);
    ren.accumulate(
        &mut grads,
        &RenTape {
            s: TapeView::full(&tape_s, t_len, k),
            xi_next: TapeView::full(&tape_next, t_len, n),
            gy: TapeView::full(&gy, t_len, p),
            g_xi: TapeView::full(&g_xi_tape, t_len, n),
            gz: TapeView::full(&gz_tape, t_len, l),
        },
    );
    (grads, g_in)
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let y = simulate(&ren.explicit(), u);
        y.iter().zip(c).map(|(a, b)| crate::linalg::dot(a, b)).sum()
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
            let ex = ren.explicit();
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
            let dist0 = crate::linalg::norm2(&s2[..d.state]);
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
}
