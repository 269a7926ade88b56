//! Figures over training seeds: the validation loss of every seed of every grid point of a
//! sweep (one shade of the point's colour per seed, each in the legend) with the mean over
//! seeds (dashed black), and, from a comparison's `per_seed.csv`,
//! the spread of key metrics (one dot per seed, a bar at the mean).

use super::loss_curve::{draw_log_mesh, log_ticks, wants_log_scale};
use super::read::{LossCurve, csv_reader, header_of};
use super::style::*;
use anyhow::{Context, Result, ensure};
use plotters::prelude::*;
use std::path::Path;

/// The validation loss curves of a sweep: `(point label, [(seed, curve)])`.
pub(crate) type SweepCurves = Vec<(String, Vec<(u64, LossCurve)>)>;

/// The mean over the curves at each epoch all of them logged.
fn mean_curve(curves: &[(u64, LossCurve)]) -> Vec<(f64, f64)> {
    let Some((_, first)) = curves.first() else {
        return Vec::new();
    };
    first
        .epoch
        .iter()
        .filter_map(|&e| {
            let vals: Vec<f64> = curves
                .iter()
                .filter_map(|(_, c)| {
                    c.epoch
                        .iter()
                        .position(|&x| x == e)
                        .map(|i| c.val[i])
                        .filter(|v| plottable(*v))
                })
                .collect();
            (vals.len() == curves.len()).then(|| (e, vals.iter().sum::<f64>() / vals.len() as f64))
        })
        .collect()
}

/// `caption`: the title's second line (which sweep).
pub(crate) fn draw_sweep_losses(file: &Path, curves: &SweepCurves, caption: &str) -> Result<()> {
    let values: Vec<f64> = curves
        .iter()
        .flat_map(|(_, cs)| cs.iter().flat_map(|(_, c)| c.val.iter().copied()))
        .filter(|v| plottable(*v))
        .collect();
    let epochs = curves
        .iter()
        .flat_map(|(_, cs)| cs.iter().flat_map(|(_, c)| c.epoch.iter().copied()));
    let x = value_range(epochs, 0.0);
    let x = (x.0.min(0.0), x.1);
    let log = wants_log_scale(&values);
    let title = format!(
        "validation loss per epoch: every training seed and their mean (dashed){}\n{caption}",
        if log { ", log scale" } else { "" }
    );
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let canvas = titled_canvas(&mut svg, (1000, 600), &title)?;
        let mut builder = chart_builder(&canvas, 80);
        if log {
            let (lo, hi) = value_range(values.iter().map(|v| v.log10()), 0.05);
            let (lo, hi) = (10f64.powf(lo), 10f64.powf(hi));
            let y = (lo..hi).log_scale().with_key_points(log_ticks(lo, hi));
            let mut chart = builder.build_cartesian_2d(x.0..x.1, y)?;
            draw_log_mesh(&mut chart, "epoch", "validation loss (log scale)")?;
            draw_sweep_series(&mut chart, curves)?;
        } else {
            let y = value_range(values.iter().copied(), 0.05);
            let mut chart = builder.build_cartesian_2d(x.0..x.1, y.0..y.1)?;
            draw_mesh(&mut chart, "epoch", "validation loss")?;
            draw_sweep_series(&mut chart, curves)?;
        }
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}

fn draw_sweep_series<Y>(chart: &mut Chart<Y>, curves: &SweepCurves) -> Result<()>
where
    Y: Ranged<ValueType = f64>,
{
    let labelled_seeds = curves.iter().map(|(_, cs)| cs.len()).sum::<usize>() <= MAX_SEED_LEGEND;
    for (k, (label, cs)) in curves.iter().enumerate() {
        let color = agent_color(k);
        let name = if label.is_empty() { "all seeds" } else { label };
        for (j, (seed, c)) in cs.iter().enumerate() {
            let pts: Vec<(f64, f64)> = c
                .epoch
                .iter()
                .zip(&c.val)
                .filter(|(_, v)| plottable(**v))
                .map(|(&e, &v)| (e, v))
                .collect();
            // Each seed a shade of its point's colour (from the full colour to a light
            // tint), opaque and 2 px wide: readable, and told apart in the legend.
            // One grid point: a colour of its own per seed.
            let shade = if curves.len() == 1 {
                agent_color(j)
            } else {
                seed_shade(color, j, cs.len())
            };
            let series = chart.draw_series(LineSeries::new(pts, shade.stroke_width(pxu(2))))?;
            if labelled_seeds {
                let text = if label.is_empty() {
                    format!("seed {seed}")
                } else {
                    format!("{label}, seed {seed}")
                };
                series.label(text).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + px(22), y)], shade.stroke_width(pxu(2)))
                });
            }
        }
        chart
            .draw_series(DashedLineSeries::new(
                mean_curve(cs),
                px(10),
                px(5),
                BLACK.mix(0.8).stroke_width(pxu(3)),
            ))?
            .label(format!("{name} (mean of {} seeds)", cs.len()))
            .legend(move |(x, y)| {
                EmptyElement::at((0, 0))
                    + PathElement::new(
                        vec![(x, y), (x + px(9), y)],
                        BLACK.mix(0.8).stroke_width(pxu(3)),
                    )
                    + PathElement::new(
                        vec![(x + px(13), y), (x + px(22), y)],
                        BLACK.mix(0.8).stroke_width(pxu(3)),
                    )
            });
    }
    draw_series_legend(chart)
}

/// More seed curves than this get no legend entry each (the mean's entry stays).
const MAX_SEED_LEGEND: usize = 12;

/// Seed `j` of `n`: from the point's full colour (j = 0) to a light tint of it (j = n − 1),
/// mixed with white, so that every seed stays visible on a white background.
fn seed_shade(color: RGBColor, j: usize, n: usize) -> RGBColor {
    let t = if n > 1 {
        0.55 * j as f64 / (n - 1) as f64
    } else {
        0.0
    };
    let mix = |c: u8| (c as f64 + (255.0 - c as f64) * t).round() as u8;
    RGBColor(mix(color.0), mix(color.1), mix(color.2))
}

/// `per_seed.csv`: (controller, seed, metric, value) rows.
pub(crate) fn read_per_seed(path: &Path) -> Result<Vec<(String, String, String, f64)>> {
    let mut reader = csv_reader(path)?;
    let header = header_of(&mut reader, path)?;
    ensure!(
        header == ["controller", "seed", "metric", "value"],
        "{}: expected the columns controller,seed,metric,value, found `{}`",
        path.display(),
        header.join(",")
    );
    let mut rows = Vec::new();
    for rec in reader.records() {
        let rec = rec.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let v: f64 = rec[3].parse().map_err(|_| {
            anyhow::anyhow!(
                "{}: line {line}: `{}` is not a number",
                path.display(),
                &rec[3]
            )
        })?;
        rows.push((
            rec[0].to_string(),
            rec[1].to_string(),
            rec[2].to_string(),
            v,
        ));
    }
    ensure!(!rows.is_empty(), "{}: no data rows", path.display());
    Ok(rows)
}

/// The metrics of the spread figure.
const SPREAD: [(&str, &str); 4] = [
    ("mean_loss", "loss"),
    ("robot_collisions", "robot collisions"),
    ("obstacle_intrusions", "obstacle intrusions"),
    ("mean_path_length", "path length [m]"),
];

/// One panel per metric: a dot per seed and a bar at the mean, per controller.
pub(crate) fn draw_spread(file: &Path, rows: &[(String, String, String, f64)]) -> Result<()> {
    let mut labels: Vec<String> = Vec::new();
    for (c, ..) in rows {
        if !labels.contains(c) {
            labels.push(c.clone());
        }
    }
    let n = labels.len();
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let canvas = titled_canvas(
            &mut svg,
            (1100, 820),
            "metrics over training seeds (dots: seeds, bar: mean; same test scenarios)",
        )?;
        let panels = canvas.split_evenly((2, 2));
        for (area, (metric, name)) in panels.iter().zip(SPREAD) {
            let values: Vec<(usize, f64)> = rows
                .iter()
                .filter(|(_, _, m, _)| m == metric)
                .map(|(c, _, _, v)| (labels.iter().position(|l| l == c).unwrap_or(0), *v))
                .collect();
            let y = value_range(values.iter().map(|(_, v)| *v).chain([0.0]), 0.08);
            let mut chart = ChartBuilder::on(area)
                .caption(name, text_style(18.0))
                .margin(px(14))
                .x_label_area_size(pxu(44))
                .y_label_area_size(pxu(70))
                .build_cartesian_2d(-0.5..(n as f64 - 0.5), y.0..y.1)?;
            chart
                .configure_mesh()
                .x_labels(n.max(1))
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n {
                        labels[i as usize].clone()
                    } else {
                        String::new()
                    }
                })
                .y_label_formatter(&|v| format_tick(*v))
                .bold_line_style(GRID_COLOR.stroke_width(pxu(1)))
                .light_line_style(TRANSPARENT)
                .axis_style(BLACK.mix(0.7).stroke_width(pxu(1)))
                .set_all_tick_mark_size(px(4))
                .label_style(text_style(13.0))
                .draw()?;
            for (k, _) in labels.iter().enumerate() {
                let color = agent_color(k);
                let vals: Vec<f64> = values
                    .iter()
                    .filter(|(i, _)| *i == k)
                    .map(|(_, v)| *v)
                    .collect();
                let m = vals.len();
                chart.draw_series(vals.iter().enumerate().map(|(j, &v)| {
                    let jitter = if m > 1 {
                        -0.15 + 0.3 * j as f64 / (m - 1) as f64
                    } else {
                        0.0
                    };
                    Circle::new((k as f64 + jitter, v), px(5), color.filled())
                }))?;
                if m > 0 {
                    let mean = vals.iter().sum::<f64>() / m as f64;
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(k as f64 - 0.3, mean), (k as f64 + 0.3, mean)],
                        BLACK.stroke_width(pxu(2)),
                    )))?;
                }
            }
        }
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}
