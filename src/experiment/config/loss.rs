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
//! | `limits` | none | soft box constraints: `state` (index into x), `min` and/or `max`, `weight` (1000), `margin` (0: the penalty starts that far inside the box; violations count from the box) |
//!
//! A weight of 0 switches its term off. `q` weighs the tracking error of the plant's outputs,
//! `q_speed` its velocity components; the collision and obstacle keys (`alpha_col`,
//! `min_dist`, `alpha_obst`, `obstacles`) are the robots' only: for other plants they are an
//! error (their transient goals are `limits`).

use super::diagnostics::{Checker, S, dflt, pair};
use super::plant::PlantShape;
use crate::core::loss::{LossConfig, Obstacle, StateLimit};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLoss {
    pub q: S<f64>,
    pub q_speed: S<f64>,
    pub alpha_u: S<f64>,
    pub alpha_col: S<f64>,
    pub min_dist: S<f64>,
    pub alpha_obst: S<f64>,
    /// Each with the span of its table (a missing key is reported there).
    pub obstacles: Option<Vec<toml::Spanned<RawObstacle>>>,
    pub limits: Option<Vec<toml::Spanned<RawLimit>>>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLimit {
    pub state: S<usize>,
    pub min: S<f64>,
    pub max: S<f64>,
    pub weight: S<f64>,
    pub margin: S<f64>,
}

/// Default weight of a soft box constraint.
pub(crate) const LIMIT_WEIGHT: f64 = 1000.0;

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawObstacle {
    pub center: S<Vec<f64>>,
    pub cov: S<Vec<f64>>,
    pub radius: S<f64>,
}

impl RawLoss {
    pub(super) fn resolve(&mut self, plant: &PlantShape) {
        let l = self;
        dflt(&mut l.q, 100.0);
        dflt(&mut l.q_speed, 100.0);
        dflt(&mut l.alpha_u, 0.1 / 400.0);
        for lim in l.limits.iter_mut().flatten().map(|t| t.get_mut()) {
            dflt(&mut lim.weight, LIMIT_WEIGHT);
            dflt(&mut lim.margin, 0.0);
        }
        if !plant.planar() {
            return;
        }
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

    pub(super) fn validate(&self, checker: &mut Checker, plant: &PlantShape) -> LossConfig {
        let l = self;
        if !plant.planar() {
            refuse_robot_keys(l, checker, plant);
        }
        let state_dim = plant.dims.map(|d| d.0);
        let limits = l
            .limits
            .iter()
            .flatten()
            .enumerate()
            .map(|(i, table)| state_limit(checker, i, table, state_dim))
            .collect();
        if !plant.planar() {
            return LossConfig {
                limits,
                ..LossConfig::quadratic(
                    weight_or_zero(checker, &l.q, "loss.q"),
                    weight_or_zero(checker, &l.q_speed, "loss.q_speed"),
                    weight_or_zero(checker, &l.alpha_u, "loss.alpha_u"),
                )
            };
        }
        let obstacles = l
            .obstacles
            .clone()
            .unwrap_or_default()
            .iter()
            .enumerate()
            .map(|(i, table)| obstacle(checker, i, table))
            .collect();
        LossConfig {
            q: optional_weight(checker, &l.q, "loss.q"),
            q_speed: optional_weight(checker, &l.q_speed, "loss.q_speed"),
            alpha_u: optional_weight(checker, &l.alpha_u, "loss.alpha_u"),
            alpha_col: optional_weight(checker, &l.alpha_col, "loss.alpha_col"),
            min_dist: checker.float(
                &l.min_dist,
                "loss.min_dist",
                |x| x > 0.0,
                "a positive distance",
            ),
            alpha_obst: optional_weight(checker, &l.alpha_obst, "loss.alpha_obst"),
            obstacles,
            planar_agents: true,
            limits,
        }
    }
}

/// The collision and obstacle keys, given for a plant other than the robots: each an error.
fn refuse_robot_keys(l: &RawLoss, checker: &mut Checker, plant: &PlantShape) {
    let first_obstacle = l.obstacles.iter().flatten().map(|o| o.span()).next();
    for (key, sp) in [
        ("alpha_col", l.alpha_col.as_ref().map(|s| s.span())),
        ("min_dist", l.min_dist.as_ref().map(|s| s.span())),
        ("alpha_obst", l.alpha_obst.as_ref().map(|s| s.span())),
        ("obstacles", first_obstacle),
    ] {
        if let Some(sp) = sp {
            checker.push(
                Some(sp),
                &format!("loss.{key}"),
                format!(
                    "is a key of kind robots, not of kind {}: collisions and obstacles need planar agents",
                    plant.kind
                ),
                Some("express a transient goal of this plant as soft box constraints on its states: [[loss.limits]] state = …, max = …"),
            );
        }
    }
}

/// `[[loss.limits]]` number `i`: a state index below n, a finite min and/or max (min ≤ max),
/// a positive weight, a margin ≥ 0 that leaves the box non-empty.
fn state_limit(
    checker: &mut Checker,
    i: usize,
    table: &toml::Spanned<RawLimit>,
    state_dim: Option<usize>,
) -> StateLimit {
    let lim = table.get_ref();
    let key = |k: &str| format!("loss.limits[{i}].{k}");
    let state = match checker.get_in(&lim.state, &key("state"), table.span()) {
        Some(s) => {
            let j = *s.get_ref();
            if let Some(n) = state_dim
                && j >= n
            {
                checker.push(
                    Some(s.span()),
                    &key("state"),
                    format!("is {j}, expected a state index below n = {n}"),
                    Some("states are numbered from 0 in the plant's order"),
                );
            }
            j
        }
        None => 0,
    };
    let bound = |checker: &mut Checker, v: &S<f64>, name: &str| {
        let s = v.as_ref()?;
        let x = *s.get_ref();
        if !x.is_finite() {
            checker.push(
                Some(s.span()),
                &key(name),
                format!("is {x}, expected a finite bound"),
                None,
            );
        }
        Some(x)
    };
    let min = bound(checker, &lim.min, "min");
    let max = bound(checker, &lim.max, "max");
    match (min, max) {
        (None, None) => checker.push(
            Some(table.span()),
            &format!("loss.limits[{i}]"),
            "has neither min nor max",
            Some("give min, max or both"),
        ),
        (Some(lo), Some(hi)) if lo > hi => checker.push(
            lim.min.as_ref().map(|s| s.span()),
            &key("min"),
            format!("is {lo}, above max = {hi}"),
            None,
        ),
        _ => {}
    }
    let weight = checker.float(
        &lim.weight,
        &key("weight"),
        |x| x > 0.0,
        "a positive weight",
    );
    let margin = checker.float(
        &lim.margin,
        &key("margin"),
        |x| x >= 0.0,
        "a margin ≥ 0 (how far inside the box the penalty starts)",
    );
    if let (Some(lo), Some(hi)) = (min, max)
        && margin.is_finite()
        && lo + margin > hi - margin
    {
        checker.push(
            lim.margin.as_ref().map(|s| s.span()),
            &key("margin"),
            format!("is {margin}, more than half the box [{lo}, {hi}]"),
            None,
        );
    }
    StateLimit {
        state,
        min,
        max,
        weight,
        margin,
    }
}

/// `[[loss.obstacles]]` number `i`: a finite center [x, y], variances > 0, a radius ≥ 0.
fn obstacle(checker: &mut Checker, i: usize, table: &toml::Spanned<RawObstacle>) -> Obstacle {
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
            match pair(s.get_ref()).filter(|c| c.iter().all(|v| v.is_finite() && *v > 0.0)) {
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
    Obstacle {
        center,
        cov,
        radius,
    }
}

/// A weight ≥ 0 of a robots' term (0: the term is off, `None`).
fn optional_weight(checker: &mut Checker, v: &S<f64>, key: &str) -> Option<f64> {
    let w = checker.float(
        v,
        key,
        |x| x >= 0.0,
        "a weight ≥ 0 (0 switches the term off)",
    );
    (w > 0.0).then_some(w)
}

/// A weight ≥ 0 of a quadratic term (0: off).
fn weight_or_zero(checker: &mut Checker, v: &S<f64>, key: &str) -> f64 {
    let w = checker.float(
        v,
        key,
        |x| x >= 0.0,
        "a weight ≥ 0 (0 switches the term off)",
    );
    if w.is_finite() { w.max(0.0) } else { 0.0 }
}
