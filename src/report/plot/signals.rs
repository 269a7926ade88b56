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
use crate::experiment::signals::{Signal, with_unit};
use anyhow::Result;
use plotters::prelude::*;
use std::path::Path;

/// The limit lines' colour.
const LIMIT_COLOR: RGBColor = RGBColor(200, 30, 30);
/// At most this many states get a panel of their own.
const MAX_STATE_PANELS: usize = 4;

/// One line of a panel; only the first line of a legend entry has a label.
struct Series {
    label: Option<String>,
    color: RGBColor,
    dashed: bool,
    /// Thin and translucent: one of many overlaid scenarios.
    thin: bool,
    points: Vec<(f64, f64)>,
}

impl Series {
    fn new(
        label: Option<String>,
        color: RGBColor,
        dashed: bool,
        thin: bool,
        points: Vec<(f64, f64)>,
    ) -> Self {
        Series {
            label,
            color,
            dashed,
            thin,
            points,
        }
    }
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
    let y = value_range(values, 0.06);
    let mut chart = chart_builder(area, 70).build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    let (x_span, y_span) = (x.1 - x.0, y.1 - y.0);
    draw_mesh_with(
        &mut chart,
        if seconds { "time [s]" } else { "step" },
        y_desc,
        &|v| tick(*v, x_span),
        &|v| tick(*v, y_span),
    )?;
    for &l in limits {
        chart
            .draw_series(DashedLineSeries::new(
                [(x.0, l), (x.1, l)],
                px(9),
                px(5),
                LIMIT_COLOR.stroke_width(pxu(2)),
            ))?
            .label(format!("limit {}", format_value(l)))
            .legend(move |(px_, py)| {
                PathElement::new(
                    vec![(px_, py), (px_ + px(22), py)],
                    LIMIT_COLOR.stroke_width(pxu(2)),
                )
            });
    }
    for s in series {
        let (alpha, width) = if s.thin { (0.55, 1) } else { (1.0, 2) };
        let style = s.color.mix(alpha).stroke_width(pxu(width));
        let points: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| p.0 <= t_end).collect();
        let color = s.color;
        let drawn = if s.dashed {
            chart.draw_series(DashedLineSeries::new(points, px(7), px(4), style))?
        } else {
            chart.draw_series(LineSeries::new(points, style))?
        };
        if let Some(label) = &s.label {
            let dashed = s.dashed;
            drawn.label(label.clone()).legend(move |(x, y)| {
                let seg = |a: i32, b: i32| {
                    PathElement::new(vec![(x + a, y), (x + b, y)], color.stroke_width(pxu(2)))
                };
                if dashed {
                    EmptyElement::at((0, 0)) + seg(0, px(9)) + seg(px(13), px(22))
                } else {
                    EmptyElement::at((0, 0)) + seg(0, px(22)) + seg(0, 0)
                }
            });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .margin(px(8))
        .legend_area_size(px(28))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(160, 160, 160).stroke_width(pxu(1)))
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

/// Outputs yᵢ (solid, one colour per channel) with their references (dashed, black), and
/// the offsets δᵢ, of every plotted scenario overlaid.
/// `labels[i]` names output i (its unit is that of rᵢ and δᵢ).
pub(crate) fn draw_outputs_figure(
    file: &Path,
    title: &str,
    scenarios: &[&SignalScenario],
    labels: &[Signal],
) -> Result<()> {
    let name = |i: usize| labels.get(i).map_or(format!("y{i}"), |s| s.name.clone());
    let thin = scenarios.len() > 1;
    let mut outputs = Vec::new();
    let mut offsets = Vec::new();
    let mut refs = Vec::new();
    for (k, scenario) in scenarios.iter().enumerate() {
        for (i, steps) in scenario.signals.iter().enumerate() {
            let color = agent_color(i);
            let first = k == 0;
            outputs.push(Series::new(
                first.then(|| labels.get(i).map_or(format!("y{i}"), Signal::label)),
                color,
                false,
                thin,
                series_of(steps, 0),
            ));
            refs.push(Series::new(
                (first && i == 0).then(|| "reference".to_string()),
                BLACK,
                true,
                thin,
                series_of(steps, 1),
            ));
            offsets.push(Series::new(
                first.then(|| format!("δ of {}", name(i))),
                color,
                false,
                thin,
                series_of(steps, 2),
            ));
        }
    }
    outputs.extend(refs);
    let unit = shared_unit(labels);
    let panels = [
        Panel {
            y_desc: with_unit("output y and reference r", &unit),
            series: outputs,
            limits: Vec::new(),
        },
        Panel {
            y_desc: if unit.is_empty() {
                "offset δ (units of its output)".into()
            } else {
                with_unit("offset δ", &unit)
            },
            series: offsets,
            limits: Vec::new(),
        },
    ];
    let seconds = scenarios.first().is_some_and(|s| in_seconds(s));
    draw_panels(file, title, 320, seconds, &panels)
}

/// The unit every signal of `labels` shares, else empty.
fn shared_unit(labels: &[Signal]) -> String {
    match labels.first() {
        Some(first) if labels.iter().all(|s| s.unit == first.unit) => first.unit.clone(),
        _ => String::new(),
    }
}

/// `labels[i]`'s `name [unit]`, or `x<i>` past their end.
fn state_label(labels: &[Signal], i: usize, prefix: &str) -> String {
    labels
        .get(i)
        .map_or_else(|| format!("{prefix}{i}"), Signal::label)
}

/// The states of every plotted scenario, one panel each (the limited ones first), with their
/// limits; `labels[i]` names state i.
pub(crate) fn draw_states_figure(
    file: &Path,
    title: &str,
    scenarios: &[&SignalScenario],
    limits: &[Limit],
    labels: &[Signal],
) -> Result<()> {
    let count = scenarios.iter().map(|s| s.signals.len()).max().unwrap_or(0);
    let thin = scenarios.len() > 1;
    let panels: Vec<Panel> = shown_states(count, limits)
        .into_iter()
        .map(|i| Panel {
            y_desc: state_label(labels, i, "x"),
            series: scenarios
                .iter()
                .filter_map(|s| s.signals.get(i))
                .enumerate()
                .map(|(k, steps)| {
                    Series::new(
                        (k == 0).then(|| labels.get(i).map_or(format!("x{i}"), |s| s.name.clone())),
                        agent_color(i),
                        false,
                        thin,
                        series_of(steps, 0),
                    )
                })
                .collect(),
            limits: limit_lines(limits, i),
        })
        .collect();
    let seconds = scenarios.first().is_some_and(|s| in_seconds(s));
    draw_panels(file, title, 250, seconds, &panels)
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

/// One controller of a comparison: its legend label, colour, and the outputs and (if
/// written) states of the plotted scenarios.
pub(crate) struct SignalRun<'a> {
    pub label: String,
    pub color: RGBColor,
    pub outputs: Vec<&'a SignalScenario>,
    pub states: Vec<&'a SignalScenario>,
}

/// Every controller's outputs (one colour each; the references dashed in black) and its
/// limited states (or the first two states) with their limits, every plotted scenario
/// overlaid, on shared axes.
pub(crate) fn draw_compare_signals(
    file: &Path,
    title: &str,
    runs: &[SignalRun],
    limits: &[Limit],
    outputs: &[Signal],
    state_labels: &[Signal],
) -> Result<()> {
    let channels = runs
        .iter()
        .flat_map(|r| r.outputs.iter().map(|s| s.signals.len()))
        .max()
        .unwrap_or(0)
        .min(MAX_STATE_PANELS);
    let state_count = runs
        .iter()
        .flat_map(|r| r.states.iter().map(|s| s.signals.len()))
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
    let thin = runs.iter().any(|r| r.outputs.len() > 1);
    let mut panels = Vec::new();
    for ch in 0..channels {
        let mut series = Vec::new();
        for run in runs {
            for (k, s) in run.outputs.iter().enumerate() {
                if let Some(steps) = s.signals.get(ch) {
                    series.push(Series::new(
                        (k == 0).then(|| run.label.clone()),
                        run.color,
                        false,
                        thin,
                        series_of(steps, 0),
                    ));
                }
            }
        }
        if let Some(first) = runs.first() {
            for (k, s) in first.outputs.iter().enumerate() {
                if let Some(steps) = s.signals.get(ch) {
                    series.push(Series::new(
                        (k == 0).then(|| "reference".to_string()),
                        BLACK,
                        true,
                        thin,
                        series_of(steps, 1),
                    ));
                }
            }
        }
        panels.push(Panel {
            y_desc: state_label(outputs, ch, "y"),
            series,
            limits: Vec::new(),
        });
    }
    for &i in &states {
        let mut series = Vec::new();
        for run in runs {
            for (k, s) in run.states.iter().enumerate() {
                if let Some(steps) = s.signals.get(i) {
                    series.push(Series::new(
                        (k == 0).then(|| run.label.clone()),
                        run.color,
                        false,
                        thin,
                        series_of(steps, 0),
                    ));
                }
            }
        }
        panels.push(Panel {
            y_desc: state_label(state_labels, i, "x"),
            series,
            limits: limit_lines(limits, i),
        });
    }
    let seconds = runs
        .first()
        .and_then(|r| r.outputs.first())
        .is_some_and(|s| in_seconds(s));
    draw_panels(file, title, 300, seconds, &panels)
}
