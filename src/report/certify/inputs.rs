//! What M1's and M2's further inputs (`controller.m1_inputs`, `controller.m2_inputs`) change
//! in a certificate, kept apart from the rest of `rpb certify`.
//!
//! - **A reference-aware M1** ([Δr]): α(M) stays a gain with respect to ŵ — Δr is exogenous,
//!   the same in both trajectories that Theorem 2's proof compares (they share the
//!   reference), and a γ-REN's bound on the gain of [ŵ, Δr] ↦ M1 bounds the gain in ŵ with Δr
//!   held; the bounds and the empirical search (which holds r, hence Δr) are unchanged. But
//!   the proof needs M(ŵ_ref) = 0 on the trajectory that tracks the reference exactly, and
//!   M1(0, Δr) ≠ 0 (Δr₀ = r₀, and every switch of a waypoint reference): the verdict is
//!   `not_applicable` with that reason, whatever the numbers, never `certified`.
//! - **An M2 that sees the relative positions**: δ is then a feedback of the state through M2,
//!   and M is not an operator of ŵ (and r) alone: α(M) has no meaning, neither bound nor
//!   estimate is computed, and the verdict is `not_applicable`.

use super::Quantity;
use super::theorem2::{Theorem2, Verdict};
use crate::core::controller::{Controller, Variant};

const REFERENCE_CHANGE: &str = "M1 receives the reference's change Δr (controller.m1_inputs = [\"w_hat\", \"reference_change\"]): M1(0, Δr) ≠ 0 (Δr₀ = r₀, and an impulse at every switch), so M does not map the reconstruction ŵ_ref of the trajectory that tracks the reference exactly to 0, which Theorem 2's proof needs; α(M) above is with respect to ŵ, Δr held (exogenous), and the condition is not checked";

const RELATIVE_POSITIONS: &str = "M2 receives the robots' relative positions (controller.m2_inputs): δ is a feedback of the state, so M is not an operator of ŵ alone and has no incremental gain α(M) in ŵ";

/// Why `controller`'s M is not an operator of ŵ (and r) alone, if it is not.
pub(super) fn not_an_operator_of_w_hat(controller: &Controller) -> Option<&'static str> {
    (controller.variant == Variant::Rpb && controller.m2_inputs.relative_positions)
        .then_some(RELATIVE_POSITIONS)
}

/// α(M) (bound, any-parameter bound or estimate) of `controller`: `computed` unless M is not
/// an operator of ŵ, then not available with the reason.
pub(super) fn m_gain(controller: &Controller, computed: impl FnOnce() -> Quantity) -> Quantity {
    match not_an_operator_of_w_hat(controller) {
        Some(why) => Quantity::not_available(why),
        None => computed(),
    }
}

/// Why Theorem 2's proof does not cover `controller`'s further inputs, if it does not.
pub(super) fn why_not_covered(controller: &Controller) -> Option<&'static str> {
    if controller.variant == Variant::Base {
        return None;
    }
    not_an_operator_of_w_hat(controller).or(controller
        .m1_inputs
        .reference_change
        .then_some(REFERENCE_CHANGE))
}

/// The Theorem 2 part of the certificate of `controller`: unchanged unless M1 or M2 has
/// further inputs, then `not_applicable` (the limit is kept, the margin dropped).
pub(super) fn theorem2_for(controller: &Controller, t2: Theorem2) -> Theorem2 {
    match why_not_covered(controller) {
        None => t2,
        Some(why) => Theorem2 {
            limit: t2.limit,
            margin: None,
            verdict: Verdict::NotApplicable,
            reason: format!("Theorem 2's proof does not apply: {why}"),
        },
    }
}
