//! The layout of every CSV file rpb writes, in one place: the writers below and the readers
//! of `rpb plot` ([`crate::report::plot`]) use the same column names.
//!
//! | file | columns |
//! |---|---|
//! | `trajectories*.csv` | [`TRAJECTORY_COLUMNS`]: long format, one row per scenario, step and agent |
//! | `obstacles.csv` | [`OBSTACLE_COLUMNS`] |
//! | `loss_curve.csv` | [`LOSS_CURVE_COLUMNS`]: one row per logged epoch |
//! | `metrics.csv` | `metric,value` |
//! | `compare.csv` | `controller`, then one column per metric |

use super::{num, write_csv};
use crate::core::loss::LossConfig;
use crate::core::plant::BuiltinPlant;
use crate::core::rollout::Trajectory;
use crate::experiment::eval::Metrics;
use std::path::Path;

/// `trajectories.csv`: `t` is the step index, `time` = t·h in seconds; positions `px, py`,
/// velocities `vx, vy`, the reference and the offset δ of each agent.
pub const TRAJECTORY_COLUMNS: [&str; 12] = [
    "scenario", "t", "time", "agent", "px", "py", "vx", "vy", "ref_x", "ref_y", "delta_x",
    "delta_y",
];

/// `obstacles.csv`: one Gaussian bump per row.
pub const OBSTACLE_COLUMNS: [&str; 5] = ["center_x", "center_y", "cov_x", "cov_y", "radius"];

/// `loss_curve.csv`: the train and validation loss and their terms, whether the epoch is the
/// best so far, the learning rate and the wall time.
pub const LOSS_CURVE_COLUMNS: [&str; 16] = [
    "epoch",
    "train_loss",
    "val_loss",
    "train_tracking",
    "train_speed",
    "train_control",
    "train_collision",
    "train_obstacle",
    "val_tracking",
    "val_speed",
    "val_control",
    "val_collision",
    "val_obstacle",
    "best",
    "lr",
    "wall_seconds",
];

/// `metrics.csv`.
pub const METRIC_COLUMNS: [&str; 2] = ["metric", "value"];

/// The first column of `compare.csv`.
pub const COMPARE_KEY: &str = "controller";

/// Writes trajectories in long format (one row per scenario, step and robot), with 8
/// significant digits (they are for plotting; metrics keep full precision).
pub fn write_trajectories(
    path: &Path,
    plant: &BuiltinPlant,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    let agents = plant.as_robots().map_or(0, |r| r.agents());
    let h = plant.time_step();
    let mut rows = Vec::new();
    for (s, tr) in trs.iter().enumerate() {
        for t in 0..tr.horizon {
            let x = tr.x_at(t);
            let r = tr.r_at(t);
            let d = tr.delta_at(t);
            for a in 0..agents {
                let num = |v: f64| format!("{v:.7e}");
                rows.push(vec![
                    s.to_string(),
                    t.to_string(),
                    format!("{}", (t as f64 * h * 1e9).round() / 1e9),
                    a.to_string(),
                    num(x[4 * a]),
                    num(x[4 * a + 1]),
                    num(x[4 * a + 2]),
                    num(x[4 * a + 3]),
                    num(r[2 * a]),
                    num(r[2 * a + 1]),
                    num(d[2 * a]),
                    num(d[2 * a + 1]),
                ]);
            }
        }
    }
    write_csv(path, &TRAJECTORY_COLUMNS, &rows)
}

/// Writes the obstacles (for plotting).
pub fn write_obstacles(path: &Path, loss: &LossConfig) -> anyhow::Result<()> {
    let rows: Vec<Vec<String>> = loss
        .obstacles
        .iter()
        .map(|o| {
            [o.center[0], o.center[1], o.cov[0], o.cov[1], o.radius]
                .iter()
                .map(|v| num(*v))
                .collect()
        })
        .collect();
    write_csv(path, &OBSTACLE_COLUMNS, &rows)
}

/// Writes `metrics.json` and `metrics.csv` (metric,value) into `dir`.
pub fn write_metrics(dir: &Path, m: &Metrics) -> anyhow::Result<()> {
    super::write_json(&dir.join("metrics.json"), m)?;
    let rows: Vec<Vec<String>> = m
        .rows()
        .iter()
        .map(|(k, v)| vec![k.to_string(), v.map_or(String::new(), num)])
        .collect();
    write_csv(&dir.join("metrics.csv"), &METRIC_COLUMNS, &rows)
}
