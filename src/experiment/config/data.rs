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
//!
//! **Waypoints** (robots): `reference.kind = "waypoints"` gives each robot a sequence of
//! targets, one `[[data.reference.segments]]` table per segment, each with the keys of a
//! constant reference (`kind = "fixed"` with `targets`, `"box"` with `x`, `y`,
//! `min_separation`) or `kind = "start"` (back to `initial_positions`). When a robot moves on
//! to its next target:
//!
//! | key | | |
//! |---|---|---|
//! | `switch` | `"steps"` | every robot at the steps `switch_steps` (one per switch, increasing) |
//! | | `"random"` | each robot `switch_range = [low, high]` steps (uniform) after its previous switch |
//! | | `"reached"` | each robot at the step after it comes within `switch_tolerance` of its target in a pre-rollout of the base controller alone (the switch times are then fixed per scenario: see `experiment::scenario`) |
//!
//! `switch` defaults to the kind its keys imply (`switch_range`: random, `switch_tolerance`:
//! reached, else steps).
//!
//! `test_reference` (same keys) draws the test set's references differently (e.g. an unseen
//! target).
//!
//! **Reference changes.** A reference-aware M1 (`controller.m1_inputs = ["w_hat",
//! "reference_change"]`) receives Δrₜ = rₜ − rₜ₋₁ (r₋₁ = 0), which must be in ℓp for
//! Theorem 1, i.e. the reference must change finitely often. Every kind here does: `fixed`,
//! `box`, `value` and `uniform` draw one constant reference per scenario (Δr is the impulse
//! r₀ at t = 0), and `waypoints` switch each robot at most once per segment after the first,
//! at steps fixed per scenario (`steps`, `random`; `reached`: within the pre-rollout's
//! horizon), after which the reference holds its last value
//! ([`crate::core::rollout::Scenario::reference_at`]). No kind changes infinitely often, so
//! none is refused; a kind added here that does (a periodic or ramp reference) must refuse
//! `reference_change`.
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
use crate::experiment::scenario::{
    DataSpec, InitialSpec, ReferenceSpec, Switching, Waypoints, sample_separated,
};
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// The default seed of the validation and test sets: the paper code's seed, so that the
/// paper's configs (experiment.seed = 5) keep their test scenarios.
pub(crate) const DEFAULT_TEST_SEED: u64 = 5;

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawData {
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
pub(crate) struct RawReference {
    /// "fixed" (targets) or "box" (x, y, min_separation).
    pub kind: S<String>,
    pub targets: S<Vec<Vec<f64>>>,
    pub x: S<Vec<f64>>,
    pub y: S<Vec<f64>>,
    pub min_separation: S<f64>,
    pub value: S<Vec<f64>>,
    pub low: S<Vec<f64>>,
    pub high: S<Vec<f64>>,
    /// Waypoints: one constant reference per segment, and when to switch.
    pub segments: S<Vec<RawReference>>,
    pub switch: S<String>,
    pub switch_steps: S<Vec<usize>>,
    pub switch_range: S<Vec<usize>>,
    pub switch_tolerance: S<f64>,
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
                if plant.planar() {
                    resolve_reference(r, plant.agents);
                } else {
                    resolve_state_reference(r, p);
                }
                if let Some(tr) = d.test_reference.as_mut() {
                    if plant.planar() {
                        resolve_reference(tr, plant.agents);
                    } else {
                        resolve_state_reference(tr, p);
                    }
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
        if eval_horizon < horizon
            && let Some(s) = d.eval_horizon.as_ref()
        {
            checker.push(
                Some(s.span()),
                "data.eval_horizon",
                format!(
                    "is {eval_horizon}, below data.horizon = {horizon}: the metrics would run over the training horizon instead"
                ),
                Some("omit it (default 4 × horizon) or set it to at least data.horizon"),
            );
        }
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
                agents: plant.agents,
            }
        };
        let starts = match &initial {
            InitialSpec::Agents(p) => p.clone(),
            InitialSpec::State { .. } => Vec::new(),
        };
        let reference = reference_spec(
            checker,
            d.reference.as_ref(),
            "data.reference",
            plant,
            &starts,
        );
        let test_reference = d
            .test_reference
            .as_ref()
            .map(|r| reference_spec(checker, Some(r), "data.test_reference", plant, &starts));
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
            if plant.planar() {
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
                keys.push((
                    format!("data.{name}.segments"),
                    r.segments.as_ref().map(|s| s.span()),
                ));
                for (k, v) in [
                    ("switch", r.switch.as_ref().map(|s| s.span())),
                    ("switch_steps", r.switch_steps.as_ref().map(|s| s.span())),
                    ("switch_range", r.switch_range.as_ref().map(|s| s.span())),
                    (
                        "switch_tolerance",
                        r.switch_tolerance.as_ref().map(|s| s.span()),
                    ),
                ] {
                    keys.push((format!("data.{name}.{k}"), v));
                }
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
    let implied = if r.targets.is_some() {
        "fixed"
    } else if r.segments.is_some() {
        "waypoints"
    } else {
        "box"
    };
    dflt(&mut r.kind, implied.to_string());
    if r.kind.as_ref().is_some_and(|k| k.get_ref() == "waypoints") {
        let implied = if r.switch_range.is_some() {
            "random"
        } else if r.switch_tolerance.is_some() {
            "reached"
        } else {
            "steps"
        };
        dflt(&mut r.switch, implied.to_string());
        if let Some(segments) = r.segments.as_mut() {
            for seg in segments.get_mut() {
                resolve_reference(seg, agents);
            }
        }
    }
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
    starts: &[[f64; 2]],
) -> ReferenceSpec {
    if !plant.planar() {
        return state_reference_spec(checker, r, key, plant.dims.map_or(0, |d| d.1));
    }
    let agents = plant.agents;
    let fallback = ReferenceSpec::Fixed(vec![[0.0; 2]; agents]);
    let Some(r) = r else { return fallback };
    let Some(kind) = checker.get(&r.kind, &format!("{key}.kind")).cloned() else {
        return fallback;
    };
    // A segment of waypoints is itself a constant reference, or the starts.
    let segment = key.ends_with(']');
    if kind.get_ref() != "waypoints" {
        refuse_waypoint_keys(checker, r, key);
    }
    match kind.get_ref().as_str() {
        "fixed" => refuse_other_keys(checker, r, key, "fixed", &["targets"]),
        "box" => refuse_other_keys(checker, r, key, "box", &["x", "y", "min_separation"]),
        "start" => refuse_other_keys(checker, r, key, "start", &[]),
        _ => {}
    }
    match kind.get_ref().as_str() {
        "start" if segment => ReferenceSpec::Fixed(starts.to_vec()),
        "waypoints" if !segment => waypoints_spec(checker, r, key, plant, starts),
        "fixed" => fixed_targets(checker, r, key, agents).map_or(fallback, ReferenceSpec::Fixed),
        "box" => box_spec(checker, r, key, agents),
        other => {
            refuse_kind(checker, &kind, key, other, segment);
            fallback
        }
    }
}

/// `kind = "fixed"`: one finite target [x, y] per agent.
fn fixed_targets(
    checker: &mut Checker,
    r: &RawReference,
    key: &str,
    agents: usize,
) -> Option<Vec<[f64; 2]>> {
    let k = format!("{key}.targets");
    let s = checker.get(&r.targets, &k)?;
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
        return None;
    }
    Some(v.into_iter().flatten().collect())
}

/// `kind = "box"`: targets drawn in x × y, at least `min_separation` apart (checked to be
/// possible by drawing one configuration).
fn box_spec(checker: &mut Checker, r: &RawReference, key: &str, agents: usize) -> ReferenceSpec {
    let x = interval(checker, &r.x, &format!("{key}.x"));
    let y = interval(checker, &r.y, &format!("{key}.y"));
    let k = format!("{key}.min_separation");
    let min_separation = checker.float(&r.min_separation, &k, |v| v >= 0.0, "a distance ≥ 0");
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

/// An interval [low, high] of a box side (`k` its key), low ≤ high.
fn interval(checker: &mut Checker, v: &S<Vec<f64>>, k: &str) -> [f64; 2] {
    match checker.get(v, k) {
        Some(s) => match pair(s.get_ref())
            .filter(|p| p[0].is_finite() && p[1].is_finite() && p[0] <= p[1])
        {
            Some(p) => p,
            None => {
                checker.push(
                    Some(s.span()),
                    k,
                    format!("is {:?}, expected [low, high] with low ≤ high", s.get_ref()),
                    Some("e.g. x = [-2.0, 2.0]; a point is [v, v]"),
                );
                [0.0; 2]
            }
        },
        None => [0.0; 2],
    }
}

/// An unknown `kind` of a reference (or of a segment of waypoints).
fn refuse_kind(
    checker: &mut Checker,
    kind: &toml::Spanned<String>,
    key: &str,
    other: &str,
    segment: bool,
) {
    let (expected, help) = if segment {
        (
            "\"fixed\", \"box\" or \"start\" (a segment of waypoints)",
            "\"fixed\" takes targets = [[x, y], …]; \"box\" takes x, y and min_separation; \"start\" returns to initial_positions",
        )
    } else {
        (
            "\"fixed\", \"box\" or \"waypoints\"",
            "\"fixed\" takes targets = [[x, y], …]; \"box\" takes x, y and min_separation; \"waypoints\" takes [[…segments]] and switch",
        )
    };
    checker.push(
        Some(kind.span()),
        &format!("{key}.kind"),
        format!("is {other:?}, expected {expected}"),
        Some(help),
    );
}

/// Whom a key of `[data.reference]` that only some kinds take belongs to, as the errors say.
const ROBOTS_FIXED: &str = "kind = \"fixed\" of the robots";
const ROBOTS_BOX: &str = "kind = \"box\" of the robots";
const OTHER_FIXED: &str = "kind = \"fixed\" of the other plants";
const OTHER_UNIFORM: &str = "kind = \"uniform\" of the other plants";
const WAYPOINTS: &str = "kind = \"waypoints\"";

/// Every key of a reference that only some kinds take: its name, where it was given (None
/// when it was not) and whom it belongs to. The one table the checks below read.
fn kind_keys(r: &RawReference) -> [(&'static str, Option<Range<usize>>, &'static str); 12] {
    fn at<T>(v: &S<T>) -> Option<Range<usize>> {
        v.as_ref().map(|s| s.span())
    }
    [
        ("targets", at(&r.targets), ROBOTS_FIXED),
        ("x", at(&r.x), ROBOTS_BOX),
        ("y", at(&r.y), ROBOTS_BOX),
        ("min_separation", at(&r.min_separation), ROBOTS_BOX),
        ("value", at(&r.value), OTHER_FIXED),
        ("low", at(&r.low), OTHER_UNIFORM),
        ("high", at(&r.high), OTHER_UNIFORM),
        ("segments", at(&r.segments), WAYPOINTS),
        ("switch", at(&r.switch), WAYPOINTS),
        ("switch_steps", at(&r.switch_steps), WAYPOINTS),
        ("switch_range", at(&r.switch_range), WAYPOINTS),
        ("switch_tolerance", at(&r.switch_tolerance), WAYPOINTS),
    ]
}

/// The given keys of `r` that belong to one of `owners`, with their spans.
fn given_keys(
    r: &RawReference,
    owners: &[&str],
) -> impl Iterator<Item = (&'static str, Range<usize>, &'static str)> {
    kind_keys(r)
        .into_iter()
        .filter(|(_, _, belongs)| owners.contains(belongs))
        .filter_map(|(name, span, belongs)| Some((name, span?, belongs)))
}

/// The keys of a constant reference that `kind` does not take (it would ignore them):
/// every one given is an error naming the kind it belongs to. (The waypoints' own keys are
/// [`refuse_waypoint_keys`]'s.)
fn refuse_other_keys(
    checker: &mut Checker,
    r: &RawReference,
    key: &str,
    kind: &str,
    takes: &[&str],
) {
    let constant = [ROBOTS_FIXED, ROBOTS_BOX, OTHER_FIXED, OTHER_UNIFORM];
    for (name, span, belongs) in given_keys(r, &constant) {
        if !takes.contains(&name) {
            checker.push(
                Some(span),
                &format!("{key}.{name}"),
                format!("belongs to {belongs}, not to kind = {kind:?}: it would have no effect"),
                Some(&format!(
                    "remove `{name}`, or set {key}.kind to the kind it belongs to"
                )),
            );
        }
    }
}

/// The keys of waypoints, given with another kind of reference.
fn refuse_waypoint_keys(checker: &mut Checker, r: &RawReference, key: &str) {
    for (name, span, _) in given_keys(r, &[WAYPOINTS]) {
        checker.push(
            Some(span),
            &format!("{key}.{name}"),
            "belongs to waypoints only",
            Some(&format!(
                "set {key}.kind = \"waypoints\" (outside a segment), or remove `{name}`"
            )),
        );
    }
}

/// `kind = "waypoints"`: the segments (each a constant reference or the starts) and the
/// switching rule.
fn waypoints_spec(
    checker: &mut Checker,
    r: &RawReference,
    key: &str,
    plant: &PlantShape,
    starts: &[[f64; 2]],
) -> ReferenceSpec {
    let fallback = ReferenceSpec::Fixed(vec![[0.0; 2]; plant.agents]);
    refuse_segment_keys(checker, r, key);
    let Some(segments) = segment_specs(checker, r, key, plant, starts) else {
        return fallback;
    };
    match switching(checker, r, key, segments.len()) {
        Some(switching) => ReferenceSpec::Waypoints(Waypoints {
            segments,
            switching,
        }),
        None => fallback,
    }
}

/// The keys of a constant reference, given to the waypoints: they belong in the segments.
fn refuse_segment_keys(checker: &mut Checker, r: &RawReference, key: &str) {
    for (name, span, _) in given_keys(r, &[ROBOTS_FIXED, ROBOTS_BOX]) {
        checker.push(
            Some(span),
            &format!("{key}.{name}"),
            "is a key of a segment, not of the waypoints",
            Some(&format!(
                "move it into a [[{key}.segments]] table (one per target)"
            )),
        );
    }
}

/// The segments of waypoints, at least one, each checked as a reference of its own.
fn segment_specs(
    checker: &mut Checker,
    r: &RawReference,
    key: &str,
    plant: &PlantShape,
    starts: &[[f64; 2]],
) -> Option<Vec<ReferenceSpec>> {
    let Some(segs) = r.segments.as_ref() else {
        checker.push(
            r.kind.as_ref().map(|s| s.span()),
            &format!("{key}.segments"),
            "missing: waypoints need at least one segment",
            Some(&format!(
                "add one [[{key}.segments]] table per target, e.g. kind = \"box\" with x, y, min_separation, or kind = \"start\""
            )),
        );
        return None;
    };
    if segs.get_ref().is_empty() {
        checker.push(
            Some(segs.span()),
            &format!("{key}.segments"),
            "is empty: waypoints need at least one segment",
            Some(&format!("add one [[{key}.segments]] table per target")),
        );
        return None;
    }
    Some(
        segs.get_ref()
            .iter()
            .enumerate()
            .map(|(i, s)| {
                reference_spec(
                    checker,
                    Some(s),
                    &format!("{key}.segments[{i}]"),
                    plant,
                    starts,
                )
            })
            .collect(),
    )
}

/// The rule that switches between `segments` segments: `"steps"` (`switch_steps`),
/// `"random"` (`switch_range`) or `"reached"` (`switch_tolerance`).
fn switching(
    checker: &mut Checker,
    r: &RawReference,
    key: &str,
    segments: usize,
) -> Option<Switching> {
    let skey = format!("{key}.switch");
    let switch = checker.get(&r.switch, &skey)?;
    for (name, span, rule) in [
        (
            "switch_steps",
            r.switch_steps.as_ref().map(|s| s.span()),
            "steps",
        ),
        (
            "switch_range",
            r.switch_range.as_ref().map(|s| s.span()),
            "random",
        ),
        (
            "switch_tolerance",
            r.switch_tolerance.as_ref().map(|s| s.span()),
            "reached",
        ),
    ] {
        if let Some(span) = span
            && switch.get_ref() != rule
        {
            checker.push(
                Some(span),
                &format!("{key}.{name}"),
                format!(
                    "belongs to switch = {rule:?}, not to switch = {:?}: it would have no effect",
                    switch.get_ref()
                ),
                Some(&format!("remove `{name}`, or set {key}.switch = {rule:?}")),
            );
        }
    }
    match switch.get_ref().as_str() {
        "steps" => Some(Switching::Steps(switch_steps(
            checker, r, key, switch, segments,
        ))),
        "random" => {
            let k = format!("{key}.switch_range");
            let s = checker.get_in(&r.switch_range, &k, switch.span())?;
            let v = s.get_ref();
            if v.len() != 2 || v[0] < 1 || v[0] > v[1] {
                checker.push(
                    Some(s.span()),
                    &k,
                    format!("is {v:?}, expected [low, high] with 1 ≤ low ≤ high (steps after the previous switch)"),
                    Some("e.g. switch_range = [40, 60]"),
                );
                return None;
            }
            Some(Switching::Random {
                low: v[0],
                high: v[1],
            })
        }
        "reached" => {
            let k = format!("{key}.switch_tolerance");
            if r.switch_tolerance.is_none() {
                checker.get_in(&r.switch_tolerance, &k, switch.span());
                return None;
            }
            let tolerance =
                checker.float(&r.switch_tolerance, &k, |v| v > 0.0, "a positive distance");
            Some(Switching::Reached {
                tolerance,
                plant: None,
            })
        }
        other => {
            checker.push(
                Some(switch.span()),
                &skey,
                format!("is {other:?}, expected \"steps\", \"random\" or \"reached\""),
                Some("\"steps\" takes switch_steps; \"random\" switch_range; \"reached\" switch_tolerance"),
            );
            None
        }
    }
}

/// `switch = "steps"`: one step per switch, increasing, from 1.
fn switch_steps(
    checker: &mut Checker,
    r: &RawReference,
    key: &str,
    switch: &toml::Spanned<String>,
    segments: usize,
) -> Vec<usize> {
    let n_switches = segments - 1;
    let k = format!("{key}.switch_steps");
    match r.switch_steps.as_ref() {
        Some(s) => {
            let v = s.get_ref();
            let increasing = v.first().is_none_or(|&f| f >= 1) && v.windows(2).all(|w| w[0] < w[1]);
            if v.len() != n_switches || !increasing {
                checker.push(
                    Some(s.span()),
                    &k,
                    format!("is {v:?}, expected {n_switches} increasing steps ≥ 1 (one per switch between the {segments} segments)"),
                    Some("e.g. switch_steps = [60] for two segments"),
                );
            }
            v.clone()
        }
        None if n_switches == 0 => Vec::new(),
        None => {
            checker.push(
                Some(switch.span()),
                &k,
                format!("missing: {n_switches} switch step(s) are needed"),
                Some("give switch_steps = [t₁, …], or switch = \"random\" with switch_range, or \"reached\" with switch_tolerance"),
            );
            Vec::new()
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
        "fixed" => refuse_other_keys(checker, r, key, "fixed", &["value"]),
        "uniform" => refuse_other_keys(checker, r, key, "uniform", &["low", "high"]),
        _ => {}
    }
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

#[cfg(test)]
mod tests {
    use crate::core::plant::Plant;
    use crate::experiment::config::Experiment;
    use crate::experiment::scenario::{ReferenceSpec, SetKind, Switching, Waypoints, scenario_set};

    fn refused(text: &str) -> String {
        Experiment::from_str(text, "test.toml", "test")
            .unwrap_err()
            .to_string()
    }

    const THERE_AND_BACK: &str = "[data]\ninitial_positions = [[-2.0, -2.0], [2.0, -2.0]]\ninitial_noise = 0.1\ntest = 20\n\n[data.reference]\nkind = \"waypoints\"\nswitch_steps = [30]\n\n[[data.reference.segments]]\nx = [-2.0, 2.0]\ny = [2.0, 2.0]\nmin_separation = 1.0\n\n[[data.reference.segments]]\nkind = \"start\"\n";

    #[test]
    fn waypoints_parse_into_segments_and_switch_at_the_given_steps() {
        let exp = Experiment::from_str(THERE_AND_BACK, "test.toml", "test").unwrap();
        let ReferenceSpec::Waypoints(Waypoints {
            segments,
            switching,
        }) = &exp.data.reference
        else {
            panic!("{:?}", exp.data.reference)
        };
        assert_eq!(switching, &Switching::Steps(vec![30]));
        assert!(matches!(segments[0], ReferenceSpec::Box { .. }));
        assert_eq!(
            segments[1],
            ReferenceSpec::Fixed(vec![[-2.0, -2.0], [2.0, -2.0]])
        );
        // The resolved config reads back to the same experiment.
        let again = Experiment::from_str(&exp.resolved_toml, "config.toml", "test").unwrap();
        assert_eq!(again.data, exp.data);
        for kind in [SetKind::Train, SetKind::Validation, SetKind::Test] {
            for sc in scenario_set(&exp.data, exp.seed, kind).unwrap() {
                assert_eq!(sc.reference.len(), 31);
                let (first, back) = (sc.reference_at(29), sc.reference_at(30));
                assert!(first.chunks(2).all(|p| p[1] == 2.0), "{first:?}");
                assert_eq!(back, [-2.0, -2.0, 2.0, -2.0]);
                assert_eq!(sc.reference_at(500), back);
                assert!((first[0] - first[2]).hypot(first[1] - first[3]) >= 1.0);
            }
        }
    }

    #[test]
    fn random_switch_times_are_per_robot_and_in_their_range() {
        let text = THERE_AND_BACK.replace("switch_steps = [30]", "switch_range = [20, 40]");
        let exp = Experiment::from_str(&text, "test.toml", "test").unwrap();
        let set = scenario_set(&exp.data, exp.seed, SetKind::Test).unwrap();
        let mut differ = false;
        for sc in &set {
            let switch = |a: usize| {
                (1..sc.reference.len())
                    .find(|&t| {
                        sc.reference_at(t)[2 * a..2 * a + 2]
                            != sc.reference_at(t - 1)[2 * a..2 * a + 2]
                    })
                    .unwrap()
            };
            let (s0, s1) = (switch(0), switch(1));
            assert!(
                (20..=40).contains(&s0) && (20..=40).contains(&s1),
                "{s0} {s1}"
            );
            differ |= s0 != s1;
        }
        assert!(differ, "every robot switched at the same step");
    }

    #[test]
    fn reaching_a_target_switches_at_the_step_after_the_base_controller_gets_there() {
        let text = THERE_AND_BACK.replace("switch_steps = [30]", "switch_tolerance = 0.3");
        let exp = Experiment::from_str(&text, "test.toml", "test").unwrap();
        assert!(matches!(
            &exp.data.reference,
            ReferenceSpec::Waypoints(Waypoints {
                switching: Switching::Reached { plant: Some(_), .. },
                ..
            })
        ));
        let set = scenario_set(&exp.data, exp.seed, SetKind::Test).unwrap();
        let (plant, loss) = (&exp.plant, &exp.loss);
        let compiled = crate::core::controller::Controller::base().compile();
        let cl = crate::core::rollout::ClosedLoop {
            plant,
            model: plant,
            controller: &compiled,
            loss,
        };
        for sc in &set {
            let mut tr = crate::core::rollout::Trajectory::default();
            cl.simulate(sc, 400, Some(&mut tr));
            let mut y = [0.0; 4];
            for a in 0..2 {
                let switch = (1..400)
                    .find(|&t| {
                        tr.r_at(t)[2 * a] != tr.r_at(t - 1)[2 * a]
                            || tr.r_at(t)[2 * a + 1] != tr.r_at(t - 1)[2 * a + 1]
                    })
                    .expect("a robot never switched");
                let reached = (0..400)
                    .find(|&t| {
                        plant.output(tr.x_at(t), &mut y);
                        let r = tr.r_at(t);
                        (y[2 * a] - r[2 * a]).hypot(y[2 * a + 1] - r[2 * a + 1]) < 0.3
                    })
                    .unwrap();
                assert_eq!(switch, reached + 1, "robot {a}");
            }
        }
    }

    #[test]
    fn bad_waypoints_are_refused_where_they_are_written() {
        let msg = refused(&THERE_AND_BACK.replace("[30]", "[30, 40]"));
        assert!(
            msg.contains("test.toml:8:16: data.reference.switch_steps")
                && msg.contains("expected 1 increasing steps"),
            "{msg}"
        );
        let msg = refused(&THERE_AND_BACK.replace("switch_steps = [30]", "switch = \"random\""));
        assert!(
            msg.contains("data.reference.switch_range: missing"),
            "{msg}"
        );
        let msg = refused(&THERE_AND_BACK.replace("switch_steps = [30]", "switch_range = [9, 3]"));
        assert!(
            msg.contains("test.toml:8:16") && msg.contains("1 ≤ low ≤ high"),
            "{msg}"
        );
        let msg =
            refused(&THERE_AND_BACK.replace("switch_steps = [30]", "switch_tolerance = -1.0"));
        assert!(
            msg.contains("data.reference.switch_tolerance: is -1"),
            "{msg}"
        );
        let msg = refused(&THERE_AND_BACK.replace("kind = \"start\"", "kind = \"home\""));
        assert!(
            msg.contains("data.reference.segments[1].kind: is \"home\"")
                && msg.contains("\"start\""),
            "{msg}"
        );
        let msg = refused(&THERE_AND_BACK.replace("kind = \"start\"", "kind = \"waypoints\""));
        assert!(msg.contains("data.reference.segments[1].kind"), "{msg}");
        let msg = refused(&THERE_AND_BACK.replace("min_separation = 1.0", "min_separation = 9.0"));
        assert!(
            msg.contains("data.reference.segments[0].min_separation: 9 cannot be met"),
            "{msg}"
        );
        let msg = refused("[data.reference]\nkind = \"box\"\nswitch_steps = [3]\n");
        assert!(
            msg.contains("test.toml:3:16: data.reference.switch_steps: belongs to waypoints only"),
            "{msg}"
        );
        let msg = refused("[data.reference]\nkind = \"waypoints\"\nx = [0.0, 1.0]\n");
        assert!(
            msg.contains("data.reference.x: is a key of a segment")
                && msg.contains("data.reference.segments: missing"),
            "{msg}"
        );
        let msg = refused("[plant]\nkind = \"pendulum\"\n\n[data.reference]\nswitch_steps = [3]\n");
        assert!(msg.contains("data.reference.switch_steps"), "{msg}");
    }
}
