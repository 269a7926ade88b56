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
    /// controller's label "base") by a suffix `-2`, `-3`, …. Labels name files, so `name`
    /// must already be a safe name (checkpoints' names are checked when loaded).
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
        Entry { label, controller }
    }
}

/// The evaluation of every entry (the base controller first).
pub struct Comparison {
    pub rows: Vec<(String, Metrics, Vec<Trajectory>)>,
}

/// Metrics shown in the table, in order (all are in compare.csv).
const TABLE: [(&str, &str); 12] = [
    ("mean_loss", "loss"),
    ("loss_obstacle", "obstacle term"),
    ("loss_collision", "collision term"),
    ("robot_collisions", "robot collisions"),
    ("rollouts_with_collision", "rollouts w/ collision"),
    ("obstacle_intrusions", "obstacle intrusions"),
    ("rollouts_with_intrusion", "rollouts w/ intrusion"),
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
    if v.fract() == 0.0 && v.abs() < 1e12 {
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
            s.push_str(&format!("| {name} |"));
            for (_, m, _) in &self.rows {
                s.push_str(&format!(" {} |", m.get(key).map_or("–".into(), fmt)));
            }
            s.push('\n');
        }
        if let Some((_, m, _)) = self.rows.first() {
            s.push_str(&format!(
                "\n{} scenarios; loss, collisions and intrusions over the training horizon T = {} steps; \"end\" is the extended horizon of {} steps.\n",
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
                r.extend(
                    m.rows()
                        .iter()
                        .map(|(_, v)| v.map_or(String::new(), crate::experiment::io::num)),
                );
                r
            })
            .collect();
        crate::experiment::io::write_csv(path, &header, &rows)
    }
}
