//! Recurrent Equilibrium Networks (Revay, Wang & Manchester, "Recurrent equilibrium
//! networks: flexible dynamic models with guaranteed stability and robustness", IEEE TAC
//! 2023): the operator M1 of rPB, with its exact reverse-mode derivative.
//!
//! Every REN here is acyclic and has no biases. In implicit form ([`ImplicitModel`]):
//!   E ξ⁺ = F ξ + B1 w + B2 u,   v = C1 ξ + D11 w + D12 u,   w = tanh(Λ⁻¹ v),
//!   y = C2 ξ⁺ + D21 w + D22 u   ([`OutputConvention::UpdatedState`], the paper code's), or
//!   y = C2 ξ  + D21 w + D22 u   ([`OutputConvention::CurrentState`], the standard REN),
//! with D11 strictly lower triangular, so the equilibrium is explicit row by row.
//!
//! The folder holds one file per concept:
//! - [`contractive`]: the contractive direct parametrization (ℓp-stable for any parameters;
//!   the paper's M1);
//! - [`lipschitz`]: the Lipschitz (γ-) direct parametrization (incremental ℓ2 gain ≤ γ for
//!   any parameters; what Theorem 2 needs);
//! - [`compiled`]: the explicit model both produce **once per parameter update**, its time
//!   step, the step's VJP and the accumulation of parameter gradients over a horizon.
//!
//! The two parametrizations differ only in how the implicit matrices are built from their
//! free parameters; both read E, F, B1, C1, D11 and Λ off a positive definite H in blocks
//! [n | l | n], so the gradient of those blocks back to H is one function,
//! [`dh_from_implicit_grads`].

pub mod compiled;
pub mod contractive;
pub mod lipschitz;

pub use compiled::{CompiledRen, RenGrads, RenLaneTape, RenTape};
pub use contractive::{ContractiveParams, ContractiveRen};
pub use lipschitz::{LipschitzParams, LipschitzRen};

use crate::core::linalg::Matrix;
use serde::{Deserialize, Serialize};

/// Sizes of a REN: input u, output y, internal state ξ (n) and equilibrium layer w (l).
///
/// Serialised (checkpoints) under the names of the config and of `rpb export`: `ren_in`,
/// `ren_out`, `ren_state`, `ren_nl`; checkpoints of version 2 and before, which wrote
/// `input`, `output`, `state`, `nl`, are read too.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RenDims {
    #[serde(rename = "ren_in", alias = "input")]
    pub input: usize,
    #[serde(rename = "ren_out", alias = "output")]
    pub output: usize,
    #[serde(rename = "ren_state", alias = "state")]
    pub state: usize,
    #[serde(rename = "ren_nl", alias = "nl")]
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

/// Compares named parameter tensors with the expected shapes (computed, not allocated: a
/// checkpoint's dimensions are not trusted); an empty tensor matches any empty shape. `kind`
/// names the REN kind in the message.
pub(crate) fn check_tensor_shapes(
    kind: &str,
    have: &[(&'static str, &Matrix)],
    want: &[(usize, usize)],
) -> Result<(), String> {
    for ((name, have), &want) in have.iter().zip(want) {
        let both_empty = have.as_slice().is_empty() && want.0 * want.1 == 0;
        if have.shape() != want && !both_empty {
            return Err(format!(
                "{kind} parameter {name} is {}x{}, expected {}x{}",
                have.rows(),
                have.cols(),
                want.0,
                want.1
            ));
        }
    }
    Ok(())
}

/// Every matrix of a REN in implicit form, whatever its parametrization:
///   E ξ⁺ = F ξ + B1 w + B2 u,   v = C1 ξ + D11 w + D12 u,   w = tanh(Λ⁻¹ v),
///   y = C2 ξ(⁺) + D21 w + D22 u.
/// The contractive REN ([`ContractiveRen::implicit_model`]) and the Lipschitz REN
/// ([`LipschitzRen::implicit_model`]) differ only in how these are built from their free parameters; the time
/// stepping, its VJP and the pull-back to these matrices ([`CompiledRen::implicit_grads`]) are
/// shared.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ImplicitModel {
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
pub(crate) type ImplicitGrads = ImplicitModel;

/// The cotangent of H from those of the implicit matrices read off it: E = ½(H11 + ρ·H33 +
/// Y − Yᵀ), F = H31, B1 = H32, Λ = ½ diag(H22), D11 = −strict_lower(H22), C1 = −H21 (blocks
/// [n | l | n]; ρ = 1 for the Lipschitz REN). Only dH + dHᵀ matters to a symmetric H(·).
pub(crate) fn dh_from_implicit_grads(ig: &ImplicitGrads, n: usize, l: usize, rho: f64) -> Matrix {
    let mut dh = Matrix::zeros(2 * n + l, 2 * n + l);
    let mut half_de = ig.e.clone();
    half_de.scale(0.5);
    dh.add_block(0, 0, &half_de);
    half_de.scale(rho);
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
    dh
}

/// a + aᵀ.
pub(crate) fn sym_sum(a: &Matrix) -> Matrix {
    Matrix::from_fn(a.rows(), a.cols(), |i, j| a[(i, j)] + a[(j, i)])
}
