//! Theorem 2's condition α(M) < α_Δ⁻¹ (α(Fˣ) + 1)⁻¹: its limit (a bound only when every
//! input is a bound of the true plant), and the verdict with the reason it rests on.

use super::{MismatchGain, PlantGain, Quantity, Scope};
use serde::Serialize;

/// What the certificate concludes about Theorem 2's condition α(M) < α_Δ⁻¹ (α(Fˣ) + 1)⁻¹.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The condition holds and every quantity in it is a bound (α(Fˣ) for the true plant or
    /// every member of its family): tracking is kept on the true plant.
    Certified,
    /// The condition holds with the numbers at hand, but at least one of α(Fˣ), α_Δ is an
    /// estimate (or α(Fˣ) is the model's): not a guarantee.
    HoldsWithEstimates,
    /// The condition does not hold with a certified α(M): Theorem 2 promises nothing.
    Fails,
    /// The condition cannot be checked or says nothing: no mismatch given, α_Δ unbounded or
    /// not available, no certified α(M), or the proof's assumptions fail.
    NotApplicable,
}

impl Verdict {
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Certified => "certified",
            Verdict::HoldsWithEstimates => "holds_with_estimates",
            Verdict::Fails => "fails",
            Verdict::NotApplicable => "not_applicable",
        }
    }
}

/// The Theorem 2 part of a certificate.
pub(super) struct Theorem2 {
    pub limit: Quantity,
    pub margin: Option<f64>,
    pub verdict: Verdict,
    pub reason: String,
}

pub(super) fn theorem2(
    m_gain: &Quantity,
    plant: &PlantGain,
    mismatch: Option<&MismatchGain>,
    notes: &[String],
) -> Theorem2 {
    let not_applicable = |limit: Quantity, reason: String| Theorem2 {
        limit,
        margin: None,
        verdict: Verdict::NotApplicable,
        reason,
    };
    let (mm, limit, estimated) = match theorem2_limit(plant, mismatch, notes) {
        Ok(found) => found,
        Err((limit, reason)) => return not_applicable(limit, reason),
    };
    if let Some(why) = &mm.inapplicable {
        return not_applicable(limit, format!("Theorem 2's proof does not apply: {why}"));
    }
    let Some(am) = m_gain.value.filter(|_| m_gain.is_bound()) else {
        return not_applicable(limit, format!("no certified α(M): {}", m_gain.how));
    };
    let Some(lim) = limit.value else {
        return not_applicable(limit, "the limit is not finite".into());
    };
    let (verdict, reason) = verdict(am, lim, &estimated);
    Theorem2 {
        limit,
        margin: Some(lim - am),
        verdict,
        reason,
    }
}

/// The limit α_Δ⁻¹ (α(Fˣ) + 1)⁻¹ of Theorem 2, with the mismatch it is of and what in it is
/// not a bound (empty: every input is a bound); `Err` (the limit as reported, and why) when
/// it cannot be formed.
fn theorem2_limit<'a>(
    plant: &PlantGain,
    mismatch: Option<&'a MismatchGain>,
    notes: &[String],
) -> Result<(&'a MismatchGain, Quantity, Vec<String>), (Quantity, String)> {
    let Some(mm) = mismatch else {
        return Err((
            Quantity::not_available("no mismatch given"),
            "no model mismatch given: pass --mismatch SPEC (a true plant) or --mismatch-gain α_Δ"
                .into(),
        ));
    };
    let Some(ad) = mm.gain.value else {
        return Err((
            Quantity::not_available("α_Δ is not available"),
            format!("α_Δ is not available: {}", mm.gain.how),
        ));
    };
    if ad == 0.0 {
        return Err((
            Quantity::not_available("unbounded: α_Δ = 0"),
            "α_Δ = 0: the true plant acts as the model, so Theorem 1 (tracking for any parameters) applies without Theorem 2".into(),
        ));
    }
    let Some(af) = plant.gain.value else {
        return Err((
            Quantity::not_available("α(Fˣ) is not available"),
            format!("α(Fˣ) is not available: {}", plant.gain.how),
        ));
    };
    let limit_value = 1.0 / (ad * (af + 1.0));
    let estimated = estimated_inputs(&mm.gain, plant, notes);
    let limit = if estimated.is_empty() {
        Quantity::bound(
            limit_value,
            "α_Δ⁻¹ (α(Fˣ) + 1)⁻¹ from bounds of α_Δ and α(Fˣ): a lower bound of the true limit",
        )
    } else {
        Quantity::estimate(
            limit_value,
            format!(
                "α_Δ⁻¹ (α(Fˣ) + 1)⁻¹ with {}: not a bound of the true limit",
                estimated.join(", ")
            ),
        )
    };
    Ok((mm, limit, estimated))
}

/// What makes the limit other than a bound of the true plant's: an estimated α_Δ or α(Fˣ),
/// an α(Fˣ) of the model only, a bound below its estimate.
fn estimated_inputs(mismatch_gain: &Quantity, plant: &PlantGain, notes: &[String]) -> Vec<String> {
    let mut estimated = Vec::new();
    if !mismatch_gain.is_bound() {
        estimated.push(format!("α_Δ is {}", mismatch_gain.kind.label()));
    }
    if !plant.gain.is_bound() {
        estimated.push(format!("α(Fˣ) is {}", plant.gain.kind.label()));
    } else if plant.scope == Scope::Model {
        estimated.push(
            "α(Fˣ) is certified for the model, not for the true plant (unknown: pass --mismatch SPEC or --plant-gain)".into(),
        );
    }
    if notes.iter().any(|n| n.contains("one of them is wrong")) {
        estimated.push("a bound is below its estimate".into());
    }
    estimated
}

/// The verdict on α(M) ≤ `am` against the limit `lim`, and why.
fn verdict(am: f64, lim: f64, estimated: &[String]) -> (Verdict, String) {
    if am >= lim {
        (
            Verdict::Fails,
            format!(
                "the certified α(M) ≤ {am:.6} is not below the limit {lim:.6}: the condition fails, and Theorem 2 promises nothing"
            ),
        )
    } else if estimated.is_empty() {
        (
            Verdict::Certified,
            format!(
                "α(M) ≤ {am:.6} < {lim:.6} ≤ α_Δ⁻¹ (α(Fˣ) + 1)⁻¹, every quantity a bound: tracking is kept on the true plant"
            ),
        )
    } else {
        (
            Verdict::HoldsWithEstimates,
            format!(
                "α(M) ≤ {am:.6} < {lim:.6}, but {}: not a guarantee",
                estimated.join("; ")
            ),
        )
    }
}
