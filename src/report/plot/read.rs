//! Reading the CSV files rpb writes, for plotting: the columns come from
//! [`crate::experiment::io::schema`], the same layout the writers use. Errors name the file
//! and, for a bad cell, its line and column.

use crate::experiment::io::schema::{DECAY_COLUMNS, OBSTACLE_COLUMNS, SIGNAL_COLUMNS};
#[cfg(test)]
use crate::experiment::io::schema::{LOSS_CURVE_COLUMNS, TRAJECTORY_COLUMNS};
use crate::experiment::signals::{Signal, SignalNames};
use anyhow::{Context, Result, anyhow, ensure};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The columns of [`TRAJECTORY_COLUMNS`] a trajectories CSV must have to be plotted (`time`,
/// t·h in seconds, is read when present: files of older rpb versions lack it).
pub(crate) const TRAJECTORY_READ: [&str; 9] = [
    "scenario", "t", "agent", "px", "py", "ref_x", "ref_y", "delta_x", "delta_y",
];
/// The columns of [`crate::experiment::io::schema::OUTPUT_TRAJECTORY_COLUMNS`] a plant's output file must have (`name` and
/// `unit` are read when present: files of older rpb versions lack them).
pub(crate) const OUTPUT_READ: [&str; 7] =
    ["scenario", "t", "time", "channel", "output", "ref", "delta"];
/// The columns of [`crate::experiment::io::schema::STATE_COLUMNS`] a states file must have (`name`, `unit` optional).
pub(crate) const STATE_READ: [&str; 5] = ["scenario", "t", "time", "state", "value"];
/// The columns of [`crate::experiment::io::schema::LIMIT_COLUMNS`] a limits file must have (`name`, `unit` optional).
pub(crate) const LIMIT_READ: [&str; 3] = ["state", "min", "max"];
/// The columns of [`LOSS_CURVE_COLUMNS`] the loss figure reads.
pub(crate) const LOSS_READ: [&str; 4] = ["epoch", "train_loss", "val_loss", "best"];
/// More agents than this in a trajectories CSV is taken as a corrupt file.
pub(crate) const MAX_AGENTS: u64 = 64;

/// The numeric columns asked for, in the order asked, with the file line of each row.
pub(crate) struct Table {
    pub path: PathBuf,
    pub rows: Vec<Row>,
}

pub(crate) struct Row {
    pub line: u64,
    pub values: Vec<f64>,
}

impl Table {
    /// Column `column` of `row` as a non-negative integer (scenario, step, agent, epoch).
    fn index(&self, row: &Row, column: usize, name: &str) -> Result<u64> {
        let v = row.values[column];
        ensure!(
            v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 1e15,
            "{}: line {}, column `{name}`: expected a non-negative integer, found {v}",
            self.path.display(),
            row.line
        );
        Ok(v as u64)
    }
}

/// The largest CSV plotted: rpb writes trajectories of a few scenarios (`--trajectories`), so
/// a larger file is not one of its outputs.
const MAX_CSV_BYTES: u64 = 1 << 30;

pub(crate) fn csv_reader(path: &Path) -> Result<csv::Reader<std::fs::File>> {
    let meta =
        std::fs::metadata(path).with_context(|| format!("cannot open {}", path.display()))?;
    ensure!(
        meta.is_file(),
        "{}: not a regular file (a device, folder or pipe cannot be plotted)",
        path.display()
    );
    ensure!(
        meta.len() <= MAX_CSV_BYTES,
        "{}: {} bytes, more than rpb writes (at most {MAX_CSV_BYTES}); plot fewer scenarios",
        path.display(),
        meta.len()
    );
    csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("cannot open {}", path.display()))
}

pub(crate) fn header_of(
    reader: &mut csv::Reader<std::fs::File>,
    path: &Path,
) -> Result<Vec<String>> {
    let header = reader
        .headers()
        .with_context(|| format!("{}: cannot read the header row", path.display()))?;
    ensure!(
        header.iter().any(|h| !h.is_empty()),
        "{}: the file is empty (no header row)",
        path.display()
    );
    Ok(header.iter().map(str::to_owned).collect())
}

pub(crate) fn read_header(path: &Path) -> Result<Vec<String>> {
    header_of(&mut csv_reader(path)?, path)
}

/// Reads the named columns of a numeric CSV; an empty cell reads as NaN (not plotted).
pub(crate) fn read_table(path: &Path, columns: &[&str]) -> Result<Table> {
    read_table_with(path, columns, &[])
}

/// [`read_table`], plus `optional` columns after the required ones (NaN where absent).
pub(crate) fn read_table_with(path: &Path, columns: &[&str], optional: &[&str]) -> Result<Table> {
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    let missing: Vec<&str> = columns
        .iter()
        .copied()
        .filter(|c| !header.iter().any(|h| h == c))
        .collect();
    ensure!(
        missing.is_empty(),
        "{}: missing column(s) {} (the header is `{}`)",
        path.display(),
        missing.join(", "),
        header.join(",")
    );
    let index: Vec<Option<usize>> = columns
        .iter()
        .chain(optional)
        .map(|c| header.iter().position(|h| h == c))
        .collect();
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let line = record.position().map_or(0, |p| p.line());
        let values = index
            .iter()
            .zip(columns.iter().chain(optional))
            .map(|(&i, name)| match i {
                Some(i) => parse_cell(path, line, name, &record[i]),
                None => Ok(f64::NAN),
            })
            .collect::<Result<Vec<f64>>>()?;
        rows.push(Row { line, values });
    }
    ensure!(
        !rows.is_empty(),
        "{}: no data rows after the header",
        path.display()
    );
    Ok(Table {
        path: path.to_owned(),
        rows,
    })
}

pub(crate) fn parse_cell(path: &Path, line: u64, column: &str, text: &str) -> Result<f64> {
    if text.is_empty() {
        return Ok(f64::NAN);
    }
    text.parse().map_err(|_| {
        anyhow!(
            "{}: line {line}, column `{column}`: `{text}` is not a number",
            path.display()
        )
    })
}

/// One logged step of one agent: `t` is the step index, `time` t·h in seconds (NaN if the
/// file has no `time` column).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Step {
    pub t: f64,
    pub time: f64,
    pub position: (f64, f64),
    pub target: (f64, f64),
    pub delta: (f64, f64),
}

#[derive(Clone, Debug, Default)]
pub(crate) struct AgentPath {
    pub steps: Vec<Step>,
}

/// All agents of one scenario; `agents[i]` is agent i (empty if absent from the file).
#[derive(Clone, Debug)]
pub(crate) struct ScenarioPaths {
    pub id: u64,
    pub agents: Vec<AgentPath>,
}

impl ScenarioPaths {
    /// Whether every step has its time in seconds (else time axes count steps).
    pub(crate) fn in_seconds(&self) -> bool {
        self.agents
            .iter()
            .flat_map(|a| a.steps.iter())
            .all(|s| s.time.is_finite())
    }
}

/// Scenarios in the order they first appear, each agent's steps sorted by t.
pub(crate) fn read_trajectories(path: &Path) -> Result<Vec<ScenarioPaths>> {
    let table = read_table_with(path, &TRAJECTORY_READ, &["time"])?;
    let mut scenarios: Vec<ScenarioPaths> = Vec::new();
    let mut position_of: HashMap<u64, usize> = HashMap::new();
    for row in &table.rows {
        let id = table.index(row, 0, "scenario")?;
        let t = table.index(row, 1, "t")?;
        let agent = table.index(row, 2, "agent")?;
        ensure!(
            agent < MAX_AGENTS,
            "{}: line {}, column `agent`: {agent} is not a plausible agent index (at most {})",
            path.display(),
            row.line,
            MAX_AGENTS - 1
        );
        let k = *position_of.entry(id).or_insert_with(|| {
            scenarios.push(ScenarioPaths {
                id,
                agents: Vec::new(),
            });
            scenarios.len() - 1
        });
        let agents = &mut scenarios[k].agents;
        if agents.len() <= agent as usize {
            agents.resize_with(agent as usize + 1, AgentPath::default);
        }
        let v = &row.values;
        agents[agent as usize].steps.push(Step {
            t: t as f64,
            time: v[9],
            position: (v[3], v[4]),
            target: (v[5], v[6]),
            delta: (v[7], v[8]),
        });
    }
    for agent in scenarios.iter_mut().flat_map(|s| s.agents.iter_mut()) {
        agent.steps.sort_by(|a, b| a.t.total_cmp(&b.t));
    }
    Ok(scenarios)
}

/// One step of a signal: step index, time in seconds, and values (output, reference, offset
/// for an output channel; the value alone for a state).
#[derive(Clone, Copy, Debug)]
pub(crate) struct SignalStep {
    pub t: f64,
    pub time: f64,
    pub values: [f64; 3],
}

/// The signals of one scenario: `signals[i]` is channel (or state) i, its steps sorted by t.
#[derive(Clone, Debug)]
pub(crate) struct SignalScenario {
    pub id: u64,
    pub signals: Vec<Vec<SignalStep>>,
}

/// More signals than this in a file is taken as a corrupt file.
pub(crate) const MAX_SIGNALS: u64 = 4096;

/// Reads a long-format signal file: `index_column` names the signal, `value_columns` its
/// values (one to three).
fn read_signals(
    path: &Path,
    index_column: &str,
    value_columns: &[&str],
) -> Result<Vec<SignalScenario>> {
    let mut columns = vec!["scenario", "t", "time", index_column];
    columns.extend_from_slice(value_columns);
    let table = read_table(path, &columns)?;
    let mut scenarios: Vec<SignalScenario> = Vec::new();
    let mut position_of: HashMap<u64, usize> = HashMap::new();
    for row in &table.rows {
        let id = table.index(row, 0, "scenario")?;
        let t = table.index(row, 1, "t")?;
        let i = table.index(row, 3, index_column)?;
        ensure!(
            i < MAX_SIGNALS,
            "{}: line {}, column `{index_column}`: {i} is not a plausible index",
            path.display(),
            row.line
        );
        let k = *position_of.entry(id).or_insert_with(|| {
            scenarios.push(SignalScenario {
                id,
                signals: Vec::new(),
            });
            scenarios.len() - 1
        });
        let signals = &mut scenarios[k].signals;
        if signals.len() <= i as usize {
            signals.resize_with(i as usize + 1, Vec::new);
        }
        let mut values = [f64::NAN; 3];
        for (v, x) in values.iter_mut().zip(&row.values[4..]) {
            *v = *x;
        }
        signals[i as usize].push(SignalStep {
            t: t as f64,
            time: row.values[2],
            values,
        });
    }
    for signal in scenarios.iter_mut().flat_map(|s| s.signals.iter_mut()) {
        signal.sort_by(|a, b| a.t.total_cmp(&b.t));
    }
    Ok(scenarios)
}

/// A trajectories CSV of a plant other than the robots ([`crate::experiment::io::schema::OUTPUT_TRAJECTORY_COLUMNS`]):
/// values (output, reference, offset) per channel.
pub(crate) fn read_outputs(path: &Path) -> Result<Vec<SignalScenario>> {
    read_signals(path, "channel", &OUTPUT_READ[4..])
}

/// A states CSV ([`crate::experiment::io::schema::STATE_COLUMNS`]): the value of each state component.
pub(crate) fn read_states(path: &Path) -> Result<Vec<SignalScenario>> {
    read_signals(path, "state", &STATE_READ[4..])
}

/// The name and unit of each signal of a long-format file (`index_column` its index), from
/// its `name` and `unit` columns: `labels[i]` is signal i's; empty for a file without them
/// (older rpb versions).
pub(crate) fn read_signal_labels(path: &Path, index_column: &str) -> Result<Vec<Option<Signal>>> {
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    let col = |name: &str| header.iter().position(|h| h == name);
    let (Some(index), Some(name)) = (col(index_column), col("name")) else {
        return Ok(Vec::new());
    };
    let unit = col("unit");
    let mut labels: Vec<Option<Signal>> = Vec::new();
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let Ok(i) = record[index].parse::<usize>() else {
            continue; // reported by the numeric reader
        };
        if i >= MAX_SIGNALS as usize {
            continue;
        }
        if labels.len() <= i {
            labels.resize(i + 1, None);
        }
        if labels[i].is_none() {
            labels[i] = Some(Signal::new(&record[name], unit.map_or("", |u| &record[u])));
        }
    }
    Ok(labels)
}

/// `signals.csv` ([`SIGNAL_COLUMNS`]) if there is one: the names and units of the plant's
/// states, outputs and inputs.
pub(crate) fn read_signal_names_if_any(path: &Path) -> Result<Option<SignalNames>> {
    if !path.is_file() {
        return Ok(None);
    }
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    ensure!(
        header == SIGNAL_COLUMNS,
        "{}: expected the columns {}, found `{}`",
        path.display(),
        SIGNAL_COLUMNS.join(","),
        header.join(",")
    );
    let mut names = SignalNames::default();
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let line = record.position().map_or(0, |p| p.line());
        let list = match &record[0] {
            "state" => &mut names.states,
            "output" => &mut names.outputs,
            "input" => &mut names.inputs,
            other => anyhow::bail!(
                "{}: line {line}: unknown signal `{other}` (expected state, output or input)",
                path.display()
            ),
        };
        ensure!(
            record[1].parse::<usize>().ok() == Some(list.len()),
            "{}: line {line}: index `{}` out of order",
            path.display(),
            &record[1]
        );
        list.push(Signal::new(&record[2], &record[3]));
    }
    Ok(Some(names))
}

/// One scenario's decay of `decay.csv` ([`DECAY_COLUMNS`]): its id, and per step the time
/// (seconds), ‖δ‖ and the tracking error.
pub(crate) struct DecayRows {
    pub id: u64,
    pub time: Vec<f64>,
    pub delta: Vec<f64>,
    pub error: Vec<f64>,
}

/// Reads a decay CSV, scenarios in the order they first appear, steps sorted by t.
pub(crate) fn read_decay(path: &Path) -> Result<Vec<DecayRows>> {
    let table = read_table(path, &DECAY_COLUMNS)?;
    let mut out: Vec<(DecayRows, Vec<u64>)> = Vec::new();
    let mut position_of: HashMap<u64, usize> = HashMap::new();
    for row in &table.rows {
        let id = table.index(row, 0, "scenario")?;
        let t = table.index(row, 1, "t")?;
        let k = *position_of.entry(id).or_insert_with(|| {
            out.push((
                DecayRows {
                    id,
                    time: Vec::new(),
                    delta: Vec::new(),
                    error: Vec::new(),
                },
                Vec::new(),
            ));
            out.len() - 1
        });
        let (d, steps) = &mut out[k];
        let v = &row.values;
        d.time.push(if v[2].is_finite() { v[2] } else { t as f64 });
        d.delta.push(v[3]);
        d.error.push(v[4]);
        steps.push(t);
    }
    Ok(out
        .into_iter()
        .map(|(mut d, steps)| {
            let mut order: Vec<usize> = (0..steps.len()).collect();
            order.sort_by_key(|&i| steps[i]);
            let pick = |v: &[f64]| order.iter().map(|&i| v[i]).collect::<Vec<f64>>();
            d.time = pick(&d.time);
            d.delta = pick(&d.delta);
            d.error = pick(&d.error);
            d
        })
        .collect())
}

/// The fewest significant digits of the first `rows` cells of `column` of a CSV in
/// scientific notation (the precision rpb wrote the file with: it writes trajectories as
/// `d.ddde±x`), if it has that column and such cells.
pub(crate) fn written_digits(path: &Path, column: &str, rows: usize) -> Result<Option<usize>> {
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    let Some(col) = header.iter().position(|h| h == column) else {
        return Ok(None);
    };
    let mut digits: Option<usize> = None;
    for record in reader.records().take(rows) {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let text = &record[col];
        if !text.contains(['e', 'E']) {
            continue;
        }
        let mantissa = text
            .trim_start_matches(['-', '+'])
            .split(['e', 'E'])
            .next()
            .unwrap_or("");
        let d = mantissa
            .trim_start_matches(['0', '.'])
            .chars()
            .filter(char::is_ascii_digit)
            .count();
        if d > 0 {
            digits = Some(digits.map_or(d, |m| m.min(d)));
        }
    }
    Ok(digits)
}

/// A soft box constraint: state index and bounds (NaN: none on that side).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Limit {
    pub state: usize,
    pub min: f64,
    pub max: f64,
}

/// The limits of `path`, or none if there is no such file.
pub(crate) fn read_limits_if_any(path: &Path) -> Result<Vec<Limit>> {
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let table = read_table(path, &LIMIT_READ)?;
    table
        .rows
        .iter()
        .map(|row| {
            let state = table.index(row, 0, "state")?;
            ensure!(
                state < MAX_SIGNALS,
                "{}: line {}: {state} is not a plausible state index",
                path.display(),
                row.line
            );
            Ok(Limit {
                state: state as usize,
                min: row.values[1],
                max: row.values[2],
            })
        })
        .collect()
}

/// A Gaussian bump: centre, standard deviations (√cov) and the intrusion radius.
#[derive(Clone, Copy, Debug)]
pub struct Obstacle {
    pub center: (f64, f64),
    pub sigma: (f64, f64),
    pub radius: f64,
}

/// The obstacles of `path`, or none if there is no such file (paths are then drawn alone).
pub(crate) fn read_obstacles_if_any(path: &Path) -> Result<Vec<Obstacle>> {
    if path.is_file() {
        // A run without obstacles writes the header alone.
        let header_only =
            std::fs::read_to_string(path).is_ok_and(|t| t.trim() == OBSTACLE_COLUMNS.join(","));
        if header_only {
            return Ok(Vec::new());
        }
        read_obstacles(path)
    } else {
        Ok(Vec::new())
    }
}

pub(crate) fn read_obstacles(path: &Path) -> Result<Vec<Obstacle>> {
    let table = read_table(path, &OBSTACLE_COLUMNS)?;
    table
        .rows
        .iter()
        .map(|row| {
            let v = &row.values;
            ensure!(
                v.iter().all(|x| x.is_finite()) && v[2] >= 0.0 && v[3] >= 0.0 && v[4] >= 0.0,
                "{}: line {}: an obstacle needs finite values and non-negative cov_x, cov_y, \
                 radius",
                path.display(),
                row.line
            );
            Ok(Obstacle {
                center: (v[0], v[1]),
                sigma: (v[2].sqrt(), v[3].sqrt()),
                radius: v[4],
            })
        })
        .collect()
}

pub(crate) struct LossCurve {
    pub epoch: Vec<f64>,
    pub train: Vec<f64>,
    pub val: Vec<f64>,
    pub best: Vec<bool>,
}

impl LossCurve {
    /// The epoch of the last row flagged best (the overall best), else the lowest val loss.
    pub(crate) fn best_point(&self) -> Option<(f64, f64)> {
        let flagged = (0..self.epoch.len()).rev().find(|&i| self.best[i]);
        let lowest = || {
            (0..self.val.len())
                .filter(|&i| self.val[i].is_finite())
                .min_by(|&a, &b| self.val[a].total_cmp(&self.val[b]))
        };
        flagged
            .or_else(lowest)
            .map(|i| (self.epoch[i], self.val[i]))
            .filter(|p| p.1.is_finite())
    }
}

pub(crate) fn read_loss_curve(path: &Path) -> Result<LossCurve> {
    let table = read_table(path, &LOSS_READ)?;
    let mut curve = LossCurve {
        epoch: Vec::new(),
        train: Vec::new(),
        val: Vec::new(),
        best: Vec::new(),
    };
    for row in &table.rows {
        curve.epoch.push(table.index(row, 0, "epoch")? as f64);
        curve.train.push(row.values[1]);
        curve.val.push(row.values[2]);
        curve.best.push(row.values[3] == 1.0);
    }
    Ok(curve)
}

/// The controller labels of compare.csv, in order; they name `trajectories_<label>.csv`.
pub(crate) fn read_controllers(path: &Path) -> Result<Vec<String>> {
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    ensure!(
        header[0] == "controller",
        "{}: the first column must be `controller`, found `{}`",
        path.display(),
        header[0]
    );
    let mut labels: Vec<String> = Vec::new();
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let line = record.position().map_or(0, |p| p.line());
        let label = record[0].to_owned();
        // `~` stands for the other characters of a sweep's grid value (`rpb sweep`'s point
        // labels, e.g. of a list value).
        let safe = !label.is_empty()
            && label
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.+~".contains(c));
        ensure!(
            safe && label != "." && label != "..",
            "{}: line {line}: `{label}` is not a usable controller label (letters, digits, \
             - _ . + ~ only)",
            path.display()
        );
        ensure!(
            !labels.contains(&label),
            "{}: line {line}: controller `{label}` is listed twice",
            path.display()
        );
        labels.push(label);
    }
    ensure!(
        !labels.is_empty(),
        "{}: no controllers listed",
        path.display()
    );
    Ok(labels)
}

/// The `variant` column of compare.csv (`None` per row where it is absent: an older
/// comparison), in the order of [`read_controllers`].
pub(crate) fn read_variants(path: &Path) -> Result<Vec<Option<String>>> {
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    let column = header.iter().position(|h| h == "variant");
    let mut out = Vec::new();
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        out.push(column.and_then(|c| record.get(c)).map(str::to_owned));
    }
    Ok(out)
}

/// The `variant` of an evaluation's metrics.json, if it has one.
pub(crate) fn read_metrics_variant(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("variant")?.as_str().map(str::to_owned)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reader's columns are the writers' (one layout, in the schema).
    #[test]
    fn read_columns_are_written_columns() {
        for c in TRAJECTORY_READ.iter().chain(&["time"]) {
            assert!(TRAJECTORY_COLUMNS.contains(c), "{c}");
        }
        for c in LOSS_READ {
            assert!(LOSS_CURVE_COLUMNS.contains(&c), "{c}");
        }
        assert_eq!(OBSTACLE_COLUMNS.len(), 5);
    }
}
