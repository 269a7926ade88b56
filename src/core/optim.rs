//! Adam with PyTorch's semantics (`torch.optim.Adam`, no weight decay, no amsgrad):
//!   m ← β1 m + (1 − β1) g,   v ← β2 v + (1 − β2) g²,
//!   θ ← θ − (lr / (1 − β1ᵏ)) · m / (√v / √(1 − β2ᵏ) + ε)      at step k = 1, 2, …
//! The state (moments and step count) is plain data so that checkpoints resume exactly.

use crate::core::lanes::kernels::{self, dispatch};
use serde::{Deserialize, Serialize};

/// Hyper-parameters; the defaults are PyTorch's.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // PyTorch's defaults but the learning rate.
/// let config = AdamConfig { lr: 1e-3, ..AdamConfig::default() };
/// let options = FitOptions { adam: config, ..FitOptions::default() };
/// assert_eq!(options.adam.lr, 1e-3);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam (Kingma & Ba) over a flat parameter vector; its moments are part of a checkpoint.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // Minimise (p − 3)² from p = 0.
/// let mut adam = Adam::new(AdamConfig { lr: 0.1, ..AdamConfig::default() }, 1);
/// let mut p = [0.0];
/// for _ in 0..500 {
///     let grad = [2.0 * (p[0] - 3.0)];
///     adam.update(&mut p, &grad, 0.1);
/// }
/// assert!((p[0] - 3.0).abs() < 1e-2);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub config: AdamConfig,
    pub step: u64,
    pub m: Vec<f64>,
    pub v: Vec<f64>,
}

impl Adam {
    pub fn new(config: AdamConfig, n_params: usize) -> Self {
        Self {
            config,
            step: 0,
            m: vec![0.0; n_params],
            v: vec![0.0; n_params],
        }
    }

    /// One update of `params` with gradient `grad` at learning rate `lr` (which may differ from
    /// `config.lr` under a schedule). Panics on a length mismatch: the trainer builds both from
    /// the same controller.
    pub fn update(&mut self, params: &mut [f64], grad: &[f64], lr: f64) {
        assert_eq!(params.len(), self.m.len(), "Adam: parameter length");
        assert_eq!(grad.len(), self.m.len(), "Adam: gradient length");
        let AdamConfig {
            beta1, beta2, eps, ..
        } = self.config;
        self.step += 1;
        let k = self.step as i32;
        let bias1 = 1.0 - beta1.powi(k);
        let bias2_sqrt = (1.0 - beta2.powi(k)).sqrt();
        let step_size = lr / bias1;
        let c = Coefficients {
            beta1,
            beta2,
            eps,
            bias2_sqrt,
            step_size,
        };
        dispatch!(update_all(params, &mut self.m, &mut self.v, grad, &c));
    }
}

/// The constants of one Adam update.
struct Coefficients {
    beta1: f64,
    beta2: f64,
    eps: f64,
    bias2_sqrt: f64,
    step_size: f64,
}

// The update of every parameter, once per build of the kernels: the vector width is the
// only difference (each parameter's operations are the same, IEEE-rounded, in every build),
// and the square roots and divisions, the update's cost, run 8 (or 4) at a time.
kernels::builds! {
    #[inline(never)]
    pub(super) fn update_all(params: &mut [f64], m: &mut [f64], v: &mut [f64], grad: &[f64], c: &Coefficients) {
        let n = params.len();
        let (m, v, grad) = (&mut m[..n], &mut v[..n], &grad[..n]);
        for i in 0..n {
            let g = grad[i];
            m[i] = c.beta1 * m[i] + (1.0 - c.beta1) * g;
            v[i] = c.beta2 * v[i] + (1.0 - c.beta2) * g * g;
            let denom = v[i].sqrt() / c.bias2_sqrt + c.eps;
            params[i] -= c.step_size * m[i] / denom;
        }
    }
}

/// The learning rate over a run: constant, or decaying linearly from the initial rate at the
/// first epoch to `final_lr` at the last.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LrSchedule {
    pub initial: f64,
    pub final_lr: Option<f64>,
    pub epochs: usize,
}

impl LrSchedule {
    /// The learning rate used during `epoch` (1-based).
    pub fn at(&self, epoch: usize) -> f64 {
        match self.final_lr {
            None => self.initial,
            Some(lf) if self.epochs > 1 => {
                let frac = (epoch.saturating_sub(1)) as f64 / (self.epochs - 1) as f64;
                self.initial + (lf - self.initial) * frac
            }
            Some(_) => self.initial,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::lanes::Kernels;
    use crate::core::rng::Rng;

    /// Every build of the update gives the generic build's bits, over lengths that end in a
    /// partial vector and over gradients with signed zeros, subnormals and large magnitudes,
    /// for a few steps (the bias corrections change with the step).
    #[test]
    fn every_build_gives_the_generic_bits() {
        let builds =
            crate::core::lanes::tests::other_builds("optim::every_build_gives_the_generic_bits");
        let mut rng = Rng::seed_from_u64(5);
        let special = [0.0, -0.0, 5e-324, -2.2e-308, 1e150, -1e-300, 3.0];
        for len in [0, 1, 3, 7, 8, 9, 17, 1733] {
            let grads: Vec<Vec<f64>> = (0..4)
                .map(|_| {
                    (0..len)
                        .map(|i| {
                            if i % 5 == 0 {
                                special[i % special.len()]
                            } else {
                                rng.normal()
                            }
                        })
                        .collect()
                })
                .collect();
            let start: Vec<f64> = (0..len).map(|_| rng.normal()).collect();
            let run = |k: Kernels| {
                k.scope(|| {
                    let mut adam = Adam::new(AdamConfig::default(), len);
                    let mut p = start.clone();
                    for g in &grads {
                        adam.update(&mut p, g, 0.01);
                    }
                    (p, adam)
                })
                .unwrap()
            };
            let (want_p, want_adam) = run(Kernels::Generic);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for &k in &builds {
                let (p, adam) = run(k);
                assert_eq!(bits(&p), bits(&want_p), "{k}: parameters, length {len}");
                assert_eq!(bits(&adam.m), bits(&want_adam.m), "{k}: m, length {len}");
                assert_eq!(bits(&adam.v), bits(&want_adam.v), "{k}: v, length {len}");
            }
        }
    }

    #[test]
    fn matches_hand_computed_first_steps() {
        // Step 1: m = 0.1 g, v = 0.001 g², bias-corrected m̂ = g, v̂ = g², so the update is
        // −lr · g / (|g| + ε).
        let mut adam = Adam::new(
            AdamConfig {
                lr: 0.1,
                ..AdamConfig::default()
            },
            2,
        );
        let mut p = vec![1.0, -2.0];
        adam.update(&mut p, &[0.5, -4.0], 0.1);
        assert!((p[0] - (1.0 - 0.1 * 0.5 / (0.5 + 1e-8))).abs() < 1e-15);
        assert!((p[1] - (-2.0 + 0.1 * 4.0 / (4.0 + 1e-8))).abs() < 1e-15);
        // Zero gradient leaves the parameter in place.
        let mut adam = Adam::new(AdamConfig::default(), 1);
        let mut q = vec![3.0];
        adam.update(&mut q, &[0.0], 1e-3);
        assert_eq!(q[0], 3.0);
    }

    /// Step 2 with non-default betas and ε, where the bias corrections no longer cancel:
    /// β1 = 0.8, β2 = 0.9, ε = 1e-3, g = 0.5 then −1.5, by hand:
    /// m₁ = 0.1, v₁ = 0.025 (m̂ = 0.5, v̂ = 0.25); m₂ = 0.8·0.1 + 0.2·(−1.5) = −0.22,
    /// v₂ = 0.9·0.025 + 0.1·2.25 = 0.2475, m̂₂ = −0.22/0.36, v̂₂ = 0.2475/0.19.
    #[test]
    fn matches_hand_computed_second_step_with_other_betas() {
        let cfg = AdamConfig {
            lr: 0.1,
            beta1: 0.8,
            beta2: 0.9,
            eps: 1e-3,
        };
        let mut adam = Adam::new(cfg, 1);
        let mut p = vec![1.0];
        adam.update(&mut p, &[0.5], 0.1);
        let p1 = 1.0 - 0.1 * 0.5 / (0.25f64.sqrt() + 1e-3);
        assert!((p[0] - p1).abs() < 1e-15, "{} vs {p1}", p[0]);
        adam.update(&mut p, &[-1.5], 0.1);
        assert!((adam.m[0] - -0.22).abs() < 1e-15 && (adam.v[0] - 0.2475).abs() < 1e-15);
        let p2 = p1 - 0.1 * (-0.22 / 0.36) / ((0.2475f64 / 0.19).sqrt() + 1e-3);
        assert!((p[0] - p2).abs() < 1e-15, "{} vs {p2}", p[0]);
        // 0.9536965516…, computed separately; without the bias corrections it would be 0.9813….
        assert!((p[0] - 0.953_696_551_600_6).abs() < 1e-12, "{}", p[0]);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(
            AdamConfig {
                lr: 0.05,
                ..AdamConfig::default()
            },
            3,
        );
        let target = [1.0, -2.0, 0.5];
        let mut p = vec![0.0; 3];
        for _ in 0..2000 {
            let g: Vec<f64> = p.iter().zip(&target).map(|(a, b)| 2.0 * (a - b)).collect();
            adam.update(&mut p, &g, 0.05);
        }
        for (a, b) in p.iter().zip(&target) {
            assert!((a - b).abs() < 1e-3, "{p:?}");
        }
    }
}
