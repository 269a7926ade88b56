//! Empirical *lower* estimates of incremental ℓ2 gains of causal sequence maps.
//!
//! The estimate is the worst ratio ‖F(u₁) − F(u₂)‖ / ‖u₁ − u₂‖ over input-sequence pairs
//! found by gradient ascent (Adam on the log-ratio) from random starts of several
//! amplitudes. It is never a bound: a certified bound must never be below it, and a
//! verdict must never rest on it alone.

use crate::core::rng::Rng;

/// A causal sequence-to-sequence map with its vector–Jacobian product, for gain estimates.
pub trait SequenceMap {
    fn input_dim(&self) -> usize;
    fn output_dim(&self) -> usize;
    /// Outputs for an input sequence (row per step).
    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>>;
    /// Σₜ ⟨cₜ, ∂yₜ/∂u⟩: the cotangent of the inputs for output cotangents `c`.
    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>>;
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
    /// The worst ratio ‖F(u₁) − F(u₂)‖ / ‖u₁ − u₂‖ found (over finite outputs).
    pub ratio: f64,
    pub horizon: usize,
    /// Random starts, and starts given by the caller (e.g. sinusoids at a peak frequency).
    pub restarts: usize,
    pub given_starts: usize,
    pub iterations: usize,
    /// Whether the map returned a non-finite output (an overflow) for some input pair: then
    /// `ratio` says nothing about the gain, which may be unbounded, and must not be used.
    pub non_finite: bool,
}

/// A start of the ascent given by the caller: an input pair and its step size (Adam's
/// learning rate, in the inputs' units).
#[derive(Clone, Debug, PartialEq)]
pub struct Start {
    pub u1: Vec<Vec<f64>>,
    pub u2: Vec<Vec<f64>>,
    pub step: f64,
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
    empirical_gain_from(map, &[], horizon, restarts, iterations, rng)
}

/// [`empirical_gain`], first from the caller's `starts` (each of `horizon` steps), then from
/// `restarts` random ones.
pub fn empirical_gain_from(
    map: &dyn SequenceMap,
    starts: &[Start],
    horizon: usize,
    restarts: usize,
    iterations: usize,
    rng: &mut Rng,
) -> GainEstimate {
    let m = map.input_dim();
    let mut search = Search {
        best: 0.0,
        non_finite: false,
    };
    for s in starts {
        debug_assert!(s.u1.len() == horizon && s.u2.len() == horizon);
        search.ascend(map, s.u1.clone(), s.u2.clone(), iterations, s.step);
    }
    let amplitudes = [0.01, 0.1, 1.0, 3.0];
    for rs in 0..restarts {
        let amp = amplitudes[rs % amplitudes.len()];
        let u1: Vec<Vec<f64>> = (0..horizon)
            .map(|_| (0..m).map(|_| amp * rng.normal()).collect())
            .collect();
        let u2: Vec<Vec<f64>> = u1
            .iter()
            .map(|row| row.iter().map(|x| x + 0.1 * amp * rng.normal()).collect())
            .collect();
        search.ascend(map, u1, u2, iterations, 0.02 * amp);
    }
    GainEstimate {
        ratio: search.best,
        horizon,
        restarts,
        given_starts: starts.len(),
        iterations,
        non_finite: search.non_finite,
    }
}

/// The state of a search: the best ratio so far, and whether an output was not finite.
struct Search {
    best: f64,
    non_finite: bool,
}

impl Search {
    /// Adam on log(‖F(u₁) − F(u₂)‖² / ‖u₁ − u₂‖²) from (u₁, u₂), step size `lr`.
    fn ascend(
        &mut self,
        map: &dyn SequenceMap,
        mut u1: Vec<Vec<f64>>,
        mut u2: Vec<Vec<f64>>,
        iterations: usize,
        lr: f64,
    ) {
        let horizon = u1.len();
        let m = map.input_dim();
        let n_var = 2 * horizon * m;
        let (mut mo, mut vo) = (vec![0.0; n_var], vec![0.0; n_var]);
        for it in 0..iterations {
            let y1 = map.apply(&u1);
            let y2 = map.apply(&u2);
            let num = sq_dist(&y1, &y2);
            let den = sq_dist(&u1, &u2);
            if !num.is_finite() || !den.is_finite() {
                self.non_finite = true;
                break;
            }
            if den <= 0.0 {
                break;
            }
            self.best = self.best.max((num / den).sqrt());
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
}
