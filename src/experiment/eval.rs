//! Evaluation of a controller on a scenario set: metrics and trajectories.
//!
//! Each scenario is simulated once over the *extended* horizon (by default 4 × the training
//! horizon, as the paper's code does). The loss terms, collision and obstacle counts, the
//! minimum robot distance and the limit violations are taken over the first `horizon` steps
//! (the training horizon, so that the loss is the training objective); the tracking error
//! and |δ| at the end of the extended horizon and the settling time over all of it show
//! whether tracking is kept.
//!
//! Statistics are over the *finite* rollouts only: a rollout whose states, offsets or loss
//! are not finite (it diverged) is counted in `non_finite_rollouts` and contributes to
//! nothing else. With no finite rollout, no statistic is defined.
//!
//! **The envelope.** A finite rollout whose plant state leaves the box
//! |xₜ|∞ ≤ [`ENVELOPE_FACTOR`] · max(1, |x₀|∞, maxₜ |rₜ|∞) at some step (10³ times the
//! largest initial state or reference of its scenario) is counted in
//! `rollouts_outside_envelope`: the controller diverges on it, even if its numbers are
//! still finite. It still counts in every statistic; `rpb eval` and `rpb compare` warn.
//!
//! The tracking error at a step is the largest robot-to-target distance for planar agents
//! (the robots), else the largest |rᵢ − yᵢ| over the outputs. Metrics that a plant does not
//! define — collisions, obstacles, robot distances and path lengths without planar agents,
//! limit violations without limits — are absent from [`Metrics`] (`None`, left out of
//! metrics.json, metrics.csv and compare tables), not 0. So is a statistic without data (no
//! finite rollout, a single robot's distances, no settled scenario): absent from
//! metrics.json, an empty cell in the CSVs.
//!
//! **Changing references** (waypoints): every tracking error is measured against the
//! reference of its step, so the errors at the end of the extended horizon and over its last
//! quarter, and `settled_fraction`/`mean_settling_time` (the error stays within the tolerance
//! until the end), are measured after the last switch when it falls before them. A rollout
//! whose reference changes also gets the per-segment metrics — a *segment* is a maximal run
//! of steps with the same target of one robot (its error: its distance to that target), or,
//! for other plants, with the same reference (the largest |rᵢ − yᵢ|): `reference_switches`
//! (mean number of switches per rollout, of all robots), `mean_last_switch_time`,
//! `segment_settled_fraction` (the share of segments, over robots and rollouts, in which the
//! error comes within the tolerance and stays there until the segment ends) and
//! `mean_segment_settling_time` (from the segment's start, over the settled segments). They
//! are absent when no reference changes.
//!
//! [`evaluate_plant`] works for any [`Plant`] (a user's own); [`evaluate`] is its use by
//! `rpb eval` and `rpb compare` on an experiment's built-in plant.

use crate::core::controller::Controller;
use crate::core::loss::{LossConfig, LossTerms};
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::rollout::{ClosedLoop, Scenario, Trajectory};
use crate::experiment::config::{Experiment, parse_mismatch};
use crate::experiment::error::{Error, Result};
use crate::experiment::scenario::{SetKind, scenario_set};
use rayon::prelude::*;
use serde::Serialize;

/// Which plants and losses define a metric.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Defined {
    /// Every plant and loss.
    Always,
    /// Plants with planar agents (the robots): collisions, obstacles, distances, paths.
    Planar,
    /// Losses with state limits.
    Limits,
    /// Evaluations in which some rollout's reference changes (waypoints).
    Switching,
}

/// One metric of [`METRICS`]: its name (the key of metrics.json, the row of metrics.csv and
/// of the summary), what it is, its unit, where it is defined and its value.
#[derive(Clone, Copy, Debug)]
pub struct Metric {
    pub name: &'static str,
    pub description: &'static str,
    /// "" for counts and dimensionless numbers.
    pub unit: &'static str,
    pub defined: Defined,
    /// The value (`None`: no data, e.g. every rollout diverged).
    pub get: fn(&Metrics) -> Option<f64>,
}

/// A field of [`Metrics`] as a metric's value.
pub(crate) trait MetricValue {
    fn value(&self) -> Option<f64>;
    /// Whether metrics.json leaves it out (a statistic without data, or not defined).
    fn is_absent(&self) -> bool {
        self.value().is_none()
    }
}

impl MetricValue for usize {
    fn value(&self) -> Option<f64> {
        Some(*self as f64)
    }
}

impl MetricValue for Option<usize> {
    fn value(&self) -> Option<f64> {
        self.map(|n| n as f64)
    }
}

impl MetricValue for Option<f64> {
    fn value(&self) -> Option<f64> {
        *self
    }
}

/// Defines [`Metrics`] (one field per metric, serialised in this order as metrics.json) and
/// [`METRICS`] (the same metrics as a table) from one list: name, type, where defined, unit,
/// description.
macro_rules! metrics {
    ($( $name:ident : $ty:ty, $defined:ident, $unit:literal, $description:literal; )*) => {
        /// What `rpb eval` reports (`metrics.json`, `metrics.csv`, and the summary table).
        /// `None`: not defined for this plant or loss, or without data (see the module doc).
        ///
        /// # Example
        ///
        /// ```
        /// use rpb::prelude::*;
        ///
        /// # fn main() -> Result<(), Box<dyn std::error::Error>> {
        /// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
        /// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
        /// let test_set = scenario_set(&exp.data, exp.seed, SetKind::Test)?;
        /// let base = Controller::random(&ControllerSpec::paper(Variant::Base), 8, 4, &mut Rng::seed_from_u64(0));
        /// let settings = EvalSettings { target_tolerance: exp.data.target_tolerance, time_step: exp.plant.time_step() };
        /// let (m, _) = evaluate_plant(&exp.plant, &exp.plant, &base, &exp.loss, &test_set, 60, 60, 0, &settings);
        /// assert_eq!(m.non_finite_rollouts, 0);
        /// assert!(m.mean_loss.is_some_and(f64::is_finite));
        /// println!("{}", serde_json::to_string_pretty(&m)?); // as metrics.json
        /// # Ok(())
        /// # }
        /// ```
        #[derive(Clone, Debug, Default, PartialEq, Serialize)]
        pub struct Metrics {
            /// The controller's variant (`rpb`, `bpb`, `base`).
            #[serde(skip_serializing_if = "Option::is_none")]
            pub variant: Option<String>,
            /// Whether the plant has planar agents (collisions, obstacles, distances, paths)
            /// and the loss has state limits: which metrics exist at all.
            #[serde(skip)]
            pub planar: bool,
            #[serde(skip)]
            pub limits: bool,
            /// Whether some rollout's reference changes (waypoints): the per-segment metrics.
            #[serde(skip)]
            pub switching: bool,
            $(
                #[doc = $description]
                #[serde(skip_serializing_if = "MetricValue::is_absent")]
                pub $name: $ty,
            )*
        }

        /// Every metric, in the order of metrics.json, metrics.csv and the summary.
        pub(crate) const METRICS: &[Metric] = &[
            $(
                Metric {
                    name: stringify!($name),
                    description: $description,
                    unit: $unit,
                    defined: Defined::$defined,
                    get: |m: &Metrics| MetricValue::value(&m.$name),
                },
            )*
        ];
    };
}

metrics! {
    scenarios: usize, Always, "", "Test scenarios evaluated.";
    non_finite_rollouts: usize, Always, "",
        "Rollouts with a non-finite state, offset or loss: excluded from every statistic.";
    rollouts_outside_envelope: usize, Always, "",
        "Finite rollouts whose state leaves |xₜ|∞ ≤ 10³ · max(1, |x₀|∞, maxₜ |rₜ|∞): the controller diverges on them (counted in every statistic).";
    horizon: usize, Always, "steps", "The training horizon T.";
    eval_horizon: usize, Always, "steps", "The simulated (extended) horizon T_e ≥ T.";
    mean_loss: Option<f64>, Always, "",
        "Mean over scenarios of the training loss (mean over the horizon).";
    loss_tracking: Option<f64>, Always, "", "The tracking term of the mean loss.";
    loss_speed: Option<f64>, Always, "", "The speed term of the mean loss.";
    loss_control: Option<f64>, Always, "", "The control-effort term of the mean loss.";
    loss_collision: Option<f64>, Planar, "", "The collision term of the mean loss.";
    loss_obstacle: Option<f64>, Planar, "", "The obstacle term of the mean loss.";
    loss_limit: Option<f64>, Limits, "", "The soft box constraints' penalty.";
    robot_collisions: Option<usize>, Planar, "",
        "(scenario, step, pair) with 10⁻⁴ < d² < min_dist² — the paper code's count.";
    rollouts_with_collision: Option<usize>, Planar, "", "Scenarios with a collision.";
    obstacle_intrusions: Option<usize>, Planar, "",
        "(scenario, step, robot) with the robot inside some obstacle's radius.";
    rollouts_with_intrusion: Option<usize>, Planar, "", "Scenarios with an intrusion.";
    limit_violations: Option<usize>, Limits, "",
        "(scenario, step) with some state outside its limits.";
    rollouts_with_violation: Option<usize>, Limits, "", "Scenarios with a violation.";
    max_limit_violation: Option<f64>, Limits, "state units",
        "The largest excess of a state over its limit, over scenarios and steps.";
    min_robot_distance: Option<f64>, Planar, "m",
        "Smallest distance between two robots over all scenarios and steps (absent: one robot).";
    final_tracking_error: Option<f64>, Always, "output units",
        "Mean over scenarios of the tracking error at the last training step (the largest robot-to-target distance, or the largest |rᵢ − yᵢ|).";
    max_final_tracking_error: Option<f64>, Always, "output units",
        "Its maximum over scenarios.";
    extended_tracking_error: Option<f64>, Always, "output units",
        "Mean over scenarios of the tracking error at the end of the extended horizon.";
    max_extended_tracking_error: Option<f64>, Always, "output units",
        "Its maximum over scenarios.";
    extended_max_abs_delta: Option<f64>, Always, "output units",
        "Largest |δ| at the end of the extended horizon, over scenarios.";
    tail_tracking_error: Option<f64>, Always, "output units",
        "Largest tracking error over the last quarter of the extended horizon, over scenarios: whether tracking survived (e.g. under model mismatch).";
    tail_max_abs_delta: Option<f64>, Always, "output units",
        "Largest |δ| over the last quarter of the extended horizon, over scenarios.";
    settled_fraction: Option<f64>, Always, "",
        "Fraction of scenarios whose tracking error ends within the tolerance and stays there until the end of the extended horizon.";
    mean_settling_time: Option<f64>, Always, "s",
        "Mean time from which that holds, over the settled scenarios.";
    mean_path_length: Option<f64>, Planar, "m",
        "Mean over scenarios of the summed path length of the robots (training horizon).";
    reference_switches: Option<f64>, Switching, "",
        "Changing references (see the module doc): mean number of reference switches per rollout.";
    mean_last_switch_time: Option<f64>, Switching, "s",
        "Mean time of the last reference switch.";
    segment_settled_fraction: Option<f64>, Switching, "",
        "Share of the segments (over rollouts) in which the tracking error comes within the tolerance and stays there until the segment ends.";
    mean_segment_settling_time: Option<f64>, Switching, "s",
        "Mean time from a segment's start to that point, over the settled segments.";
}

impl Metrics {
    /// Whether this plant and loss define metrics of `defined`.
    pub fn defines(&self, defined: Defined) -> bool {
        match defined {
            Defined::Always => true,
            Defined::Planar => self.planar,
            Defined::Limits => self.limits,
            Defined::Switching => self.switching,
        }
    }

    /// (name, value) of the metrics this plant and loss define, in [`METRICS`]'s order, for
    /// CSV and tables; a `None` value has no data (e.g. every rollout diverged).
    pub fn rows(&self) -> Vec<(&'static str, Option<f64>)> {
        METRICS
            .iter()
            .filter(|m| self.defines(m.defined))
            .map(|m| (m.name, (m.get)(self)))
            .collect()
    }

    /// The value of a metric by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.rows()
            .into_iter()
            .find(|(k, _)| *k == name)
            .and_then(|(_, v)| v)
    }
}

/// Per-scenario facts, reduced into [`Metrics`] in scenario order.
#[derive(Clone, Debug, Default)]
struct ScenarioFacts {
    /// Whether every state, offset and loss term of the rollout is finite; if not, nothing
    /// else below is meaningful.
    finite: bool,
    /// Whether the state leaves the envelope (the module doc).
    outside_envelope: bool,
    terms: LossTerms,
    collisions: usize,
    intrusions: usize,
    violations: usize,
    max_violation: f64,
    min_dist: f64,
    final_err: f64,
    ext_err: f64,
    ext_delta: f64,
    tail_err: f64,
    tail_delta: f64,
    settle_step: Option<usize>,
    path_length: f64,
    /// Steps at which the reference changes, and per segment (between them) the steps from
    /// its start to settling, if it settles.
    switches: Vec<usize>,
    segment_settling: Vec<Option<usize>>,
}

/// The tracking error at step t: the largest robot-to-target distance for planar agents,
/// else the largest |rᵢ − yᵢ|. `y` is scratch of the reference's length.
pub(crate) fn tracking_error<P: Plant>(
    plant: &P,
    planar: bool,
    tr: &Trajectory,
    t: usize,
    y: &mut [f64],
) -> f64 {
    plant.output(tr.x_at(t), y);
    let r = tr.r_at(t);
    if planar {
        (0..y.len() / 2)
            .map(|a| ((r[2 * a] - y[2 * a]).powi(2) + (r[2 * a + 1] - y[2 * a + 1]).powi(2)).sqrt())
            .fold(0.0, f64::max)
    } else {
        y.iter()
            .zip(r)
            .map(|(y, r)| (r - y).abs())
            .fold(0.0, f64::max)
    }
}

/// What one rollout contributes to the metrics: its facts over the training horizon, its
/// tracking at the end and in the tail of the extended horizon, and its reference segments.
fn facts<P: Plant>(
    plant: &P,
    loss: &LossConfig,
    tr: &Trajectory,
    horizon: usize,
    tol: f64,
) -> ScenarioFacts {
    let t_train = horizon.min(tr.horizon);
    let mut f = ScenarioFacts {
        min_dist: f64::INFINITY,
        ..Default::default()
    };
    let all_finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    f.finite =
        all_finite(&tr.x) && all_finite(&tr.delta) && tr.step_terms.iter().all(|t| t.is_finite());
    if !f.finite {
        return f;
    }
    f.outside_envelope = leaves_envelope(tr);
    training_horizon_facts(&mut f, plant, loss, tr, t_train);
    tracking_facts(&mut f, plant, loss.planar_agents, tr, t_train, tol);
    segment_facts(&mut f, plant, loss.planar_agents, tr, tol);
    f.switches.sort_unstable();
    f
}

/// The envelope's size relative to a scenario's largest initial state or reference (the
/// module doc).
pub const ENVELOPE_FACTOR: f64 = 1e3;

/// Whether some state of `tr` leaves |x|∞ ≤ [`ENVELOPE_FACTOR`] · max(1, |x₀|∞, maxₜ |rₜ|∞).
fn leaves_envelope(tr: &Trajectory) -> bool {
    let largest = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let x0 = if tr.horizon > 0 {
        largest(tr.x_at(0))
    } else {
        0.0
    };
    let bound = ENVELOPE_FACTOR * 1f64.max(x0).max(largest(&tr.r));
    tr.x.iter().any(|x| x.abs() > bound)
}

/// Over the first `t_train` steps: the mean loss terms, the limit violations, and for planar
/// agents the collisions, obstacle intrusions, robot distances and path lengths.
fn training_horizon_facts<P: Plant>(
    f: &mut ScenarioFacts,
    plant: &P,
    loss: &LossConfig,
    tr: &Trajectory,
    t_train: usize,
) {
    let planar = loss.planar_agents;
    let nr = plant.reference_dim();
    let agents = if planar { nr / 2 } else { 0 };
    let mut pos = vec![0.0; nr];
    let mut prev: Option<Vec<f64>> = None;
    for t in 0..t_train {
        let x = tr.x_at(t);
        plant.output(x, &mut pos);
        f.terms.add(&tr.step_terms[t]);
        if !loss.limits.is_empty() {
            let v = loss.violation(x);
            f.violations += usize::from(v > 0.0);
            f.max_violation = f.max_violation.max(v);
        }
        if !planar {
            continue;
        }
        f.collisions += loss.collisions(&pos);
        for a in 0..agents {
            let (px, py) = (pos[2 * a], pos[2 * a + 1]);
            if loss.obstacles.iter().any(|o| {
                ((px - o.center[0]).powi(2) + (py - o.center[1]).powi(2)).sqrt() < o.radius
            }) {
                f.intrusions += 1;
            }
            for b in a + 1..agents {
                let d = ((px - pos[2 * b]).powi(2) + (py - pos[2 * b + 1]).powi(2)).sqrt();
                f.min_dist = f.min_dist.min(d);
            }
        }
        if let Some(pp) = &prev {
            for a in 0..agents {
                f.path_length += ((pos[2 * a] - pp[2 * a]).powi(2)
                    + (pos[2 * a + 1] - pp[2 * a + 1]).powi(2))
                .sqrt();
            }
        }
        prev = Some(pos.clone());
    }
    f.terms = f.terms.scaled(1.0 / t_train.max(1) as f64);
}

/// The tracking error at the last training step and at the end of the extended horizon,
/// the largest error and |δ| over its last quarter, and the step from which the error stays
/// within `tol`.
fn tracking_facts<P: Plant>(
    f: &mut ScenarioFacts,
    plant: &P,
    planar: bool,
    tr: &Trajectory,
    t_train: usize,
    tol: f64,
) {
    let mut pos = vec![0.0; plant.reference_dim()];
    let mut err = |t: usize| tracking_error(plant, planar, tr, t, &mut pos);
    f.final_err = err(t_train - 1);
    let last = tr.horizon - 1;
    f.ext_err = err(last);
    f.ext_delta = crate::core::linalg::norm2(tr.delta_at(last));
    for t in (3 * tr.horizon / 4)..tr.horizon {
        f.tail_err = f.tail_err.max(err(t));
        f.tail_delta = f.tail_delta.max(crate::core::linalg::norm2(tr.delta_at(t)));
    }
    // Settling: the first step from which the tracking error stays within `tol` until the
    // end.
    let mut settle = None;
    for t in (0..tr.horizon).rev() {
        if err(t) <= tol {
            settle = Some(t);
        } else {
            break;
        }
    }
    f.settle_step = settle;
}

/// The reference's segments (see the module doc): the switches and, per segment, the steps
/// from its start to settling within `tol`.
fn segment_facts<P: Plant>(
    f: &mut ScenarioFacts,
    plant: &P,
    planar: bool,
    tr: &Trajectory,
    tol: f64,
) {
    let nr = plant.reference_dim();
    let agents = if planar { nr / 2 } else { 0 };
    let mut pos = vec![0.0; nr];
    // Segments: per robot for planar agents (maximal runs of steps with the same target,
    // its own distance to it), else of the whole reference and the largest |rᵢ − yᵢ|.
    let channels: Vec<std::ops::Range<usize>> = if planar {
        (0..agents).map(|a| 2 * a..2 * a + 2).collect()
    } else {
        std::iter::once(0..nr).collect()
    };
    for ch in channels {
        let switches: Vec<usize> = (1..tr.horizon)
            .filter(|&t| tr.r_at(t)[ch.clone()] != tr.r_at(t - 1)[ch.clone()])
            .collect();
        if switches.is_empty() {
            continue;
        }
        let mut err = |t: usize| {
            plant.output(tr.x_at(t), &mut pos);
            let r = tr.r_at(t);
            ch.clone()
                .map(|i| (r[i] - pos[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let err_ch: Vec<f64> = if planar {
            (0..tr.horizon).map(&mut err).collect()
        } else {
            (0..tr.horizon)
                .map(|t| tracking_error(plant, planar, tr, t, &mut pos))
                .collect()
        };
        let bounds: Vec<usize> = std::iter::once(0)
            .chain(switches.iter().copied())
            .chain(std::iter::once(tr.horizon))
            .collect();
        for b in bounds.windows(2) {
            let mut settle = None;
            for t in (b[0]..b[1]).rev() {
                if err_ch[t] <= tol {
                    settle = Some(t - b[0]);
                } else {
                    break;
                }
            }
            f.segment_settling.push(settle);
        }
        f.switches.extend(switches);
    }
}

/// How [`evaluate_plant`] measures: the settling tolerance on the tracking error and the
/// duration of a step (for settling times).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// // Settled within 5 cm; steps of 50 ms.
/// let settings = EvalSettings { target_tolerance: 0.05, time_step: 0.05 };
/// assert!(settings.target_tolerance < exp.data.target_tolerance);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalSettings {
    pub target_tolerance: f64,
    pub time_step: f64,
}

/// Evaluates `controller` on `scenarios`, simulated on `plant` with the controller's model
/// `model` (pass the same object for no mismatch); returns the metrics and the
/// trajectories of the first `keep` scenarios. Works for any [`Plant`].
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let test_set = scenario_set(&exp.data, exp.seed, SetKind::Test)?;
/// let base = Controller::random(&ControllerSpec::paper(Variant::Base), 8, 4, &mut Rng::seed_from_u64(0));
/// let settings = EvalSettings { target_tolerance: exp.data.target_tolerance, time_step: exp.plant.time_step() };
/// let (metrics, kept) = evaluate_plant(&exp.plant, &exp.plant, &base, &exp.loss, &test_set, 60, 100, 2, &settings);
/// assert_eq!((metrics.scenarios, kept.len()), (test_set.len(), 2));
/// # Ok(())
/// # }
/// ```
#[allow(clippy::too_many_arguments)]
pub fn evaluate_plant<P: Plant, M: Plant>(
    plant: &P,
    model: &M,
    controller: &Controller,
    loss: &LossConfig,
    scenarios: &[Scenario],
    horizon: usize,
    eval_horizon: usize,
    keep: usize,
    settings: &EvalSettings,
) -> (Metrics, Vec<Trajectory>) {
    let compiled = controller.compile();
    let cl = ClosedLoop {
        plant,
        model,
        controller: &compiled,
        loss,
    };
    let eval_horizon = eval_horizon.max(horizon);
    let tol = settings.target_tolerance;
    let results: Vec<(ScenarioFacts, Option<Trajectory>)> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let mut tr = Trajectory::default();
            cl.simulate(sc, eval_horizon, Some(&mut tr));
            let f = facts(plant, loss, &tr, horizon, tol);
            (f, (i < keep).then_some(tr))
        })
        .collect();
    let planar = loss.planar_agents;
    let limits = !loss.limits.is_empty();
    let mut m = Metrics {
        variant: Some(controller.variant.name().to_string()),
        scenarios: scenarios.len(),
        horizon,
        eval_horizon,
        planar,
        limits,
        ..Default::default()
    };
    let finite: Vec<&ScenarioFacts> = results
        .iter()
        .map(|(f, _)| f)
        .filter(|f| f.finite)
        .collect();
    m.non_finite_rollouts = scenarios.len() - finite.len();
    if !finite.is_empty() {
        reduce(&mut m, &finite, settings.time_step);
    }
    let trajectories = results.into_iter().filter_map(|(_, t)| t).collect();
    (m, trajectories)
}

/// The statistics of `m` over the finite rollouts' facts (at least one).
fn reduce(m: &mut Metrics, finite: &[&ScenarioFacts], time_step: f64) {
    let n = finite.len() as f64;
    let (mut collisions, mut with_collision, mut intrusions, mut with_intrusion) = (0, 0, 0, 0);
    let (mut violations, mut with_violation, mut max_violation) = (0, 0, 0.0f64);
    let (mut min_dist, mut path) = (f64::INFINITY, 0.0);
    let mut terms = LossTerms::default();
    m.rollouts_outside_envelope = finite.iter().filter(|f| f.outside_envelope).count();
    let (mut settled, mut settle_time) = (0usize, 0.0);
    let (mut final_err, mut ext_err) = (0.0, 0.0);
    let (mut max_final, mut max_ext, mut ext_delta, mut tail_err, mut tail_delta) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let (mut switches, mut last_switch) = (0usize, 0.0);
    let (mut segments, mut segments_settled, mut segment_time) = (0usize, 0usize, 0.0);
    for f in finite {
        switches += f.switches.len();
        last_switch += f.switches.last().map_or(0.0, |&s| s as f64 * time_step) / n;
        segments += f.segment_settling.len();
        for s in f.segment_settling.iter().flatten() {
            segments_settled += 1;
            segment_time += *s as f64 * time_step;
        }
        terms.add(&f.terms);
        collisions += f.collisions;
        with_collision += usize::from(f.collisions > 0);
        intrusions += f.intrusions;
        with_intrusion += usize::from(f.intrusions > 0);
        violations += f.violations;
        with_violation += usize::from(f.violations > 0);
        max_violation = max_violation.max(f.max_violation);
        min_dist = min_dist.min(f.min_dist);
        final_err += f.final_err / n;
        max_final = max_final.max(f.final_err);
        ext_err += f.ext_err / n;
        max_ext = max_ext.max(f.ext_err);
        ext_delta = ext_delta.max(f.ext_delta);
        tail_err = tail_err.max(f.tail_err);
        tail_delta = tail_delta.max(f.tail_delta);
        path += f.path_length / n;
        if let Some(s) = f.settle_step {
            settled += 1;
            settle_time += s as f64 * time_step;
        }
    }
    let terms = terms.scaled(1.0 / n);
    m.mean_loss = Some(terms.total());
    m.loss_tracking = Some(terms.tracking);
    m.loss_speed = Some(terms.speed);
    m.loss_control = Some(terms.control);
    if m.planar {
        m.loss_collision = Some(terms.collision);
        m.loss_obstacle = Some(terms.obstacle);
        m.robot_collisions = Some(collisions);
        m.rollouts_with_collision = Some(with_collision);
        m.obstacle_intrusions = Some(intrusions);
        m.rollouts_with_intrusion = Some(with_intrusion);
        // A single robot has no distance to another.
        m.min_robot_distance = min_dist.is_finite().then_some(min_dist);
        m.mean_path_length = Some(path);
    }
    if m.limits {
        m.loss_limit = Some(terms.limit);
        m.limit_violations = Some(violations);
        m.rollouts_with_violation = Some(with_violation);
        m.max_limit_violation = Some(max_violation);
    }
    m.final_tracking_error = Some(final_err);
    m.max_final_tracking_error = Some(max_final);
    m.extended_tracking_error = Some(ext_err);
    m.max_extended_tracking_error = Some(max_ext);
    m.extended_max_abs_delta = Some(ext_delta);
    m.tail_tracking_error = Some(tail_err);
    m.tail_max_abs_delta = Some(tail_delta);
    m.settled_fraction = Some(settled as f64 / n);
    m.mean_settling_time = (settled > 0).then(|| settle_time / settled as f64);
    m.switching = switches > 0;
    if m.switching {
        m.reference_switches = Some(switches as f64 / n);
        m.mean_last_switch_time = Some(last_switch);
        m.segment_settled_fraction = Some(segments_settled as f64 / segments as f64);
        m.mean_segment_settling_time =
            (segments_settled > 0).then(|| segment_time / segments_settled as f64);
    }
}

/// Evaluates `controller` on `scenarios` on `plant` (the experiment's true plant, or its
/// nominal one) with the experiment's nominal plant as the controller's model; returns the
/// metrics and the trajectories of the first `keep` scenarios.
pub fn evaluate(
    exp: &Experiment,
    plant: &BuiltinPlant,
    controller: &Controller,
    scenarios: &[Scenario],
    horizon: usize,
    eval_horizon: usize,
    keep: usize,
) -> (Metrics, Vec<Trajectory>) {
    let nominal = &exp.plant;
    // Without mismatch the model is the plant itself (one evaluation of the step per step).
    let model = if plant == nominal { plant } else { nominal };
    let settings = EvalSettings {
        target_tolerance: exp.data.target_tolerance,
        time_step: plant.time_step(),
    };
    evaluate_plant(
        plant,
        model,
        controller,
        &exp.loss,
        scenarios,
        horizon,
        eval_horizon,
        keep,
        &settings,
    )
}

/// A readable summary.
pub fn summary(m: &Metrics) -> String {
    let mut s = String::new();
    for (k, v) in m.rows() {
        let Some(v) = v else {
            s.push_str(&format!("  {k:<28} n/a\n"));
            continue;
        };
        // Scientific notation beyond 10⁶ (a diverged controller's 6.5e96 is not 97 digits).
        let val = if v.fract() == 0.0 && v.abs() < 1e6 {
            format!("{v:.0}")
        } else if v.abs() < 1e-3 || v.abs() >= 1e6 {
            format!("{v:.3e}")
        } else {
            format!("{v:.6}")
        };
        s.push_str(&format!("  {k:<28} {val}\n"));
    }
    s
}

/// The experiment on the true plant of a `--mismatch` spec (e.g. `mass=+10%,b2=-30%`),
/// relative to its nominal plant; unchanged without a spec.
pub(crate) fn with_mismatch(exp: Experiment, spec: Option<&str>) -> Result<Experiment> {
    let Some(spec) = spec else { return Ok(exp) };
    let plant = parse_mismatch(&exp.plant, exp.true_plant.as_ref(), spec).map_err(|e| {
        Error::input(
            format!("--mismatch {spec}: {e}"),
            "e.g. --mismatch mass=+10%,b2=-30%",
        )
    })?;
    Ok(exp.with_true_plant(plant))
}

/// What `eval` and `compare` run on: the experiment with the mismatch applied, its test set,
/// the extended horizon and the (true) plant.
pub struct TestSetup {
    pub exp: Experiment,
    pub set: Vec<Scenario>,
    pub eval_horizon: usize,
    pub plant: BuiltinPlant,
    /// The `--mismatch` of the true plant (`None`: the config's plant).
    pub mismatch: Option<String>,
}

impl TestSetup {
    /// `scenarios` and `horizon` override the config's test-set size and extended horizon;
    /// `mismatch` is a `--mismatch` spec (e.g. `mass=+10%,b2=-30%`).
    pub fn new(
        exp: Experiment,
        scenarios: Option<usize>,
        horizon: Option<usize>,
        mismatch: Option<&str>,
        keep: usize,
    ) -> Result<TestSetup> {
        let exp = with_mismatch(exp, mismatch)?;
        if scenarios == Some(0) {
            return Err(Error::input(
                "--scenarios 0: nothing to evaluate",
                "pass --scenarios 1 or more",
            ));
        }
        let mut data = exp.data.clone();
        if let Some(n) = scenarios {
            data.n_test = n;
        }
        let eval_horizon = match horizon {
            Some(0) => {
                return Err(Error::input(
                    "--horizon 0: the extended horizon must be at least one step",
                    "omit --horizon to use 4 × the training horizon",
                ));
            }
            Some(h) => h,
            None => exp.data.eval_horizon,
        };
        crate::experiment::budget::evaluation(
            &exp,
            data.n_test,
            eval_horizon.max(exp.data.horizon),
            keep,
            rayon::current_num_threads(),
        )
        .check(crate::experiment::io::memory_limit(), "the evaluation")?;
        let set = scenario_set(&data, exp.seed, SetKind::Test)
            .map_err(|m| Error::input(m, "check [data.test_reference] / [data.reference]"))?;
        let plant = exp.true_plant().clone();
        Ok(TestSetup {
            exp,
            set,
            eval_horizon,
            plant,
            mismatch: mismatch.map(str::to_string),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The metric table of docs/FORMATS.md: the names in the first cell of each row.
    fn documented_metrics() -> Vec<String> {
        let formats = include_str!("../../docs/FORMATS.md");
        let section = formats
            .split("## `metrics.json` and `metrics.csv`")
            .nth(1)
            .expect("the metrics section")
            .split("\n## ")
            .next()
            .unwrap();
        section
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .flat_map(|l| {
                let cell = l.split(" |").next().unwrap_or("");
                cell.split(", ")
                    .map(|n| n.trim_matches('`').to_string())
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    #[test]
    fn every_metric_is_documented_once_in_formats_md() {
        let documented = documented_metrics();
        let names: Vec<&str> = METRICS.iter().map(|m| m.name).collect();
        for name in &names {
            assert_eq!(
                documented.iter().filter(|d| d == name).count(),
                1,
                "{name} in docs/FORMATS.md"
            );
        }
        for d in &documented {
            assert!(
                d == "variant" || names.contains(&d.as_str()),
                "docs/FORMATS.md documents {d}, which is no metric"
            );
        }
        assert_eq!(names.len(), 34);
    }

    #[test]
    fn a_state_beyond_the_envelope_is_flagged() {
        // One state, reference 2: the bound is 10³ · max(1, |x₀|, 2).
        let tr = |xs: &[f64]| Trajectory {
            horizon: xs.len(),
            state_dim: 1,
            reference_dim: 1,
            x: xs.to_vec(),
            r: vec![2.0; xs.len()],
            ..Default::default()
        };
        assert!(!leaves_envelope(&tr(&[0.5, 3.0, 2000.0])));
        assert!(leaves_envelope(&tr(&[0.5, 3.0, 2000.5])));
        // A larger initial state widens it; the sign does not matter.
        assert!(!leaves_envelope(&tr(&[-3.0, -3000.0])));
        assert!(leaves_envelope(&tr(&[-3.0, 10.0, -3000.5])));
        assert_eq!(ENVELOPE_FACTOR, 1e3);
    }

    #[test]
    fn metrics_json_has_the_table_order_and_leaves_out_what_is_absent() {
        let m = Metrics {
            variant: Some("rpb".into()),
            scenarios: 3,
            mean_loss: Some(0.5),
            robot_collisions: Some(2),
            ..Default::default()
        };
        let json = serde_json::to_string(&m).unwrap();
        assert_eq!(
            json,
            r#"{"variant":"rpb","scenarios":3,"non_finite_rollouts":0,"rollouts_outside_envelope":0,"horizon":0,"eval_horizon":0,"mean_loss":0.5,"robot_collisions":2}"#
        );
        // Not planar: the collision count is not a row.
        let rows: Vec<&str> = m.rows().iter().map(|(k, _)| *k).collect();
        assert!(!rows.contains(&"robot_collisions") && rows.contains(&"mean_loss"));
    }
    use crate::core::linalg::Matrix;
    use crate::core::loss::StateLimit;
    use crate::core::plant::LinearPlant;

    /// A double integrator tracking its position, LQR gains.
    fn double_integrator() -> LinearPlant {
        let a = Matrix::from_rows(&[vec![1.0, 0.1], vec![0.0, 1.0]]).unwrap();
        let b = Matrix::from_rows(&[vec![0.005], vec![0.1]]).unwrap();
        let c = Matrix::from_rows(&[vec![1.0, 0.0]]).unwrap();
        LinearPlant::lqr(&a, &b, &c, &Matrix::identity(3), &Matrix::identity(1), &[1])
            .unwrap()
            .0
    }

    #[test]
    fn metrics_a_plant_does_not_define_are_absent_and_limit_violations_are_counted() {
        let plant = double_integrator();
        let mut loss = LossConfig::quadratic(1.0, 0.0, 0.0);
        loss.limits.push(StateLimit {
            state: 0,
            min: None,
            max: Some(0.5),
            weight: 1.0,
            margin: 0.0,
        });
        let scenarios: Vec<Scenario> = [0.3, 1.0, 2.0]
            .iter()
            .map(|&r| Scenario::constant(vec![0.0, 0.0], vec![r]))
            .collect();
        let settings = EvalSettings {
            target_tolerance: 1e-3,
            time_step: 0.1,
        };
        let (horizon, eval_horizon) = (60, 600);
        let (m, trs) = evaluate_plant(
            &plant,
            &plant,
            &Controller::base(),
            &loss,
            &scenarios,
            horizon,
            eval_horizon,
            3,
            &settings,
        );
        // The same counts by hand from the trajectories.
        let mut steps = 0;
        let mut rollouts = 0;
        let mut worst = 0.0f64;
        for tr in &trs {
            let above: Vec<f64> = (0..horizon)
                .map(|t| tr.x_at(t)[0] - 0.5)
                .filter(|e| *e > 0.0)
                .collect();
            steps += above.len();
            rollouts += usize::from(!above.is_empty());
            worst = above.iter().fold(worst, |w, e| w.max(*e));
        }
        assert!(steps > 0 && rollouts == 2, "{steps} {rollouts}");
        assert_eq!(m.limit_violations, Some(steps));
        assert_eq!(m.rollouts_with_violation, Some(rollouts));
        assert_eq!(m.max_limit_violation, Some(worst));
        assert!(m.loss_limit.unwrap() > 0.0);
        // The base controller tracks: |r − y| at the end of the extended horizon is tiny.
        assert!(m.max_extended_tracking_error.unwrap() < 1e-9, "{m:?}");
        assert_eq!(m.settled_fraction, Some(1.0));
        // No planar agents: no collisions, obstacles, robot distances or path lengths.
        let json = serde_json::to_value(&m).unwrap();
        for key in [
            "robot_collisions",
            "rollouts_with_collision",
            "obstacle_intrusions",
            "rollouts_with_intrusion",
            "min_robot_distance",
            "mean_path_length",
            "loss_collision",
            "loss_obstacle",
        ] {
            assert!(json.get(key).is_none(), "{key} in {json}");
            assert!(m.rows().iter().all(|(k, _)| *k != key), "{key}");
        }
        assert_eq!(json["limit_violations"], steps);
        // Without limits, the limit metrics are absent too.
        let (m, _) = evaluate_plant(
            &plant,
            &plant,
            &Controller::base(),
            &LossConfig::quadratic(1.0, 0.0, 0.0),
            &scenarios,
            horizon,
            eval_horizon,
            0,
            &settings,
        );
        let json = serde_json::to_value(&m).unwrap();
        assert!(json.get("limit_violations").is_none() && json.get("loss_limit").is_none());
    }

    #[test]
    fn the_robots_report_their_planar_metrics() {
        let exp = Experiment::from_str("[data]\ntest = 3\n", "t.toml", "t").unwrap();
        let set = scenario_set(&exp.data, exp.seed, SetKind::Test).unwrap();
        let (m, _) = evaluate(&exp, &exp.plant, &Controller::base(), &set, 100, 400, 0);
        let json = serde_json::to_value(&m).unwrap();
        for key in [
            "robot_collisions",
            "obstacle_intrusions",
            "min_robot_distance",
            "mean_path_length",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(json.get("limit_violations").is_none());
    }

    /// settled_fraction and mean_settling_time against a count by hand: a scenario settles at
    /// the first step from which |r − y| stays within the tolerance to the end (an overshoot
    /// that enters the band and leaves it again does not count), and only settled scenarios
    /// enter the mean time.
    #[test]
    fn settling_is_counted_from_where_the_error_stays_within_the_tolerance() {
        let plant = double_integrator();
        let loss = LossConfig::quadratic(1.0, 0.0, 0.0);
        let scenarios: Vec<Scenario> = [0.3, 1.0, 2.0, -1.5]
            .iter()
            .map(|&r| Scenario::constant(vec![0.0, 0.0], vec![r]))
            .collect();
        let tol = 0.02;
        let settings = EvalSettings {
            target_tolerance: tol,
            time_step: 0.1,
        };
        let run = |eval_horizon: usize| {
            evaluate_plant(
                &plant,
                &plant,
                &Controller::base(),
                &loss,
                &scenarios,
                10,
                eval_horizon,
                4,
                &settings,
            )
        };
        // By hand: the step from which the error stays within tol, and the first step in it.
        let by_hand = |trs: &[Trajectory]| -> Vec<(Option<usize>, Option<usize>)> {
            trs.iter()
                .map(|tr| {
                    let err = |t: usize| (tr.r_at(t)[0] - tr.x_at(t)[0]).abs();
                    let stays = (0..tr.horizon).rev().take_while(|&t| err(t) <= tol).last();
                    (stays, (0..tr.horizon).find(|&t| err(t) <= tol))
                })
                .collect()
        };
        // Over a long horizon every scenario settles; the loop overshoots into the band and
        // out again in at least one of them.
        let (_, long) = run(300);
        let steps = by_hand(&long);
        assert!(steps.iter().all(|s| s.0.is_some()), "{steps:?}");
        assert!(steps.iter().any(|s| s.1 != s.0), "no overshoot: {steps:?}");
        // Cut at the last settling step: that scenario is outside the band at its last step.
        let last = steps.iter().filter_map(|s| s.0).max().unwrap();
        let (m, trs) = run(last);
        let steps = by_hand(&trs);
        let settled: Vec<usize> = steps.iter().filter_map(|s| s.0).collect();
        assert!(!settled.is_empty() && settled.len() < 4, "{steps:?}");
        assert_eq!(m.settled_fraction, Some(settled.len() as f64 / 4.0));
        let mean = settled.iter().map(|&t| t as f64 * 0.1).sum::<f64>() / settled.len() as f64;
        let got = m.mean_settling_time.unwrap();
        assert!((got - mean).abs() < 1e-12, "{got} vs {mean}");
    }
}
