//! The decay of the offset and of the tracking error: ‖δₜ‖ and the tracking error against
//! time on log axes (an ℓp signal decays as a straight line or faster), every plotted
//! scenario of every controller overlaid, one colour per controller.
//!
//! The tracking error is the metrics' (`rpb eval`): the largest robot-to-target distance for
//! the robots, else the largest |rᵢ − yᵢ|. Values ≤ 0 (an offset that is exactly 0, as the base
//! controller's) cannot be drawn on a log axis; such a controller is named in the panel
//! instead.
//!
//! The values come from `decay*.csv`, which `rpb eval` and `rpb compare` write at full
//! precision. Without one (folders of older rpb versions) they are computed from the
//! trajectories, whose positions have 8 significant digits by default: a difference of two
//! such numbers is rounding noise below about 10^(1−digits) times their size, so the tracking
//! error is drawn only above ten times that, 10^(2−digits) of the largest position, which the panel shows as a dashed line and names
//! ([`Decay::error_floor`]).

use super::read::{DecayRows, ScenarioPaths, SignalScenario};
use super::style::*;
use anyhow::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// One scenario's decay: times and, per step, ‖δ‖ and the tracking error.
#[derive(Clone, Debug, Default)]
pub(crate) struct Decay {
    pub time: Vec<f64>,
    pub delta: Vec<f64>,
    pub error: Vec<f64>,
    /// The largest magnitude of the positions (outputs) and targets the error is computed
    /// from (0 for values read at full precision).
    pub scale: f64,
    /// The precision floor of the tracking error, when it was computed from rounded
    /// trajectories: errors below it are NaN (not drawn). `None`: full precision.
    pub error_floor: Option<f64>,
    /// The significant digits of those trajectories (with `error_floor`).
    pub digits: usize,
}

impl Decay {
    /// From the rows of a decay CSV (full precision).
    pub(crate) fn of_rows(rows: &DecayRows) -> Decay {
        Decay {
            time: rows.time.clone(),
            delta: rows.delta.clone(),
            error: rows.error.clone(),
            ..Decay::default()
        }
    }

    /// Marks the tracking error of trajectories with `digits` significant digits: the
    /// rounding of two such values is up to 10^(1−digits) · [`Self::scale`], and below ten
    /// times that the error is a staircase of rounding steps, not drawn.
    pub(crate) fn with_precision(mut self, digits: usize) -> Decay {
        let floor = 10f64.powi(2 - digits as i32) * self.scale;
        for e in &mut self.error {
            if *e < floor {
                *e = f64::NAN;
            }
        }
        self.error_floor = Some(floor);
        self.digits = digits;
        self
    }

    /// From the robots' trajectories (δ of every robot, distance of the farthest one).
    pub(crate) fn of_paths(s: &ScenarioPaths) -> Decay {
        let steps = s.agents.iter().map(|a| a.steps.len()).max().unwrap_or(0);
        let seconds = s.in_seconds();
        let mut d = Decay::default();
        for k in 0..steps {
            let (mut sq, mut err, mut t) = (0.0f64, 0.0f64, f64::NAN);
            for a in &s.agents {
                let Some(st) = a.steps.get(k) else { continue };
                t = if seconds { st.time } else { st.t };
                sq += st.delta.0 * st.delta.0 + st.delta.1 * st.delta.1;
                err = err.max((st.position.0 - st.target.0).hypot(st.position.1 - st.target.1));
                for v in [st.position.0, st.position.1, st.target.0, st.target.1] {
                    if v.is_finite() {
                        d.scale = d.scale.max(v.abs());
                    }
                }
            }
            d.time.push(t);
            d.delta.push(sq.sqrt());
            d.error.push(err);
        }
        d
    }

    /// From the outputs of another plant (output, reference, δ per channel).
    pub(crate) fn of_signals(s: &SignalScenario) -> Decay {
        let steps = s.signals.iter().map(Vec::len).max().unwrap_or(0);
        let mut d = Decay::default();
        for k in 0..steps {
            let (mut sq, mut err, mut t) = (0.0f64, 0.0f64, f64::NAN);
            for ch in &s.signals {
                let Some(st) = ch.get(k) else { continue };
                t = if st.time.is_finite() { st.time } else { st.t };
                sq += st.values[2] * st.values[2];
                err = err.max((st.values[1] - st.values[0]).abs());
                for v in [st.values[0], st.values[1]] {
                    if v.is_finite() {
                        d.scale = d.scale.max(v.abs());
                    }
                }
            }
            d.time.push(t);
            d.delta.push(sq.sqrt());
            d.error.push(err);
        }
        d
    }
}

/// One controller of the figure: its legend label, colour and scenarios.
pub(crate) struct DecayRun {
    pub label: String,
    pub color: RGBColor,
    pub scenarios: Vec<Decay>,
}

/// `unit`: the unit of positions and offsets (`m` for the robots), or empty.
pub(crate) fn draw_decay_figure(
    file: &Path,
    title: &str,
    runs: &[DecayRun],
    seconds: bool,
    unit: &str,
) -> Result<()> {
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let canvas = titled_canvas(&mut svg, (900, 720), title)?;
        let (_, height) = canvas.dim_in_pixel();
        let (top, bottom) = canvas.split_vertically(height / 2);
        let u = if unit.is_empty() {
            String::new()
        } else {
            format!(" [{unit}]")
        };
        draw_log_panel(
            &top,
            runs,
            seconds,
            &format!("offset ‖δ‖{u}"),
            false,
            |d| &d.delta,
        )?;
        draw_log_panel(
            &bottom,
            runs,
            seconds,
            &format!("tracking error{u}"),
            true,
            |d| &d.error,
        )?;
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}

/// The log range of the positive values: whole decades, at most 16 of them below the
/// largest (the resolution of f64 relative to it).
pub(crate) fn log_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| plottable(*v) && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return None;
    }
    let top = hi.log10().ceil();
    let bottom = lo.log10().floor().max(top - 16.0);
    let bottom = if bottom >= top { top - 1.0 } else { bottom };
    Some((10f64.powf(bottom), 10f64.powf(top)))
}

/// The highest precision floor of the scenarios drawn, with their digits (see the module
/// doc), if any was computed from rounded trajectories.
fn precision_floor(runs: &[DecayRun]) -> Option<(f64, usize)> {
    runs.iter()
        .flat_map(|r| r.scenarios.iter())
        .filter_map(|d| d.error_floor.map(|f| (f, d.digits)))
        .filter(|(f, _)| *f > 0.0 && f.is_finite())
        .max_by(|a, b| a.0.total_cmp(&b.0))
}

/// One panel; `with_floor`: the tracking error's, which shows the precision floor.
fn draw_log_panel(
    area: &Area,
    runs: &[DecayRun],
    seconds: bool,
    y_desc: &str,
    with_floor: bool,
    values: impl Fn(&Decay) -> &Vec<f64>,
) -> Result<()> {
    let floor = if with_floor {
        precision_floor(runs)
    } else {
        None
    };
    let t_end = runs
        .iter()
        .flat_map(|r| r.scenarios.iter())
        .filter_map(|d| {
            d.time
                .iter()
                .copied()
                .filter(|t| t.is_finite())
                .reduce(f64::max)
        })
        .fold(0.0, f64::max);
    let x = (0.0, if t_end > 0.0 { t_end } else { 1.0 });
    let all = runs
        .iter()
        .flat_map(|r| r.scenarios.iter())
        .flat_map(|d| values(d).iter().copied())
        .chain(floor.map(|f| f.0));
    let Some((lo, hi)) = log_range(all) else {
        let style = text_style(16.0).pos(Pos::new(HPos::Center, VPos::Center));
        let (w, h) = area.dim_in_pixel();
        area.draw(&Text::new(
            format!("{y_desc}: 0 throughout for every controller"),
            ((w / 2) as i32, (h / 2) as i32),
            style,
        ))?;
        return Ok(());
    };
    let mut chart = chart_builder(area, 76).build_cartesian_2d(x.0..x.1, (lo..hi).log_scale())?;
    draw_mesh_with(
        &mut chart,
        if seconds { "time [s]" } else { "step" },
        y_desc,
        &|v| format_tick(*v),
        &|v| format!("{v:.0e}"),
    )?;
    let mut silent = Vec::new();
    for run in runs {
        let color = run.color;
        let mut labelled = false;
        for d in &run.scenarios {
            let points: Vec<(f64, f64)> = d
                .time
                .iter()
                .zip(values(d))
                .filter(|(t, v)| t.is_finite() && plottable(**v) && **v >= lo)
                .map(|(t, v)| (*t, *v))
                .collect();
            if points.is_empty() {
                continue;
            }
            let series = chart.draw_series(LineSeries::new(
                points,
                color.mix(0.55).stroke_width(pxu(1)),
            ))?;
            if !labelled {
                series.label(run.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + px(22), y)], color.stroke_width(pxu(3)))
                });
                labelled = true;
            }
        }
        if !labelled {
            silent.push(run.label.clone());
        }
    }
    if let Some((f, digits)) = floor {
        chart
            .draw_series(DashedLineSeries::new(
                [(x.0, f), (x.1, f)],
                px(6),
                px(5),
                BLACK.mix(0.6).stroke_width(pxu(1)),
            ))?
            .label(format!(
                "precision floor of the {digits}-digit trajectories (not drawn below)"
            ))
            .legend(|(x, y)| {
                PathElement::new(
                    vec![(x, y), (x + px(22), y)],
                    BLACK.mix(0.6).stroke_width(pxu(1)),
                )
            });
    }
    if !silent.is_empty() {
        let style = text_style(14.0).pos(Pos::new(HPos::Left, VPos::Bottom));
        let note = Text::new(
            format!("{}: 0 throughout (not on a log axis)", silent.join(", ")),
            (x.0 + 0.02 * (x.1 - x.0), lo * (hi / lo).powf(0.04)),
            style,
        );
        chart.draw_series(std::iter::once(note))?;
    }
    draw_series_legend(&mut chart)
}
