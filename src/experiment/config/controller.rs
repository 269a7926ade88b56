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
//! | `m1_inputs` | `["w_hat"]` | or `["w_hat", "reference_change"]`: M1 also receives Δrₜ = rₜ − rₜ₋₁ (r₋₁ = 0) |
//! | `mlp_init` | `"normal"` | M2's weights and biases from N(0, `mlp_init_std`²); `"pytorch"`: uniform in ±1/√fan_in (`nn.Linear`'s default) |
//! | `m2_inputs` | `["w_hat", "reference"]` | or `["w_hat", "reference", "relative_positions"]`: M2 also receives the robots' pᵢ − pⱼ (robots, rPB only) |
//!
//! `m1_inputs`, `m2_inputs` and `mlp_init` are written into the resolved config only when given, so that
//! the resolved configs (and the checkpoints that embed them) of runs made before they existed
//! are unchanged. A reference-aware M1 needs a reference whose changes Δr are in ℓp, i.e. one
//! that changes finitely often: every reference kind of `[data]` is one (see
//! [`super::data`], "Reference changes"), so no reference is refused for it.

use super::diagnostics::{Checker, S, dflt};
use super::plant::PlantShape;
use crate::core::controller::{ControllerSpec, M1Inputs, M1Kind, M2Inputs, MlpInit, Variant};
use crate::core::mlp::Activation;
use crate::core::ren::OutputConvention;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawController {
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
    /// M1's inputs by name (default `["w_hat"]`; not filled into the resolved config).
    pub m1_inputs: S<Vec<String>>,
    /// How M2's parameters are drawn (default "normal"; not filled into the resolved config).
    pub mlp_init: S<MlpInit>,
    /// M2's inputs by name (default `["w_hat", "reference"]`; not filled into the resolved
    /// config).
    pub m2_inputs: S<Vec<String>>,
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

    pub(super) fn validate(&self, checker: &mut Checker, plant: &PlantShape) -> ControllerSpec {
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
        let m1_inputs = c.checked_m1_inputs(checker, variant);
        let m2_inputs = c.checked_m2_inputs(checker, variant, plant);
        let mlp_init = c.checked_mlp_init(checker, variant);
        ControllerSpec {
            m1_inputs,
            m2_inputs,
            mlp_init,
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

    /// What M1 receives (`m1_inputs`): ŵ, and optionally Δr; refused names, and Δr for the
    /// base controller (no M1), point at the key.
    fn checked_m1_inputs(&self, checker: &mut Checker, variant: Variant) -> M1Inputs {
        let c = self;
        match &c.m1_inputs {
            None => M1Inputs::default(),
            Some(s) => match M1Inputs::from_names(s.get_ref()) {
                Ok(inputs) if inputs.reference_change && variant == Variant::Base => {
                    checker.push(
                        Some(s.span()),
                        "controller.m1_inputs",
                        "asks for the reference's change, but the base controller has no M1",
                        Some("remove m1_inputs, or set controller.variant = \"rpb\" or \"bpb\""),
                    );
                    M1Inputs::default()
                }
                Ok(inputs) => inputs,
                Err(_) => {
                    checker.push(
                    Some(s.span()),
                    "controller.m1_inputs",
                    format!(
                        "is {:?}, expected [\"w_hat\"] or [\"w_hat\", \"reference_change\"]",
                        s.get_ref()
                    ),
                    Some("M1 always receives ŵ (\"w_hat\"), and may also receive Δrₜ = rₜ − rₜ₋₁ (\"reference_change\"), in that order"),
                );
                    M1Inputs::default()
                }
            },
        }
    }

    /// What M2 receives (`m2_inputs`): ŵ and r, and optionally the robots' relative positions
    /// (rPB on a robots plant only).
    fn checked_m2_inputs(
        &self,
        checker: &mut Checker,
        variant: Variant,
        plant: &PlantShape,
    ) -> M2Inputs {
        let c = self;
        match &c.m2_inputs {
            None => M2Inputs::default(),
            Some(s) => match M2Inputs::from_names(s.get_ref()) {
                Ok(inputs) if inputs.relative_positions && variant != Variant::Rpb => {
                    checker.push(
                        Some(s.span()),
                        "controller.m2_inputs",
                        "asks for the relative positions, but only the rpb variant has an M2",
                        Some("remove m2_inputs, or set controller.variant = \"rpb\""),
                    );
                    M2Inputs::default()
                }
                Ok(inputs) if inputs.relative_positions && !plant.is_robots() => {
                    checker.push(
                        Some(s.span()),
                        "controller.m2_inputs",
                        format!(
                            "asks for the robots' relative positions, but the plant is {}",
                            plant.kind
                        ),
                        Some("relative positions are the robots' only: remove m2_inputs"),
                    );
                    M2Inputs::default()
                }
                Ok(inputs) => inputs,
                Err(_) => {
                    checker.push(
                    Some(s.span()),
                    "controller.m2_inputs",
                    format!(
                        "is {:?}, expected [\"w_hat\", \"reference\"] or [\"w_hat\", \"reference\", \"relative_positions\"]",
                        s.get_ref()
                    ),
                    Some("M2 always receives ŵ and r, and may also receive the robots' relative positions pᵢ − pⱼ, in that order"),
                );
                    M2Inputs::default()
                }
            },
        }
    }

    /// How M2's parameters are drawn (`mlp_init`; rPB only).
    fn checked_mlp_init(&self, checker: &mut Checker, variant: Variant) -> MlpInit {
        let c = self;
        let mlp_init = c
            .mlp_init
            .as_ref()
            .map_or(MlpInit::Normal, |s| *s.get_ref());
        if let (Some(s), true) = (&c.mlp_init, variant != Variant::Rpb) {
            checker.push(
                Some(s.span()),
                "controller.mlp_init",
                "is set but only the rpb variant has an M2",
                Some("remove it, or set controller.variant = \"rpb\""),
            );
        }
        mlp_init
    }
}

#[cfg(test)]
mod tests {
    use crate::core::controller::{M1Inputs, MlpInit};
    use crate::experiment::config::Experiment;

    fn refused(text: &str) -> String {
        Experiment::from_str(text, "test.toml", "test")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn m1_inputs_and_mlp_init_are_read_and_absent_from_the_resolved_config_by_default() {
        let exp = Experiment::from_str("", "test.toml", "test").unwrap();
        assert_eq!(exp.controller.m1_inputs, M1Inputs::default());
        assert_eq!(exp.controller.mlp_init, MlpInit::Normal);
        // Absent keys stay absent: the resolved configs of older runs are unchanged.
        assert!(
            !exp.resolved_toml.contains("m1_inputs"),
            "{}",
            exp.resolved_toml
        );
        assert!(
            !exp.resolved_toml.contains("mlp_init ="),
            "{}",
            exp.resolved_toml
        );
        let text =
            "[controller]\nm1_inputs = [\"w_hat\", \"reference_change\"]\nmlp_init = \"pytorch\"\n";
        let exp = Experiment::from_str(text, "test.toml", "test").unwrap();
        assert!(exp.controller.m1_inputs.reference_change);
        assert_eq!(exp.controller.mlp_init, MlpInit::Pytorch);
        // Given keys are recorded, and the resolved config reads back to the same experiment.
        assert!(
            exp.resolved_toml
                .contains("m1_inputs = [\"w_hat\", \"reference_change\"]")
        );
        let again = Experiment::from_str(&exp.resolved_toml, "config.toml", "test").unwrap();
        assert_eq!(again.controller, exp.controller);
        // bPB may see Δr too.
        let text =
            "[controller]\nvariant = \"bpb\"\nm1_inputs = [\"w_hat\", \"reference_change\"]\n";
        let exp = Experiment::from_str(text, "test.toml", "test").unwrap();
        assert!(exp.controller.m1_inputs.reference_change);
        // So may waypoints (finitely many switches: Δr ∈ ℓp).
        let text = "[controller]\nm1_inputs = [\"w_hat\", \"reference_change\"]\n\n[data.reference]\nkind = \"waypoints\"\nswitch_steps = [30]\n\n[[data.reference.segments]]\nx = [-2.0, 2.0]\ny = [2.0, 2.0]\n\n[[data.reference.segments]]\nkind = \"start\"\n";
        Experiment::from_str(text, "test.toml", "test").unwrap();
    }

    #[test]
    fn bad_m1_inputs_and_mlp_init_are_refused_where_they_are_written() {
        for bad in [
            "[\"reference_change\"]",
            "[\"reference_change\", \"w_hat\"]",
            "[\"w_hat\", \"w_hat\"]",
            "[\"w_hat\", \"reference\"]",
            "[]",
        ] {
            let msg = refused(&format!("[controller]\nm1_inputs = {bad}\n"));
            assert!(
                msg.contains("test.toml:2:13: controller.m1_inputs: is ")
                    && msg.contains("expected [\"w_hat\"] or [\"w_hat\", \"reference_change\"]"),
                "{bad}: {msg}"
            );
        }
        let msg = refused("[controller]\nm1_inputs = \"w_hat\"\n");
        assert!(
            msg.contains("test.toml:2:13") && msg.contains("m1_inputs"),
            "{msg}"
        );
        let msg = refused(
            "[controller]\nvariant = \"base\"\nm1_inputs = [\"w_hat\", \"reference_change\"]\n",
        );
        assert!(
            msg.contains("test.toml:3:13: controller.m1_inputs: asks for the reference's change, but the base controller has no M1"),
            "{msg}"
        );
        let msg = refused("[controller]\nvariant = \"bpb\"\nmlp_init = \"pytorch\"\n");
        assert!(
            msg.contains(
                "test.toml:3:12: controller.mlp_init: is set but only the rpb variant has an M2"
            ),
            "{msg}"
        );
        let msg = refused("[controller]\nmlp_init = \"xavier\"\n");
        assert!(
            msg.contains("test.toml:2:12") && msg.contains("mlp_init"),
            "{msg}"
        );
        let msg = refused("[controller]\nm2_inputs = [\"w_hat\", \"relative_positions\"]\n");
        assert!(
            msg.contains("test.toml:2:13: controller.m2_inputs: is ")
                && msg.contains("expected [\"w_hat\", \"reference\"] or"),
            "{msg}"
        );
        let relative = "m2_inputs = [\"w_hat\", \"reference\", \"relative_positions\"]";
        let msg = refused(&format!("[controller]\nvariant = \"bpb\"\n{relative}\n"));
        assert!(
            msg.contains("test.toml:3:13: controller.m2_inputs: asks for the relative positions, but only the rpb variant has an M2"),
            "{msg}"
        );
        let msg = refused(&format!(
            "[plant]\nkind = \"pendulum\"\n\n[controller]\n{relative}\n"
        ));
        assert!(
            msg.contains("test.toml:5:13: controller.m2_inputs: asks for the robots' relative positions, but the plant is pendulum"),
            "{msg}"
        );
        let exp =
            Experiment::from_str(&format!("[controller]\n{relative}\n"), "test.toml", "t").unwrap();
        assert!(exp.controller.m2_inputs.relative_positions);
        assert!(
            exp.resolved_toml.contains(relative),
            "{}",
            exp.resolved_toml
        );
    }
}
