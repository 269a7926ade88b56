//! α_Δ: the incremental ℓ2 gain of the model mismatch Δ = F − F̂ (the true plant's step minus
//! the model's, at the same state, offset and reference), and whether Theorem 2's proof
//! applies to it at all.
//!
//! For the robots, Δ acts on the velocity components only; per axis, at the same
//! (x, v, δ, r) and with the model's constants marked ^,
//!
//! ```text
//!   Δ_q = (h/m)(−k p − b q − b2 tanh q − F) − (h/m̂)(−k̂ p − b̂ q − b̂2 tanh q − F),
//! ```
//!
//! with F = K_p x + K_i v⁺ and v⁺ = v + r + δ − p the integrator's state (Δk = k − k̂ etc.).
//! - A **mass** mismatch makes Δ contain h(1/m − 1/m̂)·K_i v⁺, and v⁺ sums the past inputs:
//!   α_Δ is unbounded (a constant input increment gives an output increment that grows
//!   linearly with time), so Theorem 2 says nothing, whatever α(M) is.
//! - With the same mass, Δ is static in x: an increment is −(h/m)(Δk Δp + (Δb + σ Δb2) Δq)
//!   per axis, σ ∈ [0, 1] tanh's mean slope, so
//!   α_Δ = (h/m) √(Δk² + max(|Δb|, |Δb + Δb2|)²) exactly (the supremum: σ → 1 for small
//!   velocities, σ → 0 for large ones); for drag alone, h|Δb2|/m.
//! - The proof of Theorem 2 compares with the trajectory that tracks the reference exactly,
//!   with ŵ_ref = Δ along it, and needs M(ŵ_ref) = 0. At rest on a constant reference
//!   (q = 0) the damping and drag terms vanish, and M(0) = 0 (no biases in M1's path); a
//!   **spring** mismatch leaves ŵ_ref = −(hΔk/m)·r ≠ 0, so the proof does not apply.
//!
//! Other plant kinds get an empirical estimate, labelled as one. An estimate is also given
//! beside the exact value (and beside "unbounded": it grows with the horizon).

use super::SearchSettings;
use super::maps::MismatchMap;
use super::quantity::{Quantity, short_number};
use crate::core::gain::empirical_gain;
use crate::core::plant::BuiltinPlant;
use crate::core::rng::Rng;
use serde::Serialize;

/// α_Δ as `rpb certify` reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MismatchGain {
    /// What the mismatch is, in words.
    pub of: String,
    /// What Theorem 2 uses: exact, given, or an estimate; not available when unbounded.
    pub gain: Quantity,
    /// An empirical lower estimate beside it (when the true plant is known).
    pub estimate: Option<Quantity>,
    /// Why Theorem 2's proof does not apply to this mismatch even with a finite α_Δ.
    pub inapplicable: Option<String>,
}

/// α_Δ given by the user (`--mismatch-gain`).
pub fn given(value: f64) -> MismatchGain {
    MismatchGain {
        of: "a mismatch of the given gain (the true plant is not known)".into(),
        gain: Quantity::given(value, "--mismatch-gain: a bound on the user's word"),
        estimate: None,
        inapplicable: None,
    }
}

/// The empirical lower estimate of α_Δ over input pairs [x; δ] of `plant_horizon` steps.
pub fn estimate(
    model: &BuiltinPlant,
    true_plant: &BuiltinPlant,
    r: &[f64],
    search: &SearchSettings,
) -> Quantity {
    let map = MismatchMap {
        plant: true_plant,
        model,
        r: r.to_vec(),
    };
    let mut rng = Rng::derived(search.seed, "certify/mismatch_gain");
    let est = empirical_gain(
        &map,
        search.plant_horizon,
        search.restarts,
        search.iterations,
        &mut rng,
    );
    if est.non_finite {
        return Quantity::not_available(
            "the mismatch map's output overflowed for some inputs: no estimate",
        );
    }
    Quantity::estimate(
        est.ratio,
        format!(
            "gradient ascent over input pairs [x; δ] of {} steps from {} random starts: a lower estimate, not a bound",
            search.plant_horizon, search.restarts
        ),
    )
}

/// What is known of the mismatch between the controller's model and a given true plant.
pub fn of_plants(
    model: &BuiltinPlant,
    true_plant: &BuiltinPlant,
    r: &[f64],
    search: &SearchSettings,
) -> MismatchGain {
    let estimate = estimate(model, true_plant, r, search);
    let of = describe(model, true_plant);
    let (Some(nom), Some(tru)) = (model.as_robots(), true_plant.as_robots()) else {
        return from_estimate(of, estimate);
    };
    let same_controller =
        nom.agents() == tru.agents() && nom.k_p() == tru.k_p() && nom.k_i() == tru.k_i();
    let (pn, pt) = (nom.physics(), tru.physics());
    if !same_controller || pn.h != pt.h {
        return from_estimate(of, estimate);
    }
    if pn.mass != pt.mass && tru.k_i().as_slice().iter().any(|&x| x != 0.0) {
        return MismatchGain {
            of,
            gain: Quantity::not_available(
                "unbounded: with a mass mismatch Δ contains h(1/m − 1/m̂)·K_i·v⁺, and the integrator state v⁺ sums the past inputs, so an output increment grows with time for a constant input increment (the estimate grows with the horizon); Theorem 2 does not apply, whatever α(M) is",
            ),
            estimate: Some(estimate),
            inapplicable: None,
        };
    }
    if pn.mass != pt.mass {
        // No integral action: Δ is static but involves the force; not worked out here.
        return from_estimate(of, estimate);
    }
    let (dk, db, db2) = (pt.k - pn.k, pt.b - pn.b, pt.b2 - pn.b2);
    let c = db.abs().max((db + db2).abs());
    let value = pt.h / pt.mass * (dk * dk + c * c).sqrt();
    let how = if dk == 0.0 && db == 0.0 {
        "exact: h|b2 − b̂2|/m for a drag-only mismatch (Δ = −h(b2 − b̂2)/m·tanh(q) is static, tanh is 1-Lipschitz, and its slope reaches 1 at q = 0)".to_string()
    } else {
        "exact: (h/m)·√(Δk² + max(|Δb|, |Δb + Δb2|)²) for a mismatch of the same mass (Δ is static in x; the supremum over tanh's slopes in [0, 1])".to_string()
    };
    MismatchGain {
        of,
        gain: Quantity::exact(value, how),
        estimate: Some(estimate),
        inapplicable: (dk != 0.0).then(|| {
            format!(
                "a spring mismatch (Δk = {dk}) leaves ŵ_ref = −(hΔk/m)·r ≠ 0 on the trajectory that tracks a constant reference r ≠ 0, so the proof's M(ŵ_ref) = 0 fails"
            )
        }),
    }
}

fn from_estimate(of: String, estimate: Quantity) -> MismatchGain {
    let gain = match estimate.value {
        Some(v) => Quantity::estimate(
            v,
            format!(
                "no closed form for this mismatch in rpb: the estimate is used ({})",
                estimate.how
            ),
        ),
        None => estimate.clone(),
    };
    MismatchGain {
        of,
        gain,
        estimate: Some(estimate),
        inapplicable: None,
    }
}

/// The constants that differ, e.g. "mass 1 → 1.3, b2 0.1 → 0.13".
fn describe(model: &BuiltinPlant, true_plant: &BuiltinPlant) -> String {
    let changes: Vec<String> = model
        .parameter_names()
        .iter()
        .filter_map(|n| {
            let (a, b) = (model.parameter(n)?, true_plant.parameter(n)?);
            (a != b).then(|| format!("{n} {} → {}", short_number(a), short_number(b)))
        })
        .collect();
    if changes.is_empty() {
        "none: the true plant is the model".into()
    } else {
        format!("true plant: {}", changes.join(", "))
    }
}
