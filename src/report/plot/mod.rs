//! SVG figures from the CSV files that `rpb` writes: this module owns reading those CSVs for
//! plotting and drawing them, and nothing else (it never runs a controller).
//!
//! [`plot_path`] takes a run folder, an eval folder, a compare folder or a single CSV file,
//! decides what it is from the files present (a single CSV: from its header, else its name),
//! and writes, every figure overlaying the plotted scenarios (by default every scenario of
//! the file, at most [`DEFAULT_SCENARIOS`]):
//! - for a trajectories CSV of the robots (`trajectories.csv`, `trajectories_<label>.csv`): the
//!   robots' paths over the obstacle field (start ●, target ★, obstacles as discs of their
//!   `radius` inside a lighter 2σ disc of the Gaussian bump, equal axis scaling, metres),
//!   `trajectories[_<label>].svg`, and the decay of ‖δ‖ and of the tracking error on log axes
//!   against time, `delta[_<label>].svg`;
//! - for `loss_curve.csv`: the training loss of every epoch and the validation loss of the
//!   log epochs, the best epoch marked, on a log axis, `loss_curve.svg`;
//! - for a compare folder: one panel per controller in the order of `compare.csv`, all on the
//!   same axes, `compare.svg`, and every controller's decay of ‖δ‖ and of the tracking error in
//!   one figure, `delta.svg`;
//! - for a lone `obstacles.csv`: the obstacle field, `obstacles.svg`;
//! - for plants other than the robots, whose trajectories CSV has one row per output channel:
//!   the outputs with their references and the offset δ, `outputs[_<label>].svg`, the states
//!   with the limits of `limits.csv` when `states[_<label>].csv` is next to it,
//!   `states[_<label>].svg`, and the decay figure; for a compare folder, all controllers'
//!   outputs and limited states on the same axes, `compare.svg`, and `delta.svg`.
//!
//! Controllers are named by their method — base, bPB, rPB (from `compare.csv`'s `variant`
//! column, or an evaluation's `metrics.json`), with the run's name added where two share one —
//! or by [`PlotOptions::labels`]. Time axes are in seconds (the CSVs' `time` column, t·h of the
//! run's own step h). Errors name the file and, for a bad cell, its line and column.

mod delta;
mod field;
mod loss_curve;
mod read;
mod seeds;
mod signals;
mod style;

use crate::experiment::error::BadInput;
use crate::experiment::io::layout::{
    comparison, evaluation, figures, is_suffixed, labelled, run, sweep, with_suffix,
};
use crate::experiment::io::schema::{DECAY_COLUMNS, SIGNAL_COLUMNS};
use crate::experiment::signals::{Signal, SignalNames};
use anyhow::{Result, anyhow, bail, ensure};
use delta::{Decay, DecayRun, draw_decay_figure};
use field::{FieldPanel, draw_field_figure};
use loss_curve::draw_loss_figure;
use read::{
    LIMIT_READ, LOSS_READ, OUTPUT_READ, STATE_READ, ScenarioPaths, TRAJECTORY_READ,
    read_controllers, read_decay, read_header, read_loss_curve, read_obstacles,
    read_obstacles_if_any, read_signal_labels, read_signal_names_if_any, read_trajectories,
    written_digits,
};
use read::{SignalScenario, read_limits_if_any, read_outputs, read_states};
use signals::{SignalRun, draw_compare_signals, draw_outputs_figure, draw_states_figure};
use std::cell::RefCell;
use std::path::{Path, PathBuf};

/// How many scenarios are overlaid when none are asked for (at most; a trajectories file
/// holds `--trajectories` of them, 10 by default).
pub(crate) const DEFAULT_SCENARIOS: usize = 25;

/// What to plot beyond the input path.
#[derive(Clone, Debug, Default)]
pub(crate) struct PlotOptions {
    /// Where the SVGs go (created if needed); default: the input folder, or the folder of the
    /// input file.
    pub out_dir: Option<PathBuf>,
    /// Scenario ids to plot, in this order; empty: the first [`DEFAULT_SCENARIOS`] present.
    pub scenarios: Vec<u64>,
    /// Legend labels instead of the method names: (controller label of compare.csv, or
    /// `trajectories_<label>.csv`'s label, text).
    pub labels: Vec<(String, String)>,
}

/// Plots a run folder, eval folder, compare folder or single CSV file into `out_dir`
/// (default: the folder of the input) and returns the SVG files written.
pub fn plot_path(input: &Path, out_dir: Option<&Path>) -> Result<Vec<PathBuf>> {
    let options = PlotOptions {
        out_dir: out_dir.map(Path::to_path_buf),
        ..PlotOptions::default()
    };
    plot_with(input, &options).map(|p| p.files)
}

/// What [`plot_with`] did: the SVG files written, and what the user must know about them
/// (e.g. a tracking error drawn only above the precision of its file).
#[derive(Clone, Debug, Default)]
pub(crate) struct Plotted {
    pub files: Vec<PathBuf>,
    pub notes: Vec<String>,
}

/// [`plot_path`] with the scenarios to plot chosen by the caller. A failure to draw or write
/// a figure is an error of its own ([`style::DrawError`]); every other error (a missing or
/// damaged input) is [`BadInput`].
pub(crate) fn plot_with(input: &Path, options: &PlotOptions) -> Result<Plotted> {
    let notes = RefCell::new(Vec::new());
    let files = style::drawing_from(input, || plot_inner(input, options, &notes)).map_err(|e| {
        if e.downcast_ref::<style::DrawError>().is_some() {
            e
        } else {
            anyhow::Error::new(BadInput(format!("{e:#}")))
        }
    })?;
    Ok(Plotted {
        files,
        notes: notes.into_inner(),
    })
}

fn plot_inner(
    input: &Path,
    options: &PlotOptions,
    notes: &RefCell<Vec<String>>,
) -> Result<Vec<PathBuf>> {
    let input_dir = if input.is_dir() {
        input
    } else {
        input
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
    };
    let out = options.out_dir.as_deref().unwrap_or(input_dir);
    let job = Job {
        out,
        scenarios: &options.scenarios,
        labels: &options.labels,
        notes,
    };
    ensure!(
        input.exists(),
        "{}: no such file or folder",
        input.display()
    );
    ensure!(
        std::fs::symlink_metadata(out).map_or(true, |m| m.is_dir()),
        "{}: not a folder (--out takes the folder the figures go to)",
        out.display()
    );
    crate::experiment::io::fs_step::create_dir_all(out).map_err(|e| {
        anyhow::Error::new(style::DrawError(format!(
            "cannot create output folder {}: {e}",
            out.display()
        )))
    })?;
    if input.is_dir() {
        plot_folder(input, &job)
    } else {
        plot_csv(input, &job)
    }
}

/// Where figures go, which scenarios they show, the labels asked for, and the notes for the
/// user collected on the way.
struct Job<'a> {
    out: &'a Path,
    scenarios: &'a [u64],
    labels: &'a [(String, String)],
    notes: &'a RefCell<Vec<String>>,
}

impl Job<'_> {
    fn note(&self, text: String) {
        let mut notes = self.notes.borrow_mut();
        if !notes.contains(&text) {
            notes.push(text);
        }
    }

    fn file(&self, name: &str) -> PathBuf {
        self.out.join(name)
    }

    /// The label asked for the controller called `name`, if any.
    fn label_for(&self, name: &str) -> Option<String> {
        self.labels
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.clone())
    }
}

/// base, bPB, rPB for a checkpoint's variant (`base`, `bpb`, `rpb`).
pub(crate) fn method_name(variant: &str) -> Option<&'static str> {
    match variant {
        "base" => Some("base"),
        "bpb" => Some("bPB"),
        "rpb" => Some("rPB"),
        _ => None,
    }
}

/// The legend label of each controller of a comparison: the label asked for, else its
/// method (from its variant, or guessed from a label of an older comparison: `base`, a
/// label with `bpb`), with the controller's own label added where methods repeat.
fn method_labels(
    job: &Job,
    labels: &[String],
    variants: &[Option<String>],
) -> Vec<(String, String)> {
    let methods: Vec<Option<&str>> = labels
        .iter()
        .zip(variants.iter().chain(std::iter::repeat(&None)))
        .map(|(l, v)| {
            v.as_deref().and_then(method_name).or_else(|| {
                if l == "base" {
                    Some("base")
                } else if l.contains("bpb") {
                    Some("bPB")
                } else {
                    None
                }
            })
        })
        .collect();
    labels
        .iter()
        .zip(&methods)
        .map(|(l, m)| {
            let shown = match (job.label_for(l), m) {
                (Some(asked), _) => asked,
                (None, Some(m)) if methods.iter().filter(|o| *o == &Some(*m)).count() == 1 => {
                    m.to_string()
                }
                (None, Some(m)) => format!("{m} ({l})"),
                (None, None) => l.clone(),
            };
            (shown, m.unwrap_or("").to_string())
        })
        .collect()
}

/// The kinds of CSV `rpb` writes, told apart by their header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CsvKind {
    Trajectories,
    /// The trajectories of a plant other than the robots: one row per output channel.
    Outputs,
    States,
    Limits,
    Decay,
    Signals,
    Obstacles,
    LossCurve,
    Compare,
}

fn classify(header: &[String]) -> Option<CsvKind> {
    let has = |cols: &[&str]| cols.iter().all(|c| header.iter().any(|h| h == c));
    if header
        .first()
        .is_some_and(|h| h == crate::experiment::io::schema::COMPARE_KEY)
    {
        Some(CsvKind::Compare)
    } else if has(&TRAJECTORY_READ) {
        Some(CsvKind::Trajectories)
    } else if has(&OUTPUT_READ) {
        Some(CsvKind::Outputs)
    } else if has(&STATE_READ) {
        Some(CsvKind::States)
    } else if has(&LIMIT_READ) {
        Some(CsvKind::Limits)
    } else if has(&DECAY_COLUMNS) {
        Some(CsvKind::Decay)
    } else if has(&SIGNAL_COLUMNS) {
        Some(CsvKind::Signals)
    } else if has(&LOSS_READ) {
        Some(CsvKind::LossCurve)
    } else if has(&crate::experiment::io::schema::OBSTACLE_COLUMNS) {
        Some(CsvKind::Obstacles)
    } else {
        None
    }
}

fn plot_csv(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let header = read_header(path)?;
    match classify(&header).or_else(|| kind_from_name(path)) {
        Some(CsvKind::Trajectories) => plot_trajectory_file(path, job),
        Some(CsvKind::Outputs) => plot_output_file(path, job),
        Some(CsvKind::States) => plot_state_file(path, job),
        Some(CsvKind::Limits) => bail!(
            "{}: limits are drawn with the states they bound; plot the folder or its states CSV",
            path.display()
        ),
        Some(CsvKind::Decay) => plot_decay_file(path, job),
        Some(CsvKind::Signals) => bail!(
            "{}: the names and units of a plant's signals label the other figures; plot the \
             folder",
            path.display()
        ),
        Some(CsvKind::LossCurve) => plot_loss_file(path, job),
        Some(CsvKind::Obstacles) => plot_obstacle_file(path, job),
        Some(CsvKind::Compare) => plot_compare(path.parent().unwrap_or(Path::new(".")), job),
        None => bail!(
            "{}: unrecognised CSV header `{}`; expected a trajectories, obstacles, loss_curve \
             or compare CSV written by rpb",
            path.display(),
            header.join(",")
        ),
    }
}

/// The kind a file's name promises, so that a damaged header is reported as the columns it
/// lacks rather than as an unknown kind of file.
fn kind_from_name(path: &Path) -> Option<CsvKind> {
    let name = path.file_name()?.to_str()?;
    match name {
        run::LOSS_CURVE => Some(CsvKind::LossCurve),
        evaluation::OBSTACLES => Some(CsvKind::Obstacles),
        comparison::TABLE_CSV => Some(CsvKind::Compare),
        evaluation::LIMITS => Some(CsvKind::Limits),
        evaluation::SIGNALS => Some(CsvKind::Signals),
        _ if is_suffixed(name, evaluation::DECAY) => Some(CsvKind::Decay),
        _ if is_suffixed(name, evaluation::STATES) => Some(CsvKind::States),
        _ if is_suffixed(name, evaluation::TRAJECTORIES) => Some(CsvKind::Trajectories),
        _ => None,
    }
}

fn plot_folder(dir: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    if dir.join(comparison::TABLE_CSV).is_file() {
        let mut written = plot_compare(dir, job)?;
        let per_seed = dir.join(comparison::PER_SEED);
        if per_seed.is_file() {
            let rows = seeds::read_per_seed(&per_seed)?;
            let file = job.file(figures::SPREAD);
            seeds::draw_spread(&file, &rows)?;
            written.push(file);
        }
        return Ok(written);
    }
    if crate::experiment::sweep::is_sweep(dir) {
        return plot_sweep(dir, job);
    }
    let mut written = Vec::new();
    let loss = dir.join(run::LOSS_CURVE);
    if loss.is_file() {
        written.extend(plot_loss_file(&loss, job)?);
    }
    for trajectories in [
        dir.join(evaluation::TRAJECTORIES),
        dir.join(run::EVAL_DIR).join(evaluation::TRAJECTORIES),
    ] {
        if trajectories.is_file() {
            if is_output_file(&trajectories)? {
                written.extend(plot_output_file(&trajectories, job)?);
            } else {
                written.extend(plot_trajectory_file(&trajectories, job)?);
            }
        }
    }
    ensure!(
        !written.is_empty(),
        "{}: not a run, eval or compare folder (none of compare.csv, loss_curve.csv, \
         trajectories.csv, eval/trajectories.csv is there)",
        dir.display()
    );
    Ok(written)
}

/// A sweep folder: the loss curves of every seed of every grid point, and the figures of its
/// comparison if it has one.
fn plot_sweep(dir: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let plan = crate::experiment::sweep::SweepPlan::load(dir).map_err(|e| anyhow!("{e}"))?;
    let mut curves: seeds::SweepCurves = Vec::new();
    for (point, runs) in plan.points() {
        let mut cs = Vec::new();
        for run in runs {
            let path = dir.join(&run.dir).join(run::LOSS_CURVE);
            if path.is_file() {
                cs.push((run.seed, read_loss_curve(&path)?));
            }
        }
        if !cs.is_empty() {
            curves.push((point, cs));
        }
    }
    ensure!(
        !curves.is_empty(),
        "{}: no run of the sweep has a loss curve yet",
        dir.display()
    );
    let file = job.file(figures::LOSS_CURVES);
    let caption = format!("the runs of sweep {}", source_name(&dir.join(sweep::PLAN)));
    seeds::draw_sweep_losses(&file, &curves, &caption)?;
    let mut written = vec![file];
    let compare = dir.join(sweep::COMPARE_DIR);
    if compare.join(comparison::TABLE_CSV).is_file() {
        let sub = Job {
            out: &compare,
            scenarios: job.scenarios,
            labels: job.labels,
            notes: job.notes,
        };
        written.extend(plot_folder(&compare, &sub)?);
    }
    Ok(written)
}

/// `trajectories_rpb.csv` → `Some("rpb")`, `trajectories.csv` → `None`.
fn trajectory_label(path: &Path) -> Option<String> {
    let stem = path.file_stem()?.to_str()?;
    let label = stem.strip_prefix("trajectories").unwrap_or(stem);
    let label = label.trim_start_matches('_');
    (!label.is_empty()).then(|| label.to_owned())
}

/// The legend label and method of a single trajectories file: the label asked for, else
/// the method of the evaluation's metrics.json, else the file's label.
fn file_method(path: &Path, job: &Job) -> (String, String) {
    let label = trajectory_label(path);
    let metrics = match &label {
        Some(l) => path.with_file_name(labelled(evaluation::METRICS_JSON, l)),
        None => path.with_file_name(evaluation::METRICS_JSON),
    };
    let method = read::read_metrics_variant(&metrics)
        .as_deref()
        .and_then(method_name)
        .map(str::to_string);
    let shown = label
        .as_deref()
        .and_then(|l| job.label_for(l))
        .or_else(|| job.label_for(""))
        .or_else(|| method.clone())
        .or_else(|| label.clone())
        .unwrap_or_default();
    (shown, method.unwrap_or_default())
}

/// "test scenario 3", "test scenarios 0–9" (consecutive ids), "test scenarios 0, 4, 7".
fn scenario_list(ids: &[u64]) -> String {
    match ids {
        [] => "no test scenario".into(),
        [one] => format!("test scenario {one}"),
        [first, .., last] if ids.windows(2).all(|w| w[1] == w[0] + 1) => {
            format!("test scenarios {first}–{last}")
        }
        _ => format!(
            "test scenarios {}",
            ids.iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The folder a file of an evaluation or comparison is in, as a figure's caption names it:
/// `RUN/eval` for a run's evaluation, else the folder's own name.
fn source_name(file: &Path) -> String {
    let dir = file.parent().filter(|p| !p.as_os_str().is_empty());
    let dir = dir
        .and_then(|d| std::fs::canonicalize(d).ok())
        .or_else(|| dir.map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."));
    let name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| p.display().to_string())
    };
    match dir.parent() {
        Some(parent) if name(&dir) == run::EVAL_DIR => {
            format!("{}/{}", name(parent), run::EVAL_DIR)
        }
        _ => name(&dir),
    }
}

/// A figure's title and, on its second line, the caption: which file of which folder and
/// which scenarios it draws.
fn titled(what: &str, file: &Path, ids: &[u64]) -> String {
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    format!(
        "{what}\n{} of {}, {}",
        name,
        source_name(file),
        scenario_list(ids)
    )
}

/// The title of a comparison's figure: its controllers by method with the runs they came
/// from, the folder and the scenarios.
fn compare_title(
    what: &str,
    dir: &Path,
    names: &[(String, String)],
    labels: &[String],
    ids: &[u64],
) -> String {
    let runs: Vec<String> = names
        .iter()
        .zip(labels)
        .map(|((shown, _), label)| {
            // A bare method name gets the run it is of (the label that names its files).
            if ["base", "bPB", "rPB"].contains(&shown.as_str()) && shown != label {
                format!("{shown} ({label})")
            } else {
                shown.clone()
            }
        })
        .collect();
    format!(
        "{what}: {}\n{} of {}, {}",
        runs.join(" vs "),
        comparison::TABLE_CSV,
        source_name(&dir.join(comparison::TABLE_CSV)),
        scenario_list(ids)
    )
}

/// `trajectories_rpb.csv` → `decay_rpb.csv` next to it (`None` for a file of another name).
fn decay_path(trajectories: &Path) -> Option<PathBuf> {
    let name = trajectories.file_name()?.to_str()?;
    let rest = name.strip_prefix("trajectories")?;
    Some(trajectories.with_file_name(format!("decay{rest}")))
}

/// The decay of the scenarios `ids` of a trajectories file: from the decay CSV beside it
/// (full precision) when there is one, else `computed` from the trajectories themselves, the
/// tracking error then drawn only above the precision floor of their digits (read from
/// `value_column`), with a note saying so.
fn decays_of(
    job: &Job,
    trajectories: &Path,
    value_column: &str,
    ids: &[u64],
    computed: Vec<Decay>,
) -> Result<Vec<Decay>> {
    let decay = decay_path(trajectories);
    if let Some(decay) = decay.as_ref().filter(|d| d.is_file()) {
        let rows = read_decay(decay)?;
        return ids
            .iter()
            .map(|id| {
                rows.iter()
                    .find(|r| r.id == *id)
                    .map(Decay::of_rows)
                    .ok_or_else(|| {
                        anyhow!(
                            "{}: there is no scenario {id}, which {} has",
                            decay.display(),
                            trajectories.display()
                        )
                    })
            })
            .collect();
    }
    let Some(digits) = written_digits(trajectories, value_column, 200)? else {
        return Ok(computed);
    };
    if digits >= 15 {
        return Ok(computed);
    }
    job.note(format!(
        "{}: no {} beside it (written by an older rpb), so the tracking error of the decay \
         figure is computed from its {digits}-digit values and drawn only above their \
         precision floor (10^{} of the positions, a dashed line); evaluate again for the \
         full-precision decay",
        trajectories.display(),
        decay
            .as_ref()
            .and_then(|d| d.file_name())
            .map_or("decay file".into(), |n| n.to_string_lossy().into_owned()),
        2 - digits as i32
    ));
    Ok(computed
        .into_iter()
        .map(|d| d.with_precision(digits))
        .collect())
}

/// The names and units of the plant's signals written beside `file` (`signals.csv`), if any.
fn signal_names_near(file: &Path) -> Result<Option<SignalNames>> {
    read_signal_names_if_any(&file.with_file_name(evaluation::SIGNALS))
}

/// One label per signal (`count` of them): the file's own `name`/`unit` columns, else
/// `fallback` (signals.csv), else `prefix<i>` without a unit.
fn labels_for(
    from_file: &[Option<Signal>],
    fallback: Option<&[Signal]>,
    count: usize,
    prefix: &str,
) -> Vec<Signal> {
    (0..count)
        .map(|i| {
            from_file
                .get(i)
                .cloned()
                .flatten()
                .or_else(|| fallback.and_then(|f| f.get(i).cloned()))
                .unwrap_or_else(|| Signal::new(format!("{prefix}{i}"), ""))
        })
        .collect()
}

/// The unit all of `signals` share (empty when they differ or have none).
fn common_unit(signals: &[Signal]) -> String {
    SignalNames {
        outputs: signals.to_vec(),
        ..SignalNames::default()
    }
    .output_unit()
    .unwrap_or("")
    .to_string()
}

/// The robots' position unit and axis titles (`signals.csv`, else metres).
fn robot_axes(file: &Path) -> Result<(String, String, String)> {
    let names = signal_names_near(file)?;
    let outputs = names.map(|n| n.outputs).unwrap_or_default();
    let unit_of = |i: usize| outputs.get(i).map_or("m".to_string(), |s| s.unit.clone());
    let x = crate::experiment::signals::with_unit("x", &unit_of(0));
    let y = crate::experiment::signals::with_unit("y", &unit_of(1));
    let common = if outputs.is_empty() {
        "m".to_string()
    } else {
        common_unit(&outputs)
    };
    Ok((common, x, y))
}

fn plot_trajectory_file(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let label = trajectory_label(path);
    let (shown, method) = file_method(path, job);
    let obstacles = read_obstacles_if_any(&path.with_file_name(evaluation::OBSTACLES))?;
    let all = read_trajectories(path)?;
    let selected = select_scenarios(&all, job.scenarios, path)?;
    let ids: Vec<u64> = selected.iter().map(|s| s.id).collect();
    let (unit, x_axis, y_axis) = robot_axes(path)?;
    let suffix = label.as_deref().map_or(String::new(), |l| format!("_{l}"));
    let prefix = title_prefix(&shown);
    let mut written = Vec::new();
    let file = job.file(&with_suffix(figures::TRAJECTORIES, &suffix));
    let title = titled(&format!("{prefix}closed-loop trajectories"), path, &ids);
    let panel = FieldPanel {
        caption: String::new(),
        scenarios: selected.clone(),
    };
    draw_field_figure(&file, &title, &[panel], &obstacles, (&x_axis, &y_axis))?;
    written.push(file);
    let seconds = selected.iter().all(|s| s.in_seconds());
    let computed = selected.iter().map(|s| Decay::of_paths(s)).collect();
    let decays = decays_of(job, path, "px", &ids, computed)?;
    written.push(decay_figure(
        job, path, &suffix, &shown, &method, &ids, decays, seconds, &unit,
    )?);
    Ok(written)
}

/// `delta{suffix}.svg`: the decay figure of one file's plotted scenarios, named as the
/// file's other figures.
#[allow(clippy::too_many_arguments)]
fn decay_figure(
    job: &Job,
    source: &Path,
    suffix: &str,
    shown: &str,
    method: &str,
    ids: &[u64],
    scenarios: Vec<Decay>,
    seconds: bool,
    unit: &str,
) -> Result<PathBuf> {
    let file = job.file(&with_suffix(figures::DELTA, suffix));
    let title = titled(
        &format!(
            "{}decay of the offset and of the tracking error",
            title_prefix(shown)
        ),
        source,
        ids,
    );
    let run = DecayRun {
        label: if shown.is_empty() {
            "controller".into()
        } else {
            shown.to_string()
        },
        color: style::method_color(method, 0),
        scenarios,
    };
    draw_decay_figure(&file, &title, &[run], seconds, unit)?;
    Ok(file)
}

/// A lone decay CSV: its decay figure.
fn plot_decay_file(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let rows = read_decay(path)?;
    let selected = select_by_id(&rows, |r| r.id, job.scenarios, path)?;
    let ids: Vec<u64> = selected.iter().map(|r| r.id).collect();
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("decay");
    let suffix = stem.strip_prefix("decay").unwrap_or("");
    let trajectories = path.with_file_name(format!("trajectories{suffix}.csv"));
    let (shown, method) = file_method(&trajectories, job);
    let unit = signal_names_near(path)?
        .map(|n| common_unit(&n.outputs))
        .unwrap_or_default();
    let decays = selected.iter().map(|r| Decay::of_rows(r)).collect();
    Ok(vec![decay_figure(
        job, path, suffix, &shown, &method, &ids, decays, true, &unit,
    )?])
}

/// "NAME: " before a figure's title, or nothing without a name.
fn title_prefix(shown: &str) -> String {
    if shown.is_empty() {
        String::new()
    } else {
        format!("{shown}: ")
    }
}

/// Whether a trajectories CSV is of a plant other than the robots (one row per channel).
fn is_output_file(path: &Path) -> Result<bool> {
    Ok(classify(&read_header(path)?) == Some(CsvKind::Outputs))
}

/// `trajectories_rpb.csv` → `states_rpb.csv` next to it.
fn states_path(trajectories: &Path) -> PathBuf {
    let name = trajectories
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or(evaluation::TRAJECTORIES);
    let rest = name.strip_prefix("trajectories").unwrap_or(name);
    trajectories.with_file_name(format!("states{rest}"))
}

/// The labels of a plant's outputs and states: the files' name and unit columns, else
/// `signals.csv` beside them, else numbered.
fn signal_labels(
    outputs_file: &Path,
    outputs: &[SignalScenario],
    states_file: &Path,
    states: &[SignalScenario],
) -> Result<(Vec<Signal>, Vec<Signal>)> {
    let names = signal_names_near(outputs_file)?;
    let count = |s: &[SignalScenario]| s.iter().map(|s| s.signals.len()).max().unwrap_or(0);
    let outputs = labels_for(
        &read_signal_labels(outputs_file, "channel")?,
        names.as_ref().map(|n| n.outputs.as_slice()),
        count(outputs),
        "y",
    );
    let from_states = if states_file.is_file() {
        read_signal_labels(states_file, "state")?
    } else {
        Vec::new()
    };
    let states = labels_for(
        &from_states,
        names.as_ref().map(|n| n.states.as_slice()),
        count(states),
        "x",
    );
    Ok((outputs, states))
}

/// The outputs, states (when written) and decay figures of the plotted scenarios.
fn plot_output_file(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let label = trajectory_label(path);
    let (shown, method) = file_method(path, job);
    let suffix = label.as_deref().map_or(String::new(), |l| format!("_{l}"));
    let prefix = title_prefix(&shown);
    let all = read_outputs(path)?;
    let selected = select_by_id(&all, |s| s.id, job.scenarios, path)?;
    let ids: Vec<u64> = selected.iter().map(|s| s.id).collect();
    let states_file = states_path(path);
    let states = if states_file.is_file() {
        read_states(&states_file)?
    } else {
        Vec::new()
    };
    let (output_labels, state_labels) = signal_labels(path, &all, &states_file, &states)?;
    let limits = read_limits_if_any(&path.with_file_name(evaluation::LIMITS))?;
    let mut written = Vec::new();
    let file = job.file(&with_suffix(figures::OUTPUTS, &suffix));
    draw_outputs_figure(
        &file,
        &titled(&format!("{prefix}outputs and offset δ"), path, &ids),
        &selected,
        &output_labels,
    )?;
    written.push(file);
    let shown_states: Vec<&SignalScenario> = selected
        .iter()
        .filter_map(|sc| states.iter().find(|s| s.id == sc.id))
        .collect();
    if !shown_states.is_empty() {
        let file = job.file(&with_suffix(figures::STATES, &suffix));
        draw_states_figure(
            &file,
            &titled(&format!("{prefix}states"), &states_file, &ids),
            &shown_states,
            &limits,
            &state_labels,
        )?;
        written.push(file);
    }
    let seconds = selected
        .iter()
        .all(|s| s.signals.iter().flatten().all(|st| st.time.is_finite()));
    let computed = selected.iter().map(|s| Decay::of_signals(s)).collect();
    let decays = decays_of(job, path, "output", &ids, computed)?;
    written.push(decay_figure(
        job,
        path,
        &suffix,
        &shown,
        &method,
        &ids,
        decays,
        seconds,
        &common_unit(&output_labels),
    )?);
    Ok(written)
}

fn plot_state_file(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("states");
    let all = read_states(path)?;
    let limits = read_limits_if_any(&path.with_file_name(evaluation::LIMITS))?;
    let selected = select_by_id(&all, |s| s.id, job.scenarios, path)?;
    let ids: Vec<u64> = selected.iter().map(|s| s.id).collect();
    let names = signal_names_near(path)?;
    let count = all.iter().map(|s| s.signals.len()).max().unwrap_or(0);
    let labels = labels_for(
        &read_signal_labels(path, "state")?,
        names.as_ref().map(|n| n.states.as_slice()),
        count,
        "x",
    );
    let file = job.file(&figures::of_stem(stem));
    draw_states_figure(
        &file,
        &titled("states", path, &ids),
        &selected,
        &limits,
        &labels,
    )?;
    Ok(vec![file])
}

/// A compare folder of a plant other than the robots: every controller's outputs and
/// limited states, and the decay figure.
fn plot_signal_compare(dir: &Path, labels: Vec<String>, job: &Job) -> Result<Vec<PathBuf>> {
    let variants = read::read_variants(&dir.join(comparison::TABLE_CSV))?;
    let names = method_labels(job, &labels, &variants);
    let mut runs: Vec<(PathBuf, Vec<SignalScenario>, Vec<SignalScenario>)> = Vec::new();
    for label in &labels {
        let path = dir.join(labelled(evaluation::TRAJECTORIES, label));
        let outputs = read_outputs(&path)?;
        let states_file = states_path(&path);
        let states = if states_file.is_file() {
            read_states(&states_file)?
        } else {
            Vec::new()
        };
        runs.push((path, outputs, states));
    }
    let limits = read_limits_if_any(&dir.join(evaluation::LIMITS))?;
    let ids: Vec<u64> = select_by_id(&runs[0].1, |s| s.id, job.scenarios, &runs[0].0)?
        .iter()
        .map(|s| s.id)
        .collect();
    let (output_labels, state_labels) =
        signal_labels(&runs[0].0, &runs[0].1, &states_path(&runs[0].0), &runs[0].2)?;
    let shown: Vec<SignalRun> = runs
        .iter()
        .zip(&names)
        .enumerate()
        .map(|(k, ((_, outputs, states), (name, method)))| SignalRun {
            label: name.clone(),
            color: style::method_color(method, k),
            outputs: ids
                .iter()
                .filter_map(|id| outputs.iter().find(|s| s.id == *id))
                .collect(),
            states: ids
                .iter()
                .filter_map(|id| states.iter().find(|s| s.id == *id))
                .collect(),
        })
        .collect();
    let file = job.file(figures::COMPARE);
    draw_compare_signals(
        &file,
        &compare_title("outputs and states", dir, &names, &labels, &ids),
        &shown,
        &limits,
        &output_labels,
        &state_labels,
    )?;
    let mut decay: Vec<DecayRun> = Vec::new();
    for (r, (path, _, _)) in shown.iter().zip(&runs) {
        let computed = r.outputs.iter().map(|s| Decay::of_signals(s)).collect();
        decay.push(DecayRun {
            label: r.label.clone(),
            color: r.color,
            scenarios: decays_of(job, path, "output", &ids, computed)?,
        });
    }
    let seconds = shown
        .iter()
        .flat_map(|r| r.outputs.iter())
        .all(|s| s.signals.iter().flatten().all(|st| st.time.is_finite()));
    let title = compare_title(DECAY_TITLE, dir, &names, &labels, &ids);
    let delta = compare_decay(job, &title, &decay, seconds, &common_unit(&output_labels))?;
    Ok(vec![file, delta])
}

fn plot_loss_file(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let curve = read_loss_curve(path)?;
    let file = job.file(figures::LOSS_CURVE);
    // The second line of the title (the first is the figure's own: its scale decides it).
    let caption = format!(
        "{} of {}",
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        source_name(path)
    );
    draw_loss_figure(&file, &curve, &caption)?;
    Ok(vec![file])
}

fn plot_obstacle_file(path: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let obstacles = read_obstacles(path)?;
    let file = job.file(figures::OBSTACLES);
    let panel = FieldPanel {
        caption: String::new(),
        scenarios: Vec::new(),
    };
    let title = format!("obstacle field\nobstacles.csv of {}", source_name(path));
    draw_field_figure(&file, &title, &[panel], &obstacles, ("x [m]", "y [m]"))?;
    Ok(vec![file])
}

/// One controller of a compare folder: its label and its trajectories.
struct Run {
    path: PathBuf,
    scenarios: Vec<ScenarioPaths>,
}

impl Run {
    fn scenario(&self, id: u64) -> Option<&ScenarioPaths> {
        self.scenarios.iter().find(|s| s.id == id)
    }
}

/// The controllers of compare.csv, in its order, each with `trajectories_<label>.csv`.
fn read_runs(dir: &Path) -> Result<Vec<Run>> {
    let labels = read_controllers(&dir.join(comparison::TABLE_CSV))?;
    labels
        .into_iter()
        .map(|label| {
            let path = dir.join(labelled(evaluation::TRAJECTORIES, label.as_str()));
            ensure!(
                path.is_file(),
                "{}: controller `{label}` is listed in compare.csv but {} is missing",
                dir.display(),
                path.display()
            );
            let scenarios = read_trajectories(&path)?;
            Ok(Run { path, scenarios })
        })
        .collect()
}

fn plot_compare(dir: &Path, job: &Job) -> Result<Vec<PathBuf>> {
    let labels = read_controllers(&dir.join(comparison::TABLE_CSV))?;
    let first = dir.join(labelled(evaluation::TRAJECTORIES, &labels[0]));
    if first.is_file() && is_output_file(&first)? {
        return plot_signal_compare(dir, labels, job);
    }
    let variants = read::read_variants(&dir.join(comparison::TABLE_CSV))?;
    let names = method_labels(job, &labels, &variants);
    let runs = read_runs(dir)?;
    let obstacles = read_obstacles_if_any(&dir.join(evaluation::OBSTACLES))?;
    let ids: Vec<u64> = select_scenarios(&runs[0].scenarios, job.scenarios, &runs[0].path)?
        .iter()
        .map(|s| s.id)
        .collect();
    let (unit, x_axis, y_axis) = robot_axes(&runs[0].path)?;
    let panels: Vec<FieldPanel> = runs
        .iter()
        .zip(&names)
        .map(|(run, (name, _))| FieldPanel {
            caption: name.clone(),
            scenarios: ids.iter().filter_map(|id| run.scenario(*id)).collect(),
        })
        .collect();
    let file = job.file(figures::COMPARE);
    draw_field_figure(
        &file,
        &compare_title("closed-loop trajectories", dir, &names, &labels, &ids),
        &panels,
        &obstacles,
        (&x_axis, &y_axis),
    )?;
    let mut decay: Vec<DecayRun> = Vec::new();
    for (k, (run, (name, method))) in runs.iter().zip(&names).enumerate() {
        let computed = ids
            .iter()
            .filter_map(|id| run.scenario(*id))
            .map(Decay::of_paths)
            .collect();
        decay.push(DecayRun {
            label: name.clone(),
            color: style::method_color(method, k),
            scenarios: decays_of(job, &run.path, "px", &ids, computed)?,
        });
    }
    let seconds = runs
        .iter()
        .flat_map(|r| r.scenarios.iter())
        .all(|s| s.in_seconds());
    let title = compare_title(DECAY_TITLE, dir, &names, &labels, &ids);
    let delta = compare_decay(job, &title, &decay, seconds, &unit)?;
    Ok(vec![file, delta])
}

const DECAY_TITLE: &str = "decay of the offset and of the tracking error";

/// A comparison's decay figure (delta.svg), every run's scenarios on one pair of axes.
fn compare_decay(
    job: &Job,
    title: &str,
    decay: &[DecayRun],
    seconds: bool,
    unit: &str,
) -> Result<PathBuf> {
    let delta = job.file(figures::DELTA);
    draw_decay_figure(&delta, title, decay, seconds, unit)?;
    Ok(delta)
}

fn select_scenarios<'a>(
    all: &'a [ScenarioPaths],
    wanted: &[u64],
    path: &Path,
) -> Result<Vec<&'a ScenarioPaths>> {
    select_by_id(all, |s| s.id, wanted, path)
}

/// The scenarios asked for (by id, in that order), or the first [`DEFAULT_SCENARIOS`].
fn select_by_id<'a, T>(
    all: &'a [T],
    id_of: impl Fn(&T) -> u64,
    wanted: &[u64],
    path: &Path,
) -> Result<Vec<&'a T>> {
    if wanted.is_empty() {
        return Ok(all.iter().take(DEFAULT_SCENARIOS).collect());
    }
    wanted
        .iter()
        .map(|&id| {
            all.iter().find(|s| id_of(s) == id).ok_or_else(|| {
                let present: Vec<String> = all.iter().map(|s| id_of(s).to_string()).collect();
                anyhow!(
                    "{}: there is no scenario {id} (present: {})",
                    path.display(),
                    present.join(", ")
                )
            })
        })
        .collect()
}

#[cfg(test)]
mod tests;
