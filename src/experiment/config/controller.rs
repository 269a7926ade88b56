//! `[controller]`: the operator M = a · M1(ŵ) ⊙ M2(ŵ, r) (rPB), a · M1(ŵ) (bPB) or 0 (the
//! base controller alone), its architecture and initialisation. Defaults are the paper
//! code's ([`ControllerSpec::paper`]): a contractive REN with n = l = 8, an MLP with hidden
//! layers 15, 20, 14 (sigmoid), amplification a = 20, initial std 0.1.
//!
//! | key | default | |
//! |---|---|---|
//! | `variant` | `"rpb"` | `"rpb"`, `"bpb"` or `"base"` |
//! | `m1` | `"contractive"` | or `"lipschitz"`: a γ-REN of incremental ℓ2 gain ≤ `gamma` |
//! | `gamma` | 1 | only with `m1 = "lipschitz"` |
//! | `amplification` | 20 | a in δ = a · M1 ⊙ M2 |
//! | `ren_state`, `ren_nl` | 8, 8 | REN state n and equilibrium width l |
//! | `contraction_rate_lb`, `posdef_tol` | 1, 10⁻³ | ρ ≥ 1 and ε of the parametrization |
//! | `ren_init_std`, `mlp_init_std` | 0.1, 0.1 | initial parameter std |
//! | `output` | `"updated_state"` | y = C2 ξ⁺ + … (paper code); `"current_state"`: y = C2 ξ + … |
//! | `mlp_hidden`, `mlp_activation` | [15, 20, 14], `"sigmoid"` | M2's hidden widths; or `"tanh"` |
//! | `m1_bound` | none | saturate M1's output at A (needed for a certified gain of M) |
//! | `m2_lipschitz` | none | M2 Lipschitz by construction with this constant (rPB only) |

use super::diagnostics::{Checker, S, dflt};
use crate::core::controller::{ControllerSpec, M1Kind, Variant};
use crate::core::mlp::Activation;
use crate::core::ren::OutputConvention;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    pub variant: S<Variant>,
    /// "contractive" (the paper) or "lipschitz" (a γ-REN, incremental ℓ2 gain ≤ gamma).
    pub m1: S<M1Kind>,
    pub gamma: S<f64>,
    pub amplification: S<f64>,
    pub ren_state: S<usize>,
    pub ren_nl: S<usize>,
    pub contraction_rate_lb: S<f64>,
    pub posdef_tol: S<f64>,
    pub ren_init_std: S<f64>,
    pub output: S<OutputConvention>,
    pub mlp_hidden: S<Vec<usize>>,
    pub mlp_activation: S<Activation>,
    pub mlp_init_std: S<f64>,
    /// Optional saturation bound A of M1's output (M1 ↦ A·tanh(M1/A)).
    pub m1_bound: S<f64>,
    /// Optional Lipschitz constant of M2, by construction (rpb only).
    pub m2_lipschitz: S<f64>,
}

impl RawController {
    pub(super) fn resolve(&mut self) {
        let c = self;
        let spec = ControllerSpec::paper(Variant::Rpb);
        dflt(&mut c.variant, spec.variant);
        dflt(&mut c.m1, spec.m1);
        let lipschitz =
            c.m1.as_ref()
                .is_some_and(|m| *m.get_ref() == M1Kind::Lipschitz);
        if lipschitz {
            dflt(&mut c.gamma, spec.gamma);
            // The γ bound holds for the standard output y = C2 ξ + D21 w + D22 u.
            dflt(&mut c.output, OutputConvention::CurrentState);
        }
        dflt(&mut c.amplification, spec.amplification);
        dflt(&mut c.ren_state, spec.ren_state);
        dflt(&mut c.ren_nl, spec.ren_nl);
        dflt(&mut c.contraction_rate_lb, spec.contraction_rate_lb);
        dflt(&mut c.posdef_tol, spec.posdef_tol);
        dflt(&mut c.ren_init_std, spec.ren_init_std);
        dflt(&mut c.output, spec.output_convention);
        dflt(&mut c.mlp_hidden, spec.mlp_hidden.clone());
        dflt(&mut c.mlp_activation, spec.mlp_activation);
        dflt(&mut c.mlp_init_std, spec.mlp_init_std);
    }

    pub(super) fn validate(&self, checker: &mut Checker) -> ControllerSpec {
        let c = self;
        let variant = checker
            .get(&c.variant, "controller.variant")
            .map_or(Variant::Rpb, |s| *s.get_ref());
        let rho = c.contraction_rate(checker);
        let hidden = c.hidden_widths(checker, variant);
        let m1_bound = checker.optional_positive(
            &c.m1_bound,
            "controller.m1_bound",
            "a positive bound",
            "omit it for an unsaturated M1",
        );
        let m2_lipschitz = checker.optional_positive(
            &c.m2_lipschitz,
            "controller.m2_lipschitz",
            "a positive Lipschitz constant",
            "omit it for an unconstrained M2, as in the paper",
        );
        if let (Some(s), true) = (&c.m2_lipschitz, variant != Variant::Rpb) {
            checker.push(
                Some(s.span()),
                "controller.m2_lipschitz",
                "is set but only the rpb variant has an M2",
                Some("remove it, or set controller.variant = \"rpb\""),
            );
        }
        let (m1, gamma) = c.m1_kind_and_gamma(checker);
        ControllerSpec {
            m1,
            gamma,
            m1_bound,
            m2_lipschitz,
            variant,
            ren_state: checker.count(&c.ren_state, "controller.ren_state", 1),
            ren_nl: checker.count(&c.ren_nl, "controller.ren_nl", 1),
            posdef_tol: checker.float(
                &c.posdef_tol,
                "controller.posdef_tol",
                |x| x > 0.0,
                "a positive number (ε in H = XᵀX + εI)",
            ),
            contraction_rate_lb: rho,
            output_convention: checker
                .get(&c.output, "controller.output")
                .map_or(OutputConvention::UpdatedState, |s| *s.get_ref()),
            mlp_hidden: hidden,
            mlp_activation: checker
                .get(&c.mlp_activation, "controller.mlp_activation")
                .map_or(Activation::Sigmoid, |s| *s.get_ref()),
            amplification: checker.float(
                &c.amplification,
                "controller.amplification",
                |_| true,
                "a finite number",
            ),
            ren_init_std: checker.float(
                &c.ren_init_std,
                "controller.ren_init_std",
                |x| x >= 0.0,
                "a standard deviation ≥ 0",
            ),
            mlp_init_std: checker.float(
                &c.mlp_init_std,
                "controller.mlp_init_std",
                |x| x >= 0.0,
                "a standard deviation ≥ 0",
            ),
        }
    }

    /// ρ ≥ 1 (`contraction_rate_lb`): the REN is contractive only then.
    fn contraction_rate(&self, checker: &mut Checker) -> f64 {
        let rho_s = checker
            .get(&self.contraction_rate_lb, "controller.contraction_rate_lb")
            .cloned();
        let rho = rho_s.as_ref().map_or(1.0, |s| *s.get_ref());
        if let Some(s) = &rho_s
            && (!rho.is_finite() || rho < 1.0)
        {
            checker.push(
                Some(s.span()),
                "controller.contraction_rate_lb",
                format!("is {rho}, expected ≥ 1"),
                Some("the direct parametrization guarantees contraction (hence ℓp-stability and tracking) only for ρ ≥ 1"),
            );
        }
        rho
    }

    /// M2's hidden widths: no zero width, and at least one layer for rPB (M2 bounded).
    fn hidden_widths(&self, checker: &mut Checker, variant: Variant) -> Vec<usize> {
        let mlp_hidden = checker
            .get(&self.mlp_hidden, "controller.mlp_hidden")
            .cloned();
        let hidden = mlp_hidden
            .as_ref()
            .map(|s| s.get_ref().clone())
            .unwrap_or_default();
        if let Some(s) = &mlp_hidden {
            if hidden.is_empty() && variant == Variant::Rpb {
                checker.push(Some(s.span()), "controller.mlp_hidden", "is empty, expected at least one hidden layer", Some("M2 must be bounded: its output layer is linear, so it needs a squashing hidden layer, e.g. [15, 20, 14]"));
            }
            if hidden.contains(&0) {
                checker.push(
                    Some(s.span()),
                    "controller.mlp_hidden",
                    format!("{hidden:?} has a zero-width layer"),
                    Some("every hidden layer needs at least one unit"),
                );
            }
        }
        hidden
    }

    /// M1's kind and, for a Lipschitz (γ-) REN, γ > 0 (1 otherwise); a γ-REN needs the
    /// standard output convention.
    fn m1_kind_and_gamma(&self, checker: &mut Checker) -> (M1Kind, f64) {
        let c = self;
        let m1 = checker
            .get(&c.m1, "controller.m1")
            .map_or(M1Kind::Contractive, |s| *s.get_ref());
        let gamma = match (&c.gamma, m1) {
            (Some(_), M1Kind::Lipschitz) => checker.float(
                &c.gamma,
                "controller.gamma",
                |x| x > 0.0,
                "a positive gain bound γ",
            ),
            (Some(g), M1Kind::Contractive) => {
                checker.push(
                    Some(g.span()),
                    "controller.gamma",
                    "is set but controller.m1 is \"contractive\"",
                    Some("set controller.m1 = \"lipschitz\" for a γ-REN, or remove gamma"),
                );
                1.0
            }
            (None, _) => 1.0,
        };
        if m1 == M1Kind::Lipschitz
            && let Some(o) = &c.output
            && *o.get_ref() != OutputConvention::CurrentState
        {
            checker.push(
                Some(o.span()),
                "controller.output",
                "must be \"current_state\" for a Lipschitz M1",
                Some("the γ bound of the parametrization holds for y = C2 ξ + D21 w + D22 u"),
            );
        }
        (m1, gamma)
    }
}
