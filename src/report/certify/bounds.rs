//! Certified bounds of the operator M's parts that hold for any parameters: the MLP's
//! output bound max_i Σⱼ |W_L,ij| sup|σ| + |b_L,i| (the hidden layers are bounded) and its
//! Lipschitz constant Π‖W_k‖₂ · (sup σ')^(layers − 1).

use crate::core::linalg::spectral_norm;
use crate::core::mlp::Mlp;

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
            let b = mlp_bounds(&m).unwrap();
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
            }
        }
    }
}
