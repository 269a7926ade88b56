//! `rpb certify`: the guarantees a user can check for a trained controller — certified
//! bounds that hold for any parameters, next to empirical *lower* estimates of the same
//! incremental gains, and the model-mismatch condition of Theorem 2.
//!
//! - The contraction certificate of a contractive REN is its direct-parametrization LMI
//!   evaluated numerically ([`crate::core::ren::ContractiveRen::lmi`]); a Lipschitz REN's is
//!   its γ-IQC LMI ([`crate::core::ren::LipschitzRen::lmi`]). Each is reported as its
//!   smallest eigenvalue.
//! - [`bounds`]: the MLP's output and Lipschitz bounds, hence a certified gain of M where the
//!   architecture has one.
//! - [`maps`]: M, the plant map Fˣ and the mismatch Δ as sequence maps, whose gains are
//!   estimated by gradient ascent ([`crate::core::gain`]): lower estimates, never bounds.

pub mod bounds;
pub mod maps;

use crate::core::gain::empirical_gain;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::rng::Rng;
use bounds::mlp_bounds;
use maps::{ControllerMap, MismatchMap, PlantMap};

/// What `rpb certify` reports (and writes as JSON). Every `Option` that is `None` is a bound
/// that is not available; `note` says why.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Certificate {
    /// "rpb-certificate": marks the file as rpb's (it is replaced only then).
    pub format: &'static str,
    pub variant: String,
    /// "contractive" or "lipschitz".
    pub m1_kind: Option<String>,
    /// Smallest eigenvalue of the LMI the parametrization makes positive definite (the
    /// contraction LMI, or the γ-IQC LMI of a Lipschitz REN).
    pub lmi_min_eigenvalue: Option<f64>,
    pub lmi_holds: Option<bool>,
    /// Certified incremental ℓ2 gain of M1 (γ for a Lipschitz REN).
    pub m1_gain: Option<f64>,
    /// Certified bound on |M1|∞ (its saturation bound A).
    pub m1_bound: Option<f64>,
    /// Certified bound on |M2|∞ (B) and its Lipschitz constant L2.
    pub m2_bound: Option<f64>,
    pub m2_lipschitz: Option<f64>,
    /// Certified incremental ℓ2 gain of M = a·M1 (bPB) or a·M1 ⊙ M2 (rPB): a·γ1, or
    /// a·(B·γ1 + A·L2).
    pub m_gain: Option<f64>,
    /// Empirical lower estimate of the incremental gain of M (never above `m_gain`).
    pub m_gain_estimate: f64,
    /// α(Fˣ): given, or an empirical lower estimate for the plant.
    pub plant_gain: f64,
    pub plant_gain_is_estimate: bool,
    /// α_Δ: given, or an empirical lower estimate for a given true plant.
    pub mismatch_gain: Option<f64>,
    pub mismatch_gain_is_estimate: bool,
    /// α_Δ⁻¹ (α(Fˣ) + 1)⁻¹, the largest α(M) Theorem 2 allows.
    pub theorem2_limit: Option<f64>,
    /// Whether α(M) < limit holds for the *certified* α(M), and limit − α(M).
    pub theorem2_holds: Option<bool>,
    pub theorem2_margin: Option<f64>,
    pub notes: Vec<String>,
}

/// The `format` field of certificate.json.
pub const CERTIFICATE_FORMAT: &str = "rpb-certificate";

/// Whether `bytes` are a certificate rpb wrote (so that it may replace them).
pub fn is_certificate(bytes: &[u8]) -> bool {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()
        .and_then(|v| v.get("format").and_then(|f| f.as_str()).map(str::to_owned))
        .is_some_and(|f| f == CERTIFICATE_FORMAT)
}

/// What is known of the mismatch between the controller's model `nominal` and a given true
/// plant, with a note on how α_Δ was obtained. For the robots with a drag-only mismatch,
/// Δₜ = −h(b2 − b̂2)/m · tanh(qₜ₋₁) is static and tanh is 1-Lipschitz, so α_Δ = h|b2 − b̂2|/m
/// exactly; otherwise Δ is given as the true plant, for an estimate.
pub fn mismatch_of<'a>(
    nominal: &BuiltinPlant,
    true_plant: &'a BuiltinPlant,
) -> (Mismatch<'a, BuiltinPlant>, Option<String>) {
    if let (Some(nom), Some(tru)) = (nominal.as_robots(), true_plant.as_robots()) {
        let (nom, tru) = (nom.physics(), tru.physics());
        if nom.mass == tru.mass && nom.k == tru.k && nom.b == tru.b {
            return (
                Mismatch::Gain(tru.h * (tru.b2 - nom.b2).abs() / tru.mass),
                Some("α_Δ = h|b2 − b̂2|/m is exact for a drag-only mismatch: Δₜ = −h(b2 − b̂2)/m · tanh(qₜ₋₁) is static and tanh is 1-Lipschitz".into()),
            );
        }
    }
    (Mismatch::Plant(true_plant), None)
}

/// What is known of the model mismatch Δ = F − F̂.
pub enum Mismatch<'a, P: Plant> {
    None,
    /// A bound α_Δ given by the user.
    Gain(f64),
    /// The true plant: α_Δ is estimated.
    Plant(&'a P),
}

/// Settings of the empirical searches.
#[derive(Clone, Copy, Debug)]
pub struct SearchSettings {
    pub horizon: usize,
    pub restarts: usize,
    pub iterations: usize,
    pub seed: u64,
}

impl Default for SearchSettings {
    fn default() -> Self {
        Self {
            horizon: 40,
            restarts: 8,
            iterations: 150,
            seed: 1,
        }
    }
}

/// Certifies `controller` for a plant of `state_dim`; `references` are the references at
/// which the (reference-dependent) empirical gain of M is estimated.
pub fn certify<P: Plant>(
    controller: &crate::core::controller::Controller,
    plant: &P,
    references: &[Vec<f64>],
    mismatch: Mismatch<'_, P>,
    plant_gain: Option<f64>,
    search: SearchSettings,
) -> Certificate {
    use crate::core::controller::{M1, Variant};
    let mut notes = Vec::new();
    let a = controller.amplification.abs();
    let (m1_kind, lmi, m1_gain) = match &controller.ren {
        Some(M1::Contractive(r)) => {
            notes.push("a contractive REN certifies contraction (hence ℓp-stability), not an incremental gain: no certified α(M1); use controller.m1 = \"lipschitz\" for Theorem 2".into());
            (Some("contractive".to_string()), Some(r.lmi().1), None)
        }
        Some(M1::Lipschitz(r)) => (
            Some("lipschitz".to_string()),
            Some(r.lmi().1),
            Some(r.gamma),
        ),
        None => (None, None, None),
    };
    let m2 = controller.mlp.as_ref().and_then(mlp_bounds);
    let m_gain = match controller.variant {
        Variant::Base => Some(0.0),
        Variant::Bpb => m1_gain.map(|g| a * g),
        Variant::Rpb => match (m1_gain, controller.m1_bound, m2) {
            (Some(g1), Some(bound_a), Some(b)) => {
                Some(a * (b.output_max * g1 + bound_a * b.lipschitz))
            }
            (Some(_), None, _) => {
                notes.push("M1 is not bounded (no controller.m1_bound), so the product M1 ⊙ M2 has no certified gain".into());
                None
            }
            _ => None,
        },
    };
    let mut rng = Rng::seed_from_u64(search.seed);
    let compiled = controller.compile();
    let state_dim = plant.state_dim();
    let refs: Vec<Vec<f64>> = if references.is_empty() {
        vec![vec![0.0; plant.reference_dim()]]
    } else {
        references.to_vec()
    };
    let m_gain_estimate = if controller.variant == Variant::Base {
        0.0
    } else {
        refs.iter()
            .map(|r| {
                let map = ControllerMap {
                    compiled: &compiled,
                    state_dim,
                    r: r.clone(),
                };
                empirical_gain(
                    &map,
                    search.horizon,
                    search.restarts,
                    search.iterations,
                    &mut rng,
                )
                .ratio
            })
            .fold(0.0, f64::max)
    };
    let (plant_gain, plant_gain_is_estimate) = match plant_gain {
        Some(g) => (g, false),
        None => {
            let map = PlantMap {
                plant,
                r: refs[0].clone(),
            };
            notes.push(format!(
                "α(Fˣ) is an empirical lower estimate (gradient ascent over {} input pairs of {} steps), not a bound; pass --plant-gain for a known bound",
                search.restarts, search.horizon
            ));
            (
                empirical_gain(
                    &map,
                    search.horizon,
                    search.restarts,
                    search.iterations,
                    &mut rng,
                )
                .ratio,
                true,
            )
        }
    };
    let (mismatch_gain, mismatch_gain_is_estimate) = match mismatch {
        Mismatch::None => (None, false),
        Mismatch::Gain(g) => (Some(g), false),
        Mismatch::Plant(true_plant) => {
            let map = MismatchMap {
                plant: true_plant,
                model: plant,
                r: refs[0].clone(),
            };
            notes.push(format!(
                "α_Δ is an empirical lower estimate for the given true plant over {} steps, not a bound (a mismatch that involves the integrator's force, e.g. in the mass, grows with the horizon)",
                search.horizon
            ));
            (
                Some(
                    empirical_gain(
                        &map,
                        search.horizon,
                        search.restarts,
                        search.iterations,
                        &mut rng,
                    )
                    .ratio,
                ),
                true,
            )
        }
    };
    let theorem2_limit = mismatch_gain.map(|ad| 1.0 / (ad * (plant_gain + 1.0)));
    let (theorem2_holds, theorem2_margin) = match (theorem2_limit, m_gain) {
        (Some(lim), Some(g)) => (Some(g < lim), Some(lim - g)),
        (Some(_), None) => {
            notes.push("Theorem 2 cannot be checked without a certified α(M)".into());
            (None, None)
        }
        _ => (None, None),
    };
    if (plant_gain_is_estimate || mismatch_gain_is_estimate) && theorem2_holds == Some(true) {
        notes.push("the condition uses estimated gains; it is certified only if those estimates are bounds".into());
    }
    Certificate {
        format: CERTIFICATE_FORMAT,
        variant: controller.variant.to_string(),
        m1_kind,
        lmi_holds: lmi.map(|e| e > 0.0),
        lmi_min_eigenvalue: lmi,
        m1_gain,
        m1_bound: controller.m1_bound,
        m2_bound: m2.map(|b| b.output_max),
        m2_lipschitz: m2.map(|b| b.lipschitz),
        m_gain,
        m_gain_estimate,
        plant_gain,
        plant_gain_is_estimate,
        mismatch_gain,
        mismatch_gain_is_estimate,
        theorem2_limit,
        theorem2_holds,
        theorem2_margin,
        notes,
    }
}

impl Certificate {
    /// A readable report.
    pub fn summary(&self) -> String {
        let opt = |v: Option<f64>| v.map_or("not available".to_string(), |x| format!("{x:.6}"));
        let mut s = String::new();
        s.push_str(&format!(
            "  variant                        {}\n",
            self.variant
        ));
        s.push_str(&format!(
            "  M1                             {}\n",
            self.m1_kind.as_deref().unwrap_or("none")
        ));
        if let Some(ev) = self.lmi_min_eigenvalue {
            s.push_str(&format!(
                "  LMI smallest eigenvalue        {ev:.6e} ({})\n",
                if ev > 0.0 {
                    "positive definite: holds"
                } else {
                    "NOT positive definite"
                }
            ));
        }
        s.push_str(&format!(
            "  certified α(M1)                {}\n",
            opt(self.m1_gain)
        ));
        s.push_str(&format!(
            "  bound |M1|∞ (saturation A)     {}\n",
            opt(self.m1_bound)
        ));
        s.push_str(&format!(
            "  bound |M2|∞ (B)                {}\n",
            opt(self.m2_bound)
        ));
        s.push_str(&format!(
            "  Lipschitz constant of M2 (L2)  {}\n",
            opt(self.m2_lipschitz)
        ));
        s.push_str(&format!(
            "  certified α(M)                 {}\n",
            opt(self.m_gain)
        ));
        s.push_str(&format!(
            "  empirical α(M) (lower est.)    {:.6}\n",
            self.m_gain_estimate
        ));
        s.push_str(&format!(
            "  α(Fˣ) ({})        {:.6}\n",
            if self.plant_gain_is_estimate {
                "lower estimate"
            } else {
                "given       "
            },
            self.plant_gain
        ));
        if let (Some(ad), Some(lim)) = (self.mismatch_gain, self.theorem2_limit) {
            let kind = if self.mismatch_gain_is_estimate {
                "lower estimate"
            } else {
                "bound"
            };
            s.push_str(&format!("  α_Δ ({kind:<14})            {ad:.6}\n"));
            s.push_str(&format!("  Theorem 2 limit α_Δ⁻¹(α(Fˣ)+1)⁻¹ {lim:.6}\n"));
            match (self.theorem2_holds, self.theorem2_margin) {
                (Some(h), Some(m)) => s.push_str(&format!(
                    "  Theorem 2 condition            {} (margin {m:.6})\n",
                    if h { "holds" } else { "does NOT hold" }
                )),
                _ => s.push_str("  Theorem 2 condition            cannot be checked\n"),
            }
        }
        for n in &self.notes {
            s.push_str(&format!("  note: {n}\n"));
        }
        s
    }
}

#[cfg(test)]
mod certificate_tests {
    use super::*;
    use crate::core::controller::{Controller, ControllerSpec, M1Kind, Variant};
    use crate::core::ren::OutputConvention;

    /// The certified bound is never below what gradient ascent finds, for every operator type
    /// that has one: bPB with a γ-REN, rPB with a saturated γ-REN (M2 unconstrained or
    /// Lipschitz by construction), on random parameters.
    #[test]
    fn certified_gain_is_never_below_the_empirical_estimate() {
        let plant = crate::core::plant::Robots::paper(2);
        for seed in 0..6u64 {
            for (variant, gamma, bound, m2_lipschitz) in [
                (Variant::Bpb, 0.5, None, None),
                (Variant::Rpb, 2.0, Some(0.7), None),
                (Variant::Rpb, 0.3, Some(3.0), None),
                (Variant::Rpb, 0.3, Some(3.0), Some(0.5)),
            ] {
                let spec = ControllerSpec {
                    m1: M1Kind::Lipschitz,
                    gamma,
                    output_convention: OutputConvention::CurrentState,
                    ren_init_std: 1.0,
                    mlp_init_std: 1.0,
                    m1_bound: bound,
                    m2_lipschitz,
                    ..ControllerSpec::paper(variant)
                };
                let c = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(seed));
                let refs = vec![vec![1.0, 2.0, -1.0, 2.0], vec![0.0; 4]];
                let cert = certify(
                    &c,
                    &plant,
                    &refs,
                    Mismatch::Gain(0.1),
                    Some(1.0),
                    SearchSettings {
                        horizon: 20,
                        restarts: 4,
                        iterations: 80,
                        seed,
                    },
                );
                let bound_m = cert.m_gain.expect("certified");
                assert!(
                    cert.m_gain_estimate <= bound_m * (1.0 + 1e-9),
                    "seed {seed} {variant}: estimate {} > bound {bound_m}",
                    cert.m_gain_estimate
                );
                assert!(cert.m_gain_estimate > 0.0);
                assert_eq!(cert.lmi_holds, Some(true));
            }
        }
    }

    #[test]
    fn contractive_m1_has_no_certified_gain_and_says_why() {
        let plant = crate::core::plant::Robots::paper(2);
        let c = Controller::random(
            &ControllerSpec::paper(Variant::Rpb),
            8,
            4,
            &mut Rng::seed_from_u64(1),
        );
        let cert = certify(
            &c,
            &plant,
            &[],
            Mismatch::Gain(0.1),
            None,
            SearchSettings {
                horizon: 10,
                restarts: 2,
                iterations: 20,
                seed: 1,
            },
        );
        assert!(cert.m_gain.is_none() && cert.theorem2_holds.is_none());
        assert!(
            cert.notes
                .iter()
                .any(|n| n.contains("not an incremental gain"))
        );
        assert!(cert.plant_gain_is_estimate && cert.plant_gain > 0.0);
        assert_eq!(cert.lmi_holds, Some(true));
    }
}
