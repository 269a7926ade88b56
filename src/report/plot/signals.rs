//! Figures of plants other than the robots, from their long-format signal files
//! (`trajectories*.csv` per output channel, `states*.csv`, `limits.csv`): the outputs with
//! their references and the offset δ against time; the states with their limits; and, for a
//! comparison, every controller's outputs and limited states on the same axes.
//!
//! The time axis shows the transient: it ends at 1.5 × the last time any line of the figure
//! is farther than 1 % of its range from its final value (at least a tenth of the file's
//! horizon), so that a long extended horizon does not squeeze the transient into its first
//! pixels.

use super::read::{Limit, SignalScenario, SignalStep};
use super::style::*;
use anyhow::Result;
use plotters::prelude::*;
use std::path::Path;

/// The limit lines' colour.
const LIMIT_COLOR: RGBColor = RGBColor(200, 30, 30);
/// At most this many states get a panel of their own.
const MAX_STATE_PANELS: usize = 4;

/// One line of a panel.
struct Series {
    label: String,
    color: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

/// Time axis of a signal: seconds when the file has them, else the step index.
fn times(steps: &[SignalStep]) -> impl Iterator<Item = f64> + '_ {
    let seconds = steps.iter().all(|s| s.time.is_finite());
    steps
        .iter()
        .map(move |s| if seconds { s.time } else { s.t })
}

fn in_seconds(scenario: &SignalScenario) -> bool {
    scenario
        .signals
        .iter()
        .flatten()
        .all(|s| s.time.is_finite())
}

fn series_of(steps: &[SignalStep], value: usize) -> Vec<(f64, f64)> {
    finite(times(steps).zip(steps.iter().map(|s| s.values[value])))
}

/// The end of the time axis for lines `series` (see the module doc).
fn transient_end<'a>(series: impl Iterator<Item = &'a [(f64, f64)]>) -> f64 {
    let (mut t_end, mut last_move) = (0.0f64, 0.0f64);
    for points in series {
        let Some(&(t_last, final_value)) = points.last() else {
            continue;
        };
        t_end = t_end.max(t_last);
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        let band = 0.01 * (hi - lo);
        if let Some(&(t, _)) = points
            .iter()
            .rev()
            .find(|p| (p.1 - final_value).abs() > band)
        {
            last_move = last_move.max(t);
        }
    }
    if t_end <= 0.0 {
        return 1.0;
    }
    (1.5 * last_move).clamp(0.1 * t_end, t_end)
}

/// Tick text that shows rounding noise around zero (|v| below 10⁻⁹ of the axis span) as 0.
fn tick(v: f64, span: f64) -> String {
    format_tick(if v.abs() < 1e-9 * span { 0.0 } else { v })
}

/// A panel of lines against time up to `t_end`, with horizontal limit lines.
fn draw_panel(
    area: &Area,
    seconds: bool,
    t_end: f64,
    y_desc: &str,
    series: &[Series],
    limits: &[f64],
) -> Result<()> {
    let x = (0.0, t_end);
    let values = series
        .iter()
        .flat_map(|s| s.points.iter().filter(|p| p.0 <= t_end).map(|p| p.1))
        .chain(limits.iter().copied());
    let y = value_range(values, 0.08);
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    let (x_span, y_span) = (x.1 - x.0, y.1 - y.0);
    chart
        .configure_mesh()
        .x_label_formatter(&|v| tick(*v, x_span))
        .y_label_formatter(&|v| tick(*v, y_span))
        .x_desc(if seconds { "time [s]" } else { "step" })
        .y_desc(y_desc)
        .bold_line_style(GRID_COLOR)
        .light_line_style(TRANSPARENT)
        .label_style(text_style(14.0))
        .axis_desc_style(text_style(16.0))
        .draw()?;
    for &l in limits {
        chart
            .draw_series(DashedLineSeries::new(
                [(x.0, l), (x.1, l)],
                9,
                5,
                LIMIT_COLOR.stroke_width(2),
            ))?
            .label(format!("limit {}", format_value(l)))
            .legend(move |(px, py)| {
                PathElement::new(vec![(px, py), (px + 22, py)], LIMIT_COLOR.stroke_width(2))
            });
    }
    for s in series {
        let style = s.color.stroke_width(2);
        let points: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| p.0 <= t_end).collect();
        let color = s.color;
        if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(points, 7, 4, style))?
                .label(s.label.clone())
                .legend(move |(px, py)| {
                    EmptyElement::at((px, py))
                        + PathElement::new(vec![(0, 0), (9, 0)], color.stroke_width(2))
                        + PathElement::new(vec![(13, 0), (22, 0)], color.stroke_width(2))
                });
        } else {
            chart
                .draw_series(LineSeries::new(points, style))?
                .label(s.label.clone())
                .legend(move |(px, py)| {
                    PathElement::new(vec![(px, py), (px + 22, py)], color.stroke_width(2))
                });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE)
        .border_style(RGBColor(160, 160, 160))
        .label_font(text_style(14.0))
        .draw()?;
    Ok(())
}

/// The bounds of the limits on state `i`.
fn limit_lines(limits: &[Limit], i: usize) -> Vec<f64> {
    limits
        .iter()
        .filter(|l| l.state == i)
        .flat_map(|l| [l.min, l.max])
        .filter(|v| v.is_finite())
        .collect()
}

/// The states that get a panel: the limited ones first, then the others, at most
/// [`MAX_STATE_PANELS`].
fn shown_states(count: usize, limits: &[Limit]) -> Vec<usize> {
    let mut shown: Vec<usize> = Vec::new();
    for l in limits {
        if l.state < count && !shown.contains(&l.state) {
            shown.push(l.state);
        }
    }
    for i in 0..count {
        if !shown.contains(&i) {
            shown.push(i);
        }
    }
    shown.truncate(MAX_STATE_PANELS);
    shown
}

/// Outputs yᵢ (solid) with their references rᵢ (dashed), and the offsets δᵢ, of one
/// scenario.
pub fn draw_outputs_figure(file: &Path, title: &str, scenario: &SignalScenario) -> Result<()> {
    let mut outputs = Vec::new();
    let mut offsets = Vec::new();
    for (i, steps) in scenario.signals.iter().enumerate() {
        let color = agent_color(i);
        outputs.push(Series {
            label: format!("y{i}"),
            color,
            dashed: false,
            points: series_of(steps, 0),
        });
        outputs.push(Series {
            label: format!("r{i}"),
            color,
            dashed: true,
            points: series_of(steps, 1),
        });
        offsets.push(Series {
            label: format!("δ{i}"),
            color,
            dashed: false,
            points: series_of(steps, 2),
        });
    }
    let panels = [
        Panel {
            y_desc: "output y, reference r".into(),
            series: outputs,
            limits: Vec::new(),
        },
        Panel {
            y_desc: "offset δ".into(),
            series: offsets,
            limits: Vec::new(),
        },
    ];
    draw_panels(file, title, 340, in_seconds(scenario), &panels)
}

/// The states of one scenario, one panel each (the limited ones first), with their limits.
pub fn draw_states_figure(
    file: &Path,
    title: &str,
    scenario: &SignalScenario,
    limits: &[Limit],
) -> Result<()> {
    let panels: Vec<Panel> = shown_states(scenario.signals.len(), limits)
        .into_iter()
        .map(|i| Panel {
            y_desc: format!("state x{i}"),
            series: vec![Series {
                label: format!("x{i}"),
                color: agent_color(i),
                dashed: false,
                points: series_of(&scenario.signals[i], 0),
            }],
            limits: limit_lines(limits, i),
        })
        .collect();
    draw_panels(file, title, 260, in_seconds(scenario), &panels)
}

/// One panel of a stacked figure.
struct Panel {
    y_desc: String,
    series: Vec<Series>,
    limits: Vec<f64>,
}

/// Panels stacked vertically, `height` pixels each, on a shared time axis.
fn draw_panels(
    file: &Path,
    title: &str,
    height: u32,
    seconds: bool,
    panels: &[Panel],
) -> Result<()> {
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let canvas = titled_canvas(&mut svg, (900, height * panels.len().max(1) as u32), title)?;
        let areas = canvas.split_evenly((panels.len().max(1), 1));
        let t_end = transient_end(
            panels
                .iter()
                .flat_map(|p| p.series.iter().map(|s| s.points.as_slice())),
        );
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(
                area,
                seconds,
                t_end,
                &panel.y_desc,
                &panel.series,
                &panel.limits,
            )?;
        }
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}

/// One controller of a comparison: its label, its outputs and (if written) its states in
/// the plotted scenario.
pub struct SignalRun<'a> {
    pub label: &'a str,
    pub outputs: &'a SignalScenario,
    pub states: Option<&'a SignalScenario>,
}

/// Every controller's outputs (one colour each, the reference dashed in black) and its
/// limited states (or the first two states) with their limits, on shared axes.
pub fn draw_compare_signals(
    file: &Path,
    title: &str,
    runs: &[SignalRun],
    limits: &[Limit],
) -> Result<()> {
    let channels = runs
        .iter()
        .map(|r| r.outputs.signals.len())
        .max()
        .unwrap_or(0)
        .min(MAX_STATE_PANELS);
    let state_count = runs
        .iter()
        .filter_map(|r| r.states.map(|s| s.signals.len()))
        .max()
        .unwrap_or(0);
    let states: Vec<usize> = if limits.is_empty() {
        (0..state_count.min(2)).collect()
    } else {
        shown_states(state_count, limits)
            .into_iter()
            .filter(|i| limits.iter().any(|l| l.state == *i))
            .collect()
    };
    let mut panels = Vec::new();
    for ch in 0..channels {
        let mut series = Vec::new();
        if let Some(steps) = runs.first().and_then(|r| r.outputs.signals.get(ch)) {
            series.push(Series {
                label: "reference".into(),
                color: BLACK,
                dashed: true,
                points: series_of(steps, 1),
            });
        }
        for (k, run) in runs.iter().enumerate() {
            if let Some(steps) = run.outputs.signals.get(ch) {
                series.push(Series {
                    label: run.label.to_string(),
                    color: agent_color(k),
                    dashed: false,
                    points: series_of(steps, 0),
                });
            }
        }
        panels.push(Panel {
            y_desc: format!("output y{ch}"),
            series,
            limits: Vec::new(),
        });
    }
    for &i in &states {
        let series = runs
            .iter()
            .enumerate()
            .filter_map(|(k, run)| {
                let steps = run.states?.signals.get(i)?;
                Some(Series {
                    label: run.label.to_string(),
                    color: agent_color(k),
                    dashed: false,
                    points: series_of(steps, 0),
                })
            })
            .collect();
        panels.push(Panel {
            y_desc: format!("state x{i}"),
            series,
            limits: limit_lines(limits, i),
        });
    }
    let seconds = runs.first().is_some_and(|r| in_seconds(r.outputs));
    draw_panels(file, title, 300, seconds, &panels)
}
