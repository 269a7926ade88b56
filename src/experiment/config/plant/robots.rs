//! The robots' `[plant]` and `[base_controller]` keys (the paper's defaults):
//!
//! | key | default | |
//! |---|---|---|
//! | `agents` | 2 | number of robots |
//! | `h` | 0.05 | time step [s] |
//! | `mass`, `k`, `b`, `b2` | 1, 1, 1, 0.1 | mass, spring, damping, nonlinear drag (0: linear) |
//!
//! `[base_controller]`: `gains = "paper"` (the paper code's gains), `"explicit"` (`k_p`, `k_i`:
//! one agent's 2 × 4 and 2 × 2 blocks) or `"poles"` (`poles_x`, `poles_y`: three discrete
//! poles per axis, `placement` = `"closed_loop"` or `"reference_code"`); implied by the keys
//! given when `gains` is absent.

use super::{RawBaseController, RawPlant};
use crate::core::linalg::Matrix;
use crate::core::plant::robots::{PolePlacement, place_axis};
use crate::core::plant::{BuiltinPlant, PAPER_KI_AGENT, PAPER_KP_AGENT, RobotPhysics, Robots};
use crate::experiment::config::diagnostics::{Checker, S, dflt};

/// The most robots a plant may have (the collision loss and count are O(N²) per step).
pub(crate) const MAX_AGENTS: usize = 1000;

impl RawPlant {
    pub(super) fn resolve_robots(&mut self) {
        let phys = RobotPhysics::PAPER;
        dflt(&mut self.agents, 2);
        dflt(&mut self.h, phys.h);
        dflt(&mut self.mass, phys.mass);
        dflt(&mut self.k, phys.k);
        dflt(&mut self.b, phys.b);
        dflt(&mut self.b2, phys.b2);
    }

    /// The number of agents as written (2 if absent or unusable): other sections' defaults
    /// depend on it.
    pub(in crate::experiment::config) fn agents(&self) -> usize {
        self.agents
            .as_ref()
            .map_or(2, |a| *a.get_ref())
            .min(MAX_AGENTS)
    }

    /// (agents, physics).
    fn validate_robots(&self, checker: &mut Checker) -> (usize, RobotPhysics) {
        let mut agents = checker.count(&self.agents, "plant.agents", 1);
        if agents > MAX_AGENTS {
            checker.push(
                self.agents.as_ref().map(|a| a.span()),
                "plant.agents",
                format!("is {agents}, more than the {MAX_AGENTS} robots rpb simulates"),
                Some("the collision terms grow with the square of the number of robots; use fewer"),
            );
            agents = MAX_AGENTS;
        }
        let physics = RobotPhysics {
            h: checker.float(&self.h, "plant.h", |x| x > 0.0, "a positive time step"),
            mass: checker.float(&self.mass, "plant.mass", |x| x > 0.0, "a positive mass"),
            k: checker.float(&self.k, "plant.k", |x| x >= 0.0, "a spring constant ≥ 0"),
            b: checker.float(&self.b, "plant.b", |x| x >= 0.0, "a damping ≥ 0"),
            b2: checker.float(
                &self.b2,
                "plant.b2",
                |x| x >= 0.0,
                "a drag ≥ 0 (0 gives the linear plant)",
            ),
        };
        (agents, physics)
    }
}

impl RawBaseController {
    pub(super) fn resolve_robots(&mut self) {
        let implied = if self.k_p.is_some() || self.k_i.is_some() {
            "explicit"
        } else if self.poles_x.is_some() || self.poles_y.is_some() {
            "poles"
        } else {
            "paper"
        };
        dflt(&mut self.gains, implied.to_string());
        match self.gains.as_ref().map(|g| g.get_ref().as_str()) {
            Some("paper") => {
                dflt(
                    &mut self.k_p,
                    PAPER_KP_AGENT.iter().map(|r| r.to_vec()).collect(),
                );
                dflt(
                    &mut self.k_i,
                    PAPER_KI_AGENT.iter().map(|r| r.to_vec()).collect(),
                );
            }
            Some("poles") => dflt(&mut self.placement, PolePlacement::ClosedLoop),
            _ => {}
        }
    }

    /// K_p (2N × 4N) and K_i (2N × 2N), block-diagonal over the agents.
    fn validate_robots(
        &self,
        checker: &mut Checker,
        agents: usize,
        phys: &RobotPhysics,
    ) -> (Matrix, Matrix) {
        let fallback = Robots::tile_agent_gains(agents, &PAPER_KP_AGENT, &PAPER_KI_AGENT);
        let Some(gains) = checker.get(&self.gains, "base_controller.gains").cloned() else {
            return fallback;
        };
        match gains.get_ref().as_str() {
            "paper" | "explicit" => {
                let block = |checker: &mut Checker,
                             v: &S<Vec<Vec<f64>>>,
                             key: &str,
                             cols: usize|
                 -> Option<Vec<Vec<f64>>> {
                    let s = checker.get(v, key)?;
                    let m = s.get_ref();
                    if m.len() != 2
                        || m.iter()
                            .any(|r| r.len() != cols || r.iter().any(|x| !x.is_finite()))
                    {
                        checker.push(
                            Some(s.span()),
                            key,
                            format!("expected one agent's 2 × {cols} block of finite gains"),
                            Some(if cols == 4 {
                                "rows are the x and y forces, columns px, py, qx, qy"
                            } else {
                                "rows are the x and y forces, columns the x and y integrators"
                            }),
                        );
                        return None;
                    }
                    Some(m.clone())
                };
                let kp = block(checker, &self.k_p, "base_controller.k_p", 4);
                let ki = block(checker, &self.k_i, "base_controller.k_i", 2);
                match (kp, ki) {
                    (Some(kp), Some(ki)) => {
                        let kp: [[f64; 4]; 2] = [
                            [kp[0][0], kp[0][1], kp[0][2], kp[0][3]],
                            [kp[1][0], kp[1][1], kp[1][2], kp[1][3]],
                        ];
                        let ki: [[f64; 2]; 2] = [[ki[0][0], ki[0][1]], [ki[1][0], ki[1][1]]];
                        Robots::tile_agent_gains(agents, &kp, &ki)
                    }
                    _ => fallback,
                }
            }
            "poles" => {
                let placement = self
                    .placement
                    .as_ref()
                    .map_or(PolePlacement::ClosedLoop, |s| *s.get_ref());
                let mut axis = |v: &S<Vec<f64>>, key: &str| -> Option<[f64; 3]> {
                    let s = checker.get(v, key)?;
                    let p = s.get_ref();
                    if p.len() != 3 || p.iter().any(|z| !(z.is_finite() && z.abs() < 1.0)) {
                        checker.push(
                            Some(s.span()),
                            key,
                            format!(
                                "is {p:?}, expected 3 real discrete-time poles inside the unit circle"
                            ),
                            Some(
                                "e.g. the paper's exp(h·[-3, -4, -2]) = [0.8607, 0.8187, 0.9048]",
                            ),
                        );
                        return None;
                    }
                    Some([p[0], p[1], p[2]])
                };
                let px = axis(&self.poles_x, "base_controller.poles_x");
                let py = axis(&self.poles_y, "base_controller.poles_y");
                match (px, py) {
                    (Some(px), Some(py)) => Robots::gain_matrices(
                        agents,
                        place_axis(phys, px, placement),
                        place_axis(phys, py, placement),
                    ),
                    _ => fallback,
                }
            }
            other => {
                checker.push(
                    Some(gains.span()),
                    "base_controller.gains",
                    format!("is {other:?}, expected \"paper\", \"explicit\" or \"poles\""),
                    Some("\"explicit\" takes k_p and k_i, \"poles\" takes poles_x and poles_y"),
                );
                fallback
            }
        }
    }
}

/// The robots with their base controller, from both sections.
pub(super) fn validate(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
) -> BuiltinPlant {
    let (agents, physics) = plant.validate_robots(checker);
    let (k_p, k_i) = base.validate_robots(checker, agents, &physics);
    BuiltinPlant::Robots(Robots::new(agents, physics, &k_p, &k_i))
}
