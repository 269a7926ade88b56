//! Drawing helpers shared by every figure: canvas, colours, axes, legends, number formats.

use crate::experiment::io::provenance::Provenance;
use anyhow::Result;
use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Robot 1 blue, robot 2 orange (as in the paper), then the rest of matplotlib's palette.
pub(crate) const AGENT_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
pub(crate) const OBSTACLE_COLOR: RGBColor = RGBColor(80, 80, 80);
pub(crate) const GRID_COLOR: RGBColor = RGBColor(228, 228, 228);
pub(crate) const FONT: &str = "sans-serif";

/// Figures are drawn at `SCALE` × their nominal size and the SVG declares the nominal size
/// (its viewBox the drawn one): plotters writes integer coordinates, so lines get a quarter
/// of a pixel's resolution instead of whole pixels (no stepped curves). Every pixel constant
/// of the figures is nominal and goes through [`px`] / [`pxu`].
pub(crate) const SCALE: u32 = 4;

/// A nominal length in pixels at the drawing scale.
pub fn px(v: i32) -> i32 {
    v * SCALE as i32
}

/// [`px`] for sizes and widths.
pub(crate) fn pxu(v: u32) -> u32 {
    v * SCALE
}

/// Method colours: base grey, bPB red, rPB blue (then the palette).
pub(crate) fn method_color(method: &str, k: usize) -> RGBColor {
    match method {
        "base" => RGBColor(110, 110, 110),
        "bPB" => RGBColor(214, 39, 40),
        "rPB" => RGBColor(31, 119, 180),
        _ => AGENT_COLORS[(k + 2) % AGENT_COLORS.len()],
    }
}

pub(crate) type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
pub(crate) type Chart<'a, Y> = ChartContext<'a, SVGBackend<'a>, Cartesian2d<RangedCoordf64, Y>>;
pub(crate) type XyChart<'a> = Chart<'a, RangedCoordf64>;

pub(crate) fn agent_color(agent: usize) -> RGBColor {
    AGENT_COLORS[agent % AGENT_COLORS.len()]
}

/// Text of nominal size `size` pixels.
pub(crate) fn text_style(size: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, size * SCALE as f64).into_font())
}

/// The colour of a figure's caption line (which runs and scenarios it draws).
const CAPTION_COLOR: RGBColor = RGBColor(90, 90, 90);

/// A white SVG canvas of nominal size `size` with a title; returns the area below the title.
/// A second line of `title` (after a newline) is drawn smaller, in grey, below the first: the
/// caption saying which runs and scenarios the figure draws.
pub(crate) fn titled_canvas<'a>(
    svg: &'a mut String,
    size: (u32, u32),
    title: &str,
) -> Result<Area<'a>> {
    let root = SVGBackend::with_string(svg, (pxu(size.0), pxu(size.1))).into_drawing_area();
    root.fill(&WHITE)?;
    let (main, caption) = title.split_once('\n').unwrap_or((title, ""));
    let area = root.titled(main, text_style(20.0))?;
    if caption.is_empty() {
        return Ok(area);
    }
    Ok(area.titled(caption, text_style(14.0).color(&CAPTION_COLOR))?)
}

/// The SVG's declared size made nominal (its viewBox keeps the drawn size, see [`SCALE`]).
fn nominal_size(svg: &mut String) {
    let Some(end) = svg.find('>') else { return };
    let head = &svg[..end];
    let attr = |name: &str| -> Option<(usize, usize, u32)> {
        let start = head.find(&format!(" {name}=\""))? + name.len() + 3;
        let len = head[start..].find('"')?;
        Some((start, start + len, head[start..start + len].parse().ok()?))
    };
    let (Some(w), Some(h)) = (attr("width"), attr("height")) else {
        return;
    };
    // The later attribute first, so that the earlier one's offsets stay valid.
    let (first, second) = if w.0 < h.0 { (w, h) } else { (h, w) };
    for (a, b, v) in [second, first] {
        svg.replace_range(a..b, &(v / SCALE).to_string());
    }
}

pub fn finish(area: &Area) -> Result<()> {
    area.present().map_err(|e| anyhow::anyhow!("{e}"))
}

/// A failure to draw or write a figure (not bad input): exit code 1.
#[derive(Debug)]
pub(crate) struct DrawError(pub String);

impl std::fmt::Display for DrawError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DrawError {}

pub(crate) fn draw_error(file: &Path, e: anyhow::Error) -> anyhow::Error {
    anyhow::Error::new(DrawError(format!("drawing {}: {e:#}", file.display())))
}

/// `text` with the characters XML gives a meaning escaped.
fn xml_text(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

thread_local! {
    /// The folder the figures being drawn come from ([`drawing_from`]).
    static DRAWN_FROM: std::cell::RefCell<Option<std::path::PathBuf>> =
        const { std::cell::RefCell::new(None) };
}

/// Names `dir` as the folder the figures written by `f` draw (a run, an evaluation, a
/// comparison, a sweep): their provenance records its inputs, config, scenarios and mismatch.
pub(crate) fn drawing_from<R>(dir: &Path, f: impl FnOnce() -> R) -> R {
    let before = DRAWN_FROM.with(|d| d.replace(Some(dir.to_path_buf())));
    let out = f();
    DRAWN_FROM.with(|d| *d.borrow_mut() = before);
    out
}

/// This command's provenance for a figure, with what its folder's own records (its
/// provenance.json, and for a run also its evaluation's) say was drawn: the input runs and
/// their checkpoints' hashes, the config, the scenario set and the mismatch.
fn figure_record() -> Provenance {
    use crate::experiment::io::{layout::PROVENANCE, provenance};
    let mut record = Provenance::now("figure");
    let Some(mut dir) = DRAWN_FROM.with(|d| d.borrow().clone()) else {
        return record;
    };
    if dir.is_file()
        && let Some(parent) = dir.parent()
    {
        dir = parent.to_path_buf();
    }
    for file in [dir.join("eval").join(PROVENANCE), dir.join(PROVENANCE)] {
        if let Some(src) = provenance::read(&file) {
            if record.inputs.is_empty() {
                record.inputs = src.inputs;
            }
            record.config = record.config.or(src.config);
            record.scenarios = record.scenarios.or(src.scenarios);
            record.mismatch = record.mismatch.or(src.mismatch);
        }
    }
    record
}

/// Writes an SVG atomically, marked as rpb's; an existing file of that name is replaced only
/// if it is one of rpb's figures.
pub(crate) fn write_svg(file: &Path, mut svg: String) -> Result<()> {
    nominal_size(&mut svg);
    if let Ok(current) = std::fs::read(file)
        && !crate::experiment::io::schema::is_rpb_svg(&current)
    {
        anyhow::bail!(
            "{} exists and is not a figure rpb drew: it was left alone (pass another --out)",
            file.display()
        );
    }
    if let Some(end) = svg.find('>') {
        // rpb's mark, then what drew the figure: a line a viewer shows as the description,
        // and the full provenance record (version, commit, command, date) as JSON.
        let record = figure_record();
        svg.insert_str(
            end + 1,
            &format!(
                "\n{}\n<desc>{}</desc>\n<metadata id=\"rpb-provenance\">{}</metadata>",
                crate::experiment::io::schema::SVG_MARK,
                xml_text(&record.short()),
                xml_text(&record.to_json())
            ),
        );
    }
    crate::experiment::io::write_atomic(file, svg.as_bytes())
        .map_err(|e| anyhow::Error::new(DrawError(format!("{e:#}"))))
}

/// Axis-aligned box in data coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Bounds {
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Bounds {
    pub fn empty() -> Self {
        Bounds {
            x: (f64::INFINITY, f64::NEG_INFINITY),
            y: (f64::INFINITY, f64::NEG_INFINITY),
        }
    }

    pub fn include(&mut self, (x, y): (f64, f64), margin: f64) {
        if plottable(x) && plottable(y) {
            self.x = (self.x.0.min(x - margin), self.x.1.max(x + margin));
            self.y = (self.y.0.min(y - margin), self.y.1.max(y + margin));
        }
    }

    /// Pads by 6 % of the larger side, at least 0.5 (an empty box becomes [−1, 1]²).
    pub(crate) fn padded(self) -> Self {
        if !(self.x.0 <= self.x.1 && self.y.0 <= self.y.1) {
            return Bounds {
                x: (-1.0, 1.0),
                y: (-1.0, 1.0),
            };
        }
        let pad = (0.06 * (self.x.1 - self.x.0).max(self.y.1 - self.y.0)).max(0.5);
        Bounds {
            x: (self.x.0 - pad, self.x.1 + pad),
            y: (self.y.0 - pad, self.y.1 + pad),
        }
    }

    /// Widens the short side so that one unit is as many pixels on both axes.
    pub(crate) fn fit_aspect(self, (width, height): (u32, u32)) -> Self {
        let (w, h) = (self.x.1 - self.x.0, self.y.1 - self.y.0);
        let units_per_pixel = (w / width.max(1) as f64).max(h / height.max(1) as f64);
        let grow = |(lo, hi): (f64, f64), pixels: u32| {
            let extra = (units_per_pixel * pixels as f64 - (hi - lo)) / 2.0;
            (lo - extra, hi + extra)
        };
        Bounds {
            x: grow(self.x, width),
            y: grow(self.y, height),
        }
    }
}

/// Lower and upper end of the finite values, padded by `pad` of the span; a flat or empty
/// series gets a unit span.
pub(crate) fn value_range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| plottable(*v))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * hi.abs().max(1.0) {
        return (lo - 0.5, hi + 0.5);
    }
    let span = hi - lo;
    (lo - pad * span, hi + pad * span)
}

/// The points with both coordinates finite (empty CSV cells read as NaN and are skipped).
pub fn finite(points: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    points
        .filter(|p| plottable(p.0) && plottable(p.1))
        .collect()
}

/// Finite and below 10³⁰⁰ in magnitude: an axis over larger values overflows (its span is
/// not finite), so they are left out like NaN.
pub(crate) fn plottable(v: f64) -> bool {
    v.is_finite() && v.abs() <= 1e300
}

/// Vertices of a five-pointed star of nominal outer radius `size` pixels, centred on (0, 0),
/// in drawn pixels.
pub(crate) fn star(size: f64) -> Vec<(i32, i32)> {
    let size = size * SCALE as f64;
    (0..10)
        .map(|k| {
            let r = if k % 2 == 0 { size } else { 0.45 * size };
            let angle = std::f64::consts::PI * (k as f64 / 5.0 - 0.5);
            (
                (r * angle.cos()).round() as i32,
                (r * angle.sin()).round() as i32,
            )
        })
        .collect()
}

/// Points of an ellipse with semi-axes `(a, b)` around `center`, in data coordinates.
pub(crate) fn ellipse(center: (f64, f64), (a, b): (f64, f64)) -> Vec<(f64, f64)> {
    (0..72)
        .map(|k| {
            let angle = std::f64::consts::TAU * k as f64 / 72.0;
            (center.0 + a * angle.cos(), center.1 + b * angle.sin())
        })
        .collect()
}

/// A legend symbol, drawn in pixel coordinates by [`draw_legend`].
#[derive(Clone, Copy, Debug)]
pub(crate) enum Mark {
    Line(RGBColor),
    Dot(RGBColor),
    Star(RGBColor),
    Disc(RGBAColor),
}

/// Draws a legend symbol centred at (x, y), in drawn pixels.
pub(crate) fn draw_mark(area: &Area, mark: Mark, (x, y): (i32, i32)) -> Result<()> {
    match mark {
        Mark::Line(color) => {
            area.draw(&PathElement::new(
                vec![(x - px(12), y), (x + px(12), y)],
                color.stroke_width(pxu(3)),
            ))?;
        }
        Mark::Dot(color) => {
            area.draw(&Circle::new((x, y), px(5), color.filled()))?;
            area.draw(&Circle::new((x, y), px(5), BLACK.stroke_width(pxu(1))))?;
        }
        Mark::Star(color) => {
            let points: Vec<(i32, i32)> = star(8.0).iter().map(|p| (x + p.0, y + p.1)).collect();
            area.draw(&Polygon::new(points.clone(), color.filled()))?;
            area.draw(&PathElement::new(
                closed(points),
                BLACK.stroke_width(pxu(1)),
            ))?;
        }
        Mark::Disc(color) => {
            area.draw(&Circle::new((x, y), px(9), color.filled()))?;
        }
    }
    Ok(())
}

pub fn closed<T: Copy>(mut points: Vec<T>) -> Vec<T> {
    if let Some(&first) = points.first() {
        points.push(first);
    }
    points
}

/// A column of symbol + label entries starting near the top of `area`.
pub(crate) fn draw_legend(area: &Area, entries: &[(Mark, String)]) -> Result<()> {
    let style = text_style(15.0).pos(Pos::new(HPos::Left, VPos::Center));
    for (i, (mark, label)) in entries.iter().enumerate() {
        let y = px(60 + 26 * i as i32);
        draw_mark(area, *mark, (px(20), y))?;
        area.draw(&Text::new(label.clone(), (px(40), y), style.clone()))?;
    }
    Ok(())
}

/// Light grid, tick labels without trailing zeros, axis descriptions.
pub(crate) fn draw_mesh<Y>(chart: &mut Chart<Y>, x_desc: &str, y_desc: &str) -> Result<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    draw_mesh_with(chart, x_desc, y_desc, &|v| format_tick(*v), &|v| {
        format_tick(*v)
    })
}

/// [`draw_mesh`] with the tick labels written by `x_tick` and `y_tick`: the one place the
/// figures' grid, axes and label sizes are set.
pub(crate) fn draw_mesh_with<Y>(
    chart: &mut Chart<Y>,
    x_desc: &str,
    y_desc: &str,
    x_tick: &dyn Fn(&f64) -> String,
    y_tick: &dyn Fn(&f64) -> String,
) -> Result<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_label_formatter(x_tick)
        .y_label_formatter(y_tick)
        .x_desc(x_desc)
        .y_desc(y_desc)
        .bold_line_style(GRID_COLOR.stroke_width(pxu(1)))
        .light_line_style(TRANSPARENT)
        .axis_style(BLACK.mix(0.7).stroke_width(pxu(1)))
        .set_all_tick_mark_size(px(4))
        .label_style(text_style(14.0))
        .axis_desc_style(text_style(16.0))
        .draw()?;
    Ok(())
}

/// A chart's frame: light grid, ticks, descriptions, at the drawing scale (log axes too).
pub(crate) fn chart_builder<'a, 'b>(
    area: &'a Area<'b>,
    y_label: u32,
) -> ChartBuilder<'a, 'b, SVGBackend<'b>> {
    let mut b = ChartBuilder::on(area);
    b.margin(px(14))
        .x_label_area_size(pxu(44))
        .y_label_area_size(pxu(y_label));
    b
}

/// The series-label box (legend) of a chart, upper right.
pub(crate) fn draw_series_legend<Y>(chart: &mut Chart<Y>) -> Result<()>
where
    Y: Ranged<ValueType = f64>,
{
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

/// Tick text: plain decimals for ordinary magnitudes, scientific notation otherwise.
pub(crate) fn format_tick(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-2..1e5).contains(&a) {
        format!("{v:.0e}")
    } else {
        let text = format!("{v:.3}");
        let text = text.trim_end_matches('0').trim_end_matches('.');
        if text == "-0" {
            "0".to_owned()
        } else {
            text.to_owned()
        }
    }
}

/// Four significant digits (like `%.4g`), scientific notation for very large or small values.
pub(crate) fn format_value(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e6).contains(&a) {
        return format!("{v:.3e}");
    }
    let magnitude = if a == 0.0 {
        0
    } else {
        a.log10().floor() as i32
    };
    let decimals = (3 - magnitude).clamp(0, 6) as usize;
    format!("{v:.decimals$}")
}
