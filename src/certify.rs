//! Guarantees a user can check: certificates and certified bounds for the operator M, and
//! empirical *lower* estimates of incremental gains to compare them with.
//!
//! - The contraction certificate of a contractive REN is its direct-parametrization LMI
//!   evaluated numerically from the implicit matrices, [[E + Eᵀ − ρP, −C1ᵀ, Fᵀ],
//!   [−C1, 2Λ − D11 − D11ᵀ, B1ᵀ], [F, B1, P]] ≻ 0, reported as its smallest eigenvalue
//!   (≥ ε for any parameters, by construction).
//! - MLP bounds: the output bound max_i Σⱼ |W_L,ij| sup|σ| + |b_L,i| (the hidden layers are
//!   bounded) and the Lipschitz constant Π‖W_k‖₂ · (sup σ')^(layers − 1).
//! - Empirical gains: the worst ratio ‖F(u₁) − F(u₂)‖ / ‖u₁ − u₂‖ over input-sequence pairs
//!   found by gradient ascent (Adam) from random starts. This is a lower estimate of the
//!   incremental ℓ2 gain, never a bound; a certified bound must never be below it.

use crate::controller::{CompiledController, ControllerWork, CotMut, StepMut, StepRef};
use crate::linalg::Matrix;
use crate::mlp::Mlp;
use crate::plant::Plant;
use crate::ren::ContractiveRen;
use crate::rng::Rng;

/// Smallest eigenvalue of a symmetric matrix (faer's self-adjoint eigensolver).
pub fn min_eigenvalue(m: &Matrix) -> f64 {
    let sym = Matrix::from_fn(m.rows(), m.cols(), |i, j| 0.5 * (m[(i, j)] + m[(j, i)]));
    sym.to_faer()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN)
}

/// Largest singular value (faer's SVD).
pub fn spectral_norm(m: &Matrix) -> f64 {
    if m.rows() == 0 || m.cols() == 0 {
        return 0.0;
    }
    m.to_faer()
        .singular_values()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN)
}

/// The contraction LMI of the direct parametrization, assembled from the implicit matrices
/// (not from H), and its smallest eigenvalue.
pub fn contraction_lmi(ren: &ContractiveRen) -> (Matrix, f64) {
    let (n, l) = (ren.dims.state, ren.dims.nl);
    let imp = ren.implicit();
    let p = imp.h.block(n + l, n + l, n, n);
    let rho = ren.contraction_rate_lb;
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
            let w =
                if i == j { 2.0 * imp.lambda[i] } else { 0.0 } - imp.d11[(i, j)] - imp.d11[(j, i)];
            m[(n + i, n + j)] = w;
        }
    }
    let ev = min_eigenvalue(&m);
    (m, ev)
}

/// Certified bounds of an MLP (with at least one hidden layer).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct MlpBounds {
    /// max over outputs of the bound on |yᵢ|.
    pub output_max: f64,
    /// Bound on the Euclidean norm of the output.
    pub output_norm: f64,
    /// Lipschitz constant (Euclidean norms).
    pub lipschitz: f64,
}

/// Bounds of the MLP as evaluated (its effective parameters, see [`Mlp::effective`]).
pub fn mlp_bounds(mlp: &Mlp) -> Option<MlpBounds> {
    let effective = mlp.effective();
    let mlp = &effective;
    let output_max = mlp.output_bound()?;
    let last = mlp.layers.last()?;
    let sup = mlp.activation.sup_abs();
    let per: Vec<f64> = (0..last.weight.rows())
        .map(|i| last.weight.row(i).iter().map(|w| w.abs()).sum::<f64>() * sup + last.bias[i].abs())
        .collect();
    let output_norm = per.iter().map(|b| b * b).sum::<f64>().sqrt();
    let slope = mlp.activation.sup_slope();
    let lipschitz = mlp
        .layers
        .iter()
        .map(|l| spectral_norm(&l.weight))
        .product::<f64>()
        * slope.powi(mlp.layers.len() as i32 - 1);
    Some(MlpBounds {
        output_max,
        output_norm,
        lipschitz,
    })
}

/// A causal sequence-to-sequence map with its vector–Jacobian product, for gain estimates.
pub trait SequenceMap {
    fn input_dim(&self) -> usize;
    fn output_dim(&self) -> usize;
    /// Outputs for an input sequence (row per step).
    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>>;
    /// Σₜ ⟨cₜ, ∂yₜ/∂u⟩: the cotangent of the inputs for output cotangents `c`.
    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>>;
}

/// The operator M of a controller as a map ŵ ↦ δ, with the reference held at `r`.
pub struct ControllerMap<'a> {
    pub compiled: &'a CompiledController,
    pub state_dim: usize,
    pub r: Vec<f64>,
}

impl SequenceMap for ControllerMap<'_> {
    fn input_dim(&self) -> usize {
        self.state_dim
    }

    fn output_dim(&self) -> usize {
        self.r.len()
    }

    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.run(u, None)
    }

    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut g = vec![vec![0.0; self.state_dim]; u.len()];
        self.run(u, Some((c, &mut g)));
        g
    }
}

/// Output cotangents and the input-cotangent buffer of a backward pass.
type SeqGrad<'a> = (&'a [Vec<f64>], &'a mut [Vec<f64>]);

impl ControllerMap<'_> {
    fn run(&self, u: &[Vec<f64>], grad: Option<SeqGrad<'_>>) -> Vec<Vec<f64>> {
        let (k, n, p, a) = self.compiled.step_sizes();
        let (l, gz) = self.compiled.cotangent_sizes();
        let nr = self.r.len();
        let t_len = u.len();
        let mut s = vec![vec![0.0; k]; t_len];
        let mut xi = vec![vec![0.0; n]; t_len];
        let mut y = vec![vec![0.0; p]; t_len];
        let mut acts = vec![vec![0.0; a]; t_len];
        let mut out = vec![vec![0.0; nr]; t_len];
        for t in 0..t_len {
            if t > 0 && n > 0 {
                let prev = xi[t - 1].clone();
                s[t][..n].copy_from_slice(&prev);
            }
            let bufs = StepMut {
                s: &mut s[t],
                xi_next: &mut xi[t],
                y: &mut y[t],
                acts: &mut acts[t],
            };
            self.compiled.step(&u[t], &self.r, bufs, &mut out[t]);
        }
        if let Some((c, g)) = grad {
            let mut work: ControllerWork = self.compiled.new_work(self.state_dim, nr);
            self.compiled.reset_work(&mut work);
            let (mut gy, mut gxi, mut gzr, mut gm) =
                (vec![0.0; p], vec![0.0; n], vec![0.0; l], vec![0.0; gz]);
            for t in (0..t_len).rev() {
                let rec = StepRef {
                    s: &s[t],
                    xi_next: &xi[t],
                    y: &y[t],
                    acts: &acts[t],
                };
                let cot = CotMut {
                    gy: &mut gy,
                    g_xi: &mut gxi,
                    gz: &mut gzr,
                    mlp_gz: &mut gm,
                };
                self.compiled
                    .step_vjp(rec, &c[t], &mut g[t], cot, &mut work);
            }
        }
        out
    }
}

/// The plant state map Fˣ: (δ, w) ↦ x from rest, the reference held at `r`. Inputs per
/// step are [δₜ; wₜ]; outputs are xₜ (x₋₁ = 0, v₋₁ = 0, δ₋₁ = 0, as in the closed loop).
pub struct PlantMap<'a, P: Plant> {
    pub plant: &'a P,
    pub r: Vec<f64>,
}

impl<P: Plant> PlantMap<'_, P> {
    fn forward(&self, u: &[Vec<f64>]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let mut xs = Vec::with_capacity(u.len());
        let mut vs = Vec::with_capacity(u.len());
        let (mut x, mut v, mut d) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
        for ut in u {
            let (mut xn, mut vn) = (vec![0.0; nx], vec![0.0; nv]);
            self.plant.step(&x, &v, &d, &self.r, &mut xn, &mut vn);
            for (xi, wi) in xn.iter_mut().zip(&ut[nr..]) {
                *xi += wi;
            }
            d.copy_from_slice(&ut[..nr]);
            x = xn;
            v = vn;
            xs.push(x.clone());
            vs.push(v.clone());
        }
        (xs, vs)
    }
}

impl<P: Plant> SequenceMap for PlantMap<'_, P> {
    fn input_dim(&self) -> usize {
        self.plant.reference_dim() + self.plant.state_dim()
    }

    fn output_dim(&self) -> usize {
        self.plant.state_dim()
    }

    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.forward(u).0
    }

    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let (xs, vs) = self.forward(u);
        let mut g = vec![vec![0.0; nr + nx]; u.len()];
        let (mut gx, mut gv) = (vec![0.0; nx], vec![0.0; nv]);
        for t in (0..u.len()).rev() {
            for (a, b) in gx.iter_mut().zip(&c[t]) {
                *a += b;
            }
            // xₜ = f(xₜ₋₁, vₜ₋₁, δₜ₋₁) + wₜ.
            g[t][nr..].copy_from_slice(&gx);
            if t == 0 {
                break;
            }
            let (xp, vp) = (&xs[t - 1], &vs[t - 1]);
            let dp = &u[t - 1][..nr];
            let (mut gxp, mut gvp, mut gdp) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
            self.plant
                .step_vjp(xp, vp, dp, &self.r, &gx, &gv, &mut gxp, &mut gvp, &mut gdp);
            for (a, b) in g[t - 1][..nr].iter_mut().zip(&gdp) {
                *a += b;
            }
            gx = gxp;
            gv = gvp;
        }
        g
    }
}

/// The model mismatch Δ = F − F̂ of Theorem 2 as a map of the plant's inputs: per step the
/// input is [xₜ; δₜ] (plant state and offset, `r` held), the base controller's state v is
/// driven by them as in the plant (v⁺ = v + r + δ − p), and the output is
/// Δₜ = fₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁) − f̂ₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁).
pub struct MismatchMap<'a, P: Plant, M: Plant> {
    pub plant: &'a P,
    pub model: &'a M,
    pub r: Vec<f64>,
}

impl<P: Plant, M: Plant> MismatchMap<'_, P, M> {
    fn forward(&self, u: &[Vec<f64>]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let (nx, nv) = (self.plant.state_dim(), self.plant.controller_dim());
        let mut out = Vec::with_capacity(u.len());
        let mut vs = Vec::with_capacity(u.len());
        let mut v = vec![0.0; nv];
        for t in 0..u.len() {
            let mut y = vec![0.0; nx];
            if t > 0 {
                let (x, d) = (&u[t - 1][..nx], &u[t - 1][nx..]);
                let (mut a, mut b, mut vn) = (vec![0.0; nx], vec![0.0; nx], vec![0.0; nv]);
                self.plant.step(x, &v, d, &self.r, &mut a, &mut vn);
                self.model.step(x, &v, d, &self.r, &mut b, &mut vn);
                for i in 0..nx {
                    y[i] = a[i] - b[i];
                }
                v = vn;
            }
            vs.push(v.clone());
            out.push(y);
        }
        (out, vs)
    }
}

impl<P: Plant, M: Plant> SequenceMap for MismatchMap<'_, P, M> {
    fn input_dim(&self) -> usize {
        self.plant.state_dim() + self.plant.reference_dim()
    }

    fn output_dim(&self) -> usize {
        self.plant.state_dim()
    }

    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.forward(u).0
    }

    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let (_, vs) = self.forward(u);
        let mut g = vec![vec![0.0; nx + nr]; u.len()];
        // gv: cotangent of vₜ₋₁ carried backwards through the integrator.
        let mut gv = vec![0.0; nv];
        let neg: Vec<Vec<f64>> = c.iter().map(|r| r.iter().map(|x| -x).collect()).collect();
        for t in (1..u.len()).rev() {
            let (x, d) = (&u[t - 1][..nx], &u[t - 1][nx..]);
            let v = &vs[t - 1];
            let (mut gx, mut gvp, mut gd) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
            // yₜ = fₓ − f̂ₓ; vₜ (carried in gv) = v⁺ of the same step (identical in both).
            self.plant
                .step_vjp(x, v, d, &self.r, &c[t], &gv, &mut gx, &mut gvp, &mut gd);
            self.model.step_vjp(
                x,
                v,
                d,
                &self.r,
                &neg[t],
                &vec![0.0; nv],
                &mut gx,
                &mut gvp,
                &mut gd,
            );
            for (a, b) in g[t - 1][..nx].iter_mut().zip(&gx) {
                *a += b;
            }
            for (a, b) in g[t - 1][nx..].iter_mut().zip(&gd) {
                *a += b;
            }
            gv = gvp;
        }
        g
    }
}

fn sq_dist(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f64>())
        .sum()
}

/// Result of an empirical gain search.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct GainEstimate {
    /// The worst ratio ‖F(u₁) − F(u₂)‖ / ‖u₁ − u₂‖ found.
    pub ratio: f64,
    pub horizon: usize,
    pub restarts: usize,
    pub iterations: usize,
}

/// Gradient ascent (Adam on the log-ratio) over input pairs from `restarts` random starts of
/// various amplitudes; returns the largest ratio seen.
pub fn empirical_gain(
    map: &dyn SequenceMap,
    horizon: usize,
    restarts: usize,
    iterations: usize,
    rng: &mut Rng,
) -> GainEstimate {
    let m = map.input_dim();
    let mut best = 0.0f64;
    let amplitudes = [0.01, 0.1, 1.0, 3.0];
    for rs in 0..restarts {
        let amp = amplitudes[rs % amplitudes.len()];
        let mut u1: Vec<Vec<f64>> = (0..horizon)
            .map(|_| (0..m).map(|_| amp * rng.normal()).collect())
            .collect();
        let mut u2: Vec<Vec<f64>> = u1
            .iter()
            .map(|row| row.iter().map(|x| x + 0.1 * amp * rng.normal()).collect())
            .collect();
        let n_var = 2 * horizon * m;
        let (mut mo, mut vo) = (vec![0.0; n_var], vec![0.0; n_var]);
        let lr = 0.02 * amp;
        for it in 0..iterations {
            let y1 = map.apply(&u1);
            let y2 = map.apply(&u2);
            let num = sq_dist(&y1, &y2);
            let den = sq_dist(&u1, &u2);
            if den <= 0.0 || !num.is_finite() {
                break;
            }
            best = best.max((num / den).sqrt());
            // ∂ log(num/den): 2 J₁ᵀ(y₁ − y₂)/num − 2(u₁ − u₂)/den, and the opposite for u₂.
            let diff: Vec<Vec<f64>> = y1
                .iter()
                .zip(&y2)
                .map(|(a, b)| {
                    a.iter()
                        .zip(b)
                        .map(|(p, q)| 2.0 * (p - q) / num.max(1e-300))
                        .collect()
                })
                .collect();
            let neg: Vec<Vec<f64>> = diff
                .iter()
                .map(|r| r.iter().map(|x| -x).collect())
                .collect();
            let g1 = map.vjp(&u1, &diff);
            let g2 = map.vjp(&u2, &neg);
            let k = (it + 1) as i32;
            let mut idx = 0;
            for t in 0..horizon {
                for j in 0..m {
                    let du = 2.0 * (u1[t][j] - u2[t][j]) / den;
                    for (which, g) in [(0, g1[t][j] - du), (1, g2[t][j] + du)] {
                        mo[idx] = 0.9 * mo[idx] + 0.1 * g;
                        vo[idx] = 0.999 * vo[idx] + 0.001 * g * g;
                        let step = lr * (mo[idx] / (1.0 - 0.9f64.powi(k)))
                            / ((vo[idx] / (1.0 - 0.999f64.powi(k))).sqrt() + 1e-12);
                        if which == 0 {
                            u1[t][j] += step;
                        } else {
                            u2[t][j] += step;
                        }
                        idx += 1;
                    }
                }
            }
        }
    }
    GainEstimate {
        ratio: best,
        horizon,
        restarts,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{Controller, ControllerSpec, Variant};
    use crate::mlp::Activation;

    #[test]
    fn contraction_lmi_is_positive_definite_for_any_parameters() {
        for seed in 0..20 {
            let spec = ControllerSpec {
                ren_init_std: 3.0,
                ..ControllerSpec::paper(Variant::Bpb)
            };
            let c = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(seed));
            let ren = c.ren.as_ref().and_then(|r| r.as_contractive()).unwrap();
            let (_, ev) = contraction_lmi(ren);
            // The LMI matrix equals H = XᵀX + εI, so its smallest eigenvalue is at least ε
            // (up to the rounding of the reconstruction).
            assert!(
                ev >= ren.posdef_tol * (1.0 - 1e-6) - 1e-9 * ren.h_matrix().max_abs(),
                "seed {seed}: {ev}"
            );
        }
    }

    #[test]
    fn mlp_bounds_hold_against_random_probes() {
        let mut rng = Rng::seed_from_u64(4);
        for act in [Activation::Sigmoid, Activation::Tanh] {
            let m = Mlp::random(&[6, 9, 7, 3], act, 1.5, &mut rng);
            let b = mlp_bounds(&m).unwrap();
            let c = m.compiled();
            let eval = |x: &[f64]| {
                let mut acts = vec![0.0; c.activations_len()];
                acts[..6].copy_from_slice(x);
                c.forward(&mut acts);
                acts[acts.len() - 3..].to_vec()
            };
            for _ in 0..2000 {
                let x: Vec<f64> = (0..6).map(|_| 5.0 * rng.normal()).collect();
                let dx: Vec<f64> = (0..6).map(|_| 0.01 * rng.normal()).collect();
                let x2: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a + b).collect();
                let (y1, y2) = (eval(&x), eval(&x2));
                assert!(crate::linalg::norm2(&y1) <= b.output_norm);
                assert!(y1.iter().all(|v| v.abs() <= b.output_max));
                let dy: Vec<f64> = y1.iter().zip(&y2).map(|(a, b)| a - b).collect();
                assert!(
                    crate::linalg::norm2(&dy)
                        <= b.lipschitz * crate::linalg::norm2(&dx) * (1.0 + 1e-12)
                );
            }
        }
    }

    #[test]
    fn vjps_of_the_sequence_maps_match_central_differences() {
        let plant = crate::plant::Robots::paper(2);
        let spec = ControllerSpec {
            ren_init_std: 0.5,
            mlp_init_std: 0.5,
            ..ControllerSpec::paper(Variant::Rpb)
        };
        let ctrl = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(1));
        let compiled = ctrl.compile();
        let cm = ControllerMap {
            compiled: &compiled,
            state_dim: 8,
            r: vec![1.0, 2.0, -1.0, 2.0],
        };
        let pm = PlantMap {
            plant: &plant,
            r: vec![1.0, 2.0, -1.0, 2.0],
        };
        let mut rng = Rng::seed_from_u64(2);
        for map in [&cm as &dyn SequenceMap, &pm] {
            let t = 6;
            let u: Vec<Vec<f64>> = (0..t)
                .map(|_| (0..map.input_dim()).map(|_| rng.normal()).collect())
                .collect();
            let c: Vec<Vec<f64>> = (0..t)
                .map(|_| (0..map.output_dim()).map(|_| rng.normal()).collect())
                .collect();
            let g = map.vjp(&u, &c);
            let f = |u: &[Vec<f64>]| -> f64 {
                map.apply(u)
                    .iter()
                    .zip(&c)
                    .map(|(y, cc)| crate::linalg::dot(y, cc))
                    .sum()
            };
            for tt in 0..t {
                for j in 0..map.input_dim() {
                    let h = 1e-6;
                    let mut up = u.clone();
                    up[tt][j] += h;
                    let mut um = u.clone();
                    um[tt][j] -= h;
                    let fd = (f(&up) - f(&um)) / (2.0 * h);
                    assert!(
                        (fd - g[tt][j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "t{tt} j{j}: {fd} vs {}",
                        g[tt][j]
                    );
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The certificate of a trained controller
// ---------------------------------------------------------------------------------------

/// What `rpb certify` reports (and writes as JSON). Every `Option` that is `None` is a bound
/// that is not available; `note` says why.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Certificate {
    pub variant: String,
    /// "contractive" or "lipschitz".
    pub m1_kind: Option<String>,
    /// Smallest eigenvalue of the LMI the parametrization makes positive definite (the
    /// contraction LMI, or the γ-IQC LMI of a Lipschitz REN).
    pub lmi_min_eigenvalue: Option<f64>,
    pub lmi_holds: Option<bool>,
    /// Certified incremental ℓ2 gain of M1 (γ for a Lipschitz REN).
    pub m1_gain: Option<f64>,
    /// Certified bound on |M1|∞ (its saturation bound A).
    pub m1_bound: Option<f64>,
    /// Certified bound on |M2|∞ (B) and its Lipschitz constant L2.
    pub m2_bound: Option<f64>,
    pub m2_lipschitz: Option<f64>,
    /// Certified incremental ℓ2 gain of M = a·M1 (bPB) or a·M1 ⊙ M2 (rPB): a·γ1, or
    /// a·(B·γ1 + A·L2).
    pub m_gain: Option<f64>,
    /// Empirical lower estimate of the incremental gain of M (never above `m_gain`).
    pub m_gain_estimate: f64,
    /// α(Fˣ): given, or an empirical lower estimate for the plant.
    pub plant_gain: f64,
    pub plant_gain_is_estimate: bool,
    /// α_Δ: given, or an empirical lower estimate for a given true plant.
    pub mismatch_gain: Option<f64>,
    pub mismatch_gain_is_estimate: bool,
    /// α_Δ⁻¹ (α(Fˣ) + 1)⁻¹, the largest α(M) Theorem 2 allows.
    pub theorem2_limit: Option<f64>,
    /// Whether α(M) < limit holds for the *certified* α(M), and limit − α(M).
    pub theorem2_holds: Option<bool>,
    pub theorem2_margin: Option<f64>,
    pub notes: Vec<String>,
}

/// What is known of the model mismatch Δ = F − F̂.
pub enum Mismatch<'a, P: Plant> {
    None,
    /// A bound α_Δ given by the user.
    Gain(f64),
    /// The true plant: α_Δ is estimated.
    Plant(&'a P),
}

/// Settings of the empirical searches.
#[derive(Clone, Copy, Debug)]
pub struct SearchSettings {
    pub horizon: usize,
    pub restarts: usize,
    pub iterations: usize,
    pub seed: u64,
}

impl Default for SearchSettings {
    fn default() -> Self {
        Self {
            horizon: 40,
            restarts: 8,
            iterations: 150,
            seed: 1,
        }
    }
}

/// Certifies `controller` for a plant of `state_dim`; `references` are the references at
/// which the (reference-dependent) empirical gain of M is estimated.
pub fn certify<P: Plant>(
    controller: &crate::controller::Controller,
    plant: &P,
    references: &[Vec<f64>],
    mismatch: Mismatch<'_, P>,
    plant_gain: Option<f64>,
    search: SearchSettings,
) -> Certificate {
    use crate::controller::{M1, Variant};
    let mut notes = Vec::new();
    let a = controller.amplification.abs();
    let (m1_kind, lmi, m1_gain) = match &controller.ren {
        Some(M1::Contractive(r)) => {
            notes.push("a contractive REN certifies contraction (hence ℓp-stability), not an incremental gain: no certified α(M1); use controller.m1 = \"lipschitz\" for Theorem 2".into());
            (
                Some("contractive".to_string()),
                Some(contraction_lmi(r).1),
                None,
            )
        }
        Some(M1::Lipschitz(r)) => (
            Some("lipschitz".to_string()),
            Some(r.lmi().1),
            Some(r.gamma),
        ),
        None => (None, None, None),
    };
    let m2 = controller.mlp.as_ref().and_then(mlp_bounds);
    let m_gain = match controller.variant {
        Variant::Base => Some(0.0),
        Variant::Bpb => m1_gain.map(|g| a * g),
        Variant::Rpb => match (m1_gain, controller.m1_bound, m2) {
            (Some(g1), Some(bound_a), Some(b)) => {
                Some(a * (b.output_max * g1 + bound_a * b.lipschitz))
            }
            (Some(_), None, _) => {
                notes.push("M1 is not bounded (no controller.m1_bound), so the product M1 ⊙ M2 has no certified gain".into());
                None
            }
            _ => None,
        },
    };
    let mut rng = Rng::seed_from_u64(search.seed);
    let compiled = controller.compile();
    let state_dim = plant.state_dim();
    let refs: Vec<Vec<f64>> = if references.is_empty() {
        vec![vec![0.0; plant.reference_dim()]]
    } else {
        references.to_vec()
    };
    let m_gain_estimate = if controller.variant == Variant::Base {
        0.0
    } else {
        refs.iter()
            .map(|r| {
                let map = ControllerMap {
                    compiled: &compiled,
                    state_dim,
                    r: r.clone(),
                };
                empirical_gain(
                    &map,
                    search.horizon,
                    search.restarts,
                    search.iterations,
                    &mut rng,
                )
                .ratio
            })
            .fold(0.0, f64::max)
    };
    let (plant_gain, plant_gain_is_estimate) = match plant_gain {
        Some(g) => (g, false),
        None => {
            let map = PlantMap {
                plant,
                r: refs[0].clone(),
            };
            notes.push(format!(
                "α(Fˣ) is an empirical lower estimate (gradient ascent over {} input pairs of {} steps), not a bound; pass --plant-gain for a known bound",
                search.restarts, search.horizon
            ));
            (
                empirical_gain(
                    &map,
                    search.horizon,
                    search.restarts,
                    search.iterations,
                    &mut rng,
                )
                .ratio,
                true,
            )
        }
    };
    let (mismatch_gain, mismatch_gain_is_estimate) = match mismatch {
        Mismatch::None => (None, false),
        Mismatch::Gain(g) => (Some(g), false),
        Mismatch::Plant(true_plant) => {
            let map = MismatchMap {
                plant: true_plant,
                model: plant,
                r: refs[0].clone(),
            };
            notes.push(format!(
                "α_Δ is an empirical lower estimate for the given true plant over {} steps, not a bound (a mismatch that involves the integrator's force, e.g. in the mass, grows with the horizon)",
                search.horizon
            ));
            (
                Some(
                    empirical_gain(
                        &map,
                        search.horizon,
                        search.restarts,
                        search.iterations,
                        &mut rng,
                    )
                    .ratio,
                ),
                true,
            )
        }
    };
    let theorem2_limit = mismatch_gain.map(|ad| 1.0 / (ad * (plant_gain + 1.0)));
    let (theorem2_holds, theorem2_margin) = match (theorem2_limit, m_gain) {
        (Some(lim), Some(g)) => (Some(g < lim), Some(lim - g)),
        (Some(_), None) => {
            notes.push("Theorem 2 cannot be checked without a certified α(M)".into());
            (None, None)
        }
        _ => (None, None),
    };
    if (plant_gain_is_estimate || mismatch_gain_is_estimate) && theorem2_holds == Some(true) {
        notes.push("the condition uses estimated gains; it is certified only if those estimates are bounds".into());
    }
    Certificate {
        variant: controller.variant.to_string(),
        m1_kind,
        lmi_holds: lmi.map(|e| e > 0.0),
        lmi_min_eigenvalue: lmi,
        m1_gain,
        m1_bound: controller.m1_bound,
        m2_bound: m2.map(|b| b.output_max),
        m2_lipschitz: m2.map(|b| b.lipschitz),
        m_gain,
        m_gain_estimate,
        plant_gain,
        plant_gain_is_estimate,
        mismatch_gain,
        mismatch_gain_is_estimate,
        theorem2_limit,
        theorem2_holds,
        theorem2_margin,
        notes,
    }
}

impl Certificate {
    /// A readable report.
    pub fn summary(&self) -> String {
        let opt = |v: Option<f64>| v.map_or("not available".to_string(), |x| format!("{x:.6}"));
        let mut s = String::new();
        s.push_str(&format!(
            "  variant                        {}\n",
            self.variant
        ));
        s.push_str(&format!(
            "  M1                             {}\n",
            self.m1_kind.as_deref().unwrap_or("none")
        ));
        if let Some(ev) = self.lmi_min_eigenvalue {
            s.push_str(&format!(
                "  LMI smallest eigenvalue        {ev:.6e} ({})\n",
                if ev > 0.0 {
                    "positive definite: holds"
                } else {
                    "NOT positive definite"
                }
            ));
        }
        s.push_str(&format!(
            "  certified α(M1)                {}\n",
            opt(self.m1_gain)
        ));
        s.push_str(&format!(
            "  bound |M1|∞ (saturation A)     {}\n",
            opt(self.m1_bound)
        ));
        s.push_str(&format!(
            "  bound |M2|∞ (B)                {}\n",
            opt(self.m2_bound)
        ));
        s.push_str(&format!(
            "  Lipschitz constant of M2 (L2)  {}\n",
            opt(self.m2_lipschitz)
        ));
        s.push_str(&format!(
            "  certified α(M)                 {}\n",
            opt(self.m_gain)
        ));
        s.push_str(&format!(
            "  empirical α(M) (lower est.)    {:.6}\n",
            self.m_gain_estimate
        ));
        s.push_str(&format!(
            "  α(Fˣ) ({})        {:.6}\n",
            if self.plant_gain_is_estimate {
                "lower estimate"
            } else {
                "given       "
            },
            self.plant_gain
        ));
        if let (Some(ad), Some(lim)) = (self.mismatch_gain, self.theorem2_limit) {
            let kind = if self.mismatch_gain_is_estimate {
                "lower estimate"
            } else {
                "bound"
            };
            s.push_str(&format!("  α_Δ ({kind:<14})            {ad:.6}\n"));
            s.push_str(&format!("  Theorem 2 limit α_Δ⁻¹(α(Fˣ)+1)⁻¹ {lim:.6}\n"));
            match (self.theorem2_holds, self.theorem2_margin) {
                (Some(h), Some(m)) => s.push_str(&format!(
                    "  Theorem 2 condition            {} (margin {m:.6})\n",
                    if h { "holds" } else { "does NOT hold" }
                )),
                _ => s.push_str("  Theorem 2 condition            cannot be checked\n"),
            }
        }
        for n in &self.notes {
            s.push_str(&format!("  note: {n}\n"));
        }
        s
    }
}

#[cfg(test)]
mod certificate_tests {
    use super::*;
    use crate::controller::{Controller, ControllerSpec, M1Kind, Variant};
    use crate::ren::OutputConvention;

    /// The certified bound is never below what gradient ascent finds, for every operator type
    /// that has one: bPB with a γ-REN, rPB with a saturated γ-REN (M2 unconstrained or
    /// Lipschitz by construction), on random parameters.
    #[test]
    fn certified_gain_is_never_below_the_empirical_estimate() {
        let plant = crate::plant::Robots::paper(2);
        for seed in 0..6u64 {
            for (variant, gamma, bound, m2_lipschitz) in [
                (Variant::Bpb, 0.5, None, None),
                (Variant::Rpb, 2.0, Some(0.7), None),
                (Variant::Rpb, 0.3, Some(3.0), None),
                (Variant::Rpb, 0.3, Some(3.0), Some(0.5)),
            ] {
                let spec = ControllerSpec {
                    m1: M1Kind::Lipschitz,
                    gamma,
                    output_convention: OutputConvention::CurrentState,
                    ren_init_std: 1.0,
                    mlp_init_std: 1.0,
                    m1_bound: bound,
                    m2_lipschitz,
                    ..ControllerSpec::paper(variant)
                };
                let c = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(seed));
                let refs = vec![vec![1.0, 2.0, -1.0, 2.0], vec![0.0; 4]];
                let cert = certify(
                    &c,
                    &plant,
                    &refs,
                    Mismatch::Gain(0.1),
                    Some(1.0),
                    SearchSettings {
                        horizon: 20,
                        restarts: 4,
                        iterations: 80,
                        seed,
                    },
                );
                let bound_m = cert.m_gain.expect("certified");
                assert!(
                    cert.m_gain_estimate <= bound_m * (1.0 + 1e-9),
                    "seed {seed} {variant}: estimate {} > bound {bound_m}",
                    cert.m_gain_estimate
                );
                assert!(cert.m_gain_estimate > 0.0);
                assert_eq!(cert.lmi_holds, Some(true));
            }
        }
    }

    #[test]
    fn contractive_m1_has_no_certified_gain_and_says_why() {
        let plant = crate::plant::Robots::paper(2);
        let c = Controller::random(
            &ControllerSpec::paper(Variant::Rpb),
            8,
            4,
            &mut Rng::seed_from_u64(1),
        );
        let cert = certify(
            &c,
            &plant,
            &[],
            Mismatch::Gain(0.1),
            None,
            SearchSettings {
                horizon: 10,
                restarts: 2,
                iterations: 20,
                seed: 1,
            },
        );
        assert!(cert.m_gain.is_none() && cert.theorem2_holds.is_none());
        assert!(
            cert.notes
                .iter()
                .any(|n| n.contains("not an incremental gain"))
        );
        assert!(cert.plant_gain_is_estimate && cert.plant_gain > 0.0);
        assert_eq!(cert.lmi_holds, Some(true));
    }
}
