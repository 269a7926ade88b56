//! The metadata of an export, shared by both formats: every setting of the controller and of
//! its nominal plant as a string (the list is [`metadata`]'s documentation).

use super::naming::{controller_tensors, paper_incompatibilities, plant_tensors, uses_paper_names};
use super::{EXPORT_FORMAT, EXPORT_VERSION};
use crate::core::controller::{Controller, M1};
use crate::core::mlp::Activation;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::ren::OutputConvention;
use std::collections::BTreeMap;

fn list(v: &[usize]) -> String {
    v.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
}

/// The metadata of an export (every value a string; floats in shortest round-trip form,
/// lists comma-separated, absent settings "none"):
///
/// - `format` ([`EXPORT_FORMAT`]), `format_version`, `rpb_version`;
/// - `naming` ("paper" | "rpb"), `paper_compatible` ("true" | "false"),
///   `paper_incompatible` (the reasons, "; "-separated, empty when compatible);
/// - `variant` (rpb | bpb | base), `amplification` (a in δ = a·M1 ⊙ M2);
/// - M1 (named as the config's `[controller]` keys): `m1` (contractive | lipschitz | none),
///   `ren_in`, `ren_out`, `ren_state` (n), `ren_nl` (l), `output` ("updated_state":
///   y = C2 ξ⁺ + D21 w + D22 u, the paper code's; "current_state": y = C2 ξ + …),
///   `posdef_tol`, `contraction_rate_lb` (contractive; "none" otherwise), `gamma`
///   (Lipschitz; else "none"), `m1_bound`;
/// - M2: `mlp_widths` (input, hidden…, output), `mlp_hidden` (the hidden ones),
///   `mlp_activation` (sigmoid | tanh | none), `m2_lipschitz`;
/// - plant: `plant` (robots | linear | pendulum, the config's `[plant] kind`), `h`,
///   `state_dim`, `reference_dim`, `plant_step` (the step's equations), `state_layout`;
///   the robots' `agents`, `mass`, `k`, `b`, `b2`; the pendulums' `links`, `mass`,
///   `length`, `b`, `g`; `closed_loop` (the order of one closed-loop step);
/// - `tensors` (the names, comma-separated, in [`controller_tensors`] order then the plant's).
pub fn metadata(c: &Controller, plant: &BuiltinPlant) -> BTreeMap<String, String> {
    let mut m = Meta::default();
    format_and_compatibility(&mut m, c, plant);
    m1_settings(&mut m, c);
    m2_settings(&mut m, c);
    plant_settings(&mut m, plant);
    m.put(
        "closed_loop",
        "x_-1 = v_-1 = delta_-1 = 0; (x_t, v_t) = f(x_t-1, v_t-1, delta_t-1, r_t) + (w_t, 0) with w_0 = x0; what_t = x_t - f_x(x_t-1, v_t-1, delta_t-1, r_t); delta_t = M(what, r_t)".into(),
    );
    let names: Vec<String> = controller_tensors(c)
        .into_iter()
        .chain(plant_tensors(plant))
        .map(|t| t.name)
        .collect();
    m.put("tensors", names.join(","));
    m.0
}

/// The metadata being built.
#[derive(Default)]
struct Meta(BTreeMap<String, String>);

impl Meta {
    fn put(&mut self, key: &str, value: String) {
        self.0.insert(key.to_string(), value);
    }
}

/// An absent setting.
fn none() -> String {
    "none".to_string()
}

/// `format`, `format_version`, `rpb_version`, `naming`, `paper_compatible`,
/// `paper_incompatible`, `variant` and `amplification`.
fn format_and_compatibility(m: &mut Meta, c: &Controller, plant: &BuiltinPlant) {
    let paper = uses_paper_names(c);
    let incompatible = paper_incompatibilities(c, plant);
    m.put("format", EXPORT_FORMAT.into());
    m.put("format_version", EXPORT_VERSION.to_string());
    m.put("rpb_version", env!("CARGO_PKG_VERSION").into());
    m.put("naming", if paper { "paper" } else { "rpb" }.into());
    m.put("paper_compatible", incompatible.is_empty().to_string());
    m.put("paper_incompatible", incompatible.join("; "));
    m.put("variant", c.variant.name().into());
    m.put("amplification", c.amplification.to_string());
}

/// M1's settings, named as the config's `[controller]` keys ("none" without M1).
fn m1_settings(m: &mut Meta, c: &Controller) {
    match &c.ren {
        Some(ren) => {
            let d = ren.dims();
            m.put("ren_in", d.input.to_string());
            m.put("ren_out", d.output.to_string());
            m.put("ren_state", d.state.to_string());
            m.put("ren_nl", d.nl.to_string());
            match ren {
                M1::Contractive(r) => {
                    m.put("m1", "contractive".into());
                    m.put(
                        "output",
                        match r.convention {
                            OutputConvention::UpdatedState => "updated_state",
                            OutputConvention::CurrentState => "current_state",
                        }
                        .into(),
                    );
                    m.put("posdef_tol", r.posdef_tol.to_string());
                    m.put("contraction_rate_lb", r.contraction_rate_lb.to_string());
                    m.put("gamma", none());
                }
                M1::Lipschitz(r) => {
                    m.put("m1", "lipschitz".into());
                    m.put("output", "current_state".into());
                    m.put("posdef_tol", r.posdef_tol.to_string());
                    m.put("contraction_rate_lb", none());
                    m.put("gamma", r.gamma.to_string());
                }
            }
        }
        None => {
            m.put("m1", none());
            for k in [
                "ren_in",
                "ren_out",
                "ren_state",
                "ren_nl",
                "output",
                "posdef_tol",
                "contraction_rate_lb",
                "gamma",
            ] {
                m.put(k, none());
            }
        }
    }
    m.put("m1_bound", c.m1_bound.map_or_else(none, |b| b.to_string()));
}

/// M2's settings ("none" without an MLP).
fn m2_settings(m: &mut Meta, c: &Controller) {
    match &c.mlp {
        Some(mlp) => {
            let w = mlp.widths();
            m.put("mlp_widths", list(&w));
            m.put("mlp_hidden", list(&w[1..w.len() - 1]));
            m.put(
                "mlp_activation",
                match mlp.activation {
                    Activation::Sigmoid => "sigmoid",
                    Activation::Tanh => "tanh",
                }
                .into(),
            );
            m.put(
                "m2_lipschitz",
                mlp.lipschitz.map_or_else(none, |l| l.to_string()),
            );
        }
        None => {
            m.put("mlp_widths", none());
            m.put("mlp_hidden", none());
            m.put("mlp_activation", none());
            m.put("m2_lipschitz", none());
        }
    }
}

/// The plant's kind, step, dimensions, physics and the equations of its step.
fn plant_settings(m: &mut Meta, plant: &BuiltinPlant) {
    m.put("plant", plant.kind().into());
    m.put("h", plant.time_step().to_string());
    m.put("state_dim", plant.state_dim().to_string());
    m.put("reference_dim", plant.reference_dim().to_string());
    match plant {
        BuiltinPlant::Robots(r) => {
            let p = r.physics();
            m.put("agents", r.agents().to_string());
            m.put("mass", p.mass.to_string());
            m.put("k", p.k.to_string());
            m.put("b", p.b.to_string());
            m.put("b2", p.b2.to_string());
            m.put(
                "plant_step",
                "v+ = v + (r + delta - p); F = -K_p x - K_i v+; p+ = p + h q; q+ = q + h(-k/m p - b/m q) - h b2/m tanh(q) + h/m F".into(),
            );
            m.put(
                "state_layout",
                "x = [px py vx vy] per agent; v (integrator), r and delta = [x y] per agent".into(),
            );
        }
        BuiltinPlant::Linear(_) => {
            m.put(
                "plant_step",
                "v+ = v + (r + delta - C x); u = -K x - K_i v+; x+ = A x + B u".into(),
            );
            m.put(
                "state_layout",
                "x as A acts on it; v (integrator), r and delta = one entry per row of C".into(),
            );
        }
        BuiltinPlant::Pendulum(pend) => {
            let p = pend.physics();
            m.put("links", pend.links().to_string());
            m.put("mass", p.mass.to_string());
            m.put("length", p.length.to_string());
            m.put("b", p.b.to_string());
            m.put("g", p.g.to_string());
            m.put(
                "plant_step",
                "v+ = v + (r + delta - theta); tau = -k_p theta - k_d omega - k_i v+; theta+ = theta + h omega; omega+ = omega + h(-(g/l) sin theta - b/(m l^2) omega + tau/(m l^2))".into(),
            );
            m.put(
                "state_layout",
                "x = [theta omega] per link; v (integrator), r and delta = theta per link".into(),
            );
        }
    }
}
