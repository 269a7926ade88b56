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

/// The comment that marks an SVG as drawn by `rpb plot`.
pub const SVG_MARK: &str = "<!-- written by rpb plot -->";

/// Whether a file is an SVG `rpb plot` drew: marked, or drawn by an rpb version before the
/// mark (plotters' exact opening tag).
pub fn is_rpb_svg(bytes: &[u8]) -> bool {
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    if text.contains(SVG_MARK) {
        return true;
    }
    // `<svg width="W" height="H" viewBox="0 0 W H" xmlns="http://www.w3.org/2000/svg">`
    let Some(first) = text.lines().next() else {
        return false;
    };
    let Some(rest) = first.strip_prefix("<svg width=\"") else {
        return false;
    };
    let mut nums = rest.split('"');
    let w = nums.next().unwrap_or("");
    let h = nums.nth(1).unwrap_or("");
    w.bytes().all(|b| b.is_ascii_digit())
        && h.bytes().all(|b| b.is_ascii_digit())
        && first
            == format!(
                "<svg width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" xmlns=\"http://www.w3.org/2000/svg\">"
            )
}

/// Writes trajectories in long format (one row per scenario, step and robot), with 8
/// significant digits (they are for plotting; metrics keep full precision).
pub fn write_trajectories(
    path: &Path,
    plant: &BuiltinPlant,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    let agents = plant.as_robots().map_or(0, |r| r.agents());
    let h = plant.time_step();
    // Streamed row by row: a long extended horizon must not be held as strings.
    super::write_atomic_with(path, |w| {
        let mut out = csv::Writer::from_writer(w);
        out.write_record(TRAJECTORY_COLUMNS)?;
        let num = |v: f64| format!("{v:.7e}");
        for (s, tr) in trs.iter().enumerate() {
            for t in 0..tr.horizon {
                let x = tr.x_at(t);
                let r = tr.r_at(t);
                let d = tr.delta_at(t);
                let time = format!("{}", (t as f64 * h * 1e9).round() / 1e9);
                for a in 0..agents {
                    out.write_record([
                        s.to_string(),
                        t.to_string(),
                        time.clone(),
                        a.to_string(),
                        num(x[4 * a]),
                        num(x[4 * a + 1]),
                        num(x[4 * a + 2]),
                        num(x[4 * a + 3]),
                        num(r[2 * a]),
                        num(r[2 * a + 1]),
                        num(d[2 * a]),
                        num(d[2 * a + 1]),
                    ])?;
                }
            }
        }
        out.flush()?;
        Ok(())
    })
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
