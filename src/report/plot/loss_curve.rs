//! Train loss per epoch and validation loss at the log epochs, with the best epoch marked,
//! on a log axis fitted to the values (a linear one for a loss within a decade, or not
//! positive).

use super::read::LossCurve;
use super::style::*;
use anyhow::Result;
use plotters::prelude::*;
use std::path::Path;

pub(crate) const TRAIN_COLOR: RGBColor = RGBColor(31, 119, 180);
pub(crate) const VAL_COLOR: RGBColor = RGBColor(214, 39, 40);

/// True when every finite value is positive and they span more than a decade: a loss
/// decays geometrically, which a log axis shows (within a decade a fitted linear axis reads
/// better, and has ticks).
pub(crate) fn wants_log_scale(values: &[f64]) -> bool {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let (lo, hi) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    !finite.is_empty() && lo > 0.0 && hi > 10.0 * lo
}

/// More decades than this on a log axis are drawn as log₁₀ of the loss on a linear axis (a
/// log axis over hundreds of decades — a diverged run — has no readable ticks).
const MAX_DECADES: f64 = 30.0;

pub(crate) fn draw_loss_figure(file: &Path, curve: &LossCurve) -> Result<()> {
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
            return draw_curve(file, &logged, Scale::Log10Values);
        }
        return draw_curve(file, curve, Scale::Log);
    }
    draw_curve(file, curve, Scale::Linear)
}

/// How the loss axis is drawn.
#[derive(Clone, Copy, PartialEq)]
enum Scale {
    Linear,
    Log,
    /// The curve holds log₁₀ of the loss, on a linear axis.
    Log10Values,
}

fn draw_curve(file: &Path, curve: &LossCurve, scale: Scale) -> Result<()> {
    let values: Vec<f64> = curve.train.iter().chain(&curve.val).copied().collect();
    let x = value_range(curve.epoch.iter().copied(), 0.0);
    let x = (x.0.min(0.0), x.1);
    let mut svg = String::new();
    let drawn = (|| -> Result<()> {
        let log = scale == Scale::Log;
        let (title, y_desc) = match scale {
            Scale::Log => ("training and validation loss", "loss (log scale)"),
            Scale::Linear => ("training and validation loss", "loss"),
            Scale::Log10Values => (
                "loss per epoch (log₁₀ of the loss: it spans too many decades for a log axis)",
                "log₁₀ loss",
            ),
        };
        let canvas = titled_canvas(&mut svg, (900, 560), title)?;
        let mut builder = chart_builder(&canvas, 80);
        if log {
            let finite = values.iter().copied().filter(|v| v.is_finite());
            let (lo, hi) = value_range(finite.map(f64::log10), 0.04);
            let y = (10f64.powf(lo)..10f64.powf(hi)).log_scale();
            let mut chart = builder.build_cartesian_2d(x.0..x.1, y)?;
            draw_mesh(&mut chart, "epoch", y_desc)?;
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
