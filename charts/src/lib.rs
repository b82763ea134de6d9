//! Charts for bricklay's reports: one small description of a figure — panels
//! of line, marker and step series with titled axes, ticks, a legend and
//! labelled reference lines — drawn by [`plotters`] as a PNG and an SVG.
//!
//! Why a description instead of plotters calls at each site: every figure of
//! the project (training losses, per-task success, error histograms, the design
//! space, episode lengths) gets the same fonts, palette, layout and legend
//! rules, and the output is a pure function of the description:
//!
//! * the font is embedded ([`FONT`], DejaVu Sans cut to the characters used),
//!   so nothing depends on the machine's fonts, and the same figure gives the
//!   same PNG bytes on every machine;
//! * the SVG keeps every text as a `<text>` element, so tests (and readers) can
//!   check titles, axis labels, tick labels and legend entries as text.
//!
//! ```
//! use bricklay_charts::{svg_texts, Figure, Panel, Series};
//! let mut panel = Panel::new("Loss", "epoch", "loss");
//! panel.series.push(Series::line("meta", 0, vec![(1.0, 0.9), (2.0, 0.5), (3.0, 0.4)]));
//! panel.v_marks.push((2.0, "best".into()));
//! let figure = Figure::new("Training", vec![panel], 1);
//! let drawn = figure.render().unwrap();
//! assert!(svg_texts(&drawn.svg).contains(&"epoch".to_string()));
//! assert!(drawn.png.starts_with(b"\x89PNG"));
//! ```

#![deny(missing_docs)]

pub mod strip;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontStyle;

/// The embedded font (DejaVu Sans, a subset; see `fonts/README.md`).
pub const FONT: &[u8] = include_bytes!("../fonts/DejaVuSans-subset.ttf");

/// The series colours, in order (tab10's first six): blue, orange, green, red,
/// purple, brown; then grey.
pub const PALETTE: [[u8; 3]; 7] =
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75], [127, 127, 127]];

/// The colour of series `k` ([`PALETTE`], cycling).
pub fn colour(k: usize) -> [u8; 3] {
    PALETTE[k % PALETTE.len()]
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// A line through the points, in order.
    Line,
    /// A marker (a filled circle) at each point.
    Markers,
    /// Both.
    LineMarkers,
    /// A histogram outline: the points are bin edges and counts, `(edge, count)`
    /// for each bin's left edge, the last point closing the last bin.
    Steps,
}

/// One series of a panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend entry (empty: not in the legend).
    pub label: String,
    /// RGB.
    pub colour: [u8; 3],
    /// How it is drawn.
    pub style: Style,
    /// Points in data coordinates; non-finite ones are left out.
    pub points: Vec<(f64, f64)>,
    /// Marker radius (pixels).
    pub marker_size: u32,
}

impl Series {
    fn new(label: &str, k: usize, style: Style, points: Vec<(f64, f64)>) -> Self {
        Self { label: label.into(), colour: colour(k), style, points, marker_size: 3 }
    }
    /// A line in the palette's colour `k`.
    pub fn line(label: &str, k: usize, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, k, Style::Line, points)
    }
    /// Markers in the palette's colour `k`.
    pub fn markers(label: &str, k: usize, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, k, Style::Markers, points)
    }
    /// A line with markers in the palette's colour `k`.
    pub fn line_markers(label: &str, k: usize, points: Vec<(f64, f64)>) -> Self {
        Self::new(label, k, Style::LineMarkers, points)
    }
    /// A histogram outline of `values` in `bins` equal bins over `range`
    /// (values outside it go to the first or last bin), in colour `k`.
    pub fn histogram(label: &str, k: usize, values: &[f64], range: (f64, f64), bins: usize) -> Self {
        let bins = bins.max(1);
        let width = (range.1 - range.0) / bins as f64;
        let mut counts = vec![0usize; bins];
        for &v in values.iter().filter(|v| v.is_finite()) {
            let b = ((v - range.0) / width).floor();
            counts[(b.max(0.0) as usize).min(bins - 1)] += 1;
        }
        let mut points: Vec<(f64, f64)> =
            counts.iter().enumerate().map(|(b, &n)| (range.0 + b as f64 * width, n as f64)).collect();
        points.push((range.1, counts.last().copied().unwrap_or(0) as f64));
        Self::new(label, k, Style::Steps, points)
    }
}

/// An axis: its range (default: the data's, padded) and whether it is
/// logarithmic (base 10; non-positive values are left out).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Axis {
    /// The range shown; `None`: from the data.
    pub range: Option<(f64, f64)>,
    /// Log scale.
    pub log: bool,
    /// Labels at integer positions instead of numbers (e.g. task indices at
    /// positions 0, 1, …); empty: numeric ticks.
    pub tick_labels: Vec<String>,
}

/// One panel: a titled plot with labelled axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Drawn above the plot.
    pub title: String,
    /// The x axis title, with its unit.
    pub x_label: String,
    /// The y axis title, with its unit.
    pub y_label: String,
    /// The x axis.
    pub x: Axis,
    /// The y axis.
    pub y: Axis,
    /// The series, drawn in order.
    pub series: Vec<Series>,
    /// Vertical reference lines `(x, label)`, dashed red, labelled at the top.
    pub v_marks: Vec<(f64, String)>,
    /// Horizontal reference lines `(y, label)`, dashed red, labelled at the left.
    pub h_marks: Vec<(f64, String)>,
    /// Name the vertical marks in the legend (a dashed red entry each) instead
    /// of beside the lines, where the legend would cover them.
    pub marks_in_legend: bool,
    /// Empty room kept at the right of the data for the legend, as a fraction
    /// of the x range (0: none; the legend may then cover data).
    pub legend_room: f64,
}

impl Panel {
    /// An empty panel.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x: Axis::default(),
            y: Axis::default(),
            series: Vec::new(),
            v_marks: Vec::new(),
            h_marks: Vec::new(),
            marks_in_legend: false,
            legend_room: 0.0,
        }
    }
}

/// A figure: a title over a grid of panels.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Drawn at the top.
    pub title: String,
    /// The panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row.
    pub columns: usize,
    /// Size of one panel (pixels).
    pub panel_size: (u32, u32),
}

/// A figure drawn both ways.
#[derive(Debug, Clone, PartialEq)]
pub struct Drawn {
    /// PNG bytes (RGB, 8 bit).
    pub png: Vec<u8>,
    /// SVG text.
    pub svg: String,
}

/// A figure that could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum ChartError {
    /// plotters refused the figure (the message names what).
    #[error("drawing the chart: {0}")]
    Draw(String),
    /// A file could not be written (the error names it).
    #[error(transparent)]
    Write(#[from] bricklay_schema::SchemaError),
}

const TITLE_PX: u32 = 34;

impl Figure {
    /// A figure of `panels`, `columns` per row, 480 × 320 pixels each.
    pub fn new(title: &str, panels: Vec<Panel>, columns: usize) -> Self {
        Self { title: title.into(), panels, columns: columns.max(1), panel_size: (480, 320) }
    }

    /// The figure's size in pixels.
    pub fn size(&self) -> (u32, u32) {
        let rows = self.panels.len().div_ceil(self.columns).max(1) as u32;
        let cols = self.columns.min(self.panels.len().max(1)) as u32;
        (cols * self.panel_size.0, rows * self.panel_size.1 + TITLE_PX)
    }

    /// The PNG and the SVG of the figure.
    pub fn render(&self) -> Result<Drawn, ChartError> {
        register_font()?;
        let (w, h) = self.size();
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            self.draw(&root)?;
            root.present().map_err(draw_error)?;
        }
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
            self.draw(&root)?;
            root.present().map_err(draw_error)?;
        }
        let image = image::RgbImage::from_raw(w, h, rgb).ok_or_else(|| ChartError::Draw("buffer size".into()))?;
        let mut png = Vec::new();
        image
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .map_err(|e| ChartError::Draw(e.to_string()))?;
        Ok(Drawn { png, svg })
    }

    /// Writes the PNG to `png` and the SVG beside it (`.svg` for `.png`), each
    /// to a temporary name first and renamed when complete; returns both paths.
    pub fn write(&self, png: &Path) -> Result<[PathBuf; 2], ChartError> {
        let drawn = self.render()?;
        let svg = png.with_extension("svg");
        bricklay_schema::files::write_atomic(png, &drawn.png)?;
        bricklay_schema::files::write_atomic(&svg, drawn.svg.as_bytes())?;
        Ok([png.to_path_buf(), svg])
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), ChartError> {
        root.fill(&WHITE).map_err(draw_error)?;
        let body = root.titled(&self.title, ("sans-serif", 20).into_font().color(&BLACK)).map_err(draw_error)?;
        let rows = self.panels.len().div_ceil(self.columns).max(1);
        let cols = self.columns.min(self.panels.len().max(1));
        for (panel, area) in self.panels.iter().zip(body.split_evenly((rows, cols))) {
            draw_panel(panel, &area)?;
        }
        Ok(())
    }
}

fn draw_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> ChartError {
    ChartError::Draw(e.to_string())
}

fn register_font() -> Result<(), ChartError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
                .map_err(|_| "the embedded font is not a valid TrueType font".to_string())
        })
        .clone()
        .map_err(ChartError::Draw)
}

/// Maps a value to plot coordinates (log10 on a log axis).
fn to_plot(v: f64, log: bool) -> Option<f64> {
    match (v.is_finite(), log) {
        (false, _) => None,
        (true, true) => (v > 0.0).then(|| v.log10()),
        (true, false) => Some(v),
    }
}

/// The shown range of an axis: its own, or the data's with 5 % padding (a
/// degenerate range is widened to ±1, or ±10 % of the value).
fn plot_range(axis: &Axis, values: impl Iterator<Item = f64>) -> (f64, f64) {
    if let Some((a, b)) = axis.range {
        if let (Some(a), Some(b)) = (to_plot(a, axis.log), to_plot(b, axis.log)) {
            if a < b {
                return (a, b);
            }
        }
    }
    let (lo, hi) = values
        .filter_map(|v| to_plot(v, axis.log))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let d = if lo.abs() > 1e-12 { lo.abs() * 0.1 } else { 1.0 };
        return (lo - d, hi + d);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// A tick label: 3 significant digits, no trailing zeros, `−` for minus.
pub fn format_tick(v: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    // Ticks at zero come out of the tick arithmetic as ±1e-17 and the like.
    if v.abs() < 1e-12 {
        return "0".into();
    }
    let magnitude = v.abs().log10().floor() as i32;
    let text = if !(-3..5).contains(&magnitude) {
        format!("{v:.1e}")
    } else {
        let decimals = (2 - magnitude).max(0) as usize;
        let s = format!("{v:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    text.replace('-', "−")
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

const MARK: RGBColor = RGBColor(214, 39, 40);

/// The x and y ranges a panel is drawn over (in plot coordinates: log10 on a log axis).
fn panel_ranges(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let xs = panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let xs = xs.chain(panel.v_marks.iter().map(|m| m.0));
    let mut x_range = plot_range(&panel.x, xs);
    if !panel.x.tick_labels.is_empty() {
        x_range = (-0.5, panel.x.tick_labels.len() as f64 - 0.5);
    }
    x_range.1 += panel.legend_room.max(0.0) * (x_range.1 - x_range.0);
    let ys = panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let ys = ys.chain(panel.h_marks.iter().map(|m| m.0));
    let ys: Vec<f64> = ys.collect();
    let mut y_range = plot_range(&panel.y, ys.iter().copied());
    // Histograms and bars stand on 0.
    if panel.series.iter().any(|s| s.style == Style::Steps) && panel.y.range.is_none() && !panel.y.log {
        y_range.0 = 0.0;
    }
    (x_range, y_range)
}

/// A panel's chart: two linear axes over plot coordinates.
type PanelChart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

fn draw_panel<DB: DrawingBackend>(panel: &Panel, area: &DrawingArea<DB, Shift>) -> Result<(), ChartError> {
    let (x_range, y_range) = panel_ranges(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 15).into_font().color(&BLACK))
        .margin(8)
        .margin_right(16)
        .x_label_area_size(38)
        .y_label_area_size(56)
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
        .map_err(draw_error)?;
    let (x_log, y_log) = (panel.x.log, panel.y.log);
    let tick_labels = &panel.x.tick_labels;
    let x_format = |v: &f64| -> String {
        if !tick_labels.is_empty() {
            let k = v.round();
            return if (v - k).abs() < 1e-6 && k >= 0.0 {
                tick_labels.get(k as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            };
        }
        format_tick(if x_log { 10f64.powf(*v) } else { *v })
    };
    let y_format = |v: &f64| format_tick(if y_log { 10f64.powf(*v) } else { *v });
    let x_ticks = if tick_labels.is_empty() { 8 } else { tick_labels.len().min(40) };
    let label_style = ("sans-serif", 12).into_font().color(&BLACK);
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .x_labels(x_ticks)
        .y_labels(6)
        .x_label_formatter(&x_format)
        .y_label_formatter(&y_format)
        .label_style(label_style.clone())
        .axis_desc_style(("sans-serif", 13).into_font().color(&BLACK))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(draw_error)?;
    let mut legend = draw_series(panel, &mut chart)?;
    legend |= draw_marks(panel, &mut chart, x_range, y_range)?;
    if legend {
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 11).into_font().color(&BLACK))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(draw_error)?;
    }
    Ok(())
}

/// A panel's series (lines, markers, steps); whether any went into the legend.
fn draw_series<DB: DrawingBackend>(panel: &Panel, chart: &mut PanelChart<'_, DB>) -> Result<bool, ChartError> {
    let (x_log, y_log) = (panel.x.log, panel.y.log);
    let at = |p: &(f64, f64)| Some((to_plot(p.0, x_log)?, to_plot(p.1, y_log)?));
    let mut legend = false;
    for s in &panel.series {
        let c = rgb(s.colour);
        let pts: Vec<(f64, f64)> = s.points.iter().filter_map(at).collect();
        let line = matches!(s.style, Style::Line | Style::LineMarkers);
        let markers = matches!(s.style, Style::Markers | Style::LineMarkers);
        let labelled = !s.label.is_empty();
        if markers {
            let r = s.marker_size;
            let drawn =
                chart.draw_series(pts.iter().map(|&p| Circle::new(p, r, c.mix(0.75).filled()))).map_err(draw_error)?;
            if labelled && !line {
                legend = true;
                drawn.label(&s.label).legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
            }
        }
        let path = match s.style {
            Style::Steps => pts.windows(2).flat_map(|w| [(w[0].0, w[0].1), (w[1].0, w[0].1)]).collect(),
            _ if line => pts,
            _ => continue,
        };
        let drawn = chart.draw_series(LineSeries::new(path, c.stroke_width(2))).map_err(draw_error)?;
        if labelled {
            legend = true;
            drawn.label(&s.label).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
    }
    Ok(legend)
}

/// A panel's vertical and horizontal marks (dashed lines with their labels,
/// or legend entries); whether any went into the legend.
fn draw_marks<DB: DrawingBackend>(
    panel: &Panel,
    chart: &mut PanelChart<'_, DB>,
    x_range: (f64, f64),
    y_range: (f64, f64),
) -> Result<bool, ChartError> {
    let (x_log, y_log) = (panel.x.log, panel.y.log);
    let mut legend = false;
    let mark_font = ("sans-serif", 11).into_font().color(&MARK);
    // Labels of vertical marks one line apart (neighbouring marks do not
    // overwrite each other), to the left of the line in the right half.
    let mid = 0.5 * (x_range.0 + x_range.1);
    for (k, (x, label)) in panel.v_marks.iter().enumerate() {
        let Some(x) = to_plot(*x, x_log) else { continue };
        chart
            .draw_series(DashedLineSeries::new(vec![(x, y_range.0), (x, y_range.1)], 5, 4, MARK.stroke_width(1)))
            .map_err(draw_error)?;
        if panel.marks_in_legend {
            // An invisible segment carries the legend entry.
            legend = true;
            chart
                .draw_series(LineSeries::new(vec![(x, y_range.0), (x, y_range.0)], MARK.stroke_width(1)))
                .map_err(draw_error)?
                .label(label)
                .legend(move |(x, y)| {
                    plotters::element::DashedPathElement::new(
                        vec![(x, y), (x + 20, y)].into_iter(),
                        5,
                        4,
                        MARK.stroke_width(1),
                    )
                });
            continue;
        }
        let top = y_range.1 - (0.02 + 0.06 * k as f64) * (y_range.1 - y_range.0);
        let anchor = if x > mid { HPos::Right } else { HPos::Left };
        let font = mark_font.clone().pos(Pos::new(anchor, VPos::Top));
        let x = x + if x > mid { -0.005 } else { 0.005 } * (x_range.1 - x_range.0);
        chart.draw_series(std::iter::once(Text::new(label.clone(), (x, top), font))).map_err(draw_error)?;
    }
    for (y, label) in &panel.h_marks {
        let Some(y) = to_plot(*y, y_log) else { continue };
        chart
            .draw_series(DashedLineSeries::new(vec![(x_range.0, y), (x_range.1, y)], 5, 4, MARK.stroke_width(1)))
            .map_err(draw_error)?;
        let left = x_range.0 + 0.01 * (x_range.1 - x_range.0);
        chart
            .draw_series(std::iter::once(Text::new(label.clone(), (left, y), mark_font.clone())))
            .map_err(draw_error)?;
    }
    Ok(legend)
}

/// The contents of every `<text>` element of an SVG, in order, trimmed, with
/// the five XML entities decoded (for tests of what a figure says).
pub fn svg_texts(svg: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find("<text") {
        rest = &rest[i..];
        let Some(open_end) = rest.find('>') else { break };
        let Some(close) = rest.find("</text>") else { break };
        if close > open_end {
            let text = rest[open_end + 1..close].trim();
            out.push(
                text.replace("&lt;", "<")
                    .replace("&gt;", ">")
                    .replace("&quot;", "\"")
                    .replace("&apos;", "'")
                    .replace("&amp;", "&"),
            );
        }
        rest = &rest[close + "</text>".len()..];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Figure {
        let mut a = Panel::new("(a) losses", "epoch", "loss (log scale)");
        a.y.log = true;
        a.series.push(Series::line_markers("meta-loss", 0, vec![(1.0, 2.0), (2.0, 0.5), (3.0, 0.05)]));
        a.series.push(Series::line("val query", 6, vec![(1.0, 2.5), (2.0, 0.8), (3.0, f64::NAN)]));
        a.v_marks.push((2.0, "best val: epoch 2".into()));
        let mut b = Panel::new("(b) errors", "position error (mm)", "rollouts");
        b.series.push(Series::histogram("maml", 0, &[1.0, 2.0, 30.0, 45.0, 70.0], (0.0, 85.0), 17));
        b.v_marks.push((42.5, "strict 42.5 mm".into()));
        b.h_marks.push((1.0, "one".into()));
        let mut c = Panel::new("(c) tasks", "test task", "success");
        c.x.tick_labels = vec!["380".into(), "381".into(), "395".into()];
        c.y.range = Some((-0.1, 1.1));
        c.series.push(Series::markers("rollouts", 1, vec![(0.0, 1.0), (1.0, 0.0), (2.0, 1.0)]));
        Figure::new("A <test> & figure", vec![a, b, c], 2)
    }

    #[test]
    fn the_svg_says_what_the_figure_shows() {
        let drawn = sample().render().unwrap();
        let texts = svg_texts(&drawn.svg);
        for want in [
            "A <test> & figure",
            "(a) losses",
            "epoch",
            "loss (log scale)",
            "meta-loss",
            "val query",
            "best val: epoch 2",
            "position error (mm)",
            "rollouts",
            "strict 42.5 mm",
            "one",
            "maml",
            "380",
            "395",
        ] {
            assert!(texts.iter().any(|t| t == want), "{want:?} not among {texts:?}");
        }
        // Numeric ticks: the log axis is labelled in data units (0.1, 1 lie in 0.05..2.5).
        assert!(texts.iter().any(|t| t == "1") && texts.iter().any(|t| t == "0.1"), "{texts:?}");
        // Task ticks only at integer positions: no stray labels between tasks.
        assert_eq!(texts.iter().filter(|t| *t == "381").count(), 1, "{texts:?}");
    }

    #[test]
    fn the_png_is_the_same_bytes_every_time_and_has_the_figure_size() {
        let f = sample();
        let (a, b) = (f.render().unwrap(), f.render().unwrap());
        assert_eq!(a.png, b.png);
        assert_eq!(a.svg, b.svg);
        let img = image::load_from_memory(&a.png).unwrap();
        assert_eq!((img.width(), img.height()), f.size());
        assert_eq!(f.size(), (960, 2 * 320 + TITLE_PX));
        // Text is drawn into the PNG: the title row is not blank.
        let rgb = img.to_rgb8();
        let dark = (0..f.size().0)
            .flat_map(|x| (0..TITLE_PX).map(move |y| (x, y)))
            .filter(|&(x, y)| rgb.get_pixel(x, y).0[0] < 100);
        assert!(dark.count() > 50);
    }

    #[test]
    fn writing_puts_the_svg_beside_the_png() {
        let dir = tempfile::tempdir().unwrap();
        let [png, svg] = sample().write(&dir.path().join("fig.png")).unwrap();
        assert_eq!(svg, dir.path().join("fig.svg"));
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        assert!(std::fs::read_to_string(&svg).unwrap().starts_with("<svg"));
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "no temporary left: {names:?}");
    }

    #[test]
    fn histograms_count_every_value_once_and_ticks_read_well() {
        let s = Series::histogram("", 0, &[-5.0, 0.0, 0.5, 1.0, 9.9, 10.0, 50.0, f64::NAN], (0.0, 10.0), 10);
        assert_eq!(s.points.len(), 11);
        assert_eq!(s.points.iter().take(10).map(|p| p.1).sum::<f64>(), 7.0);
        assert_eq!((s.points[0].1, s.points[1].1, s.points[9].1), (3.0, 1.0, 3.0));
        assert_eq!(format_tick(0.5), "0.5");
        assert_eq!(format_tick(-42.5), "−42.5");
        assert_eq!(format_tick(1200.0), "1200");
        assert_eq!(format_tick(0.0316), "0.0316");
        assert_eq!(format_tick(0.0), "0");
        assert_eq!(format_tick(-1.4e-17), "0");
    }
}
