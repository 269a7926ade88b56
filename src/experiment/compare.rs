//! Side-by-side evaluation of several trained controllers and the base controller on
//! *identical* scenarios: a markdown table, `compare.csv`, and one trajectory file per
//! controller.

use crate::core::controller::Controller;
use crate::core::plant::BuiltinPlant;
use crate::core::rollout::{Scenario, Trajectory};
use crate::experiment::config::Experiment;
use crate::experiment::eval::{Metrics, evaluate};

/// One controller to compare, with its label.
pub struct Entry {
    pub label: String,
    pub controller: Controller,
}

impl Entry {
    /// An entry labelled `name`, made unique among `taken` (and distinct from the base
    /// controller's label "base") by appending primes.
    pub fn new(name: &str, controller: Controller, taken: &[Entry]) -> Entry {
        let mut label = name.to_string();
        while label == "base" || taken.iter().any(|e| e.label == label) {
            label.push('\'');
        }
        Entry { label, controller }
    }
}

/// The evaluation of every entry (the base controller first).
pub struct Comparison {
    pub rows: Vec<(String, Metrics, Vec<Trajectory>)>,
}

/// Metrics shown in the table, in order, where the plant defines them (all are in
/// compare.csv).
const TABLE: [(&str, &str); 16] = [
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
    ("mean_path_length", "path length"),
];

pub fn compare(
    exp: &Experiment,
    plant: &BuiltinPlant,
    entries: Vec<Entry>,
    scenarios: &[Scenario],
    horizon: usize,
    eval_horizon: usize,
    keep: usize,
) -> Comparison {
    let mut all = vec![Entry {
        label: "base".into(),
        controller: Controller::base(),
    }];
    all.extend(entries);
    let rows = all
        .into_iter()
        .map(|e| {
            let (m, trs) = evaluate(
                exp,
                plant,
                &e.controller,
                scenarios,
                horizon,
                eval_horizon,
                keep,
            );
            (e.label, m, trs)
        })
        .collect();
    Comparison { rows }
}

fn fmt(v: f64) -> String {
    if v.is_nan() {
        "–".into()
    } else if v.fract() == 0.0 && v.abs() < 1e12 {
        format!("{v:.0}")
    } else if v.abs() < 1e-3 {
        format!("{v:.2e}")
    } else if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.4}")
    }
}

impl Comparison {
    /// The markdown table (controllers as columns).
    pub fn markdown(&self, title: &str) -> String {
        let mut s = format!("### {title}\n\n| metric |");
        for (label, _, _) in &self.rows {
            s.push_str(&format!(" {label} |"));
        }
        s.push_str("\n|---|");
        s.push_str(&"---:|".repeat(self.rows.len()));
        s.push('\n');
        for (key, name) in TABLE {
            let defined = self
                .rows
                .iter()
                .any(|(_, m, _)| m.rows().iter().any(|(k, _)| *k == key));
            if !defined {
                continue;
            }
            s.push_str(&format!("| {name} |"));
            for (_, m, _) in &self.rows {
                let v = m
                    .rows()
                    .into_iter()
                    .find(|(k, _)| *k == key)
                    .map_or(f64::NAN, |(_, v)| v);
                s.push_str(&format!(" {} |", fmt(v)));
            }
            s.push('\n');
        }
        if let Some((_, m, _)) = self.rows.first() {
            let counted = match (m.robot_collisions.is_some(), m.limit_violations.is_some()) {
                (true, true) => "loss, collisions, intrusions and limit violations",
                (true, false) => "loss, collisions and intrusions",
                (false, true) => "loss and limit violations",
                (false, false) => "loss",
            };
            s.push_str(&format!(
                "\n{} scenarios; {counted} over the training horizon T = {} steps; \"end\" is the extended horizon of {} steps.\n",
                m.scenarios, m.horizon, m.eval_horizon
            ));
        }
        s
    }

    /// compare.csv: one row per controller, every metric as a column.
    pub fn write_csv(&self, path: &std::path::Path) -> anyhow::Result<()> {
        let Some((_, first, _)) = self.rows.first() else {
            return Ok(());
        };
        let mut header = vec![crate::experiment::io::schema::COMPARE_KEY];
        header.extend(first.rows().iter().map(|(k, _)| *k));
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|(label, m, _)| {
                let mut r = vec![label.clone()];
                r.extend(m.rows().iter().map(|(_, v)| crate::experiment::io::num(*v)));
                r
            })
            .collect();
        crate::experiment::io::write_csv(path, &header, &rows)
    }
}
