//! α(M), the incremental gain of the controller's operator M = a · M1 ⊙ M2 as Theorem 2
//! needs it: M1's LMI, gain and saturation bound, M2's output bound and Lipschitz constants
//! in ŵ and in [ŵ, r], α(M) of the trained parameters and for any parameters, and the
//! empirical lower estimate beside them.

use super::bounds::{
    LmiCheck, LmiStatus, MlpBounds, any_parameter_output_bound, lmi_check, mlp_bounds,
};
use super::maps::ControllerMap;
use super::{Quantity, SearchSettings};
use crate::core::controller::{Controller, M1, Variant};
use crate::core::gain::empirical_gain;
use crate::core::plant::Plant;
use crate::core::rng::Rng;

/// What the certificate says of M1: its kind, its parametrization's LMI, its gain and its
/// output bound.
pub(super) struct M1Quantities {
    pub kind: Option<&'static str>,
    pub lmi: Option<LmiCheck>,
    pub gain: Quantity,
    pub bound: Quantity,
}

/// M1's quantities; an LMI within its rounding floor adds a note.
pub(super) fn m1_quantities(controller: &Controller, notes: &mut Vec<String>) -> M1Quantities {
    let (kind, lmi, gamma) = match &controller.ren {
        Some(M1::Contractive(r)) => {
            let (l, ev) = r.lmi();
            (Some("contractive"), Some(lmi_check(&l, ev)), None)
        }
        Some(M1::Lipschitz(r)) => {
            let (l, ev) = r.lmi();
            (Some("lipschitz"), Some(lmi_check(&l, ev)), Some(r.gamma))
        }
        None => (None, None, None),
    };
    if let Some(c) = lmi
        && c.status == LmiStatus::WithinRounding
    {
        notes.push(format!(
            "the REN's LMI is positive definite by construction, but its smallest eigenvalue relative to ‖L‖ ({:.3e}) is within the rounding floor {:.3e}: f64 cannot tell it from singular",
            c.relative_min_eigenvalue, c.relative_rounding_floor
        ));
    }
    let gain = match (kind, lmi, gamma) {
        (None, _, _) => Quantity::not_available("no M1 (the base controller alone)"),
        (Some("contractive"), _, _) => Quantity::not_available(
            "a contractive REN certifies contraction (hence ℓp-stability), not an incremental gain: use controller.m1 = \"lipschitz\" for Theorem 2",
        ),
        (_, Some(c), _) if c.status == LmiStatus::Fails => Quantity::not_available(format!(
            "the γ-IQC LMI check failed (λ_min/‖L‖ = {:.3e}): γ is not certified",
            c.relative_min_eigenvalue
        )),
        (_, _, Some(g)) => Quantity::bound(
            g,
            "γ of the γ-REN: its direct parametrization makes the γ-IQC LMI hold for any parameters (checked numerically, see lmi)",
        ),
        _ => Quantity::not_available("no certified gain of M1"),
    };
    let bound = match controller.m1_bound {
        Some(bound) => Quantity::bound(
            bound,
            "M1's output is saturated as A·tanh(y/A): |M1| < A for any parameters, and 1-Lipschitz",
        ),
        None => Quantity::not_available("M1 is not saturated (no controller.m1_bound)"),
    };
    M1Quantities {
        kind,
        lmi,
        gain,
        bound,
    }
}

/// What the certificate says of the MLP M2: its bounds, and the quantities made of them.
pub(super) struct M2Quantities {
    pub bounds: Option<MlpBounds>,
    /// |M2|∞ ≤ B.
    pub bound: Quantity,
    /// L2, in ŵ (the reference held).
    pub lipschitz: Quantity,
    /// In the whole input [ŵ, r].
    pub lipschitz_all_inputs: Quantity,
}

pub(super) fn m2_quantities(controller: &Controller, state_dim: usize) -> M2Quantities {
    let m2 = controller
        .mlp
        .as_ref()
        .and_then(|mlp| mlp_bounds(mlp, state_dim));
    let no_mlp = || Quantity::not_available("no bounded MLP M2");
    let bound = m2.map_or_else(no_mlp, |b| {
        Quantity::bound(
            b.output_max,
            "max_i Σ_j |W_L,ij|·sup|σ| + |b_L,i| of the trained parameters",
        )
    });
    let lipschitz = m2.map_or_else(no_mlp, |b| {
        Quantity::bound(
            b.lipschitz_first,
            format!(
                "‖W₁[:, ŵ]‖₂ · Π_k ‖W_k‖₂ · (sup σ')^(layers − 1) over the {} ŵ columns of the first layer, r held: Theorem 2 compares trajectories with the same reference",
                b.first_inputs
            ),
        )
    });
    let lipschitz_all_inputs = m2.map_or_else(no_mlp, |b| {
        Quantity::bound(
            b.lipschitz,
            "Π_k ‖W_k‖₂ · (sup σ')^(layers − 1), in the whole input [ŵ, r]",
        )
    });
    M2Quantities {
        bounds: m2,
        bound,
        lipschitz,
        lipschitz_all_inputs,
    }
}

/// α(M) of the trained parameters: 0 (base), a·γ (bPB), a·(B·γ + A·L2) (rPB).
pub(super) fn m_gain(
    controller: &Controller,
    m1_gain: &Quantity,
    m2: &M2Quantities,
    a: f64,
) -> Quantity {
    match controller.variant {
        Variant::Base => Quantity::exact(0.0, "δ = 0"),
        Variant::Bpb => match m1_gain.value {
            Some(g) => Quantity::bound(a * g, "a·γ"),
            None => Quantity::not_available(m1_gain.how.clone()),
        },
        Variant::Rpb => match (m1_gain.value, controller.m1_bound, m2.bounds) {
            (Some(g), Some(bound_a), Some(b)) => Quantity::bound(
                a * (b.output_max * g + bound_a * b.lipschitz_first),
                "a·(B·γ + A·L2), L2 in ŵ: δ₁ − δ₂ = a((M1₁ − M1₂) ⊙ M2₁ + M1₂ ⊙ (M2₁ − M2₂)) with |M2| ≤ B, |M1| ≤ A",
            ),
            (Some(_), None, _) => Quantity::not_available(
                "M1 is not bounded (no controller.m1_bound), so the product M1 ⊙ M2 has no certified gain",
            ),
            (None, _, _) => Quantity::not_available(m1_gain.how.clone()),
            (Some(_), Some(_), None) => Quantity::not_available("no bounded MLP M2"),
        },
    }
}

/// α(M) for any parameters: a·γ for bPB with a γ-REN; a·(B·γ + A·L) for rPB with a γ-REN
/// saturated at A and an M2 that is L-Lipschitz by construction (then B ≤ √(n + 1)·c for any
/// parameters, see [`any_parameter_output_bound`], and its Lipschitz constant in ŵ is ≤ L).
pub(super) fn any_parameter_gain(controller: &Controller, m1_gain: &Quantity, a: f64) -> Quantity {
    let Some(g) = m1_gain.value else {
        return Quantity::not_available(m1_gain.how.clone());
    };
    match controller.variant {
        Variant::Base => Quantity::exact(0.0, "δ = 0"),
        Variant::Bpb => Quantity::bound(a * g, "a·γ, for any parameters"),
        Variant::Rpb => {
            let mlp = controller.mlp.as_ref();
            match (
                controller.m1_bound,
                mlp.and_then(|m| m.lipschitz),
                mlp.and_then(any_parameter_output_bound),
            ) {
                (Some(bound_a), Some(l), Some(b)) => Quantity::bound(
                    a * (b * g + bound_a * l),
                    format!(
                        "a·(B·γ + A·L) for any parameters: M2 is {l}-Lipschitz by construction (in ŵ too) and B ≤ √(n + 1)·c = {b:.6}"
                    ),
                ),
                (None, _, _) => {
                    Quantity::not_available("M1 is not bounded (no controller.m1_bound)")
                }
                _ => Quantity::not_available(
                    "M2 is not Lipschitz by construction (no controller.m2_lipschitz): the bound holds for the trained parameters only",
                ),
            }
        }
    }
}

/// The empirical lower estimate of α(M), the reference held at each of `references`.
pub(super) fn estimate_m<P: Plant>(
    controller: &Controller,
    model: &P,
    references: &[Vec<f64>],
    search: &SearchSettings,
) -> Quantity {
    if controller.variant == Variant::Base {
        return Quantity::exact(0.0, "δ = 0");
    }
    let mut rng = Rng::seed_from_u64(search.seed);
    let compiled = controller.compile();
    let refs: Vec<Vec<f64>> = if references.is_empty() {
        vec![vec![0.0; model.reference_dim()]]
    } else {
        references.to_vec()
    };
    let mut best = 0.0f64;
    for r in &refs {
        let map = ControllerMap {
            compiled: &compiled,
            state_dim: model.state_dim(),
            r: r.clone(),
        };
        let est = empirical_gain(
            &map,
            search.horizon,
            search.restarts,
            search.iterations,
            &mut rng,
        );
        if est.non_finite {
            return Quantity::not_available("M's output was not finite for some inputs");
        }
        best = best.max(est.ratio);
    }
    Quantity::estimate(
        best,
        format!(
            "gradient ascent over ŵ pairs of {} steps, r held at each of {} test references, {} random starts: a lower estimate, not a bound",
            search.horizon,
            refs.len(),
            search.restarts
        ),
    )
}
