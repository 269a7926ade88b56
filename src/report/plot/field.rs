//! Trajectories over the obstacle field: one panel per controller (or a single panel),
//! every plotted scenario overlaid — each robot's path with its start and target —, the
//! obstacles as discs of their radius inside the 2σ disc of their Gaussian bump, equal axis
//! scaling, positions in metres.

use super::read::{Obstacle, ScenarioPaths};
use super::style::*;
use anyhow::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Side of one trajectory panel and width of the legend column, in pixels.
pub(crate) const PANEL_SIZE: u32 = 480;
pub(crate) const LEGEND_WIDTH: u32 = 200;

/// One panel of a field figure: a caption (may be empty) and the scenarios overlaid on it
/// (none: the obstacles only).
pub(crate) struct FieldPanel<'a> {
    pub caption: String,
    pub scenarios: Vec<&'a ScenarioPaths>,
}

/// Trajectory panels side by side, all on the same axes, with one legend on the right.
pub(crate) fn draw_field_figure(
    file: &Path,
    title: &str,
    panels: &[FieldPanel],
    obstacles: &[Obstacle],
    axes: (&str, &str),
) -> Result<()> {
    let n = panels.len().max(1) as u32;
    let caption_height = if panels.iter().any(|p| !p.caption.is_empty()) {
        30
    } else {
        0
    };
    let size = (
        n * PANEL_SIZE + LEGEND_WIDTH,
        PANEL_SIZE + caption_height + 40,
    );
    let size_px = (pxu(n * PANEL_SIZE), pxu(size.1));
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let canvas = titled_canvas(&mut svg, size, title)?;
        let (plots, legend) = canvas.split_horizontally(size_px.0);
        let bounds = field_bounds(panels, obstacles);
        for (area, panel) in plots.split_evenly((1, n as usize)).iter().zip(panels) {
            draw_field_panel(area, panel, obstacles, bounds, axes)?;
        }
        draw_legend(&legend, &field_legend(panels, !obstacles.is_empty()))?;
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}

/// The box holding every path, target and obstacle (out to 2σ) of all panels.
pub(crate) fn field_bounds(panels: &[FieldPanel], obstacles: &[Obstacle]) -> Bounds {
    let mut bounds = Bounds::empty();
    for o in obstacles {
        let reach = o.radius.max(2.0 * o.sigma.0.max(o.sigma.1));
        bounds.include(o.center, reach);
    }
    let steps = panels
        .iter()
        .flat_map(|p| p.scenarios.iter())
        .flat_map(|s| s.agents.iter())
        .flat_map(|a| a.steps.iter());
    for step in steps {
        bounds.include(step.position, 0.0);
        bounds.include(step.target, 0.0);
    }
    bounds.padded()
}

pub(crate) fn field_legend(panels: &[FieldPanel], with_obstacles: bool) -> Vec<(Mark, String)> {
    let agents = panels
        .iter()
        .flat_map(|p| p.scenarios.iter())
        .map(|s| s.agents.len())
        .max()
        .unwrap_or(0);
    let mut entries: Vec<(Mark, String)> = (0..agents)
        .map(|i| (Mark::Line(agent_color(i)), format!("robot {}", i + 1)))
        .collect();
    if agents > 0 {
        let grey = RGBColor(150, 150, 150);
        entries.push((Mark::Dot(grey), "start".to_owned()));
        entries.push((Mark::Star(grey), "target".to_owned()));
    }
    if with_obstacles {
        entries.push((Mark::Disc(obstacle_core()), "obstacle (radius)".to_owned()));
        entries.push((Mark::Disc(obstacle_halo()), "Gaussian bump (2σ)".to_owned()));
    }
    entries
}

pub(crate) fn obstacle_core() -> RGBAColor {
    OBSTACLE_COLOR.mix(0.55)
}

pub(crate) fn obstacle_halo() -> RGBAColor {
    OBSTACLE_COLOR.mix(0.16)
}

pub(crate) fn draw_field_panel(
    area: &Area,
    panel: &FieldPanel,
    obstacles: &[Obstacle],
    bounds: Bounds,
    axes: (&str, &str),
) -> Result<()> {
    let area = if panel.caption.is_empty() {
        area.clone()
    } else {
        area.titled(&panel.caption, text_style(18.0))?
    };
    let mut builder = chart_builder(&area, 52);
    // A chart built only to learn the plotting area's size in pixels (it draws nothing).
    let probe = builder.build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
    let b = bounds.fit_aspect(probe.plotting_area().dim_in_pixel());
    let mut chart = builder.build_cartesian_2d(b.x.0..b.x.1, b.y.0..b.y.1)?;
    draw_mesh(&mut chart, axes.0, axes.1)?;
    draw_obstacles(&mut chart, obstacles)?;
    match panel.scenarios.as_slice() {
        [] if !panel.caption.is_empty() => {
            let centre = ((b.x.0 + b.x.1) / 2.0, (b.y.0 + b.y.1) / 2.0);
            let style = text_style(16.0).pos(Pos::new(HPos::Center, VPos::Center));
            chart.draw_series(std::iter::once(Text::new(
                "no data for this scenario",
                centre,
                style,
            )))?;
            Ok(())
        }
        scenarios => draw_paths(&mut chart, scenarios),
    }
}

pub(crate) fn draw_obstacles(chart: &mut XyChart, obstacles: &[Obstacle]) -> Result<()> {
    chart.draw_series(obstacles.iter().map(|o| {
        let halo = (2.0 * o.sigma.0, 2.0 * o.sigma.1);
        Polygon::new(ellipse(o.center, halo), obstacle_halo().filled())
    }))?;
    chart.draw_series(obstacles.iter().map(|o| {
        Polygon::new(
            ellipse(o.center, (o.radius, o.radius)),
            obstacle_core().filled(),
        )
    }))?;
    Ok(())
}

/// Each agent's path in every scenario (translucent when there are several), then the
/// starts (●) and targets (★: every target it was given, in order — one unless the reference
/// changes during the rollout) on top.
pub(crate) fn draw_paths(chart: &mut XyChart, scenarios: &[&ScenarioPaths]) -> Result<()> {
    let many = scenarios.len() > 1;
    let (alpha, width) = if many { (0.6, 1) } else { (1.0, 2) };
    for scenario in scenarios {
        for (i, agent) in scenario.agents.iter().enumerate() {
            let points = finite(agent.steps.iter().map(|s| s.position));
            let style = agent_color(i).mix(alpha).stroke_width(pxu(width));
            chart.draw_series(LineSeries::new(points, style))?;
        }
    }
    let (dot, star_size) = if many { (3, 6.0) } else { (5, 9.0) };
    for scenario in scenarios {
        for (i, agent) in scenario.agents.iter().enumerate() {
            let color = agent_color(i);
            let (Some(first), Some(last)) = (agent.steps.first(), agent.steps.last()) else {
                continue;
            };
            chart.draw_series(std::iter::once(
                EmptyElement::at(first.position)
                    + Circle::new((0, 0), px(dot), color.filled())
                    + Circle::new((0, 0), px(dot), BLACK.stroke_width(pxu(1))),
            ))?;
            let mut targets: Vec<(f64, f64)> = Vec::new();
            for s in &agent.steps {
                if targets.last() != Some(&s.target) {
                    targets.push(s.target);
                }
            }
            if targets.last() != Some(&last.target) {
                targets.push(last.target);
            }
            chart.draw_series(targets.into_iter().map(|t| {
                EmptyElement::at(t)
                    + Polygon::new(star(star_size), color.filled())
                    + PathElement::new(closed(star(star_size)), BLACK.stroke_width(pxu(1)))
            }))?;
        }
    }
    Ok(())
}
