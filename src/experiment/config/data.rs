//! `[data]`, `[data.reference]` and `[data.test_reference]`: the horizons, the sizes of the
//! training, validation and test sets, how initial states and references are drawn.
//!
//! | key | default | |
//! |---|---|---|
//! | `horizon` | 100 | training horizon T (steps) |
//! | `eval_horizon` | 4 T | extended horizon of evaluation (tracking metrics) |
//! | `train`, `validation`, `test` | 200, 50, 500 | set sizes |
//! | `initial_positions` | robots on a row at y = −2 | one [x, y] per agent |
//! | `initial_noise`, `initial_velocity_noise` | 0.5, 0 | std of the initial state draws |
//! | `target_tolerance` | 0.1 | distance at which a robot counts as settled |
//! | `reference.kind` | `"box"` (`"fixed"` if `targets` given) | `targets`, or `x`, `y`, `min_separation` |
//!
//! `test_reference` (same keys) draws the test set's references differently (e.g. an unseen
//! target).
//!
//! Plants other than the robots use, instead of `initial_positions` and the robots' reference
//! keys:
//!
//! | key | default | |
//! |---|---|---|
//! | `initial_state` | 0 | the mean initial state x₀ (n values) |
//! | `initial_noise`, `initial_velocity_noise` | 0, 0 | std of x₀'s non-velocity and velocity components |
//! | `reference.kind` | `"uniform"` (`"fixed"` if `value` given) | `value` (p values), or `low`, `high` (p values each, default −1, 1) |

use super::diagnostics::{Checker, S, dflt, pair};
use super::plant::PlantShape;
use crate::core::rng::Rng;
use crate::experiment::scenario::{DataSpec, InitialSpec, ReferenceSpec, sample_separated};
use serde::{Deserialize, Serialize};

/// The default seed of the validation and test sets: the paper code's seed, so that the
/// paper's configs (experiment.seed = 5) keep their test scenarios.
pub const DEFAULT_TEST_SEED: u64 = 5;

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawData {
    pub horizon: S<usize>,
    pub eval_horizon: S<usize>,
    pub train: S<usize>,
    pub validation: S<usize>,
    pub test: S<usize>,
    /// Seed of the validation and test sets (independent of experiment.seed, so that every
    /// training seed is validated and tested on the same scenarios).
    pub test_seed: S<u64>,
    pub initial_positions: S<Vec<Vec<f64>>>,
    pub initial_state: S<Vec<f64>>,
    pub initial_noise: S<f64>,
    pub initial_velocity_noise: S<f64>,
    pub target_tolerance: S<f64>,
    pub reference: Option<RawReference>,
    pub test_reference: Option<RawReference>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawReference {
    /// "fixed" (targets) or "box" (x, y, min_separation).
    pub kind: S<String>,
    pub targets: S<Vec<Vec<f64>>>,
    pub x: S<Vec<f64>>,
    pub y: S<Vec<f64>>,
    pub min_separation: S<f64>,
    pub value: S<Vec<f64>>,
    pub low: S<Vec<f64>>,
    pub high: S<Vec<f64>>,
}

impl RawData {
    pub(super) fn resolve(&mut self, plant: &PlantShape) {
        let d = self;
        dflt(&mut d.horizon, 100);
        let horizon = d.horizon.as_ref().map_or(100, |h| *h.get_ref());
        // A derived default must not raise an error of its own when `horizon` is invalid.
        dflt(&mut d.eval_horizon, horizon.max(1).saturating_mul(4));
        dflt(&mut d.train, 200);
        dflt(&mut d.validation, 50);
        dflt(&mut d.test, 500);
        dflt(&mut d.test_seed, DEFAULT_TEST_SEED);
        if !plant.is_robots() {
            if let Some((n, p)) = plant.dims {
                dflt(&mut d.initial_state, vec![0.0; n]);
                let r = d.reference.get_or_insert_with(Default::default);
                resolve_state_reference(r, p);
                if let Some(tr) = d.test_reference.as_mut() {
                    resolve_state_reference(tr, p);
                }
            }
            dflt(&mut d.initial_noise, 0.0);
            dflt(&mut d.initial_velocity_noise, 0.0);
            dflt(&mut d.target_tolerance, 0.1);
            return;
        }
        let agents = plant.agents;
        let starts: Vec<Vec<f64>> = (0..agents)
            .map(|i| {
                let x = if agents == 1 {
                    0.0
                } else {
                    -2.0 + 4.0 * i as f64 / (agents - 1) as f64
                };
                vec![x, -2.0]
            })
            .collect();
        dflt(&mut d.initial_positions, starts);
        dflt(&mut d.initial_noise, 0.5);
        dflt(&mut d.initial_velocity_noise, 0.0);
        dflt(&mut d.target_tolerance, 0.1);
        let r = d.reference.get_or_insert_with(Default::default);
        resolve_reference(r, agents);
        if let Some(tr) = d.test_reference.as_mut() {
            resolve_reference(tr, agents);
        }
    }

    pub(super) fn validate(&self, checker: &mut Checker, plant: &PlantShape) -> DataSpec {
        let d = self;
        let agents = plant.agents;
        self.refuse_foreign_keys(checker, plant);
        let horizon = checker.count(&d.horizon, "data.horizon", 1);
        let eval_horizon = checker.count(&d.eval_horizon, "data.eval_horizon", 1);
        let n_train = checker.count(&d.train, "data.train", 1);
        let n_validation = checker.count(&d.validation, "data.validation", 1);
        let n_test = checker.count(&d.test, "data.test", 1);
        let initial = if plant.is_robots() {
            InitialSpec::Agents(self.initial_positions(checker, agents))
        } else {
            let n = plant.dims.map_or(0, |d| d.0);
            // Unknown sizes (a bad plant, reported there) leave nothing to check here.
            let mean = match plant
                .dims
                .and_then(|_| checker.get(&d.initial_state, "data.initial_state"))
            {
                Some(s) if s.get_ref().len() != n || s.get_ref().iter().any(|x| !x.is_finite()) => {
                    checker.push(
                        Some(s.span()),
                        "data.initial_state",
                        format!(
                            "has {} entries, expected the n = {n} finite components of x₀",
                            s.get_ref().len()
                        ),
                        Some("give one finite number per state, e.g. initial_state = [0.0, 0.0] for n = 2"),
                    );
                    vec![0.0; n]
                }
                Some(s) => s.get_ref().clone(),
                None => vec![0.0; n],
            };
            InitialSpec::State {
                mean,
                velocities: plant.velocities.clone(),
            }
        };
        let reference = reference_spec(checker, d.reference.as_ref(), "data.reference", plant);
        let test_reference = d
            .test_reference
            .as_ref()
            .map(|r| reference_spec(checker, Some(r), "data.test_reference", plant));
        DataSpec {
            horizon,
            eval_horizon,
            n_train,
            n_validation,
            n_test,
            test_seed: d
                .test_seed
                .as_ref()
                .map_or(DEFAULT_TEST_SEED, |s| *s.get_ref()),
            initial,
            initial_noise: checker.float(
                &d.initial_noise,
                "data.initial_noise",
                |x| x >= 0.0,
                "a standard deviation ≥ 0",
            ),
            initial_velocity_noise: checker.float(
                &d.initial_velocity_noise,
                "data.initial_velocity_noise",
                |x| x >= 0.0,
                "a standard deviation ≥ 0",
            ),
            target_tolerance: checker.float(
                &d.target_tolerance,
                "data.target_tolerance",
                |x| x > 0.0,
                "a positive distance",
            ),
            reference,
            test_reference,
        }
    }

    /// The robots' initial positions, one pair per agent.
    fn initial_positions(&self, checker: &mut Checker, agents: usize) -> Vec<[f64; 2]> {
        let d = self;
        match checker.get(&d.initial_positions, "data.initial_positions") {
            Some(s) => {
                let v: Vec<Option<[f64; 2]>> = s.get_ref().iter().map(|p| pair(p)).collect();
                if v.len() != agents
                    || v.iter()
                        .any(|p| p.is_none_or(|p| !p.iter().all(|x| x.is_finite())))
                {
                    checker.push(
                        Some(s.span()),
                        "data.initial_positions",
                        format!(
                            "has {} entries, expected {agents} pairs [x, y] (one per agent)",
                            v.len()
                        ),
                        None,
                    );
                    vec![[0.0; 2]; agents]
                } else {
                    v.into_iter().flatten().collect()
                }
            }
            None => vec![[0.0; 2]; agents],
        }
    }

    /// Keys of the other kind of data: the robots' `initial_positions` and reference box
    /// for other plants, `initial_state` and a reference vector for the robots.
    fn refuse_foreign_keys(&self, checker: &mut Checker, plant: &PlantShape) {
        let foreign: &[&str] = if plant.is_robots() {
            &["linear", "pendulum"]
        } else {
            &["robots"]
        };
        let sp = |v: Option<std::ops::Range<usize>>| v;
        let mut keys: Vec<(String, Option<std::ops::Range<usize>>)> = Vec::new();
        if plant.is_robots() {
            keys.push((
                "data.initial_state".into(),
                sp(self.initial_state.as_ref().map(|s| s.span())),
            ));
        } else {
            keys.push((
                "data.initial_positions".into(),
                sp(self.initial_positions.as_ref().map(|s| s.span())),
            ));
        }
        for (name, r) in [
            ("reference", &self.reference),
            ("test_reference", &self.test_reference),
        ] {
            let Some(r) = r else { continue };
            if plant.is_robots() {
                for (k, v) in [("value", &r.value), ("low", &r.low), ("high", &r.high)] {
                    keys.push((format!("data.{name}.{k}"), v.as_ref().map(|s| s.span())));
                }
            } else {
                keys.push((
                    format!("data.{name}.targets"),
                    r.targets.as_ref().map(|s| s.span()),
                ));
                for (k, v) in [("x", &r.x), ("y", &r.y)] {
                    keys.push((format!("data.{name}.{k}"), v.as_ref().map(|s| s.span())));
                }
                keys.push((
                    format!("data.{name}.min_separation"),
                    r.min_separation.as_ref().map(|s| s.span()),
                ));
            }
        }
        for (key, span) in keys {
            if let Some(span) = span {
                checker.foreign_key(span, &key, foreign, plant.kind);
            }
        }
    }
}

/// The reference defaults of a plant other than the robots: fixed at `value`, or uniform in
/// [−1, 1] per component.
fn resolve_state_reference(r: &mut RawReference, p: usize) {
    let implied = if r.value.is_some() {
        "fixed"
    } else {
        "uniform"
    };
    dflt(&mut r.kind, implied.to_string());
    if r.kind.as_ref().is_some_and(|k| k.get_ref() == "uniform") {
        dflt(&mut r.low, vec![-1.0; p]);
        dflt(&mut r.high, vec![1.0; p]);
    }
}

fn resolve_reference(r: &mut RawReference, agents: usize) {
    let implied = if r.targets.is_some() { "fixed" } else { "box" };
    dflt(&mut r.kind, implied.to_string());
    if r.kind.as_ref().is_some_and(|k| k.get_ref() == "box") {
        dflt(&mut r.x, vec![-2.0, 2.0]);
        dflt(&mut r.y, vec![2.0, 2.0]);
        dflt(&mut r.min_separation, if agents > 1 { 1.0 } else { 0.0 });
    }
}

fn reference_spec(
    checker: &mut Checker,
    r: Option<&RawReference>,
    key: &str,
    plant: &PlantShape,
) -> ReferenceSpec {
    if !plant.is_robots() {
        return state_reference_spec(checker, r, key, plant.dims.map_or(0, |d| d.1));
    }
    let agents = plant.agents;
    let fallback = ReferenceSpec::Fixed(vec![[0.0; 2]; agents]);
    let Some(r) = r else { return fallback };
    let Some(kind) = checker.get(&r.kind, &format!("{key}.kind")).cloned() else {
        return fallback;
    };
    match kind.get_ref().as_str() {
        "fixed" => {
            let k = format!("{key}.targets");
            let Some(s) = checker.get(&r.targets, &k) else {
                return fallback;
            };
            let v: Vec<Option<[f64; 2]>> = s.get_ref().iter().map(|p| pair(p)).collect();
            if v.len() != agents
                || v.iter()
                    .any(|p| p.is_none_or(|p| !p.iter().all(|x| x.is_finite())))
            {
                checker.push(
                    Some(s.span()),
                    &k,
                    format!(
                        "has {} entries, expected {agents} pairs [x, y] (one target per agent)",
                        v.len()
                    ),
                    Some("e.g. targets = [[2.0, 2.0], [-2.0, 2.0]] for two robots"),
                );
                return fallback;
            }
            ReferenceSpec::Fixed(v.into_iter().flatten().collect())
        }
        "box" => {
            let mut interval = |v: &S<Vec<f64>>, name: &str| -> [f64; 2] {
                let k = format!("{key}.{name}");
                match checker.get(v, &k) {
                    Some(s) => match pair(s.get_ref())
                        .filter(|p| p[0].is_finite() && p[1].is_finite() && p[0] <= p[1])
                    {
                        Some(p) => p,
                        None => {
                            checker.push(
                                Some(s.span()),
                                &k,
                                format!(
                                    "is {:?}, expected [low, high] with low ≤ high",
                                    s.get_ref()
                                ),
                                Some("e.g. x = [-2.0, 2.0]; a point is [v, v]"),
                            );
                            [0.0; 2]
                        }
                    },
                    None => [0.0; 2],
                }
            };
            let x = interval(&r.x, "x");
            let y = interval(&r.y, "y");
            let k = format!("{key}.min_separation");
            let min_separation =
                checker.float(&r.min_separation, &k, |v| v >= 0.0, "a distance ≥ 0");
            if agents >= 2 && min_separation.is_finite() && min_separation > 0.0 {
                // The farthest two points of a box are its diagonal; more agents need more
                // room, checked by trying to draw a configuration.
                let diag = ((x[1] - x[0]).powi(2) + (y[1] - y[0]).powi(2)).sqrt();
                let feasible = diag >= min_separation
                    && sample_separated(
                        &mut Rng::seed_from_u64(0),
                        x,
                        y,
                        min_separation,
                        agents,
                        20_000,
                    )
                    .is_some();
                if !feasible {
                    checker.push(
                        r.min_separation.as_ref().map(|s| s.span()),
                        &k,
                        format!("{min_separation} cannot be met by {agents} targets in the box x ∈ [{}, {}], y ∈ [{}, {}] (diagonal {diag:.3})", x[0], x[1], y[0], y[1]),
                        Some("enlarge the box or lower min_separation"),
                    );
                }
            }
            ReferenceSpec::Box {
                x,
                y,
                min_separation,
            }
        }
        other => {
            checker.push(
                Some(kind.span()),
                &format!("{key}.kind"),
                format!("is {other:?}, expected \"fixed\" or \"box\""),
                Some(
                    "\"fixed\" takes targets = [[x, y], …]; \"box\" takes x, y and min_separation",
                ),
            );
            fallback
        }
    }
}

/// The reference of a plant other than the robots: `"fixed"` (`value`) or `"uniform"`
/// (`low`, `high`), p components each.
fn state_reference_spec(
    checker: &mut Checker,
    r: Option<&RawReference>,
    key: &str,
    p: usize,
) -> ReferenceSpec {
    let fallback = ReferenceSpec::Value(vec![0.0; p]);
    let Some(r) = r else { return fallback };
    let Some(kind) = checker.get(&r.kind, &format!("{key}.kind")).cloned() else {
        return fallback;
    };
    let vector = |checker: &mut Checker, v: &S<Vec<f64>>, name: &str| -> Option<Vec<f64>> {
        let k = format!("{key}.{name}");
        let s = checker.get(v, &k)?;
        let x = s.get_ref();
        if x.len() != p || x.iter().any(|v| !v.is_finite()) {
            checker.push(
                Some(s.span()),
                &k,
                format!("has {} entries, expected the p = {p} finite components of the reference (one per tracked output)", x.len()),
                None,
            );
            return None;
        }
        Some(x.clone())
    };
    match kind.get_ref().as_str() {
        "fixed" => vector(checker, &r.value, "value").map_or(fallback, ReferenceSpec::Value),
        "uniform" => {
            let low = vector(checker, &r.low, "low");
            let high = vector(checker, &r.high, "high");
            match (low, high) {
                (Some(low), Some(high)) => {
                    if let Some(i) = (0..p).find(|&i| low[i] > high[i]) {
                        checker.push(
                            r.low.as_ref().map(|s| s.span()),
                            &format!("{key}.low"),
                            format!("component {i} is {}, above high = {}", low[i], high[i]),
                            None,
                        );
                        return fallback;
                    }
                    ReferenceSpec::Uniform { low, high }
                }
                _ => fallback,
            }
        }
        other => {
            checker.push(
                Some(kind.span()),
                &format!("{key}.kind"),
                format!("is {other:?}, expected \"fixed\" (value) or \"uniform\" (low, high)"),
                None,
            );
            fallback
        }
    }
}
