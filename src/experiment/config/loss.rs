//! `[loss]` and `[[loss.obstacles]]`: the training cost (see [`crate::core::loss`] for its
//! terms). Defaults are the paper code's corridor weights.
//!
//! | key | default | |
//! |---|---|---|
//! | `q`, `q_speed` | 100, 100 | weights of the tracking error and of the speed |
//! | `alpha_u` | 0.1 / 400 | weight of |δ|² |
//! | `alpha_col`, `min_dist` | 100, 1.0 | robot–robot collision term, active below min_dist + 0.2 |
//! | `alpha_obst` | 5000 | obstacle term |
//! | `obstacles` | none | `center = [x, y]`, `cov = [σ²x, σ²y]` (0.2, 0.2), `radius` (√max cov) |
//!
//! A weight of 0 switches its term off.

use super::diagnostics::{Checker, S, dflt, pair};
use crate::core::loss::{LossConfig, Obstacle};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLoss {
    pub q: S<f64>,
    pub q_speed: S<f64>,
    pub alpha_u: S<f64>,
    pub alpha_col: S<f64>,
    pub min_dist: S<f64>,
    pub alpha_obst: S<f64>,
    /// Each with the span of its table (a missing key is reported there).
    pub obstacles: Option<Vec<toml::Spanned<RawObstacle>>>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawObstacle {
    pub center: S<Vec<f64>>,
    pub cov: S<Vec<f64>>,
    pub radius: S<f64>,
}

impl RawLoss {
    pub(super) fn resolve(&mut self) {
        let l = self;
        dflt(&mut l.q, 100.0);
        dflt(&mut l.q_speed, 100.0);
        dflt(&mut l.alpha_u, 0.1 / 400.0);
        dflt(&mut l.alpha_col, 100.0);
        dflt(&mut l.min_dist, 1.0);
        dflt(&mut l.alpha_obst, 5000.0);
        let obstacles = l.obstacles.get_or_insert_with(Vec::new);
        for ob in obstacles.iter_mut().map(|o| o.get_mut()) {
            dflt(&mut ob.cov, vec![0.2, 0.2]);
            let sigma = ob
                .cov
                .as_ref()
                .map(|c| {
                    c.get_ref()
                        .iter()
                        .fold(0.0f64, |m, v| m.max(*v))
                        .max(0.0)
                        .sqrt()
                })
                .unwrap_or(0.0);
            dflt(&mut ob.radius, sigma);
        }
    }

    pub(super) fn validate(&self, checker: &mut Checker) -> LossConfig {
        let l = self;
        let weight = |checker: &mut Checker, v: &S<f64>, key: &str| {
            let w = checker.float(
                v,
                key,
                |x| x >= 0.0,
                "a weight ≥ 0 (0 switches the term off)",
            );
            (w > 0.0).then_some(w)
        };
        let mut obstacles = Vec::new();
        for (i, table) in l.obstacles.clone().unwrap_or_default().iter().enumerate() {
            let ob = table.get_ref();
            let key = |k: &str| format!("loss.obstacles[{i}].{k}");
            let center = match checker.get_in(&ob.center, &key("center"), table.span()) {
                Some(s) => match pair(s.get_ref()).filter(|c| c.iter().all(|v| v.is_finite())) {
                    Some(c) => c,
                    None => {
                        checker.push(
                            Some(s.span()),
                            &key("center"),
                            format!("is {:?}, expected [x, y]", s.get_ref()),
                            Some("e.g. center = [1.5, 0.0]"),
                        );
                        [0.0; 2]
                    }
                },
                None => [0.0; 2],
            };
            let cov = match ob.cov.as_ref() {
                Some(s) => {
                    match pair(s.get_ref()).filter(|c| c.iter().all(|v| v.is_finite() && *v > 0.0))
                    {
                        Some(c) => c,
                        None => {
                            checker.push(
                                Some(s.span()),
                                &key("cov"),
                                format!(
                                    "is {:?}, expected [σ²x, σ²y] with both variances > 0",
                                    s.get_ref()
                                ),
                                Some("the obstacle is a Gaussian bump with diagonal covariance"),
                            );
                            [1.0; 2]
                        }
                    }
                }
                None => [1.0; 2],
            };
            let radius = checker.float(&ob.radius, &key("radius"), |x| x >= 0.0, "a radius ≥ 0");
            obstacles.push(Obstacle {
                center,
                cov,
                radius,
            });
        }
        LossConfig {
            q: weight(checker, &l.q, "loss.q"),
            q_speed: weight(checker, &l.q_speed, "loss.q_speed"),
            alpha_u: weight(checker, &l.alpha_u, "loss.alpha_u"),
            alpha_col: weight(checker, &l.alpha_col, "loss.alpha_col"),
            min_dist: checker.float(
                &l.min_dist,
                "loss.min_dist",
                |x| x > 0.0,
                "a positive distance",
            ),
            alpha_obst: weight(checker, &l.alpha_obst, "loss.alpha_obst"),
            obstacles,
        }
    }
}
