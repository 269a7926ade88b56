//! Evaluation of a controller on a scenario set: metrics and trajectories.
//!
//! Each scenario is simulated once over the *extended* horizon (by default 4 × the training
//! horizon, as the paper's code does). The loss terms, collision and obstacle counts and the
//! minimum robot distance are taken over the first `horizon` steps (the training horizon, so
//! that the loss is the training objective); the tracking error and |δ| at the end of the
//! extended horizon and the settling time over all of it show whether tracking is kept.

use crate::core::controller::Controller;
use crate::core::loss::{LossConfig, LossTerms};
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::rollout::{ClosedLoop, Scenario, Trajectory};
use crate::experiment::config::{Experiment, parse_mismatch};
use crate::experiment::error::{Error, Result};
use crate::experiment::scenario::{SetKind, scenario_set};
use rayon::prelude::*;
use serde::Serialize;

/// What `rpb eval` reports (`metrics.json`, `metrics.csv`, and the summary table).
///
/// Statistics are over the *finite* rollouts only: a rollout whose states, offsets or loss
/// are not finite (it diverged) is counted in `non_finite_rollouts` and contributes to
/// nothing else. A statistic that is not defined (no finite rollout, a single robot's
/// distances, no settled scenario) is absent from metrics.json, never 0.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Metrics {
    pub scenarios: usize,
    /// Rollouts with a non-finite state, offset or loss: excluded from every statistic.
    pub non_finite_rollouts: usize,
    pub horizon: usize,
    pub eval_horizon: usize,
    /// Mean over scenarios of the training loss (mean over the horizon), and its terms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_loss: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loss_tracking: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loss_speed: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loss_control: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loss_collision: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loss_obstacle: Option<f64>,
    /// (scenario, step, pair) with 10⁻⁴ < d² < min_dist² — the paper code's count.
    pub robot_collisions: usize,
    pub rollouts_with_collision: usize,
    /// (scenario, step, robot) with the robot inside some obstacle's radius.
    pub obstacle_intrusions: usize,
    pub rollouts_with_intrusion: usize,
    /// Smallest distance between two robots over all scenarios and steps.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_robot_distance: Option<f64>,
    /// Mean over scenarios of the largest robot-to-target distance at the last training step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_tracking_error: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_final_tracking_error: Option<f64>,
    /// Mean over scenarios of the largest robot-to-target distance at the end of the extended
    /// horizon, and its maximum over scenarios.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub extended_tracking_error: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_extended_tracking_error: Option<f64>,
    /// Largest |δ| at the end of the extended horizon, over scenarios.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub extended_max_abs_delta: Option<f64>,
    /// Largest robot-to-target distance and largest |δ| over the last quarter of the extended
    /// horizon, over scenarios: whether tracking survived (e.g. under model mismatch).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tail_tracking_error: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tail_max_abs_delta: Option<f64>,
    /// Fraction of scenarios in which every robot ends within the tolerance of its target and
    /// stays there until the end of the extended horizon.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settled_fraction: Option<f64>,
    /// Mean time (seconds) from which that holds, over the settled scenarios.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_settling_time: Option<f64>,
    /// Mean over scenarios of the summed path length of the robots (training horizon).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_path_length: Option<f64>,
}

impl Metrics {
    /// (name, value) in a fixed order, for CSV and tables; `None`: not defined.
    pub fn rows(&self) -> Vec<(&'static str, Option<f64>)> {
        let n = |v: usize| Some(v as f64);
        vec![
            ("scenarios", n(self.scenarios)),
            ("non_finite_rollouts", n(self.non_finite_rollouts)),
            ("horizon", n(self.horizon)),
            ("eval_horizon", n(self.eval_horizon)),
            ("mean_loss", self.mean_loss),
            ("loss_tracking", self.loss_tracking),
            ("loss_speed", self.loss_speed),
            ("loss_control", self.loss_control),
            ("loss_collision", self.loss_collision),
            ("loss_obstacle", self.loss_obstacle),
            ("robot_collisions", n(self.robot_collisions)),
            ("rollouts_with_collision", n(self.rollouts_with_collision)),
            ("obstacle_intrusions", n(self.obstacle_intrusions)),
            ("rollouts_with_intrusion", n(self.rollouts_with_intrusion)),
            ("min_robot_distance", self.min_robot_distance),
            ("final_tracking_error", self.final_tracking_error),
            ("max_final_tracking_error", self.max_final_tracking_error),
            ("extended_tracking_error", self.extended_tracking_error),
            (
                "max_extended_tracking_error",
                self.max_extended_tracking_error,
            ),
            ("extended_max_abs_delta", self.extended_max_abs_delta),
            ("tail_tracking_error", self.tail_tracking_error),
            ("tail_max_abs_delta", self.tail_max_abs_delta),
            ("settled_fraction", self.settled_fraction),
            ("mean_settling_time", self.mean_settling_time),
            ("mean_path_length", self.mean_path_length),
        ]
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
    terms: LossTerms,
    collisions: usize,
    intrusions: usize,
    min_dist: f64,
    final_err: f64,
    ext_err: f64,
    ext_delta: f64,
    tail_err: f64,
    tail_delta: f64,
    settle_step: Option<usize>,
    path_length: f64,
}

fn agent_errors(plant: &BuiltinPlant, tr: &Trajectory, t: usize) -> f64 {
    let x = tr.x_at(t);
    let r = tr.r_at(t);
    let idx = plant.tracked();
    (0..idx.len() / 2)
        .map(|a| {
            ((r[2 * a] - x[idx[2 * a]]).powi(2) + (r[2 * a + 1] - x[idx[2 * a + 1]]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

fn facts(
    plant: &BuiltinPlant,
    loss: &LossConfig,
    tr: &Trajectory,
    horizon: usize,
    tol: f64,
) -> ScenarioFacts {
    let idx = plant.tracked();
    let agents = idx.len() / 2;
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
    let mut pos = vec![0.0; idx.len()];
    let mut prev: Option<Vec<f64>> = None;
    for t in 0..t_train {
        let x = tr.x_at(t);
        for (p, &i) in pos.iter_mut().zip(idx) {
            *p = x[i];
        }
        f.terms.add(&tr.step_terms[t]);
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
    f.final_err = agent_errors(plant, tr, t_train - 1);
    let last = tr.horizon - 1;
    f.ext_err = agent_errors(plant, tr, last);
    f.ext_delta = crate::core::linalg::norm2(tr.delta_at(last));
    for t in (3 * tr.horizon / 4)..tr.horizon {
        f.tail_err = f.tail_err.max(agent_errors(plant, tr, t));
        f.tail_delta = f.tail_delta.max(crate::core::linalg::norm2(tr.delta_at(t)));
    }
    // Settling: the first step from which every robot stays within `tol` until the end.
    let mut settle = None;
    for t in (0..tr.horizon).rev() {
        if agent_errors(plant, tr, t) <= tol {
            settle = Some(t);
        } else {
            break;
        }
    }
    f.settle_step = settle;
    f
}

/// Evaluates `controller` on `scenarios`; returns the metrics and the trajectories of the
/// first `keep` scenarios.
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
    let compiled = controller.compile();
    let cl = ClosedLoop {
        plant,
        model,
        controller: &compiled,
        loss: &exp.loss,
    };
    let eval_horizon = eval_horizon.max(horizon);
    let tol = exp.data.target_tolerance;
    let results: Vec<(ScenarioFacts, Option<Trajectory>)> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let mut tr = Trajectory::default();
            cl.simulate(sc, eval_horizon, Some(&mut tr));
            let f = facts(plant, &exp.loss, &tr, horizon, tol);
            (f, (i < keep).then_some(tr))
        })
        .collect();
    let mut m = Metrics {
        scenarios: scenarios.len(),
        horizon,
        eval_horizon,
        ..Default::default()
    };
    let finite: Vec<&ScenarioFacts> = results
        .iter()
        .map(|(f, _)| f)
        .filter(|f| f.finite)
        .collect();
    m.non_finite_rollouts = scenarios.len() - finite.len();
    if !finite.is_empty() {
        let n = finite.len() as f64;
        let mut terms = LossTerms::default();
        let (mut settled, mut settle_time) = (0usize, 0.0);
        let (mut min_dist, mut final_err, mut ext_err, mut path) = (f64::INFINITY, 0.0, 0.0, 0.0);
        let (mut max_final, mut max_ext, mut ext_delta, mut tail_err, mut tail_delta) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for f in &finite {
            terms.add(&f.terms);
            m.robot_collisions += f.collisions;
            m.rollouts_with_collision += usize::from(f.collisions > 0);
            m.obstacle_intrusions += f.intrusions;
            m.rollouts_with_intrusion += usize::from(f.intrusions > 0);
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
                settle_time += s as f64 * plant.time_step();
            }
        }
        let terms = terms.scaled(1.0 / n);
        m.mean_loss = Some(terms.total());
        m.loss_tracking = Some(terms.tracking);
        m.loss_speed = Some(terms.speed);
        m.loss_control = Some(terms.control);
        m.loss_collision = Some(terms.collision);
        m.loss_obstacle = Some(terms.obstacle);
        // A single robot has no pairwise distance.
        m.min_robot_distance = min_dist.is_finite().then_some(min_dist);
        m.final_tracking_error = Some(final_err);
        m.max_final_tracking_error = Some(max_final);
        m.extended_tracking_error = Some(ext_err);
        m.max_extended_tracking_error = Some(max_ext);
        m.extended_max_abs_delta = Some(ext_delta);
        m.tail_tracking_error = Some(tail_err);
        m.tail_max_abs_delta = Some(tail_delta);
        m.settled_fraction = Some(settled as f64 / n);
        m.mean_settling_time = (settled > 0).then(|| settle_time / settled as f64);
        m.mean_path_length = Some(path);
    }
    let trajectories = results.into_iter().filter_map(|(_, t)| t).collect();
    (m, trajectories)
}

/// A readable summary.
pub fn summary(m: &Metrics) -> String {
    let mut s = String::new();
    for (k, v) in m.rows() {
        let Some(v) = v else {
            s.push_str(&format!("  {k:<28} n/a\n"));
            continue;
        };
        let val = if v.fract() == 0.0 && v.abs() < 1e15 {
            format!("{v:.0}")
        } else if v.abs() < 1e-3 {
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
pub fn with_mismatch(exp: Experiment, spec: Option<&str>) -> Result<Experiment> {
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
        .check(
            crate::experiment::budget::machine_memory(),
            "the evaluation",
        )?;
        let set = scenario_set(&data, exp.seed, SetKind::Test)
            .map_err(|m| Error::input(m, "check [data.test_reference] / [data.reference]"))?;
        let plant = exp.true_plant().clone();
        Ok(TestSetup {
            exp,
            set,
            eval_horizon,
            plant,
        })
    }
}
