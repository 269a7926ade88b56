//! Multilayer perceptron M2 of rPB: hidden layers with a squashing activation (sigmoid, the
//! paper's, or tanh) and a linear output layer, in PyTorch's layout (weight out × in,
//! y = W x + b).
//!
//! Because the hidden activations are bounded, the output is bounded for *any* parameters:
//! |yᵢ| ≤ Σⱼ |W_L,ij| · max|σ| + |b_L,i|, which is what rPB needs from M2 (Remark 1 of the
//! paper). The forward step records every layer's activation in caller-provided buffers; the
//! backward step is the vector–Jacobian product that adds into [`Mlp`]-shaped gradients.
//!
//! Optionally ([`Mlp::lipschitz`]) the MLP is Lipschitz with a given constant L *by
//! construction*: each layer's [W | b] is scaled onto the Frobenius ball of radius
//! c = (L / σ'^(n−1))^(1/n) (n layers, σ' = sup of the activation's slope) whenever it leaves
//! it, W_eff = W · min(1, c / ‖[W | b]‖_F). Since ‖W‖₂ ≤ ‖[W | b]‖_F ≤ c, the product of the
//! layer norms times the slopes is at most L, for any raw parameters; the output bound
//! shrinks with it. The forward pass uses W_eff (computed once per parameter update), and
//! [`Mlp::pull_back`] maps gradients with respect to W_eff to the raw parameters.

use crate::core::lanes::{self, Init, LaneView, gemv, lanes, lanes_mut};
use crate::core::linalg::{Matrix, TapeView, add_col_sums, add_gt_a, axpy_wide, dot};
use crate::core::rng::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    #[default]
    Sigmoid,
    Tanh,
}

impl Activation {
    /// Applies the activation in place, vectorised (see [`crate::core::fastmath`]).
    #[inline]
    fn apply_slice(self, v: &mut [f64]) {
        match self {
            Activation::Sigmoid => crate::core::fastmath::sigmoid_slice(v),
            Activation::Tanh => crate::core::fastmath::tanh_slice(v),
        }
    }

    /// Derivative expressed through the activation's output a (what the forward pass kept).
    #[inline]
    fn slope_from_output(self, a: f64) -> f64 {
        match self {
            Activation::Sigmoid => a * (1.0 - a),
            Activation::Tanh => 1.0 - a * a,
        }
    }

    /// `g ← g · σ'` elementwise, σ' from the outputs `a` ([`Self::slope_from_output`]), for
    /// lane vectors: the activation chosen once, outside the loop, and each element one
    /// straight-line lane operation (with the choice inside, LLVM vectorised the loop across
    /// elements with gathers and scatters).
    #[inline(always)]
    fn scale_by_slope<const L: usize>(self, g: &mut [[f64; L]], a: &[[f64; L]]) {
        match self {
            Activation::Sigmoid => {
                lanes::map2_assign(g, a, |g, a| g * Activation::Sigmoid.slope_from_output(a))
            }
            Activation::Tanh => {
                lanes::map2_assign(g, a, |g, a| g * Activation::Tanh.slope_from_output(a))
            }
        }
    }

    /// sup |σ| and sup |σ'|, for bounds.
    pub fn sup_abs(self) -> f64 {
        1.0
    }

    pub(crate) fn sup_slope(self) -> f64 {
        match self {
            Activation::Sigmoid => 0.25,
            Activation::Tanh => 1.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layer {
    pub weight: Matrix,
    pub bias: Vec<f64>,
}

impl Layer {
    /// ‖θ‖ of the layer's parameters θ = [W | b]: (‖W‖_F² + ‖b‖²)^½. Not
    /// [`crate::core::linalg::frobenius`] of a matrix: it takes the bias too, summed apart,
    /// which is what a trained Lipschitz MLP's scaling was computed with.
    pub(crate) fn parameter_norm(&self) -> f64 {
        (dot(self.weight.as_slice(), self.weight.as_slice()) + dot(&self.bias, &self.bias)).sqrt()
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    pub activation: Activation,
    pub layers: Vec<Layer>,
    /// If set, the Lipschitz constant L (Euclidean norms) that the MLP has by construction
    /// (see the module documentation). `None`: unconstrained, as in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lipschitz: Option<f64>,
}

impl Mlp {
    /// Widths `[in, h1, …, out]`. Weights and biases drawn from N(0, std²).
    pub fn random(widths: &[usize], activation: Activation, std: f64, rng: &mut Rng) -> Self {
        let layers = widths
            .windows(2)
            .map(|w| {
                let weight = Matrix::from_fn(w[1], w[0], |_, _| std * rng.normal());
                let bias = (0..w[1]).map(|_| std * rng.normal()).collect();
                Layer { weight, bias }
            })
            .collect();
        Self {
            activation,
            layers,
            lipschitz: None,
        }
    }

    /// Widths `[in, h1, …, out]`, drawn as PyTorch's `nn.Linear` does by default: a layer's
    /// weight and bias uniform in [−k, k], k = 1/√fan_in (fan_in its input width), the
    /// weight row by row, then the bias, layer after layer (the order of [`Self::random`]).
    pub(crate) fn random_pytorch(widths: &[usize], activation: Activation, rng: &mut Rng) -> Self {
        let layers = widths
            .windows(2)
            .map(|w| {
                let k = 1.0 / (w[0] as f64).sqrt();
                let weight = Matrix::from_fn(w[1], w[0], |_, _| rng.uniform_in(-k, k));
                let bias = (0..w[1]).map(|_| rng.uniform_in(-k, k)).collect();
                Layer { weight, bias }
            })
            .collect();
        Self {
            activation,
            layers,
            lipschitz: None,
        }
    }

    pub(crate) fn zeros_like(&self) -> Self {
        Self {
            activation: self.activation,
            lipschitz: None,
            layers: self
                .layers
                .iter()
                .map(|l| Layer {
                    weight: Matrix::zeros(l.weight.rows(), l.weight.cols()),
                    bias: vec![0.0; l.bias.len()],
                })
                .collect(),
        }
    }

    /// `[in, h1, …, out]`.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = vec![self.layers[0].weight.cols()];
        w.extend(self.layers.iter().map(|l| l.weight.rows()));
        w
    }

    pub fn input_dim(&self) -> usize {
        self.layers[0].weight.cols()
    }

    pub(crate) fn output_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.weight.rows())
    }

    /// Total length of all activations, input included (the tape size of one step).
    pub fn activations_len(&self) -> usize {
        self.widths().iter().sum()
    }

    pub fn num_params(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.weight.as_slice().len() + l.bias.len())
            .sum()
    }

    /// Checks that consecutive layers fit and biases match.
    pub fn check_shapes(&self) -> Result<(), String> {
        if self.layers.is_empty() {
            return Err("the MLP has no layers".into());
        }
        for (i, l) in self.layers.iter().enumerate() {
            if l.bias.len() != l.weight.rows() {
                return Err(format!(
                    "MLP layer {i}: bias has {} entries, weight has {} rows",
                    l.bias.len(),
                    l.weight.rows()
                ));
            }
            if i > 0 && l.weight.cols() != self.layers[i - 1].weight.rows() {
                return Err(format!(
                    "MLP layer {i}: weight has {} columns, previous layer has {} outputs",
                    l.weight.cols(),
                    self.layers[i - 1].weight.rows()
                ));
            }
        }
        Ok(())
    }

    /// The Frobenius radius c of each layer's [W | b] that gives the Lipschitz constant
    /// [`Mlp::lipschitz`]: c = (L / σ'^(n−1))^(1/n).
    pub(crate) fn layer_radius(&self) -> Option<f64> {
        let l = self.lipschitz?;
        let n = self.layers.len() as f64;
        let slope = self.activation.sup_slope();
        Some((l / slope.powf(n - 1.0)).powf(1.0 / n))
    }

    /// The scale min(1, c / ‖[W | b]‖_F) of every layer (all 1 when unconstrained).
    fn layer_scales(&self) -> Vec<f64> {
        let radius = self.layer_radius();
        self.layers
            .iter()
            .map(|l| match radius {
                None => 1.0,
                Some(c) => {
                    let norm = l.parameter_norm();
                    if norm > c { c / norm } else { 1.0 }
                }
            })
            .collect()
    }

    /// The MLP that is actually evaluated: the raw one if unconstrained, else every layer
    /// scaled onto its Frobenius ball (a plain, unconstrained [`Mlp`]).
    pub fn effective(&self) -> Mlp {
        let mut e = self.clone();
        e.lipschitz = None;
        for (l, s) in e.layers.iter_mut().zip(self.layer_scales()) {
            if s != 1.0 {
                l.weight.as_mut_slice().iter_mut().for_each(|w| *w *= s);
                l.bias.iter_mut().for_each(|b| *b *= s);
            }
        }
        e
    }

    /// Gradients with respect to the raw parameters from gradients `g` with respect to the
    /// effective ones ([`Mlp::effective`]). For a scaled layer θ_eff = c θ / ‖θ‖:
    /// ∂/∂θ = (c / ‖θ‖) (g − ⟨g, θ⟩ θ / ‖θ‖²).
    pub(crate) fn pull_back(&self, g: &Mlp) -> Mlp {
        let mut out = g.clone();
        let Some(c) = self.layer_radius() else {
            return out;
        };
        for (l, gl) in self.layers.iter().zip(out.layers.iter_mut()) {
            let norm = l.parameter_norm();
            if norm <= c {
                continue;
            }
            let inner = dot(l.weight.as_slice(), gl.weight.as_slice()) + dot(&l.bias, &gl.bias);
            let (s, k) = (c / norm, inner / (norm * norm));
            for (gw, w) in gl.weight.as_mut_slice().iter_mut().zip(l.weight.as_slice()) {
                *gw = s * (*gw - k * w);
            }
            for (gb, b) in gl.bias.iter_mut().zip(&l.bias) {
                *gb = s * (*gb - k * b);
            }
        }
        out
    }

    /// A copy laid out for the hot path (of the effective parameters).
    pub fn compile(&self) -> CompiledMlp {
        let e = if self.lipschitz.is_some() {
            std::borrow::Cow::Owned(self.effective())
        } else {
            std::borrow::Cow::Borrowed(self)
        };
        CompiledMlp {
            activation: e.activation,
            widths: e.widths(),
            weight_cm: e.layers.iter().map(|l| l.weight.col_major()).collect(),
            weight_rm: e
                .layers
                .iter()
                .map(|l| l.weight.as_slice().to_vec())
                .collect(),
            bias: e.layers.iter().map(|l| l.bias.clone()).collect(),
        }
    }

    /// `self += other` (same shapes).
    pub fn add(&mut self, other: &Mlp) {
        for (a, b) in self.layers.iter_mut().zip(&other.layers) {
            axpy_wide(a.weight.as_mut_slice(), 1.0, b.weight.as_slice());
            axpy_wide(&mut a.bias, 1.0, &b.bias);
        }
    }

    /// Parameter slices in a fixed order: weight0, bias0, weight1, …
    pub fn tensors(&self) -> Vec<&[f64]> {
        self.layers
            .iter()
            .flat_map(|l| [l.weight.as_slice(), l.bias.as_slice()])
            .collect()
    }

    pub fn tensors_mut(&mut self) -> Vec<&mut [f64]> {
        self.layers
            .iter_mut()
            .flat_map(|l| [l.weight.as_mut_slice(), l.bias.as_mut_slice()])
            .collect()
    }

    /// A bound on |yᵢ| valid for every input: Σⱼ|W_L,ij|·sup|σ| + |b_L,i|, maximised over i,
    /// of the effective parameters. (With a single, linear layer there is no bound.)
    pub fn output_bound(&self) -> Option<f64> {
        if self.layers.len() < 2 {
            return None;
        }
        if self.lipschitz.is_some() {
            return self.effective().output_bound();
        }
        let last = self.layers.last()?;
        let sup = self.activation.sup_abs();
        (0..last.weight.rows())
            .map(|i| {
                last.weight.row(i).iter().map(|w| w.abs()).sum::<f64>() * sup + last.bias[i].abs()
            })
            .reduce(f64::max)
    }
}

/// The MLP in hot-path layout: weights column-major (forward) and row-major (backward).
pub struct CompiledMlp {
    activation: Activation,
    widths: Vec<usize>,
    weight_cm: Vec<Vec<f64>>,
    weight_rm: Vec<Vec<f64>>,
    bias: Vec<Vec<f64>>,
}

impl CompiledMlp {
    pub fn widths(&self) -> &[usize] {
        &self.widths
    }

    pub fn input_dim(&self) -> usize {
        self.widths[0]
    }

    pub(crate) fn output_dim(&self) -> usize {
        *self.widths.last().unwrap_or(&0)
    }

    pub(crate) fn activations_len(&self) -> usize {
        self.widths.iter().sum()
    }

    /// Forward pass. `acts` has length [`Self::activations_len`]; its first `in` entries hold
    /// the input on entry. On return it holds every layer's output, the last block being y.
    #[inline]
    pub fn forward(&self, acts: &mut [f64]) {
        self.forward_lanes::<1>(lanes_mut(acts));
    }

    /// [`Self::forward`] for L rollouts in lockstep ([`crate::core::lanes`]).
    #[inline(always)]
    pub fn forward_lanes<const L: usize>(&self, acts: &mut [[f64; L]]) {
        for piece in 0..self.forward_pieces() {
            self.forward_piece(acts, piece);
        }
    }

    /// The forward pass in order is pieces 0, 1, …: each layer's product, then (but for the
    /// output layer) its activation.
    pub(crate) fn forward_pieces(&self) -> usize {
        2 * self.weight_cm.len() - 1
    }

    /// Piece `piece` of the forward pass ([`Self::forward_pieces`]), on the activations of
    /// the pieces before it.
    #[inline(always)]
    pub(crate) fn forward_piece<const L: usize>(&self, acts: &mut [[f64; L]], piece: usize) {
        let k = piece / 2;
        let off: usize = self.widths[..k].iter().sum();
        let (w_in, w_out) = (self.widths[k], self.widths[k + 1]);
        let (prev, rest) = acts[off..].split_at_mut(w_in);
        let out = &mut rest[..w_out];
        if piece.is_multiple_of(2) {
            gemv(out, Init::Bias(&self.bias[k]), &self.weight_cm[k], prev);
        } else {
            self.activation.apply_slice(out.as_flattened_mut());
        }
    }

    /// Total length of the pre-activation cotangents of one step (Σ of the layer widths).
    pub(crate) fn cotangents_len(&self) -> usize {
        self.widths[1..].iter().sum()
    }

    /// Vector–Jacobian product. `acts` as left by [`Self::forward`], `gy` the output cotangent;
    /// `g_in` receives the input cotangent and `gz` (length [`Self::cotangents_len`]) the
    /// cotangents of every layer's pre-activation, layer by layer — record them for
    /// [`Self::accumulate`].
    pub fn backward(&self, acts: &[f64], gy: &[f64], g_in: &mut [f64], gz: &mut [f64]) {
        self.backward_lanes::<1>(lanes(acts), lanes(gy), Some(lanes_mut(g_in)), lanes_mut(gz));
    }

    /// [`Self::backward`] for L rollouts in lockstep; without `g_in` the input cotangent (the
    /// first layer's transposed product) is not computed.
    #[inline(always)]
    pub(crate) fn backward_lanes<const L: usize>(
        &self,
        acts: &[[f64; L]],
        gy: &[[f64; L]],
        g_in: Option<&mut [[f64; L]]>,
        gz: &mut [[f64; L]],
    ) {
        let n_layers = self.weight_cm.len();
        let mut gz_off = gz.len() - gy.len();
        gz[gz_off..].copy_from_slice(gy);
        let mut act_off = acts.len() - self.output_dim();
        for k in (0..n_layers).rev() {
            let (w_in, w_out) = (self.widths[k], self.widths[k + 1]);
            act_off -= w_in;
            let (before, cur) = gz.split_at_mut(gz_off);
            let g_out = &cur[..w_out];
            if k == 0 {
                if let Some(g_in) = g_in {
                    gemv(g_in, Init::Zero, &self.weight_rm[0], g_out);
                }
                break;
            }
            // The previous layer's pre-activation cotangent: Wᵀ g, through the activation.
            let gprev = &mut before[gz_off - w_in..];
            gemv(gprev, Init::Zero, &self.weight_rm[k], g_out);
            self.activation
                .scale_by_slope(gprev, &acts[act_off..act_off + w_in]);
            gz_off -= w_in;
        }
    }

    /// Adds Σₜ gₜ aₜᵀ (weights) and Σₜ gₜ (biases) over a recorded horizon: `acts`
    /// (T × [`Self::activations_len`]) and `gz` (T × [`Self::cotangents_len`]).
    pub(crate) fn accumulate(&self, grads: &mut Mlp, acts: TapeView<'_>, gz: TapeView<'_>) {
        let (mut a_off, mut g_off) = (0, 0);
        for (k, layer) in grads.layers.iter_mut().enumerate() {
            let (w_in, w_out) = (self.widths[k], self.widths[k + 1]);
            let g = gz.cols(g_off, w_out);
            add_gt_a(layer.weight.as_mut_slice(), g, acts.cols(a_off, w_in));
            add_col_sums(&mut layer.bias, g);
            a_off += w_in;
            g_off += w_out;
        }
    }
}

impl CompiledMlp {
    /// [`Self::accumulate`] over the L rollouts of a lockstep block (lane tapes).
    pub(crate) fn accumulate_lanes<const L: usize>(
        &self,
        grads: &mut Mlp,
        acts: LaneView<'_, L>,
        gz: LaneView<'_, L>,
    ) {
        let (mut a_off, mut g_off) = (0, 0);
        for (k, layer) in grads.layers.iter_mut().enumerate() {
            let (w_in, w_out) = (self.widths[k], self.widths[k + 1]);
            let g = gz.cols(g_off, w_out);
            lanes::add_gt_a(
                layer.weight.as_mut_slice(),
                w_in,
                0,
                g,
                acts.cols(a_off, w_in),
            );
            lanes::add_col_sums(&mut layer.bias, g);
            a_off += w_in;
            g_off += w_out;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// PyTorch's nn.Linear default: every weight and bias of a layer with fan_in inputs in
    /// [−1/√fan_in, 1/√fan_in], spread over it (the variance of U[−k, k] is k²/3), drawn in
    /// the order of the normal initialisation (weights row by row, then the bias).
    #[test]
    fn pytorch_initialisation_is_uniform_in_one_over_root_fan_in() {
        let widths = [12, 150, 200, 4];
        let m = Mlp::random_pytorch(&widths, Activation::Sigmoid, &mut Rng::seed_from_u64(3));
        assert_eq!(m.widths(), widths);
        for (l, w) in m.layers.iter().zip(widths.windows(2)) {
            let k = 1.0 / (w[0] as f64).sqrt();
            let all: Vec<f64> = l.weight.as_slice().iter().chain(&l.bias).copied().collect();
            assert!(all.iter().all(|x| x.abs() <= k), "fan_in {}", w[0]);
            let var = all.iter().map(|x| x * x).sum::<f64>() / all.len() as f64;
            assert!(
                (var / (k * k / 3.0) - 1.0).abs() < 0.1,
                "fan_in {}: {var}",
                w[0]
            );
            let peak = all.iter().fold(0.0f64, |p, x| p.max(x.abs()));
            assert!(peak > 0.9 * k, "fan_in {}: peak {peak} of {k}", w[0]);
        }
        // The first weight is the first draw, uniform on [−1/√12, 1/√12].
        let mut rng = Rng::seed_from_u64(3);
        let k = 1.0 / 12f64.sqrt();
        assert_eq!(m.layers[0].weight[(0, 0)], rng.uniform_in(-k, k));
        assert_eq!(m.layers[0].weight[(0, 1)], rng.uniform_in(-k, k));
    }

    fn eval(m: &Mlp, x: &[f64]) -> Vec<f64> {
        let c = m.compile();
        let mut acts = vec![0.0; c.activations_len()];
        acts[..x.len()].copy_from_slice(x);
        c.forward(&mut acts);
        acts[acts.len() - c.output_dim()..].to_vec()
    }

    #[test]
    fn gradients_match_central_differences() {
        // Unconstrained, and Lipschitz-capped with every layer outside its ball (the scaling
        // is then active and its pull-back is exercised).
        for (act, lipschitz) in [
            (Activation::Sigmoid, None),
            (Activation::Tanh, None),
            (Activation::Sigmoid, Some(0.3)),
            (Activation::Tanh, Some(0.3)),
        ] {
            let mut rng = Rng::seed_from_u64(4);
            let mut m = Mlp::random(&[5, 7, 6, 3], act, 0.8, &mut rng);
            m.lipschitz = lipschitz;
            if lipschitz.is_some() {
                let c = m.layer_radius().unwrap();
                assert!(m.layers.iter().all(|l| l.parameter_norm() > 1.5 * c));
            }
            let x: Vec<f64> = (0..5).map(|_| rng.normal()).collect();
            let c: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
            let comp = m.compile();
            let mut acts = vec![0.0; comp.activations_len()];
            acts[..5].copy_from_slice(&x);
            comp.forward(&mut acts);
            let mut grads = m.zeros_like();
            let mut g_in = vec![0.0; 5];
            let mut gz = vec![0.0; comp.cotangents_len()];
            comp.backward(&acts, &c, &mut g_in, &mut gz);
            comp.accumulate(
                &mut grads,
                TapeView::full(&acts, 1, acts.len()),
                TapeView::full(&gz, 1, gz.len()),
            );
            let grads = m.pull_back(&grads);
            let h = 1e-6;
            let f = |mm: &Mlp, xx: &[f64]| dot(&eval(mm, xx), &c);
            let n_t = m.tensors().len();
            for ti in 0..n_t {
                for idx in 0..m.tensors()[ti].len() {
                    let mut p = m.clone();
                    p.tensors_mut()[ti][idx] += h;
                    let mut q = m.clone();
                    q.tensors_mut()[ti][idx] -= h;
                    let fd = (f(&p, &x) - f(&q, &x)) / (2.0 * h);
                    let an = grads.tensors()[ti][idx];
                    assert!(
                        (fd - an).abs() < 1e-7 * (1.0 + fd.abs()),
                        "{act:?} {lipschitz:?} t{ti}[{idx}]: fd {fd} vs {an}"
                    );
                }
            }
            for j in 0..5 {
                let mut xp = x.clone();
                xp[j] += h;
                let mut xm = x.clone();
                xm[j] -= h;
                let fd = (f(&m, &xp) - f(&m, &xm)) / (2.0 * h);
                assert!((fd - g_in[j]).abs() < 1e-7 * (1.0 + fd.abs()));
            }
        }
    }

    #[test]
    fn output_bound_holds_for_extreme_inputs() {
        let mut rng = Rng::seed_from_u64(9);
        let m = Mlp::random(&[4, 6, 2], Activation::Sigmoid, 3.0, &mut rng);
        let b = m.output_bound().unwrap();
        for _ in 0..1000 {
            let x: Vec<f64> = (0..4).map(|_| 100.0 * rng.normal()).collect();
            for y in eval(&m, &x) {
                assert!(y.abs() <= b);
            }
        }
    }

    #[test]
    fn capped_mlp_is_lipschitz_for_any_parameters() {
        let mut rng = Rng::seed_from_u64(21);
        for (act, lipschitz) in [(Activation::Sigmoid, 0.7), (Activation::Tanh, 2.0)] {
            for std in [0.05, 1.0, 5.0] {
                let mut m = Mlp::random(&[4, 9, 6, 2], act, std, &mut rng);
                m.lipschitz = Some(lipschitz);
                let e = m.effective();
                let c = m.layer_radius().unwrap();
                assert!(
                    e.layers
                        .iter()
                        .all(|l| l.parameter_norm() <= c * (1.0 + 1e-12))
                );
                // Product of spectral norms (≤ Frobenius) times slopes is at most L.
                let bound: f64 = e.layers.iter().map(Layer::parameter_norm).product::<f64>()
                    * act.sup_slope().powi(e.layers.len() as i32 - 1);
                assert!(bound <= lipschitz * (1.0 + 1e-12), "{bound} > {lipschitz}");
                let b = m.output_bound().unwrap();
                for _ in 0..300 {
                    let x: Vec<f64> = (0..4).map(|_| 3.0 * rng.normal()).collect();
                    let dx: Vec<f64> = (0..4).map(|_| 1e-2 * rng.normal()).collect();
                    let xp: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a + b).collect();
                    let (y, yp) = (eval(&m, &x), eval(&m, &xp));
                    let dy: f64 = y.iter().zip(&yp).map(|(a, b)| (a - b).powi(2)).sum();
                    let dxn: f64 = dot(&dx, &dx);
                    assert!(dy.sqrt() <= lipschitz * dxn.sqrt() * (1.0 + 1e-9));
                    assert!(y.iter().all(|v| v.abs() <= b));
                }
            }
        }
    }
}
