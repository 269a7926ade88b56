//! The compiled (explicit) REN: what both parametrizations produce once per parameter
//! update, and the only form that runs in the time loop.
//!
//! From the implicit matrices ([`ImplicitModel`]) E is solved once (LU) and the model keeps
//! E⁻¹F, E⁻¹B1, E⁻¹B2 and Λ⁻¹C1, Λ⁻¹D11, Λ⁻¹D12, each as a column-major copy (forward) and a
//! row-major copy (backward), so a step is three matrix–vector products and a row-by-row
//! tanh — for one rollout, or for a lockstep block of them ([`CompiledRen::step_lanes`]). The backward pass:
//! - [`CompiledRen::step_vjp`]: the vector–Jacobian product of one step (propagates
//!   cotangents and records, per step, those of the pre-activations and of ξ⁺);
//! - [`CompiledRen::accumulate`]: *adds* the gradients of the explicit matrices, Σₜ gₜ aₜᵀ
//!   over a whole horizon, into [`RenGrads`] as a few small matrix products;
//! - [`CompiledRen::implicit_grads`]: pulls those back to the implicit matrices once per
//!   batch; each parametrization then maps them to its free parameters.

use super::{ImplicitGrads, ImplicitModel, OutputConvention, RenDims};
use crate::core::lanes::{self, Init, LaneView, gemv, lanes, lanes_mut, per_element};
use crate::core::linalg::{Matrix, TapeView, add_gt_a, add_gt_a_block, axpy_wide};
use faer::linalg::solvers::{PartialPivLu, Solve};

/// The explicit REN, ready for time stepping. Vector layout of one step:
/// s = [ξ; u; w] (length n + in + l).
pub struct CompiledRen {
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

/// What [`CompiledRen::accumulate`] reads: the forward records and the recorded cotangents.
pub struct RenTape<'a> {
    pub s: TapeView<'a>,
    pub xi_next: TapeView<'a>,
    pub gy: TapeView<'a>,
    pub g_xi: TapeView<'a>,
    pub gz: TapeView<'a>,
}

/// [`RenTape`] for a lockstep block.
pub struct RenLaneTape<'a, const L: usize> {
    pub s: LaneView<'a, L>,
    pub xi_next: LaneView<'a, L>,
    pub gy: LaneView<'a, L>,
    pub g_xi: LaneView<'a, L>,
    pub gz: LaneView<'a, L>,
}

/// Gradients of the explicit matrices (row-major, same blocks as [`CompiledRen`]).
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
            axpy_wide(a, 1.0, b);
        }
    }
}

impl CompiledRen {
    /// Derives the explicit model from implicit matrices (solves with E once).
    pub(crate) fn from_implicit(
        dims: RenDims,
        convention: OutputConvention,
        imp: &ImplicitModel,
    ) -> Self {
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
    pub(crate) fn step_len(&self) -> usize {
        self.dims.state + self.dims.input + self.dims.nl
    }

    /// One step. `s` holds [ξ; u; ·] on entry; the w block is filled in. Writes ξ⁺ and y.
    #[inline]
    pub fn step(&self, s: &mut [f64], xi_next: &mut [f64], y: &mut [f64]) {
        self.step_lanes::<1>(lanes_mut(s), lanes_mut(xi_next), lanes_mut(y));
    }

    /// [`Self::step`] for L rollouts in lockstep ([`crate::core::lanes`]): lane q of every
    /// buffer is rollout q, and computes exactly what a one-lane step of it computes.
    ///
    /// The step is [`Self::chain_start`], then [`Self::chain_link`] for j = 0 .. l (the
    /// equilibrium's chain of dependent tanh's), then [`Self::chain_end`]: a caller with other
    /// independent work (the controller's MLP) may put it between the links, where the
    /// processor runs it during the chain's latency.
    #[inline(always)]
    pub fn step_lanes<const L: usize>(
        &self,
        s: &mut [[f64; L]],
        xi_next: &mut [[f64; L]],
        y: &mut [[f64; L]],
    ) {
        let mut z = self.chain_start(s);
        for j in 0..self.dims.nl {
            z = self.chain_link(s, j, z);
        }
        self.chain_end(s, xi_next, y);
    }

    /// The pre-activations z = Λ⁻¹(C1 ξ + D12 u) into the w block of s = [ξ; u; w]; returns
    /// the first, for [`Self::chain_link`] 0 (zeros without a nonlinearity).
    #[inline(always)]
    pub(crate) fn chain_start<const L: usize>(&self, s: &mut [[f64; L]]) -> [f64; L] {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            ..
        } = self.dims;
        debug_assert_eq!(s.len(), n + m + l);
        let (xu, w) = s.split_at_mut(n + m);
        gemv(w, Init::Zero, &self.pre_cm, xu);
        w.first().copied().unwrap_or([0.0; L])
    }

    /// Link j of the triangular part: wⱼ = tanh(zⱼ + Σᵢ<ⱼ dⱼᵢ wᵢ), then, as soon as wⱼ is
    /// known, it is added into every later row (column j of D11), so consecutive tanh's are
    /// separated by a single multiply-add. Each zᵢ still sums its terms in the order
    /// j = 0, 1, … The branch-free tanh evaluates all lanes in one vector kernel.
    ///
    /// `zj` is wⱼ's completed sum zⱼ + Σᵢ<ⱼ dⱼᵢ wᵢ (also in s), as the link before returned it
    /// ([`Self::chain_start`] for j = 0); the link returns link j + 1's (wⱼ itself after the
    /// last link). Handed on in registers, the chain does not wait at each link for a value
    /// stored to s and loaded back.
    #[inline(always)]
    pub(crate) fn chain_link<const L: usize>(
        &self,
        s: &mut [[f64; L]],
        j: usize,
        zj: [f64; L],
    ) -> [f64; L] {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            ..
        } = self.dims;
        let w = &mut s[n + m..];
        debug_assert_eq!(zj.map(f64::to_bits), w[j].map(f64::to_bits));
        let mut wj = zj;
        for v in wj.iter_mut() {
            *v = crate::core::fastmath::tanh(*v);
        }
        w[j] = wj;
        let col = &self.d11_cm[j * l + j + 1..(j + 1) * l];
        let Some((next, later)) = w[j + 1..].split_first_mut() else {
            return wj;
        };
        // Row j + 1 first: the next link waits on it alone.
        let nv = *next;
        let z_next = std::array::from_fn(|q| col[0].mul_add(wj[q], nv[q]));
        *next = z_next;
        for (wi, &dij) in later.iter_mut().zip(&col[1..]) {
            per_element::<L>();
            let wv = *wi;
            *wi = std::array::from_fn(|q| dij.mul_add(wj[q], wv[q]));
        }
        z_next
    }

    /// ξ⁺ and y from the completed s.
    #[inline(always)]
    pub(crate) fn chain_end<const L: usize>(
        &self,
        s: &[[f64; L]],
        xi_next: &mut [[f64; L]],
        y: &mut [[f64; L]],
    ) {
        let n = self.dims.state;
        gemv(xi_next, Init::Zero, &self.state_cm, s);
        match self.convention {
            OutputConvention::CurrentState => gemv(y, Init::Zero, &self.out_cm, s),
            OutputConvention::UpdatedState => {
                gemv(y, Init::Zero, &self.out_cm[..y.len() * n], xi_next);
                gemv(y, Init::Add, &self.out_cm[y.len() * n..], &s[n..]);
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
        self.step_vjp_lanes::<1>(
            lanes(s),
            lanes(gy),
            lanes_mut(g_xi_next),
            lanes_mut(gz),
            lanes_mut(g_s),
        );
    }

    /// [`Self::step_vjp`] for L rollouts in lockstep.
    #[inline(always)]
    pub(crate) fn step_vjp_lanes<const L: usize>(
        &self,
        s: &[[f64; L]],
        gy: &[[f64; L]],
        g_xi_next: &mut [[f64; L]],
        gz: &mut [[f64; L]],
        g_s: &mut [[f64; L]],
    ) {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            ..
        } = self.dims;
        debug_assert_eq!(g_s.len(), n + m + l);
        // Output map: g_s' = [C2 D22 D21]ᵀ gy, where s' = s or [ξ⁺; u; w].
        gemv(g_s, Init::Zero, &self.out_rm, gy);
        if self.convention == OutputConvention::UpdatedState {
            for (g, gs) in g_xi_next.iter_mut().zip(&mut g_s[..n]) {
                per_element::<L>();
                let (gv, gsv) = (*g, *gs);
                *g = std::array::from_fn(|q| gv[q] + gsv[q]);
                *gs = [0.0; L];
            }
        }
        // State update ξ⁺ = [A B2 B1] s.
        gemv(g_s, Init::Add, &self.state_rm, g_xi_next);
        // Equilibrium layer, back-substitution with (I − J Λ⁻¹D11)ᵀ, J = diag(1 − w²).
        let (g_xu, g_w) = g_s.split_at_mut(n + m);
        let w = &s[n + m..];
        // The cotangent of wᵢ, complete once row i + 1 is done: handed from one row to the
        // next in registers, as in the forward chain (Self::chain_link), so the chain does
        // not wait on a store to g_w and its reload. Row i adds into wᵢ₋₁ first for that.
        let mut gwi = g_w.last().copied().unwrap_or([0.0; L]);
        for i in (0..l).rev() {
            debug_assert_eq!(gwi.map(f64::to_bits), g_w[i].map(f64::to_bits));
            let mut gzi = [0.0; L];
            for q in 0..L {
                gzi[q] = gwi[q] * (1.0 - w[i][q] * w[i][q]);
            }
            gz[i] = gzi;
            let row = &self.d11[i * l..i * l + i];
            let Some((prev, earlier)) = g_w[..i].split_last_mut() else {
                break;
            };
            let pv = *prev;
            gwi = std::array::from_fn(|q| row[i - 1].mul_add(gzi[q], pv[q]));
            *prev = gwi;
            for (gwj, &dij) in earlier.iter_mut().zip(row) {
                per_element::<L>();
                let gv = *gwj;
                *gwj = std::array::from_fn(|q| dij.mul_add(gzi[q], gv[q]));
            }
        }
        gemv(g_xu, Init::Add, &self.pre_rm, gz);
    }

    /// Adds Σₜ of the explicit-matrix gradients over a recorded horizon: `s` (T × (n+in+l)),
    /// `xi_next` (T × n), and the cotangents `gy` (T × out), `g_xi` (T × n, totals as left by
    /// [`Self::step_vjp`]) and `gz` (T × l).
    pub(crate) fn accumulate(&self, grads: &mut RenGrads, tape: &RenTape<'_>) {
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

    /// [`Self::accumulate`] over the L rollouts of a lockstep block (lane tapes; the same
    /// layout per step as the one-rollout tape, each element L wide).
    pub(crate) fn accumulate_lanes<const L: usize>(
        &self,
        grads: &mut RenGrads,
        tape: &RenLaneTape<'_, L>,
    ) {
        let RenDims {
            state: n,
            input: m,
            nl: l,
            output: p,
        } = self.dims;
        let k = n + m + l;
        match self.convention {
            OutputConvention::CurrentState => {
                lanes::add_gt_a(&mut grads.out, k, 0, tape.gy, tape.s);
            }
            OutputConvention::UpdatedState => {
                lanes::add_gt_a(&mut grads.out, k, 0, tape.gy, tape.xi_next);
                lanes::add_gt_a(&mut grads.out, k, n, tape.gy, tape.s.cols(n, m + l));
            }
        }
        debug_assert_eq!(grads.out.len(), p * k);
        lanes::add_gt_a(&mut grads.state, k, 0, tape.g_xi, tape.s);
        lanes::add_gt_a(&mut grads.pre, n + m, 0, tape.gz, tape.s.cols(0, n + m));
        // D11 is strictly lower triangular: only those entries are parameters.
        let mut full = vec![0.0; l * l];
        lanes::add_gt_a(&mut full, l, 0, tape.gz, tape.s.cols(n + m, l));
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
    pub(crate) fn implicit_grads(&self, g: &RenGrads) -> ImplicitGrads {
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

/// Runs a REN over an input sequence from ξ = 0 (no tape): returns the outputs, row per step.
pub fn simulate(ren: &CompiledRen, inputs: &[Vec<f64>]) -> Vec<Vec<f64>> {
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

/// Gradient of Σₜ ⟨cotangentₜ, yₜ⟩ over a sequence from ξ = 0: (explicit-matrix grads, input
/// grads). For tests and the golden files; training records its own tape.
pub(crate) fn sequence_grads(
    ren: &CompiledRen,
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
