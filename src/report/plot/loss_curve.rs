//! Train loss per epoch and validation loss at the log epochs, with the best epoch marked,
//! on a log axis fitted to the values, also when they stay within a decade (then with ticks
//! at 1, 2, 5 or finer steps of the decade, so that the axis still reads). Exceptions, named
//! in the title: a loss that is not positive somewhere (0 has no place on a log axis) is
//! drawn on a linear axis, and one spanning more than [`MAX_DECADES`] decades (a diverged
//! run) as log₁₀ of the loss on a linear axis.

use super::read::LossCurve;
use super::style::*;
use anyhow::Result;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;
use std::path::Path;

pub(crate) const TRAIN_COLOR: RGBColor = RGBColor(31, 119, 180);
pub(crate) const VAL_COLOR: RGBColor = RGBColor(214, 39, 40);

/// True when there are finite values and every one is positive: a loss decays
/// geometrically, which a log axis shows, however few decades it spans.
pub(crate) fn wants_log_scale(values: &[f64]) -> bool {
    let mut finite = values.iter().copied().filter(|v| v.is_finite()).peekable();
    finite.peek().is_some() && finite.all(|v| v > 0.0)
}

/// Tick values for a log axis over [lo, hi]: the powers of ten inside it, and when there are
/// fewer than four of them, the multiples 2 and 5 of each decade, then every integer multiple,
/// then finer steps, until there are at least four ticks.
pub(crate) fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo > 0.0 && hi > lo && lo.is_finite() && hi.is_finite()) {
        return Vec::new();
    }
    let (first, last) = (lo.log10().floor() as i32 - 1, hi.log10().ceil() as i32);
    let mut ticks = Vec::new();
    for mantissas in [
        &[1.0][..],
        &[1.0, 2.0, 5.0],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
    ] {
        ticks = (first..=last)
            .flat_map(|e| mantissas.iter().map(move |m| m * 10f64.powi(e)))
            .filter(|v| *v >= lo && *v <= hi)
            .collect();
        if ticks.len() >= 4 {
            return ticks;
        }
    }
    // Within one step of the 1…9 grid: an even linear split of the range.
    let step = {
        let raw = (hi - lo) / 4.0;
        let p = 10f64.powf(raw.log10().floor());
        [1.0, 2.0, 5.0, 10.0]
            .into_iter()
            .map(|m| m * p)
            .find(|s| (hi - lo) / s <= 6.0)
            .unwrap_or(raw)
    };
    let mut v = (lo / step).ceil() * step;
    let mut fine = Vec::new();
    while v <= hi && fine.len() < 12 {
        fine.push(v);
        v += step;
    }
    if fine.len() > ticks.len() {
        fine
    } else {
        ticks
    }
}

/// More decades than this on a log axis are drawn as log₁₀ of the loss on a linear axis (a
/// log axis over hundreds of decades — a diverged run — has no readable ticks).
const MAX_DECADES: f64 = 30.0;

/// A log axis's tick: up to four significant digits, shortest form (`0.0025`, `2.5e-5`).
pub(crate) fn log_tick(v: f64) -> String {
    let r: f64 = format!("{v:.3e}").parse().unwrap_or(v);
    if r == 0.0 || (1e-2..1e5).contains(&r.abs()) {
        format!("{r}")
    } else {
        format!("{r:e}")
    }
}

/// [`draw_mesh`] for a log y axis, its ticks written by [`log_tick`].
pub(crate) fn draw_log_mesh<Y>(chart: &mut Chart<Y>, x_desc: &str, y_desc: &str) -> Result<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    draw_mesh_with(chart, x_desc, y_desc, &|v| format_tick(*v), &|v| {
        log_tick(*v)
    })
}

/// `caption`: the second line of the title (which file of which run).
pub(crate) fn draw_loss_figure(file: &Path, curve: &LossCurve, caption: &str) -> Result<()> {
    let values: Vec<f64> = curve.train.iter().chain(&curve.val).copied().collect();
    let huge = values.iter().any(|v| v.is_finite() && v.abs() > 1e300);
    if wants_log_scale(&values) || huge {
        let finite = values.iter().copied().filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        if huge || (hi / lo).log10() > MAX_DECADES || !(hi / lo).is_finite() {
            let log10 = |v: &[f64]| v.iter().map(|x| x.log10()).collect::<Vec<_>>();
            let logged = LossCurve {
                epoch: curve.epoch.clone(),
                train: log10(&curve.train),
                val: log10(&curve.val),
                best: curve.best.clone(),
            };
            return draw_curve(file, &logged, Scale::Log10Values, caption);
        }
        return draw_curve(file, curve, Scale::Log, caption);
    }
    draw_curve(file, curve, Scale::Linear, caption)
}

/// How the loss axis is drawn.
#[derive(Clone, Copy, PartialEq)]
enum Scale {
    Linear,
    Log,
    /// The curve holds log₁₀ of the loss, on a linear axis.
    Log10Values,
}

fn draw_curve(file: &Path, curve: &LossCurve, scale: Scale, caption: &str) -> Result<()> {
    let values: Vec<f64> = curve.train.iter().chain(&curve.val).copied().collect();
    let x = value_range(curve.epoch.iter().copied(), 0.0);
    let x = (x.0.min(0.0), x.1);
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let log = scale == Scale::Log;
        let (title, y_desc) = match scale {
            Scale::Log => ("training and validation loss", "loss (log scale)"),
            Scale::Linear => (
                "training and validation loss (linear axis: the loss is not positive everywhere)",
                "loss",
            ),
            Scale::Log10Values => (
                "loss per epoch (log₁₀ of the loss: it spans too many decades for a log axis)",
                "log₁₀ loss",
            ),
        };
        let title = if caption.is_empty() {
            title.to_string()
        } else {
            format!("{title}\n{caption}")
        };
        let canvas = titled_canvas(&mut svg, (900, 560), &title)?;
        let mut builder = chart_builder(&canvas, 80);
        if log {
            let finite = values.iter().copied().filter(|v| v.is_finite());
            let (lo, hi) = value_range(finite.map(f64::log10), 0.04);
            let (lo, hi) = (10f64.powf(lo), 10f64.powf(hi));
            let y = (lo..hi).log_scale().with_key_points(log_ticks(lo, hi));
            let mut chart = builder.build_cartesian_2d(x.0..x.1, y)?;
            draw_log_mesh(&mut chart, "epoch", y_desc)?;
            draw_loss_series(&mut chart, curve)?;
        } else {
            let y = value_range(values.iter().copied(), 0.05);
            let mut chart = builder.build_cartesian_2d(x.0..x.1, y.0..y.1)?;
            draw_mesh(&mut chart, "epoch", y_desc)?;
            draw_loss_series(&mut chart, curve)?;
        }
        finish(&canvas)
    })();
    drawn.map_err(|e| draw_error(file, e))?;
    write_svg(file, svg)
}

/// Train and validation curves and the best epoch (a dashed vertical line and a dot).
pub(crate) fn draw_loss_series<Y>(chart: &mut Chart<Y>, curve: &LossCurve) -> Result<()>
where
    Y: Ranged<ValueType = f64>,
{
    let series = |values: &[f64]| -> Vec<(f64, f64)> {
        curve
            .epoch
            .iter()
            .zip(values)
            .filter(|(_, v)| plottable(**v))
            .map(|(&e, &v)| (e, v))
            .collect()
    };
    for (values, color, name) in [
        (&curve.train, TRAIN_COLOR, "train"),
        (&curve.val, VAL_COLOR, "validation"),
    ] {
        chart
            .draw_series(LineSeries::new(series(values), color.stroke_width(pxu(2))))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + px(22), y)], color.stroke_width(pxu(2)))
            });
    }
    if let Some((epoch, val)) = curve.best_point() {
        let (y0, y1) = {
            let r = chart.y_range();
            (r.start, r.end)
        };
        let line = vec![(epoch, y0), (epoch, y1)];
        chart.draw_series(DashedLineSeries::new(
            line,
            px(6),
            px(5),
            BLACK.mix(0.5).stroke_width(pxu(1)),
        ))?;
        chart
            .draw_series(std::iter::once(Circle::new(
                (epoch, val),
                px(5),
                BLACK.filled(),
            )))?
            .label(format!("best: epoch {epoch}, val {}", format_value(val)))
            .legend(|(x, y)| Circle::new((x + px(11), y), px(5), BLACK.filled()));
    }
    draw_series_legend(chart)
}
