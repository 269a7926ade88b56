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
//! - `controller_gain.rs`: α(M) from M1's and M2's quantities, and its estimate; `theorem2.rs`:
//!   the limit and the verdict.
//! - [`request`]: what `rpb certify` is asked, checked, and the certificate it gets
//!   ([`certify_run`]: where α(Fˣ) and α_Δ come from).
//!
//! The verdict ([`Verdict`]) is "certified" only when α(M), α(Fˣ) and α_Δ are all bounds
//! (α(Fˣ) for the true plant) and α(M) < α_Δ⁻¹ (α(Fˣ) + 1)⁻¹.

pub mod bounds;
mod controller_gain;
mod inputs;
pub(crate) mod maps;
pub mod mismatch;
pub mod plant_gain;
pub(crate) mod quantity;
pub mod request;
mod theorem2;

pub use mismatch::MismatchGain;
pub use plant_gain::{PlantGain, Scope, SolverReport};
pub use quantity::{Kind, Quantity};
pub use request::{Request, certify_run, test_references};
pub use theorem2::Verdict;

use crate::core::controller::Controller;
use crate::core::plant::Plant;
use bounds::{LmiCheck, LmiStatus};
use controller_gain::{any_parameter_gain, estimate_m, m_gain, m1_quantities, m2_quantities};
use serde::Serialize;
use theorem2::theorem2;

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
    /// What made it: rpb's version and commit, the command, the run and the hash of its
    /// checkpoint (set by the command that writes the file).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::experiment::io::provenance::Provenance>,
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
pub(crate) const CHANGING_REFERENCE_NOTE: &str = "this experiment's references change during a rollout (waypoints). Theorem 1 still applies segment by segment: without mismatch ŵ = w whatever the reference (the model is fed the reference of each step), so δ depends on (w, r) only and is in ℓp for any parameters, and after the last switch the base controller tracks the last target. Between switches the robots are not at rest, and a switch is a step of the reference: Theorem 2's proof, which compares with a trajectory that tracks a constant reference exactly and needs M(ŵ_ref) = 0 along it, covers at most the time after the last switch; the verdict above says nothing about the segments before it. The gain of M is estimated at every target of the first test scenarios";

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
    let m1 = m1_quantities(controller, &mut notes);
    let m2 = m2_quantities(controller, model.state_dim());
    let m_gain = inputs::m_gain(controller, || m_gain(controller, &m1.gain, &m2, a));
    let m_gain_any_parameters =
        inputs::m_gain(controller, || any_parameter_gain(controller, &m1.gain, a));
    // (The search would step M without the relative positions an M2 may need.)
    let m_gain_estimate = inputs::m_gain(controller, || {
        estimate_m(controller, model, references, &search)
    });
    let plant = plant_gain;
    notes.extend(bounds_below_estimates(&[
        ("α(M)", &m_gain, &m_gain_estimate),
        ("α(Fˣ)", &plant.gain, &plant.estimate),
    ]));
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
        m1_kind: m1.kind.map(str::to_string),
        lmi: m1.lmi,
        m1_gain: m1.gain,
        m1_bound: m1.bound,
        m2_bound: m2.bound,
        m2_lipschitz: m2.lipschitz,
        m2_lipschitz_all_inputs: m2.lipschitz_all_inputs,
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
        provenance: None,
    }
}

/// A note for every bound below its estimate (which an input pair reaches): one of them is
/// wrong.
fn bounds_below_estimates(pairs: &[(&str, &Quantity, &Quantity)]) -> Vec<String> {
    let mut notes = Vec::new();
    for &(name, bound, est) in pairs {
        if let (true, Some(b), Some(e)) = (bound.kind == Kind::Bound, bound.value, est.value)
            && b < e * (1.0 - 1e-9)
        {
            notes.push(format!(
                "{name}: the bound {b} is below the estimate {e}, which an input pair reaches: one of them is wrong"
            ));
        }
    }
    notes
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
