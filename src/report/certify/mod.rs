//! `rpb certify`: the guarantees a user can check for a trained controller — certified
//! bounds, each beside an empirical *lower* estimate of the same quantity, and the
//! model-mismatch condition of Theorem 2 with a verdict that says what it rests on.
//!
//! Every number is a [`Quantity`]: a bound (certified by rpb), exact, given by the user, an
//! estimate (search or simulation: never a bound), or not available with the reason.
//! - The REN's LMI (contraction, or the γ-IQC LMI of a Lipschitz REN) is checked numerically:
//!   its smallest eigenvalue relative to ‖L‖, against a rounding floor ([`bounds::lmi_check`]).
//! - [`bounds`]: the MLP's output bound B and its Lipschitz constant L2 *in ŵ* (Theorem 2
//!   compares trajectories with the same reference), hence α(M) ≤ a (B γ + A L2) for rPB
//!   with a γ-REN saturated at A, and a·γ for bPB.
//! - [`plant_gain`]: α(Fˣ) of the true plant (or every member of the run's plant family, or
//!   the model), certified by a Lur'e LMI where the plant kind has one.
//! - [`mismatch`]: α_Δ, exact for the robots with the same mass, unbounded for a mass
//!   mismatch, else estimated.
//! - [`maps`]: M, Fˣ and Δ as sequence maps for the empirical searches ([`crate::core::gain`]).
//!
//! The verdict ([`Verdict`]) is "certified" only when α(M), α(Fˣ) and α_Δ are all bounds
//! (α(Fˣ) for the true plant) and α(M) < α_Δ⁻¹ (α(Fˣ) + 1)⁻¹.

pub mod bounds;
mod inputs;
pub mod maps;
pub mod mismatch;
pub mod plant_gain;
pub mod quantity;

pub use mismatch::MismatchGain;
pub use plant_gain::{PlantGain, Scope, SolverReport};
pub use quantity::{Kind, Quantity};

use crate::core::controller::{Controller, M1, Variant};
use crate::core::gain::empirical_gain;
use crate::core::plant::Plant;
use crate::core::rng::Rng;
use bounds::{LmiCheck, LmiStatus, any_parameter_output_bound, lmi_check, mlp_bounds};
use maps::ControllerMap;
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

/// What `rpb certify` reports (and writes as JSON).
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    /// "rpb-certificate": marks the file as rpb's (it is replaced only then).
    pub format: &'static str,
    /// 2 since every number carries its kind.
    pub version: u32,
    pub variant: String,
    /// "contractive" or "lipschitz".
    pub m1_kind: Option<String>,
    /// The LMI the REN's parametrization makes positive definite (the contraction LMI, or
    /// the γ-IQC LMI of a Lipschitz REN), checked numerically.
    pub lmi: Option<LmiCheck>,
    /// Incremental ℓ2 gain of M1 (γ for a Lipschitz REN).
    pub m1_gain: Quantity,
    /// |M1|∞ ≤ A (its saturation bound).
    pub m1_bound: Quantity,
    /// |M2|∞ ≤ B.
    pub m2_bound: Quantity,
    /// L2: the Lipschitz constant of M2 in ŵ, the reference held (what Theorem 2 needs).
    pub m2_lipschitz: Quantity,
    /// The Lipschitz constant of M2 in its whole input [ŵ, r] (for reference).
    pub m2_lipschitz_all_inputs: Quantity,
    /// α(M) of the trained parameters: a·γ (bPB), a·(B·γ + A·L2) (rPB).
    pub m_gain: Quantity,
    /// α(M) for any parameters of the architecture, where it has such a bound.
    pub m_gain_any_parameters: Quantity,
    /// The empirical lower estimate of α(M).
    pub m_gain_estimate: Quantity,
    /// Which plant α(Fˣ) is of, in words and as a scope.
    pub plant_gain_of: String,
    pub plant_gain_scope: Scope,
    /// α(Fˣ) as Theorem 2 uses it (the bound where there is one), and the estimate beside it.
    pub plant_gain: Quantity,
    pub plant_gain_estimate: Quantity,
    pub plant_gain_solver: Option<SolverReport>,
    /// The mismatch, in words (`null`: none given).
    pub mismatch: Option<String>,
    /// α_Δ as Theorem 2 uses it, and an estimate beside it where the true plant is known.
    pub mismatch_gain: Quantity,
    pub mismatch_gain_estimate: Option<Quantity>,
    /// α_Δ⁻¹ (α(Fˣ) + 1)⁻¹, the largest α(M) Theorem 2 allows (a bound: a lower bound of the
    /// true limit, computed from upper bounds).
    pub theorem2_limit: Quantity,
    /// limit − α(M) with the certified α(M).
    pub theorem2_margin: Option<f64>,
    pub theorem2_verdict: Verdict,
    /// `theorem2_verdict == "certified"`.
    pub theorem2_holds: bool,
    /// Why the verdict is what it is.
    pub theorem2_reason: String,
    pub notes: Vec<String>,
}

/// The `format` field of certificate.json, and what recognises one (in the io layer, which
/// knows every file rpb writes).
pub use crate::experiment::io::{CERTIFICATE_FORMAT, is_certificate};

/// Settings of the empirical searches.
#[derive(Clone, Copy, Debug)]
pub struct SearchSettings {
    /// Steps of the input sequences of the search for α(M).
    pub horizon: usize,
    /// Steps of the searches for α(Fˣ) and α_Δ: long enough for the plant's slow modes.
    pub plant_horizon: usize,
    pub restarts: usize,
    pub iterations: usize,
    pub seed: u64,
}

impl Default for SearchSettings {
    fn default() -> Self {
        Self {
            horizon: 40,
            plant_horizon: 400,
            restarts: 8,
            iterations: 150,
            seed: 1,
        }
    }
}

/// The note of a certificate whose experiment's references change during a rollout
/// (waypoints).
pub const CHANGING_REFERENCE_NOTE: &str = "this experiment's references change during a rollout (waypoints). Theorem 1 still applies segment by segment: without mismatch ŵ = w whatever the reference (the model is fed the reference of each step), so δ depends on (w, r) only and is in ℓp for any parameters, and after the last switch the base controller tracks the last target. Between switches the robots are not at rest, and a switch is a step of the reference: Theorem 2's proof, which compares with a trajectory that tracks a constant reference exactly and needs M(ŵ_ref) = 0 along it, covers at most the time after the last switch; the verdict above says nothing about the segments before it. The gain of M is estimated at every target of the first test scenarios";

/// Certifies `controller` (whose internal model is `model`); `references` are the references
/// at which the (reference-dependent) empirical gain of M is estimated; `plant_gain` and
/// `mismatch` come from [`plant_gain`] and [`mismatch`] (`None`: no mismatch given).
pub fn certify<P: Plant>(
    controller: &Controller,
    model: &P,
    references: &[Vec<f64>],
    plant_gain: PlantGain,
    mismatch: Option<MismatchGain>,
    search: SearchSettings,
) -> Certificate {
    let mut notes = Vec::new();
    let a = controller.amplification.abs();
    let (m1_kind, lmi, gamma) = match &controller.ren {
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
    let m1_gain = match (m1_kind, lmi, gamma) {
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
    let m1_bound = match controller.m1_bound {
        Some(bound) => Quantity::bound(
            bound,
            "M1's output is saturated as A·tanh(y/A): |M1| < A for any parameters, and 1-Lipschitz",
        ),
        None => Quantity::not_available("M1 is not saturated (no controller.m1_bound)"),
    };
    let state_dim = model.state_dim();
    let m2 = controller
        .mlp
        .as_ref()
        .and_then(|mlp| mlp_bounds(mlp, state_dim));
    let no_mlp = || Quantity::not_available("no bounded MLP M2");
    let m2_bound = m2.map_or_else(no_mlp, |b| {
        Quantity::bound(
            b.output_max,
            "max_i Σ_j |W_L,ij|·sup|σ| + |b_L,i| of the trained parameters",
        )
    });
    let m2_lipschitz = m2.map_or_else(no_mlp, |b| {
        Quantity::bound(
            b.lipschitz_first,
            format!(
                "‖W₁[:, ŵ]‖₂ · Π_k ‖W_k‖₂ · (sup σ')^(layers − 1) over the {} ŵ columns of the first layer, r held: Theorem 2 compares trajectories with the same reference",
                b.first_inputs
            ),
        )
    });
    let m2_lipschitz_all_inputs = m2.map_or_else(no_mlp, |b| {
        Quantity::bound(
            b.lipschitz,
            "Π_k ‖W_k‖₂ · (sup σ')^(layers − 1), in the whole input [ŵ, r]",
        )
    });
    let m_gain = match controller.variant {
        Variant::Base => Quantity::exact(0.0, "δ = 0"),
        Variant::Bpb => match m1_gain.value {
            Some(g) => Quantity::bound(a * g, "a·γ"),
            None => Quantity::not_available(m1_gain.how.clone()),
        },
        Variant::Rpb => match (m1_gain.value, controller.m1_bound, m2) {
            (Some(g), Some(bound_a), Some(b)) => Quantity::bound(
                a * (b.output_max * g + bound_a * b.lipschitz_first),
                "a·(B·γ + A·L2), L2 in ŵ: δ₁ − δ₂ = a((M1₁ − M1₂) ⊙ M2₁ + M1₂ ⊙ (M2₁ − M2₂)) with |M2| ≤ B, |M1| ≤ A",
            ),
            (Some(_), None, _) => Quantity::not_available(
                "M1 is not bounded (no controller.m1_bound), so the product M1 ⊙ M2 has no certified gain",
            ),
            (None, _, _) => Quantity::not_available(m1_gain.how.clone()),
            (Some(_), Some(_), None) => no_mlp(),
        },
    };
    let m_gain = inputs::m_gain(controller, || m_gain);
    let m_gain_any_parameters =
        inputs::m_gain(controller, || any_parameter_gain(controller, &m1_gain, a));
    // (The search would step M without the relative positions an M2 may need.)
    let m_gain_estimate = inputs::m_gain(controller, || {
        estimate_m(controller, model, references, &search)
    });
    let plant = plant_gain;
    for (name, bound, est) in [
        ("α(M)", &m_gain, &m_gain_estimate),
        ("α(Fˣ)", &plant.gain, &plant.estimate),
    ] {
        if let (true, Some(b), Some(e)) = (bound.kind == Kind::Bound, bound.value, est.value)
            && b < e * (1.0 - 1e-9)
        {
            notes.push(format!(
                "{name}: the bound {b} is below the estimate {e}, which an input pair reaches: one of them is wrong"
            ));
        }
    }
    let t2 = theorem2(&m_gain, &plant, mismatch.as_ref(), &notes);
    // M1's or M2's further inputs put M outside the proof, whatever the numbers.
    let t2 = inputs::theorem2_for(controller, t2);
    if t2.verdict != Verdict::NotApplicable || t2.limit.value.is_some() {
        notes.push(
            "Theorem 2's proof compares with the trajectory that tracks the reference exactly and needs M(ŵ_ref) = 0 along it: true for a constant reference (one target per scenario, as in rpb's configs), where the robots are at rest, a drag or damping mismatch vanishes (q = 0), and M(0) = 0 (no biases in M1; A·tanh(0) = 0). For a reference that changes over time ŵ_ref ≠ 0, and this verdict does not cover it".into(),
        );
    }
    Certificate {
        format: CERTIFICATE_FORMAT,
        version: 2,
        variant: controller.variant.to_string(),
        m1_kind: m1_kind.map(str::to_string),
        lmi,
        m1_gain,
        m1_bound,
        m2_bound,
        m2_lipschitz,
        m2_lipschitz_all_inputs,
        m_gain,
        m_gain_any_parameters,
        m_gain_estimate,
        plant_gain_of: plant.of,
        plant_gain_scope: plant.scope,
        plant_gain: plant.gain,
        plant_gain_estimate: plant.estimate,
        plant_gain_solver: plant.solver,
        mismatch: mismatch.as_ref().map(|m| m.of.clone()),
        mismatch_gain: mismatch.as_ref().map_or_else(
            || Quantity::not_available("no mismatch given (--mismatch or --mismatch-gain)"),
            |m| m.gain.clone(),
        ),
        mismatch_gain_estimate: mismatch.and_then(|m| m.estimate),
        theorem2_limit: t2.limit,
        theorem2_margin: t2.margin,
        theorem2_verdict: t2.verdict,
        theorem2_holds: t2.verdict == Verdict::Certified,
        theorem2_reason: t2.reason,
        notes,
    }
}

/// α(M) for any parameters: a·γ for bPB with a γ-REN; a·(B·γ + A·L) for rPB with a γ-REN
/// saturated at A and an M2 that is L-Lipschitz by construction (then B ≤ √(n + 1)·c for any
/// parameters, see [`any_parameter_output_bound`], and its Lipschitz constant in ŵ is ≤ L).
fn any_parameter_gain(controller: &Controller, m1_gain: &Quantity, a: f64) -> Quantity {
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
fn estimate_m<P: Plant>(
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

/// The Theorem 2 part of a certificate.
struct Theorem2 {
    limit: Quantity,
    margin: Option<f64>,
    verdict: Verdict,
    reason: String,
}

fn theorem2(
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
    let Some(mm) = mismatch else {
        return not_applicable(
            Quantity::not_available("no mismatch given"),
            "no model mismatch given: pass --mismatch SPEC (a true plant) or --mismatch-gain α_Δ"
                .into(),
        );
    };
    let Some(ad) = mm.gain.value else {
        return not_applicable(
            Quantity::not_available("α_Δ is not available"),
            format!("α_Δ is not available: {}", mm.gain.how),
        );
    };
    if ad == 0.0 {
        return not_applicable(
            Quantity::not_available("unbounded: α_Δ = 0"),
            "α_Δ = 0: the true plant acts as the model, so Theorem 1 (tracking for any parameters) applies without Theorem 2".into(),
        );
    }
    let Some(af) = plant.gain.value else {
        return not_applicable(
            Quantity::not_available("α(Fˣ) is not available"),
            format!("α(Fˣ) is not available: {}", plant.gain.how),
        );
    };
    let limit_value = 1.0 / (ad * (af + 1.0));
    let mut estimated = Vec::new();
    if !mm.gain.is_bound() {
        estimated.push(format!("α_Δ is {}", mm.gain.kind.label()));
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
    if let Some(why) = &mm.inapplicable {
        return not_applicable(limit, format!("Theorem 2's proof does not apply: {why}"));
    }
    let Some(am) = m_gain.value.filter(|_| m_gain.is_bound()) else {
        return not_applicable(limit, format!("no certified α(M): {}", m_gain.how));
    };
    let Some(lim) = limit.value else {
        return not_applicable(limit, "the limit is not finite".into());
    };
    let margin = lim - am;
    let (verdict, reason) = if am >= lim {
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
    };
    Theorem2 {
        limit,
        margin: Some(margin),
        verdict,
        reason,
    }
}

impl Certificate {
    /// A readable report: every number with its kind.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let mut line = |label: &str, text: String| s.push_str(&format!("  {label:<38} {text}\n"));
        let q = |x: &Quantity| match x.value {
            Some(_) => x.cell(),
            None => format!("not available: {}", x.how),
        };
        line("variant", self.variant.clone());
        line("M1", self.m1_kind.clone().unwrap_or_else(|| "none".into()));
        if let Some(c) = self.lmi {
            let what = match c.status {
                LmiStatus::Holds => "positive definite: holds",
                LmiStatus::WithinRounding => "within the rounding floor: cannot be told from 0",
                LmiStatus::Fails => "NOT positive definite",
            };
            line(
                "REN LMI λ_min/‖L‖ (rounding floor)",
                format!(
                    "{:.3e} ({:.1e}): {what}; λ_min = {:.6e}, ‖L‖ = {:.4e}",
                    c.relative_min_eigenvalue, c.relative_rounding_floor, c.min_eigenvalue, c.norm
                ),
            );
        }
        line("α(M1)", q(&self.m1_gain));
        line("|M1|∞ ≤ A", q(&self.m1_bound));
        line("|M2|∞ ≤ B", q(&self.m2_bound));
        line("L2: Lipschitz constant of M2 in ŵ", q(&self.m2_lipschitz));
        line("    … in [ŵ, r]", q(&self.m2_lipschitz_all_inputs));
        line("α(M)", q(&self.m_gain));
        line("α(M) for any parameters", q(&self.m_gain_any_parameters));
        line("α(M) by search", q(&self.m_gain_estimate));
        line("α(Fˣ) is of", self.plant_gain_of.clone());
        let solver = self.plant_gain_solver.as_ref().map_or(String::new(), |r| {
            format!(" (LMI in {:.2} s, {} solves)", r.seconds, r.solves)
        });
        line("α(Fˣ)", format!("{}{solver}", q(&self.plant_gain)));
        line("α(Fˣ) by search", q(&self.plant_gain_estimate));
        if let Some(m) = &self.mismatch {
            line("mismatch", m.clone());
            line("α_Δ", q(&self.mismatch_gain));
            if let Some(e) = &self.mismatch_gain_estimate {
                line("α_Δ by search", q(e));
            }
            line("Theorem 2 limit α_Δ⁻¹(α(Fˣ)+1)⁻¹", q(&self.theorem2_limit));
        }
        let margin = self
            .theorem2_margin
            .map_or(String::new(), |m| format!(" (margin {m:.6})"));
        line(
            "Theorem 2",
            format!("{}{margin}", self.theorem2_verdict.name()),
        );
        line("", self.theorem2_reason.clone());
        for n in &self.notes {
            s.push_str(&format!("  note: {n}\n"));
        }
        s
    }
}

#[cfg(test)]
mod certificate_tests;
