//! Certified bounds of the operator M's parts, and the numerical check of a REN's LMI.
//!
//! - The MLP M2: its output bound max_i Σⱼ |W_L,ij| sup|σ| + |b_L,i| (the hidden layers are
//!   bounded) and its Lipschitz constant Π‖W_k‖₂ · (sup σ')^(layers − 1), both of the trained
//!   parameters; also its Lipschitz constant in the first inputs alone (ŵ, with r held:
//!   W₁ restricted to those columns), which is what Theorem 2 needs, since it compares two
//!   trajectories with the same reference. For an MLP Lipschitz by construction
//!   ([`Mlp::lipschitz`]), the output bound that holds for *any* parameters.
//! - [`lmi_check`]: a REN LMI's smallest eigenvalue relative to ‖L‖, against a rounding
//!   floor, so that "holds" can be told from rounding noise.

use crate::core::linalg::{Matrix, spectral_norm};
use crate::core::mlp::Mlp;

/// Certified bounds of an MLP (with at least one hidden layer).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub(crate) struct MlpBounds {
    /// max over outputs of the bound on |yᵢ|.
    pub output_max: f64,
    /// Bound on the Euclidean norm of the output.
    pub output_norm: f64,
    /// Lipschitz constant (Euclidean norms), in the whole input.
    pub lipschitz: f64,
    /// Lipschitz constant in the first `first_inputs` inputs, the others held:
    /// ‖W₁[:, ..first_inputs]‖₂ · Πₖ₌₂ ‖Wₖ‖₂ · (sup σ')^(layers − 1) ≤ `lipschitz`.
    pub lipschitz_first: f64,
    pub first_inputs: usize,
}

/// Bounds of the MLP as evaluated (its effective parameters, see [`Mlp::effective`]);
/// `first_inputs` is the number of leading inputs of [`MlpBounds::lipschitz_first`] (ŵ's
/// dimension for M2, whose input is [ŵ, r]).
pub(crate) fn mlp_bounds(mlp: &Mlp, first_inputs: usize) -> Option<MlpBounds> {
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
    let slopes = slope.powi(mlp.layers.len() as i32 - 1);
    let norms: Vec<f64> = mlp
        .layers
        .iter()
        .map(|l| spectral_norm(&l.weight))
        .collect();
    let lipschitz = norms.iter().product::<f64>() * slopes;
    let w1 = &mlp.layers[0].weight;
    let first_inputs = first_inputs.min(w1.cols());
    let lipschitz_first = spectral_norm(&w1.block(0, 0, w1.rows(), first_inputs))
        * norms[1..].iter().product::<f64>()
        * slopes;
    Some(MlpBounds {
        output_max,
        output_norm,
        lipschitz,
        lipschitz_first,
        first_inputs,
    })
}

/// For an MLP Lipschitz by construction, a bound on max |yᵢ| that holds for *any* raw
/// parameters: every layer's [W | b] lies in the Frobenius ball of radius c, so row i of the
/// last layer gives Σⱼ |W_ij| sup|σ| + |b_i| ≤ √(n + 1) · max(sup|σ|, 1) · c (Cauchy–Schwarz,
/// n the last hidden width). `None` for an unconstrained MLP.
pub(crate) fn any_parameter_output_bound(mlp: &Mlp) -> Option<f64> {
    let c = mlp.layer_radius()?;
    let last = mlp.layers.last()?;
    if mlp.layers.len() < 2 {
        return None;
    }
    let n = last.weight.cols() as f64;
    Some((n + 1.0).sqrt() * mlp.activation.sup_abs().max(1.0) * c)
}

/// What the smallest eigenvalue of an LMI matrix L (which a parametrization makes positive
/// definite) says, relative to ‖L‖₂.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LmiStatus {
    /// λ_min / ‖L‖ above the rounding floor: positive definite.
    Holds,
    /// |λ_min| / ‖L‖ within the rounding floor: positive definite in exact arithmetic (the
    /// parametrization's), not distinguishable from singular in f64.
    WithinRounding,
    /// Below minus the floor (or not computable): not positive definite.
    Fails,
}

/// The check of a REN's LMI (see [`lmi_check`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct LmiCheck {
    /// Smallest eigenvalue of L.
    pub min_eigenvalue: f64,
    /// ‖L‖₂ (largest |eigenvalue|).
    pub norm: f64,
    /// λ_min / ‖L‖₂.
    pub relative_min_eigenvalue: f64,
    /// 8 d ε for a d × d matrix: the relative rounding of forming L and of the symmetric
    /// eigensolver's backward error, under the usual error model (not interval arithmetic).
    pub relative_rounding_floor: f64,
    pub status: LmiStatus,
    /// `status` is [`LmiStatus::Holds`].
    pub holds: bool,
}

/// Classifies the smallest eigenvalue `min_eigenvalue` of the LMI matrix `l`.
pub(crate) fn lmi_check(l: &Matrix, min_eigenvalue: f64) -> LmiCheck {
    let norm = spectral_norm(l);
    let relative = min_eigenvalue / norm;
    let floor = 8.0 * l.rows() as f64 * f64::EPSILON;
    let status = if relative > floor {
        LmiStatus::Holds
    } else if relative >= -floor {
        LmiStatus::WithinRounding
    } else {
        // Including NaN (an eigensolver failure).
        LmiStatus::Fails
    };
    LmiCheck {
        min_eigenvalue,
        norm,
        relative_min_eigenvalue: relative,
        relative_rounding_floor: floor,
        status,
        holds: status == LmiStatus::Holds,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mlp::Activation;
    use crate::core::rng::Rng;

    #[test]
    fn mlp_bounds_hold_against_random_probes() {
        let mut rng = Rng::seed_from_u64(4);
        for act in [Activation::Sigmoid, Activation::Tanh] {
            let m = Mlp::random(&[6, 9, 7, 3], act, 1.5, &mut rng);
            let b = mlp_bounds(&m, 4).unwrap();
            assert!(b.lipschitz_first <= b.lipschitz * (1.0 + 1e-12));
            let c = m.compile();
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
                assert!(crate::core::linalg::norm2(&y1) <= b.output_norm);
                assert!(y1.iter().all(|v| v.abs() <= b.output_max));
                let dy: Vec<f64> = y1.iter().zip(&y2).map(|(a, b)| a - b).collect();
                assert!(
                    crate::core::linalg::norm2(&dy)
                        <= b.lipschitz * crate::core::linalg::norm2(&dx) * (1.0 + 1e-12)
                );
                // A change of the first 4 inputs only.
                let mut x3 = x.clone();
                for (a, d) in x3[..4].iter_mut().zip(&dx) {
                    *a += d;
                }
                let dy: Vec<f64> = y1.iter().zip(eval(&x3)).map(|(a, b)| a - b).collect();
                assert!(
                    crate::core::linalg::norm2(&dy)
                        <= b.lipschitz_first * crate::core::linalg::norm2(&dx[..4]) * (1.0 + 1e-12)
                );
            }
        }
    }

    /// The restriction to the first inputs uses exactly their columns: a network that reads
    /// its last inputs through large weights and its first ones through small ones has a
    /// small `lipschitz_first` and a large `lipschitz`.
    #[test]
    fn lipschitz_in_the_first_inputs_uses_only_their_columns() {
        let mut rng = Rng::seed_from_u64(9);
        let mut m = Mlp::random(&[6, 5, 3], Activation::Tanh, 1.0, &mut rng);
        for i in 0..5 {
            for j in 0..6 {
                m.layers[0].weight[(i, j)] = if j < 2 { 1e-3 } else { 10.0 } * rng.normal();
            }
        }
        let b = mlp_bounds(&m, 2).unwrap();
        let w1 = &m.layers[0].weight;
        let want = spectral_norm(&w1.block(0, 0, 5, 2)) * spectral_norm(&m.layers[1].weight);
        assert!(
            (b.lipschitz_first - want).abs() <= 1e-12 * want,
            "{b:?} vs {want}"
        );
        assert!(b.lipschitz_first < 1e-2 * b.lipschitz, "{b:?}");
    }

    #[test]
    fn any_parameter_output_bound_holds_for_huge_raw_parameters() {
        let mut rng = Rng::seed_from_u64(5);
        let mut m = Mlp::random(&[12, 15, 20, 14, 4], Activation::Sigmoid, 50.0, &mut rng);
        assert_eq!(any_parameter_output_bound(&m), None);
        m.lipschitz = Some(1.0);
        let any = any_parameter_output_bound(&m).unwrap();
        // c = (1 / (1/4)³)^(1/4) = √8 and √15 · c = 10.954…: configs/mountain_certified.toml.
        assert!((any - 15f64.sqrt() * 8f64.sqrt()).abs() < 1e-12, "{any}");
        let trained = mlp_bounds(&m, 8).unwrap();
        assert!(trained.output_max <= any, "{} > {any}", trained.output_max);
        assert!(trained.lipschitz <= 1.0 + 1e-12, "{trained:?}");
    }

    #[test]
    fn lmi_check_tells_holds_from_rounding_noise() {
        let l = Matrix::from_fn(3, 3, |i, j| if i == j { [4.0, 2.0, 1e-3][i] } else { 0.0 });
        let c = lmi_check(&l, 1e-3);
        assert_eq!(c.status, LmiStatus::Holds);
        assert!(c.holds && (c.relative_min_eigenvalue - 2.5e-4).abs() < 1e-15);
        assert_eq!(lmi_check(&l, 1e-16).status, LmiStatus::WithinRounding);
        assert_eq!(lmi_check(&l, -1e-16).status, LmiStatus::WithinRounding);
        assert_eq!(lmi_check(&l, -1e-9).status, LmiStatus::Fails);
        assert_eq!(lmi_check(&l, f64::NAN).status, LmiStatus::Fails);
        assert!(!lmi_check(&l, 1e-16).holds);
    }
}
