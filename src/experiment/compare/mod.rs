//! Side-by-side evaluation of trained controllers and the base controller on *identical*
//! scenarios: a markdown table, `compare.csv`, and one trajectory file per controller.
//!
//! A controller is a [`Group`] of runs: one checkpoint, or every training seed of one grid
//! point of a sweep. A group of several seeds is reduced to statistics over its seeds
//! ([`Stats`]: n, mean, sample std, min, max and a 95 % confidence interval of the mean by
//! Student's t), written long-format to `aggregate.csv` (one row per controller and metric)
//! and `per_seed.csv`, and shown as mean ± std with "k of n seeds" for the count metrics.
//!
//! [`Lineup`] turns the command line's runs into entries; `files.rs` writes the folder.

mod files;
mod lineup;

pub use lineup::Lineup;

use crate::core::controller::{Controller, Variant};
use crate::core::rollout::Trajectory;
use crate::experiment::eval::{Metrics, TestSetup, evaluate};

/// One controller (or one grid point's seeds) to compare, with its label.
pub struct Entry {
    pub label: String,
    /// The controllers, with their training seed when they come from a sweep.
    pub members: Vec<(Option<u64>, Controller)>,
}

impl Entry {
    /// An entry of one controller labelled `name`, made unique among `taken` (and distinct
    /// from the base controller's label "base") by a suffix `-2`, `-3`, …. Labels name files,
    /// so `name` must already be a safe name (checkpoints' names are checked when loaded).
    pub fn new(name: &str, controller: Controller, taken: &[Entry]) -> Entry {
        let free = |l: &str| l != "base" && !taken.iter().any(|e| e.label == l);
        let label = (1..)
            .map(|k| {
                if k == 1 {
                    name.to_string()
                } else {
                    format!("{name}-{k}")
                }
            })
            .find(|l| free(l))
            .expect("some suffix is free");
        Entry {
            label,
            members: vec![(None, controller)],
        }
    }
}

/// The evaluation of one entry: the metrics of each member, the trajectories of the first.
pub struct Group {
    pub label: String,
    /// The method: base, bPB or rPB (that of the first member).
    pub variant: Variant,
    pub members: Vec<(Option<u64>, Metrics)>,
    pub trajectories: Vec<Trajectory>,
}

impl Group {
    /// Whether this is one controller that has no training seed of a sweep (the base
    /// controller, a run named alone): it has no "k of n seeds".
    pub(crate) fn untrained_or_single(&self) -> bool {
        matches!(self.members.as_slice(), [(None, _)])
    }

    /// Statistics of a metric over the members (`None`: not defined for any).
    pub fn stats(&self, metric: &str) -> Option<Stats> {
        let values: Vec<f64> = self
            .members
            .iter()
            .filter_map(|(_, m)| m.get(metric))
            .collect();
        Stats::of(&values)
    }
}

/// The evaluation of every entry (the base controller first).
pub struct Comparison {
    pub groups: Vec<Group>,
    /// The `--mismatch` of the true plant the controllers ran on (`None`: the nominal one).
    pub mismatch: Option<String>,
}

/// Statistics of one metric over seeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (n − 1); 0 for a single value.
    pub std: f64,
    pub min: f64,
    pub max: f64,
    /// 95 % confidence interval of the mean, mean ± t₀.₉₇₅,ₙ₋₁ · std/√n (the mean itself for a
    /// single value: no spread is known).
    pub ci95: (f64, f64),
}

impl Stats {
    pub fn of(values: &[f64]) -> Option<Stats> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let half = if n > 1 {
            distrs::StudentsT::ppf(0.975, (n - 1) as f64) * std / (n as f64).sqrt()
        } else {
            0.0
        };
        Some(Stats {
            n,
            mean,
            std,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ci95: (mean - half, mean + half),
        })
    }
}

/// Metrics shown in the table, in order, where the plant defines them (all are in
/// compare.csv).
const TABLE: [(&str, &str); 21] = [
    (
        "rollouts_outside_envelope",
        "rollouts outside the envelope (diverging)",
    ),
    ("mean_loss", "loss"),
    ("loss_obstacle", "obstacle term"),
    ("loss_collision", "collision term"),
    ("loss_limit", "limit term"),
    ("robot_collisions", "robot collisions"),
    ("rollouts_with_collision", "rollouts w/ collision"),
    ("obstacle_intrusions", "obstacle intrusions"),
    ("rollouts_with_intrusion", "rollouts w/ intrusion"),
    ("limit_violations", "limit violations (steps)"),
    ("rollouts_with_violation", "rollouts w/ violation"),
    ("max_limit_violation", "max limit violation"),
    ("min_robot_distance", "min robot distance"),
    ("final_tracking_error", "tracking error at T"),
    ("extended_tracking_error", "tracking error at end"),
    ("extended_max_abs_delta", "max ‖δ‖ at end"),
    ("tail_tracking_error", "tail tracking error (last quarter)"),
    ("tail_max_abs_delta", "tail max ‖δ‖ (last quarter)"),
    ("mean_path_length", "path length, all robots [m]"),
    ("segment_settled_fraction", "segments settled"),
    (
        "mean_segment_settling_time",
        "settling time per segment (s)",
    ),
];

/// A single value smaller than this (but not 0) is shown as `< 1e-12` in the table: the
/// rounding floor of a metre-sized state, not a difference between controllers.
const TINY: f64 = 1e-12;

/// Count metrics whose zero is a claim ("no collisions"): reported as k of n seeds.
const ZERO_COUNTS: [(&str, &str); 3] = [
    ("robot_collisions", "0 robot collisions"),
    ("obstacle_intrusions", "0 obstacle intrusions"),
    ("limit_violations", "0 limit violations"),
];

/// Evaluates the base controller and every entry's members on the test scenarios of
/// `setup`, in order, keeping the first `keep` trajectories of each entry's first member.
pub fn compare(setup: &TestSetup, entries: Vec<Entry>, keep: usize) -> Comparison {
    let mut all = vec![Entry {
        label: "base".into(),
        members: vec![(None, Controller::base())],
    }];
    all.extend(entries);
    let groups = all
        .into_iter()
        .map(|e| {
            let mut members = Vec::new();
            let mut trajectories = Vec::new();
            for (k, (seed, controller)) in e.members.iter().enumerate() {
                let keep = if k == 0 { keep } else { 0 };
                let (m, trs) = evaluate(
                    &setup.exp,
                    &setup.plant,
                    controller,
                    &setup.set,
                    setup.exp.data.horizon,
                    setup.eval_horizon,
                    keep,
                );
                if k == 0 {
                    trajectories = trs;
                }
                members.push((*seed, m));
            }
            Group {
                label: e.label,
                variant: e.members.first().map_or(Variant::Base, |(_, c)| c.variant),
                members,
                trajectories,
            }
        })
        .collect();
    Comparison {
        groups,
        mismatch: setup.mismatch.clone(),
    }
}

/// Metrics that count events or scenarios: shown as integers (a mean over seeds that is
/// not one has four significant digits like every other number).
const COUNTS: [&str; 11] = [
    "scenarios",
    "non_finite_rollouts",
    "rollouts_outside_envelope",
    "horizon",
    "eval_horizon",
    "robot_collisions",
    "rollouts_with_collision",
    "obstacle_intrusions",
    "rollouts_with_intrusion",
    "limit_violations",
    "rollouts_with_violation",
];

/// A number in a table: four significant digits, in scientific notation below 10⁻³ and from
/// 10⁴ (`0.01235`, `12.29`, `1167`, `1.235e4`, `8.100e-9`); 0 as `0`.
pub fn fmt(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        return "0".into();
    }
    if !a.is_finite() || !(1e-3..1e4).contains(&a) {
        return format!("{v:.3e}");
    }
    let digits = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.digits$}");
    // Rounding up to the next power of ten (9999.7 → "10000") leaves five digits.
    if s.trim_start_matches('-').len() > 4 && !s.contains('.') {
        return format!("{v:.3e}");
    }
    s
}

/// A metric's value in a table: counts as integers, everything else by [`fmt`].
pub fn fmt_metric(metric: &str, v: f64) -> String {
    if COUNTS.contains(&metric) && v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.0}")
    } else {
        fmt(v)
    }
}

impl Comparison {
    /// Every member's metrics with its controller's label.
    pub fn metrics(&self) -> Vec<(&str, &Metrics)> {
        self.groups
            .iter()
            .flat_map(|g| g.members.iter().map(move |(_, m)| (g.label.as_str(), m)))
            .collect()
    }

    /// Whether some controller has several seeds.
    pub(crate) fn has_seeds(&self) -> bool {
        self.groups.iter().any(|g| g.members.len() > 1)
    }

    /// The markdown table (controllers as columns): values, or mean ± std over seeds with
    /// n, and "k of n seeds" for the claims of zero.
    pub fn markdown(&self, title: &str) -> String {
        let seeds = self.has_seeds();
        let mut s = format!("### {title}\n\n| metric |");
        for g in &self.groups {
            s.push_str(&format!(" {} |", g.label));
        }
        s.push_str("\n|---|");
        s.push_str(&"---:|".repeat(self.groups.len()));
        s.push('\n');
        if seeds {
            s.push_str("| training seeds |");
            for g in &self.groups {
                if g.untrained_or_single() {
                    s.push_str(" – |");
                } else {
                    s.push_str(&format!(" {} |", g.members.len()));
                }
            }
            s.push('\n');
        }
        // Rows of the metrics this plant and loss define.
        let defined = |key: &str| {
            self.groups
                .iter()
                .flat_map(|g| &g.members)
                .any(|(_, m)| m.rows().iter().any(|(k, _)| *k == key))
        };
        for (key, name) in TABLE {
            // The tail shows whether tracking survived a mismatch; nominally it is ≈ 0.
            let tail = key.starts_with("tail_");
            if !defined(key) || tail && self.mismatch.is_none() {
                continue;
            }
            // The envelope flag only where some rollout left it.
            if key == "rollouts_outside_envelope"
                && !self
                    .groups
                    .iter()
                    .flat_map(|g| &g.members)
                    .any(|(_, m)| m.rollouts_outside_envelope > 0)
            {
                continue;
            }
            s.push_str(&format!("| {name} |"));
            for g in &self.groups {
                let cell = match g.stats(key) {
                    None => "–".to_string(),
                    Some(st) if st.n == 1 && st.mean != 0.0 && st.mean.abs() < TINY => {
                        format!("< {TINY:e}")
                    }
                    Some(st) if st.n == 1 => fmt_metric(key, st.mean),
                    Some(st) => format!("{} ± {}", fmt_metric(key, st.mean), fmt(st.std)),
                };
                s.push_str(&format!(" {cell} |"));
            }
            s.push('\n');
        }
        if seeds {
            for (key, name) in ZERO_COUNTS {
                if !defined(key) {
                    continue;
                }
                s.push_str(&format!("| seeds with {name} |"));
                for g in &self.groups {
                    if g.untrained_or_single() {
                        s.push_str(" – |");
                        continue;
                    }
                    let zero = g
                        .members
                        .iter()
                        .filter(|(_, m)| m.get(key) == Some(0.0))
                        .count();
                    s.push_str(&format!(" {zero} of {} |", g.members.len()));
                }
                s.push('\n');
            }
        }
        if let Some((_, m)) = self.groups.first().and_then(|g| g.members.first()) {
            let counted = match (m.planar, m.limits) {
                (true, true) => "loss, collisions, intrusions and limit violations",
                (true, false) => "loss, collisions and intrusions",
                (false, true) => "loss and limit violations",
                (false, false) => "loss",
            };
            s.push_str(&format!(
                "\n{} scenarios; {counted} over the training horizon T = {} steps; \"end\" is the extended horizon of {} steps.",
                m.scenarios, m.horizon, m.eval_horizon
            ));
            s.push_str(&format!(
                " Values below {TINY:e} are shown as < {TINY:e} (compare.csv has them exactly)."
            ));
            if let Some(mm) = &self.mismatch {
                s.push_str(&format!(
                    " Run on a true plant with the mismatch {mm}; the tail is the last quarter of the extended horizon."
                ));
            }
            if seeds {
                s.push_str(" Mean ± sample standard deviation over training seeds, every seed on the same test scenarios; aggregate.csv has n, min, max and the 95 % confidence interval of each mean. A column of one controller without training seeds (the base controller, a single run) has – in the seed rows.");
            }
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_of_known_values() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!((s.n, s.mean, s.min, s.max), (5, 3.0, 1.0, 5.0));
        assert!((s.std - 2.5f64.sqrt()).abs() < 1e-15);
        // t₀.₉₇₅ with 4 degrees of freedom is 2.7764451051977987.
        let half = 2.7764451051977987 * 2.5f64.sqrt() / 5f64.sqrt();
        assert!((s.ci95.0 - (3.0 - half)).abs() < 1e-6, "{s:?}");
        assert!((s.ci95.1 - (3.0 + half)).abs() < 1e-6, "{s:?}");
        // Two values: t₀.₉₇₅,₁ = 12.706204736174698.
        let s = Stats::of(&[0.0, 2.0]).unwrap();
        let half = 12.706204736174698 * 2f64.sqrt() / 2f64.sqrt();
        assert!((s.ci95.1 - (1.0 + half)).abs() < 1e-5, "{s:?}");
        let one = Stats::of(&[7.0]).unwrap();
        assert_eq!((one.std, one.ci95), (0.0, (7.0, 7.0)));
        assert!(Stats::of(&[]).is_none());
    }

    #[test]
    fn numbers_have_four_significant_digits() {
        assert_eq!(fmt(3.0), "3.000");
        assert_eq!(fmt(1167.1588), "1167");
        assert_eq!(fmt(12.2895), "12.29");
        assert_eq!(fmt(0.012345), "0.01235");
        assert_eq!(fmt(8.1e-9), "8.100e-9");
        assert_eq!(fmt(2.5e7), "2.500e7");
        assert_eq!(fmt(12345.6), "1.235e4");
        assert_eq!(fmt(9999.7), "1.000e4");
        assert_eq!(fmt(-0.5), "-0.5000");
        assert_eq!(fmt(0.0), "0");
        // Counts stay integers; a mean count over seeds does not.
        assert_eq!(fmt_metric("robot_collisions", 2671.0), "2671");
        assert_eq!(fmt_metric("robot_collisions", 2.5), "2.500");
        assert_eq!(fmt_metric("mean_path_length", 10.0), "10.00");
    }
}
