//! The layout of every CSV file rpb writes, in one place: the writers below and the readers
//! of `rpb plot` ([`crate::report::plot`]) use the same column names.
//!
//! | file | columns |
//! |---|---|
//! | `trajectories*.csv` (robots) | [`TRAJECTORY_COLUMNS`]: long format, one row per scenario, step and agent |
//! | `trajectories*.csv` (other plants) | [`OUTPUT_TRAJECTORY_COLUMNS`]: long format, one row per scenario, step and output channel |
//! | `states*.csv` (other plants) | [`STATE_COLUMNS`]: long format, one row per scenario, step and state component |
//! | `limits.csv` | [`LIMIT_COLUMNS`]: the soft box constraints on states (written when there are some) |
//! | `obstacles.csv` | [`OBSTACLE_COLUMNS`] |
//! | `loss_curve.csv` | [`loss_curve_columns`] (the robots': [`LOSS_CURVE_COLUMNS`]): one row per logged epoch |
//! | `metrics.csv` | `metric,value` (the metrics the plant defines) |
//! | `compare.csv` | `controller`, then one column per metric |

use super::{num, write_csv};
use crate::core::loss::LossConfig;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::rollout::Trajectory;
use crate::experiment::eval::Metrics;
use std::path::Path;

/// `trajectories.csv`: `t` is the step index, `time` = t·h in seconds; positions `px, py`,
/// velocities `vx, vy`, the reference and the offset δ of each agent.
pub const TRAJECTORY_COLUMNS: [&str; 12] = [
    "scenario", "t", "time", "agent", "px", "py", "vx", "vy", "ref_x", "ref_y", "delta_x",
    "delta_y",
];

/// `trajectories.csv` of a plant other than the robots: per scenario, step and output
/// channel i, the output yᵢ = h(x)ᵢ, its reference rᵢ and the offset δᵢ.
pub const OUTPUT_TRAJECTORY_COLUMNS: [&str; 7] =
    ["scenario", "t", "time", "channel", "output", "ref", "delta"];

/// `states.csv`: per scenario, step and state component, its value.
pub const STATE_COLUMNS: [&str; 5] = ["scenario", "t", "time", "state", "value"];

/// `limits.csv`: one soft box constraint per row (an empty cell: no bound on that side).
pub const LIMIT_COLUMNS: [&str; 3] = ["state", "min", "max"];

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

/// The columns of `loss_curve.csv` for a loss with the terms `terms`
/// ([`LossConfig::term_names`]): epoch, the train and validation totals, each term of the
/// train and then of the validation loss, best, lr, wall_seconds.
pub fn loss_curve_columns(terms: &[&str]) -> Vec<String> {
    let mut cols: Vec<String> = ["epoch", "train_loss", "val_loss"]
        .map(String::from)
        .to_vec();
    for set in ["train", "val"] {
        cols.extend(terms.iter().map(|t| format!("{set}_{t}")));
    }
    cols.extend(["best", "lr", "wall_seconds"].map(String::from));
    cols
}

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

/// Writes a long-format CSV row by row: a long extended horizon must not be held as
/// strings. `rows` calls its argument once per row.
fn stream_csv(
    path: &Path,
    header: &[&str],
    rows: impl FnOnce(&mut dyn FnMut(&[String]) -> csv::Result<()>) -> csv::Result<()>,
) -> anyhow::Result<()> {
    super::write_atomic_with(path, |w| {
        let mut out = csv::Writer::from_writer(w);
        out.write_record(header)?;
        rows(&mut |r| out.write_record(r))?;
        out.flush()?;
        Ok(())
    })
}

/// Trajectory values with 8 significant digits.
fn num8(v: f64) -> String {
    format!("{v:.7e}")
}

/// Writes trajectories in long format with 8 significant digits (they are for plotting;
/// metrics keep full precision): one row per scenario, step and robot for the robots
/// ([`TRAJECTORY_COLUMNS`]), else one per scenario, step and output channel
/// ([`write_output_trajectories`]).
pub fn write_trajectories(
    path: &Path,
    plant: &BuiltinPlant,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    let Some(robots) = plant.as_robots() else {
        return write_output_trajectories(path, plant, plant.time_step(), trs);
    };
    let agents = robots.agents();
    let h = plant.time_step();
    stream_csv(path, &TRAJECTORY_COLUMNS, |row| {
        for (s, tr) in trs.iter().enumerate() {
            for t in 0..tr.horizon {
                let (x, r, d) = (tr.x_at(t), tr.r_at(t), tr.delta_at(t));
                let time = time_cell(t, h);
                for a in 0..agents {
                    row(&[
                        s.to_string(),
                        t.to_string(),
                        time.clone(),
                        a.to_string(),
                        num8(x[4 * a]),
                        num8(x[4 * a + 1]),
                        num8(x[4 * a + 2]),
                        num8(x[4 * a + 3]),
                        num8(r[2 * a]),
                        num8(r[2 * a + 1]),
                        num8(d[2 * a]),
                        num8(d[2 * a + 1]),
                    ])?;
                }
            }
        }
        Ok(())
    })
}

fn time_cell(t: usize, h: f64) -> String {
    format!("{}", (t as f64 * h * 1e9).round() / 1e9)
}

/// Writes the outputs yₜ = h(xₜ) of any plant with their references and offsets
/// ([`OUTPUT_TRAJECTORY_COLUMNS`]); `h` is the duration of a step in seconds.
pub fn write_output_trajectories<P: Plant>(
    path: &Path,
    plant: &P,
    h: f64,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    let nr = plant.reference_dim();
    let mut y = vec![0.0; nr];
    stream_csv(path, &OUTPUT_TRAJECTORY_COLUMNS, |row| {
        for (s, tr) in trs.iter().enumerate() {
            for t in 0..tr.horizon {
                plant.output(tr.x_at(t), &mut y);
                let (r, d) = (tr.r_at(t), tr.delta_at(t));
                let time = time_cell(t, h);
                for i in 0..nr {
                    row(&[
                        s.to_string(),
                        t.to_string(),
                        time.clone(),
                        i.to_string(),
                        num8(y[i]),
                        num8(r[i]),
                        num8(d[i]),
                    ])?;
                }
            }
        }
        Ok(())
    })
}

/// Writes every state component of the trajectories ([`STATE_COLUMNS`]).
pub fn write_states(path: &Path, h: f64, trs: &[Trajectory]) -> anyhow::Result<()> {
    stream_csv(path, &STATE_COLUMNS, |row| {
        for (s, tr) in trs.iter().enumerate() {
            for t in 0..tr.horizon {
                let time = time_cell(t, h);
                for (i, x) in tr.x_at(t).iter().enumerate() {
                    row(&[
                        s.to_string(),
                        t.to_string(),
                        time.clone(),
                        i.to_string(),
                        num8(*x),
                    ])?;
                }
            }
        }
        Ok(())
    })
}

/// Writes the soft box constraints ([`LIMIT_COLUMNS`]).
pub fn write_limits(path: &Path, loss: &LossConfig) -> anyhow::Result<()> {
    let bound = |b: Option<f64>| b.map_or(String::new(), num);
    let rows: Vec<Vec<String>> = loss
        .limits
        .iter()
        .map(|l| vec![l.state.to_string(), bound(l.min), bound(l.max)])
        .collect();
    write_csv(path, &LIMIT_COLUMNS, &rows)
}

/// What `rpb eval` writes of the trajectories of a plant into `dir`: `trajectories.csv` and
/// `obstacles.csv` for the robots, [`write_signal_rollouts`] for other plants; `suffix`
/// (e.g. `_rpb`) names the files of one controller of a comparison.
pub fn write_rollouts(
    dir: &Path,
    suffix: &str,
    plant: &BuiltinPlant,
    loss: &LossConfig,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    if plant.as_robots().is_none() {
        return write_signal_rollouts(dir, suffix, plant, plant.time_step(), loss, trs);
    }
    write_trajectories(&dir.join(format!("trajectories{suffix}.csv")), plant, trs)?;
    write_obstacles(&dir.join("obstacles.csv"), loss)?;
    if !loss.limits.is_empty() {
        write_limits(&dir.join("limits.csv"), loss)?;
    }
    Ok(())
}

/// The trajectories of any plant (a user's own too) into `dir`, as `rpb plot` reads them:
/// `trajectories{suffix}.csv` (outputs, references, offsets per channel),
/// `states{suffix}.csv`, and `limits.csv` when the loss has limits; `h` is the duration of a
/// step in seconds.
pub fn write_signal_rollouts<P: Plant>(
    dir: &Path,
    suffix: &str,
    plant: &P,
    h: f64,
    loss: &LossConfig,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    write_output_trajectories(
        &dir.join(format!("trajectories{suffix}.csv")),
        plant,
        h,
        trs,
    )?;
    write_states(&dir.join(format!("states{suffix}.csv")), h, trs)?;
    if !loss.limits.is_empty() {
        write_limits(&dir.join("limits.csv"), loss)?;
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_robots_loss_curve_keeps_its_columns() {
        let loss = crate::experiment::config::Experiment::from_str("", "t.toml", "t")
            .unwrap()
            .loss;
        assert_eq!(loss_curve_columns(&loss.term_names()), LOSS_CURVE_COLUMNS);
        let mut plain = LossConfig::quadratic(1.0, 1.0, 1.0);
        plain.limits.push(crate::core::loss::StateLimit {
            state: 0,
            min: None,
            max: Some(1.0),
            weight: 1.0,
            margin: 0.0,
        });
        assert_eq!(
            loss_curve_columns(&plain.term_names()),
            [
                "epoch",
                "train_loss",
                "val_loss",
                "train_tracking",
                "train_speed",
                "train_control",
                "train_limit",
                "val_tracking",
                "val_speed",
                "val_control",
                "val_limit",
                "best",
                "lr",
                "wall_seconds"
            ]
        );
    }
}
