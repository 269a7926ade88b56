//! The layout of every CSV file rpb writes, in one place: the writers below and the readers
//! of `rpb plot` ([`crate::report::plot`]) use the same column names.
//!
//! | file | columns |
//! |---|---|
//! | `trajectories*.csv` (robots) | [`TRAJECTORY_COLUMNS`]: long format, one row per scenario, step and agent |
//! | `trajectories*.csv` (other plants) | [`OUTPUT_TRAJECTORY_COLUMNS`]: long format, one row per scenario, step and output channel |
//! | `states*.csv` (other plants) | [`STATE_COLUMNS`]: long format, one row per scenario, step and state component |
//! | `scenarios.csv` | [`SCENARIO_COLUMNS`]: every test scenario's initial state, references and disturbances, 17 significant digits |
//! | `limits.csv` | [`LIMIT_COLUMNS`]: the soft box constraints on states (written when there are some) |
//! | `decay*.csv` | [`DECAY_COLUMNS`]: ‖δₜ‖ and the tracking error of the plotted scenarios, 17 significant digits |
//! | `signals.csv` | [`SIGNAL_COLUMNS`]: the name and unit of every state, output and input component |
//! | `obstacles.csv` | [`OBSTACLE_COLUMNS`] |
//! | `loss_curve.csv` | [`loss_curve_columns`] (the robots': [`LOSS_CURVE_COLUMNS`]): one row per logged epoch |
//! | `metrics.csv` | `metric,value` (the metrics the plant defines) |
//! | `compare.csv` | `controller`, `variant`, then one column per metric |

use super::layout::{evaluation, with_suffix};
use super::write_csv;
use crate::core::loss::LossConfig;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::rollout::{Scenario, Trajectory};
use crate::experiment::eval::{Metrics, tracking_error};
use crate::experiment::signals::{Signal, SignalNames};
use crate::experiment::text::num;
use std::path::Path;

/// `trajectories.csv`: `t` is the step index, `time` = t·h in seconds; positions `px, py`,
/// velocities `vx, vy`, the reference and the offset δ of each agent.
///
/// Row t holds xₜ, rₜ, δₜ of the closed loop of [`crate::core::rollout`]: x₋₁ = 0, v₋₁ = 0,
/// δ₋₁ = 0 and (xₜ, vₜ) = f(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ) + (wₜ, 0) with w₀ = x₀, so row t = 0 is
/// **not** the initial state x₀ but x₀ + f(0, 0, 0, r₀): the positions of x₀ (a step moves
/// them by h·velocity = 0) and the velocities of x₀ plus the first push of the integrator
/// (−(h/m) · K_i r₀ for the robots: F = −K_p·0 − K_i v⁺ with v⁺ = r₀). δ₀ is the
/// controller's first output.
pub(crate) const TRAJECTORY_COLUMNS: [&str; 12] = [
    "scenario", "t", "time", "agent", "px", "py", "vx", "vy", "ref_x", "ref_y", "delta_x",
    "delta_y",
];

/// `trajectories.csv` of a plant other than the robots: per scenario, step and output
/// channel i (its `name` and `unit`: [`SignalNames`]), the output yᵢ = h(x)ᵢ, its reference
/// rᵢ and the offset δᵢ (in the output's unit).
pub(crate) const OUTPUT_TRAJECTORY_COLUMNS: [&str; 9] = [
    "scenario", "t", "time", "channel", "name", "unit", "output", "ref", "delta",
];

/// `states.csv`: per scenario, step and state component (with its `name` and `unit`), its
/// value.
pub(crate) const STATE_COLUMNS: [&str; 7] =
    ["scenario", "t", "time", "state", "name", "unit", "value"];

/// `decay.csv`: per plotted scenario and step, ‖δₜ‖ (the Euclidean norm of the whole offset)
/// and the tracking error eₜ of the metrics ([`tracking_error`]), with 17 significant
/// digits whatever `--precision` says: the decay figures draw them on log axes down to
/// 10⁻¹⁶ of their start, below the resolution of 8-digit positions.
pub(crate) const DECAY_COLUMNS: [&str; 5] =
    ["scenario", "t", "time", "delta_norm", "tracking_error"];

/// `signals.csv`: one row per component of x (`signal` = `state`), y (`output`) and u
/// (`input`): its index, name and unit (empty: none).
pub(crate) const SIGNAL_COLUMNS: [&str; 4] = ["signal", "index", "name", "unit"];

/// `scenarios.csv`: one row per scenario, signal, step and component, long format.
/// `signal` is `x0` (the initial state, `t` = 0), `reference` (entry k of the scenario's
/// references, `t` = k: rₜ = reference[min(t, last)]) or `disturbance` (wₜ for `t` ≥ 1;
/// zero after the last one); `value` has 17 significant digits, so it reads back exactly.
pub(crate) const SCENARIO_COLUMNS: [&str; 5] = ["scenario", "signal", "t", "component", "value"];

/// Significant digits of the trajectory CSVs unless `--precision` says otherwise (they are
/// for plotting; metrics keep full precision).
pub const DEFAULT_DIGITS: usize = 8;
/// Significant digits that read back the exact f64 (`--precision 17`).
pub(crate) const FULL_DIGITS: usize = 17;

/// `limits.csv`: one soft box constraint per row, the state's index, name and unit, its
/// bounds (an empty cell: no bound on that side).
pub(crate) const LIMIT_COLUMNS: [&str; 5] = ["state", "name", "unit", "min", "max"];

/// `obstacles.csv`: one Gaussian bump per row.
pub(crate) const OBSTACLE_COLUMNS: [&str; 5] = ["center_x", "center_y", "cov_x", "cov_y", "radius"];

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
pub(crate) fn loss_curve_columns(terms: &[&str]) -> Vec<String> {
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
pub(crate) const METRIC_COLUMNS: [&str; 2] = ["metric", "value"];

/// The first column of `compare.csv`.
pub(crate) const COMPARE_KEY: &str = "controller";
/// The second column of `compare.csv`: the controller's variant (`base`, `bpb`, `rpb`), which
/// `rpb plot` shows as base, bPB, rPB.
pub(crate) const COMPARE_VARIANT: &str = "variant";

/// The comment that marks an SVG as drawn by `rpb plot`.
pub(crate) const SVG_MARK: &str = "<!-- written by rpb plot -->";

/// Whether a file is an SVG `rpb plot` drew: marked, or drawn by an rpb version before the
/// mark (plotters' exact opening tag).
pub(crate) fn is_rpb_svg(bytes: &[u8]) -> bool {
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

/// A value with `digits` significant digits (1 to 17), in scientific notation.
pub(crate) fn sig(v: f64, digits: usize) -> String {
    let d = digits.clamp(1, FULL_DIGITS) - 1;
    format!("{v:.d$e}")
}

/// Writes trajectories in long format with `digits` significant digits
/// ([`DEFAULT_DIGITS`] for plotting, [`FULL_DIGITS`] to read the exact values back): one row
/// per scenario, step and robot for the robots ([`TRAJECTORY_COLUMNS`]), else one per
/// scenario, step and output channel ([`write_output_trajectories`]).
pub(crate) fn write_trajectories(
    path: &Path,
    plant: &BuiltinPlant,
    names: &SignalNames,
    trs: &[Trajectory],
    digits: usize,
) -> anyhow::Result<()> {
    let Some(robots) = plant.as_robots() else {
        return write_output_trajectories(path, plant, plant.time_step(), names, trs, digits);
    };
    let cell = |v: f64| sig(v, digits);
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
                        cell(x[4 * a]),
                        cell(x[4 * a + 1]),
                        cell(x[4 * a + 2]),
                        cell(x[4 * a + 3]),
                        cell(r[2 * a]),
                        cell(r[2 * a + 1]),
                        cell(d[2 * a]),
                        cell(d[2 * a + 1]),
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

/// The name and unit of component `i` of `list` (`fallback<i>` past its end: a list that
/// does not fit the plant is a caller's mistake, not a reason to lose the trajectories).
fn signal_of(list: &[Signal], i: usize, fallback: &str) -> (String, String) {
    list.get(i).map_or_else(
        || (format!("{fallback}{i}"), String::new()),
        |s| (s.name.clone(), s.unit.clone()),
    )
}

/// Writes the outputs yₜ = h(xₜ) of any plant with their references and offsets
/// ([`OUTPUT_TRAJECTORY_COLUMNS`]), each channel named by `names.outputs`; `h` is the
/// duration of a step in seconds.
pub(crate) fn write_output_trajectories<P: Plant>(
    path: &Path,
    plant: &P,
    h: f64,
    names: &SignalNames,
    trs: &[Trajectory],
    digits: usize,
) -> anyhow::Result<()> {
    let cell = |v: f64| sig(v, digits);
    let nr = plant.reference_dim();
    let labels: Vec<(String, String)> =
        (0..nr).map(|i| signal_of(&names.outputs, i, "y")).collect();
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
                        labels[i].0.clone(),
                        labels[i].1.clone(),
                        cell(y[i]),
                        cell(r[i]),
                        cell(d[i]),
                    ])?;
                }
            }
        }
        Ok(())
    })
}

/// Writes every state component of the trajectories ([`STATE_COLUMNS`]), named by
/// `names.states`, with `digits` significant digits.
pub(crate) fn write_states(
    path: &Path,
    h: f64,
    names: &SignalNames,
    trs: &[Trajectory],
    digits: usize,
) -> anyhow::Result<()> {
    let cell = |v: f64| sig(v, digits);
    let n = trs.first().map_or(0, |tr| tr.x_at(0).len());
    let labels: Vec<(String, String)> = (0..n).map(|i| signal_of(&names.states, i, "x")).collect();
    stream_csv(path, &STATE_COLUMNS, |row| {
        for (s, tr) in trs.iter().enumerate() {
            for t in 0..tr.horizon {
                let time = time_cell(t, h);
                for (i, x) in tr.x_at(t).iter().enumerate() {
                    let (name, unit) = labels
                        .get(i)
                        .cloned()
                        .unwrap_or_else(|| signal_of(&names.states, i, "x"));
                    row(&[
                        s.to_string(),
                        t.to_string(),
                        time.clone(),
                        i.to_string(),
                        name,
                        unit,
                        cell(*x),
                    ])?;
                }
            }
        }
        Ok(())
    })
}

/// Writes the soft box constraints ([`LIMIT_COLUMNS`]), each state named by `names.states`.
pub(crate) fn write_limits(
    path: &Path,
    loss: &LossConfig,
    names: &SignalNames,
) -> anyhow::Result<()> {
    let bound = |b: Option<f64>| b.map_or(String::new(), num);
    let rows: Vec<Vec<String>> = loss
        .limits
        .iter()
        .map(|l| {
            let (name, unit) = signal_of(&names.states, l.state, "x");
            vec![l.state.to_string(), name, unit, bound(l.min), bound(l.max)]
        })
        .collect();
    write_csv(path, &LIMIT_COLUMNS, &rows)
}

/// Writes `signals.csv` ([`SIGNAL_COLUMNS`]): every state, output and input component's
/// name and unit.
pub(crate) fn write_signal_names(path: &Path, names: &SignalNames) -> anyhow::Result<()> {
    let rows: Vec<Vec<String>> = [
        ("state", &names.states),
        ("output", &names.outputs),
        ("input", &names.inputs),
    ]
    .into_iter()
    .flat_map(|(signal, list)| {
        list.iter().enumerate().map(move |(i, s)| {
            vec![
                signal.to_string(),
                i.to_string(),
                s.name.clone(),
                s.unit.clone(),
            ]
        })
    })
    .collect();
    write_csv(path, &SIGNAL_COLUMNS, &rows)
}

/// Writes the decay of the trajectories ([`DECAY_COLUMNS`]) at full precision: ‖δₜ‖ and the
/// tracking error of the metrics (robot-to-target distances for planar agents, `planar`).
pub(crate) fn write_decay<P: Plant>(
    path: &Path,
    plant: &P,
    h: f64,
    planar: bool,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    let full = |v: f64| sig(v, FULL_DIGITS);
    let mut y = vec![0.0; plant.reference_dim()];
    stream_csv(path, &DECAY_COLUMNS, |row| {
        for (s, tr) in trs.iter().enumerate() {
            for t in 0..tr.horizon {
                let delta = tr.delta_at(t).iter().map(|d| d * d).sum::<f64>().sqrt();
                let error = tracking_error(plant, planar, tr, t, &mut y);
                row(&[
                    s.to_string(),
                    t.to_string(),
                    time_cell(t, h),
                    full(delta),
                    full(error),
                ])?;
            }
        }
        Ok(())
    })
}

/// Writes `scenarios.csv` ([`SCENARIO_COLUMNS`]): every scenario, at full precision.
pub(crate) fn write_scenarios(path: &Path, scenarios: &[Scenario]) -> anyhow::Result<()> {
    let full = |v: f64| sig(v, FULL_DIGITS);
    stream_csv(path, &SCENARIO_COLUMNS, |row| {
        for (s, sc) in scenarios.iter().enumerate() {
            let mut put = |signal: &str, t: usize, values: &[f64]| {
                for (i, v) in values.iter().enumerate() {
                    row(&[
                        s.to_string(),
                        signal.to_string(),
                        t.to_string(),
                        i.to_string(),
                        full(*v),
                    ])?;
                }
                Ok::<(), csv::Error>(())
            };
            put("x0", 0, &sc.x0)?;
            for (k, r) in sc.reference.iter().enumerate() {
                put("reference", k, r)?;
            }
            for (k, w) in sc.disturbances.iter().enumerate() {
                put("disturbance", k + 1, w)?;
            }
        }
        Ok(())
    })
}

/// Reads `scenarios.csv` back ([`write_scenarios`]).
pub fn read_scenarios(path: &Path) -> anyhow::Result<Vec<Scenario>> {
    use anyhow::Context;
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let header = r.headers()?.clone();
    if header.iter().ne(SCENARIO_COLUMNS) {
        anyhow::bail!("{} is not a scenarios.csv of rpb's", path.display());
    }
    let mut out: Vec<Scenario> = Vec::new();
    for rec in r.records() {
        let rec = rec?;
        let field = |i: usize| rec.get(i).unwrap_or("");
        let int = |i: usize| -> anyhow::Result<usize> {
            field(i)
                .parse()
                .with_context(|| format!("{}: {:?} is not a count", path.display(), field(i)))
        };
        let (s, t, c) = (int(0)?, int(2)?, int(3)?);
        let v: f64 = field(4)
            .parse()
            .with_context(|| format!("{}: {:?} is not a number", path.display(), field(4)))?;
        if s == out.len() {
            out.push(Scenario {
                x0: Vec::new(),
                reference: Vec::new(),
                disturbances: Vec::new(),
            });
        }
        let sc = out
            .get_mut(s)
            .with_context(|| format!("{}: scenario {s} out of order", path.display()))?;
        let list = match field(1) {
            "x0" => {
                if c != sc.x0.len() {
                    anyhow::bail!("{}: scenario {s}: x0 out of order", path.display());
                }
                sc.x0.push(v);
                continue;
            }
            "reference" => (&mut sc.reference, t),
            "disturbance" if t >= 1 => (&mut sc.disturbances, t - 1),
            other => anyhow::bail!("{}: unknown signal {other:?} at step {t}", path.display()),
        };
        let (rows, k) = list;
        if k == rows.len() {
            rows.push(Vec::new());
        }
        match rows.get_mut(k) {
            Some(row) if c == row.len() => row.push(v),
            _ => anyhow::bail!("{}: scenario {s}: step {t} out of order", path.display()),
        }
    }
    Ok(out)
}

/// What `rpb eval` writes of the trajectories of a plant into `dir`: `trajectories.csv` and
/// `obstacles.csv` for the robots, [`write_signal_rollouts_named`] for other plants, with
/// `digits` significant digits; and for every plant `decay.csv` (full precision),
/// `signals.csv` (`names`) and `limits.csv` when the loss has limits. `suffix` (e.g.
/// `_rpb`) names the files of one controller of a comparison.
pub(crate) fn write_rollouts(
    dir: &Path,
    suffix: &str,
    plant: &BuiltinPlant,
    names: &SignalNames,
    loss: &LossConfig,
    trs: &[Trajectory],
    digits: usize,
) -> anyhow::Result<()> {
    let h = plant.time_step();
    if plant.as_robots().is_none() {
        return write_signal_rollouts_named(dir, suffix, plant, h, names, loss, trs, digits);
    }
    write_trajectories(
        &dir.join(with_suffix(evaluation::TRAJECTORIES, suffix)),
        plant,
        names,
        trs,
        digits,
    )?;
    write_decay_and_signals(dir, suffix, plant, h, names, loss, trs)?;
    write_obstacles(&dir.join(evaluation::OBSTACLES), loss)?;
    if !loss.limits.is_empty() {
        write_limits(&dir.join(evaluation::LIMITS), loss, names)?;
    }
    Ok(())
}

/// The trajectories of any plant (a user's own too) into `dir`, as `rpb plot` reads them,
/// its signals numbered `x0…`, `y0…` without units ([`SignalNames::numbered`]): see
/// [`write_signal_rollouts_named`].
#[allow(clippy::too_many_arguments)]
pub fn write_signal_rollouts<P: Plant>(
    dir: &Path,
    suffix: &str,
    plant: &P,
    h: f64,
    loss: &LossConfig,
    trs: &[Trajectory],
    digits: usize,
) -> anyhow::Result<()> {
    let names = SignalNames::numbered(plant.state_dim(), plant.reference_dim(), 0);
    write_signal_rollouts_named(dir, suffix, plant, h, &names, loss, trs, digits)
}

/// The trajectories of any plant into `dir`, as `rpb plot` reads them:
/// `trajectories{suffix}.csv` (outputs, references, offsets per channel),
/// `states{suffix}.csv`, `decay{suffix}.csv` (‖δ‖ and the tracking error at full precision),
/// `signals.csv` (`names`), and `limits.csv` when the loss has limits; `h` is the duration
/// of a step in seconds, `digits` the significant digits of the trajectories
/// ([`DEFAULT_DIGITS`]).
#[allow(clippy::too_many_arguments)]
pub fn write_signal_rollouts_named<P: Plant>(
    dir: &Path,
    suffix: &str,
    plant: &P,
    h: f64,
    names: &SignalNames,
    loss: &LossConfig,
    trs: &[Trajectory],
    digits: usize,
) -> anyhow::Result<()> {
    write_output_trajectories(
        &dir.join(with_suffix(evaluation::TRAJECTORIES, suffix)),
        plant,
        h,
        names,
        trs,
        digits,
    )?;
    write_states(
        &dir.join(with_suffix(evaluation::STATES, suffix)),
        h,
        names,
        trs,
        digits,
    )?;
    write_decay_and_signals(dir, suffix, plant, h, names, loss, trs)?;
    if !loss.limits.is_empty() {
        write_limits(&dir.join(evaluation::LIMITS), loss, names)?;
    }
    Ok(())
}

/// What every plant's evaluation writes beside its trajectories: `decay{suffix}.csv` and
/// `signals.csv`.
fn write_decay_and_signals<P: Plant>(
    dir: &Path,
    suffix: &str,
    plant: &P,
    h: f64,
    names: &SignalNames,
    loss: &LossConfig,
    trs: &[Trajectory],
) -> anyhow::Result<()> {
    write_decay(
        &dir.join(with_suffix(evaluation::DECAY, suffix)),
        plant,
        h,
        loss.planar_agents,
        trs,
    )?;
    write_signal_names(&dir.join(evaluation::SIGNALS), names)
}

/// Writes the obstacles (for plotting).
pub(crate) fn write_obstacles(path: &Path, loss: &LossConfig) -> anyhow::Result<()> {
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
    super::write_json(&dir.join(evaluation::METRICS_JSON), m)?;
    let rows: Vec<Vec<String>> = m
        .rows()
        .iter()
        .map(|(k, v)| vec![k.to_string(), v.map_or(String::new(), num)])
        .collect();
    write_csv(&dir.join(evaluation::METRICS_CSV), &METRIC_COLUMNS, &rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenarios_read_back_exactly() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("scenarios.csv");
        let sc = vec![
            Scenario::constant(
                vec![0.1, -2.0 / 3.0, 1e-300, 7.0],
                vec![std::f64::consts::PI, -1.0],
            ),
            Scenario {
                x0: vec![1.0 / 3.0],
                reference: vec![vec![0.5], vec![-0.25]],
                disturbances: vec![vec![1e-17], vec![-3.5]],
            },
        ];
        write_scenarios(&p, &sc).unwrap();
        assert_eq!(read_scenarios(&p).unwrap(), sc);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.starts_with("scenario,signal,t,component,value\n0,x0,0,0,1.0000000000000001e-1\n"),
            "{text}"
        );
        assert!(
            text.contains("\n1,disturbance,2,0,-3.5000000000000000e0\n"),
            "{text}"
        );
        assert_eq!(sig(2.0 / 3.0, 8), "6.6666667e-1");
        assert_eq!(sig(-1234.5, 3), "-1.23e3");
        assert_eq!(
            (2.0f64 / 3.0).to_string(),
            sig(2.0 / 3.0, 17).parse::<f64>().unwrap().to_string()
        );
    }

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
