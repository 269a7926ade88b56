//! The offset δ and the distance to the target against time, one figure per scenario.

use super::read::{ScenarioPaths, Step};
use super::style::*;
use anyhow::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

pub fn draw_delta_figure(file: &Path, title: &str, scenario: &ScenarioPaths) -> Result<()> {
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let canvas = titled_canvas(&mut svg, (900, 700), title)?;
        let (_, height) = canvas.dim_in_pixel();
        let (top, bottom) = canvas.split_vertically(height / 2);
        draw_delta_panel(&top, scenario)?;
        draw_error_panel(&bottom, scenario)?;
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}

/// A step's position on the time axis: seconds when the file has them, else the step index.
fn step_time(scenario: &ScenarioPaths, s: &Step) -> f64 {
    if scenario.in_seconds() { s.time } else { s.t }
}

pub fn time_range(scenario: &ScenarioPaths) -> (f64, f64) {
    let last = scenario
        .agents
        .iter()
        .filter_map(|a| a.steps.last())
        .map(|s| step_time(scenario, s))
        .fold(0.0, f64::max);
    (0.0, if last > 0.0 { last } else { 1.0 })
}

pub fn time_chart<'a>(area: &Area<'a>, x: (f64, f64), y: (f64, f64)) -> Result<XyChart<'a>> {
    Ok(ChartBuilder::on(area)
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?)
}

pub fn draw_time_mesh(chart: &mut XyChart, scenario: &ScenarioPaths, y_desc: &str) -> Result<()> {
    let x_desc = if scenario.in_seconds() {
        "time [s]"
    } else {
        "step"
    };
    draw_mesh(chart, x_desc, y_desc)
}

pub fn draw_series_labels(chart: &mut XyChart) -> Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE)
        .border_style(RGBColor(160, 160, 160))
        .label_font(text_style(14.0))
        .draw()?;
    Ok(())
}

/// δx (solid) and δy (dashed) of each agent.
pub fn draw_delta_panel(area: &Area, scenario: &ScenarioPaths) -> Result<()> {
    let deltas = scenario
        .agents
        .iter()
        .flat_map(|a| a.steps.iter())
        .flat_map(|s| [s.delta.0, s.delta.1, 0.0]);
    let mut chart = time_chart(area, time_range(scenario), value_range(deltas, 0.08))?;
    draw_time_mesh(&mut chart, scenario, "offset δ")?;
    for (i, agent) in scenario.agents.iter().enumerate() {
        let color = agent_color(i);
        let at = |s: &Step, v: f64| (step_time(scenario, s), v);
        let xs = finite(agent.steps.iter().map(|s| at(s, s.delta.0)));
        let ys = finite(agent.steps.iter().map(|s| at(s, s.delta.1)));
        chart
            .draw_series(LineSeries::new(xs, color.stroke_width(2)))?
            .label(format!("robot {} δx", i + 1))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(2))
            });
        chart
            .draw_series(DashedLineSeries::new(ys, 7, 4, color.stroke_width(2)))?
            .label(format!("robot {} δy", i + 1))
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (9, 0)], color.stroke_width(2))
                    + PathElement::new(vec![(13, 0), (22, 0)], color.stroke_width(2))
            });
    }
    let all_zero = scenario
        .agents
        .iter()
        .flat_map(|a| a.steps.iter())
        .all(|s| s.delta == (0.0, 0.0));
    if all_zero {
        let (t0, t1) = time_range(scenario);
        let style = text_style(16.0).pos(Pos::new(HPos::Center, VPos::Bottom));
        let note = Text::new(
            "δ = 0 throughout (no offset)",
            ((t0 + t1) / 2.0, 0.1),
            style,
        );
        chart.draw_series(std::iter::once(note))?;
    }
    draw_series_labels(&mut chart)
}

/// |e| = ‖p − target‖ of each agent.
pub fn draw_error_panel(area: &Area, scenario: &ScenarioPaths) -> Result<()> {
    let distance = |s: &Step| (s.position.0 - s.target.0).hypot(s.position.1 - s.target.1);
    let all = scenario
        .agents
        .iter()
        .flat_map(|a| a.steps.iter())
        .map(distance);
    let (_, top) = value_range(all.chain([0.0]), 0.05);
    let mut chart = time_chart(area, time_range(scenario), (0.0, top))?;
    draw_time_mesh(&mut chart, scenario, "distance to target |e|")?;
    for (i, agent) in scenario.agents.iter().enumerate() {
        let color = agent_color(i);
        let points: Vec<(f64, f64)> = agent
            .steps
            .iter()
            .map(|s| (step_time(scenario, s), distance(s)))
            .filter(|p| plottable(p.1))
            .collect();
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(format!("robot {} |e|", i + 1))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(2))
            });
    }
    draw_series_labels(&mut chart)
}
