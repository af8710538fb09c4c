//! PNG figures of recorded runs, in the spirit of the paper's figures: one panel per control area,
//! several runs (e.g. GITSMC and PI) overlaid with a legend naming each run's controller.
//!
//! Long series are decimated per pixel column before drawing (first, minimum, maximum and last
//! sample of every column are kept, in time order), so spikes and sliding-mode chattering stay
//! visible while a 40,001-sample run draws only a few thousand points per line.
//!
//! Text uses the DejaVu Sans font embedded in the binary; no system font lookup is done.

use std::error::Error as StdError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plant_node::model::{state_index, STATE_DIM};
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::register_font;

use crate::trace::{AreaTrace, RunTrace};

/// Width of every figure in pixels.
pub const PLOT_WIDTH: u32 = 1400;
/// Height of every figure in pixels.
pub const PLOT_HEIGHT: u32 = 900;

/// File names written by [`write_plots`], in the order they are returned.
pub const PLOT_FILES: [&str; 4] = [
    "disturbances.png",
    "frequency.png",
    "tie_line.png",
    "command.png",
];

const FONT_FAMILY: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Line colours, by trace index (the first trace always gets the first colour, in every file).
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),  // blue
    RGBColor(214, 39, 40),   // red
    RGBColor(44, 160, 44),   // green
    RGBColor(255, 127, 14),  // orange
    RGBColor(148, 103, 189), // purple
    RGBColor(140, 86, 75),   // brown
    RGBColor(227, 119, 194), // pink
    RGBColor(127, 127, 127), // grey
    RGBColor(188, 189, 34),  // olive
    RGBColor(23, 190, 207),  // cyan
];

/// Colours of the load, PV input and wind input lines of `disturbances.png`.
const DISTURBANCE_COLOURS: [RGBColor; 3] = [
    RGBColor(40, 40, 40),  // load: near black
    RGBColor(230, 159, 0), // PV: amber
    RGBColor(0, 140, 160), // wind: teal
];

/// Height of the figure header holding the title and the legend.
const HEADER_PX: u32 = 76;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("no traces to plot")]
    NoTraces,
    #[error("trace {index} (controller `{controller}`) has no samples")]
    EmptyTrace { index: usize, controller: String },
    #[error("no trace has any area to plot")]
    NoAreas,
    #[error("the embedded font could not be registered with plotters")]
    Font,
    #[error("cannot create plot directory {}: {source}", path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("drawing {} failed: {message}", path.display())]
    Draw { path: PathBuf, message: String },
}

/// Renders the standard figures of `traces` into `dir` (created if missing) and returns the paths
/// written, in [`PLOT_FILES`] order:
///
/// 1. `disturbances.png`: load, PV input and wind input per area (from the first trace);
/// 2. `frequency.png`: the frequency deviation of each area, every trace overlaid;
/// 3. `tie_line.png`: the tie-line power deviation of each area, every trace overlaid;
/// 4. `command.png`: the control command of each area, every trace overlaid.
///
/// Each trace gets the colour of its index in `traces` (consistently across files) and a legend
/// entry named after its `controller`. The first trace is the primary one (GITSMC in `compare`):
/// it is drawn last, on top, so the lines of the others (the PIs oscillate more) do not hide it. Existing files are overwritten. Traces may have different
/// lengths and area counts; one panel is drawn per area of the trace with the most areas, and a
/// series is cut at the shortest of its time and value vectors. Non-finite samples are left out
/// (the line is broken there).
pub fn write_plots(dir: &Path, traces: &[&RunTrace]) -> Result<Vec<PathBuf>, PlotError> {
    if traces.is_empty() {
        return Err(PlotError::NoTraces);
    }
    for (index, trace) in traces.iter().enumerate() {
        if trace.is_empty() {
            return Err(PlotError::EmptyTrace {
                index,
                controller: trace.controller.clone(),
            });
        }
    }
    let n_areas = traces.iter().map(|t| t.areas.len()).max().unwrap_or(0);
    if n_areas == 0 {
        return Err(PlotError::NoAreas);
    }
    ensure_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;

    let first = traces[0];
    let scenario = if first.scenario.is_empty() {
        String::new()
    } else {
        format!(" \u{2014} scenario {}", first.scenario)
    };
    let trace_legend: Vec<(String, RGBColor)> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| (legend_name(t, i), colour(i)))
        .collect();

    let mut written = Vec::with_capacity(PLOT_FILES.len());

    // 1. Disturbances, from the first trace.
    {
        let path = dir.join(PLOT_FILES[0]);
        let signals: [(&str, Disturbance); 3] = [
            ("load", |a| a.load_pu.as_slice()),
            ("PV input", |a| a.pv_input_pu.as_slice()),
            ("wind input", |a| a.wind_input_pu.as_slice()),
        ];
        let legend: Vec<(String, RGBColor)> = signals
            .iter()
            .zip(DISTURBANCE_COLOURS)
            .map(|((name, _), c)| (name.to_string(), c))
            .collect();
        let figure = Figure {
            title: format!(
                "Disturbances: load, PV and wind inputs{scenario} (from run {})",
                legend_name(first, 0)
            ),
            y_desc: "disturbance (pu)",
            legend: &legend,
            n_panels: first.areas.len().max(1),
        };
        render(&path, &figure, |area| {
            let Some(a) = first.areas.get(area) else {
                return Vec::new();
            };
            signals
                .iter()
                .zip(DISTURBANCE_COLOURS)
                .map(|((_, get), c)| Series {
                    time: &first.time_s,
                    values: Values::Slice(get(a)),
                    colour: c,
                })
                .collect()
        })?;
        written.push(path);
    }

    // 2.-4. One state or command per area, every trace overlaid.
    let overlays: [(usize, &str, &str, Signal); 3] = [
        (
            1,
            "Frequency deviation \u{0394}f",
            "df (pu)",
            Signal::State(state_index::FREQUENCY),
        ),
        (
            2,
            "Tie-line power deviation \u{0394}P_tie",
            "dP_tie (pu)",
            Signal::State(state_index::TIE_LINE),
        ),
        (3, "Control command \u{03bc}", "mu (pu)", Signal::Command),
    ];
    for (file, title, y_desc, signal) in overlays {
        let path = dir.join(PLOT_FILES[file]);
        let figure = Figure {
            title: format!("{title}{scenario}"),
            y_desc,
            legend: &trace_legend,
            n_panels: n_areas,
        };
        render(&path, &figure, |area| {
            traces
                .iter()
                .enumerate()
                .rev()
                .filter_map(|(i, t)| {
                    let a = t.areas.get(area)?;
                    Some(Series {
                        time: &t.time_s,
                        values: signal.values(a),
                        colour: colour(i),
                    })
                })
                .collect()
        })?;
        written.push(path);
    }

    Ok(written)
}

/// Registers the embedded font with plotters (once per process).
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

fn colour(index: usize) -> RGBColor {
    PALETTE[index % PALETTE.len()]
}

fn legend_name(trace: &RunTrace, index: usize) -> String {
    if trace.controller.is_empty() {
        format!("run {}", index + 1)
    } else {
        trace.controller.clone()
    }
}

/// Picks one disturbance input out of an area's trace.
type Disturbance = fn(&AreaTrace) -> &[f64];

/// Which per-area signal an overlay figure shows.
#[derive(Clone, Copy)]
enum Signal {
    State(usize),
    Command,
}

impl Signal {
    fn values(self, area: &AreaTrace) -> Values<'_> {
        match self {
            Signal::State(i) => Values::State(&area.states, i),
            Signal::Command => Values::Slice(&area.command_pu),
        }
    }
}

/// The y samples of one line.
#[derive(Clone, Copy)]
enum Values<'a> {
    Slice(&'a [f64]),
    State(&'a [[f64; STATE_DIM]], usize),
}

impl Values<'_> {
    fn len(&self) -> usize {
        match self {
            Values::Slice(v) => v.len(),
            Values::State(v, _) => v.len(),
        }
    }

    fn get(&self, k: usize) -> f64 {
        match self {
            Values::Slice(v) => v[k],
            Values::State(v, i) => v[k].get(*i).copied().unwrap_or(f64::NAN),
        }
    }
}

/// One line of a panel.
struct Series<'a> {
    time: &'a [f64],
    values: Values<'a>,
    colour: RGBColor,
}

impl Series<'_> {
    /// The (time, value) samples, cut at the shorter of the two vectors.
    fn points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        let n = self.time.len().min(self.values.len());
        (0..n).map(move |k| (self.time[k], self.values.get(k)))
    }
}

struct Figure<'a> {
    title: String,
    y_desc: &'a str,
    legend: &'a [(String, RGBColor)],
    n_panels: usize,
}

type BoxError = Box<dyn StdError>;

fn render<'a>(
    path: &Path,
    figure: &Figure<'_>,
    series_of_panel: impl Fn(usize) -> Vec<Series<'a>>,
) -> Result<(), PlotError> {
    draw_figure(path, figure, series_of_panel).map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn draw_figure<'a>(
    path: &Path,
    figure: &Figure<'_>,
    series_of_panel: impl Fn(usize) -> Vec<Series<'a>>,
) -> Result<(), BoxError> {
    let root = BitMapBackend::new(path, (PLOT_WIDTH, PLOT_HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(HEADER_PX);
    draw_header(&header, &figure.title, figure.legend)?;

    let n = figure.n_panels.max(1);
    let cols = grid_columns(n);
    let rows = n.div_ceil(cols);
    let panels = body.split_evenly((rows, cols));
    let (panel_w, panel_h) = panels[0].dim_in_pixel();
    let scale = panel_scale(panel_w, panel_h);
    // One y range for every panel: the areas are meant to be compared (which area swings most,
    // and by how much), and a reader of a paper figure compares panels by their lines, not by
    // reading each panel's tick labels. Per-panel ranges made area 1's +-0.02 look like the
    // others' +-0.04.
    let series: Vec<Vec<Series<'a>>> = (0..n).map(&series_of_panel).collect();
    let shared = ranges(series.iter().flatten());
    for (area, panel) in panels.iter().enumerate().take(n) {
        draw_panel(panel, area, figure.y_desc, &series[area], shared, scale)?;
    }
    root.present()?;
    Ok(())
}

/// Number of grid columns for `n` panels: ceil(sqrt(n)).
fn grid_columns(n: usize) -> usize {
    let mut cols = (n as f64).sqrt().ceil() as usize;
    while cols * cols < n {
        cols += 1;
    }
    while cols > 1 && (cols - 1) * (cols - 1) >= n {
        cols -= 1;
    }
    cols.max(1)
}

/// Text and margin scale for a panel of the given size (1 for a 2x2 grid at 1400x900).
fn panel_scale(w: u32, h: u32) -> f64 {
    (f64::from(w) / 700.0)
        .min(f64::from(h) / 412.0)
        .clamp(0.35, 1.0)
}

fn draw_header(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    legend: &[(String, RGBColor)],
) -> Result<(), BoxError> {
    let (w, _) = area.dim_in_pixel();
    let title_style = TextStyle::from((FONT_FAMILY, 26).into_font()).color(&BLACK);
    let (tw, _) = area.estimate_text_size(title, &title_style)?;
    area.draw_text(title, &title_style, (centre(w, tw), 10))?;

    let text_style = TextStyle::from((FONT_FAMILY, 18).into_font()).color(&BLACK);
    const SWATCH: i32 = 32;
    const GAP: i32 = 8;
    const SPACING: i32 = 28;
    let mut widths = Vec::with_capacity(legend.len());
    for (name, _) in legend {
        widths.push(area.estimate_text_size(name, &text_style)?.0 as i32);
    }
    let total: i32 = widths.iter().map(|tw| SWATCH + GAP + tw).sum::<i32>()
        + SPACING * (legend.len() as i32 - 1).max(0);
    let mut x = (w as i32 - total).max(0) / 2;
    let y = 50;
    for ((name, c), tw) in legend.iter().zip(widths) {
        area.draw(&PathElement::new(
            vec![(x, y), (x + SWATCH, y)],
            c.stroke_width(3),
        ))?;
        area.draw_text(name, &text_style, (x + SWATCH + GAP, y - 9))?;
        x += SWATCH + GAP + tw + SPACING;
    }
    Ok(())
}

fn centre(outer: u32, inner: u32) -> i32 {
    (outer as i32 - inner as i32).max(0) / 2
}

fn draw_panel(
    panel: &DrawingArea<BitMapBackend<'_>, Shift>,
    area: usize,
    y_desc: &str,
    series: &[Series<'_>],
    (x_range, y_range): ((f64, f64), (f64, f64)),
    scale: f64,
) -> Result<(), BoxError> {
    let px = |v: f64| (v * scale).round().max(1.0) as u32;
    let y_fmt = |v: &f64| format_tick(*v, y_range.1 - y_range.0);
    let x_fmt = |v: &f64| format_tick(*v, x_range.1 - x_range.0);

    let mut chart = ChartBuilder::on(panel)
        .caption(format!("Area {}", area + 1), (FONT_FAMILY, px(20.0)))
        .margin(px(10.0))
        .x_label_area_size(px(44.0))
        .y_label_area_size(px(86.0))
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .label_style((FONT_FAMILY, px(14.0)))
        .axis_desc_style((FONT_FAMILY, px(16.0)))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .x_labels(8)
        .y_labels(7)
        .bold_line_style(BLACK.mix(0.15))
        .light_line_style(BLACK.mix(0.05))
        .draw()?;

    let columns = chart.plotting_area().dim_in_pixel().0.max(1) as usize;
    for s in series {
        for segment in decimate(s.points(), x_range.0, x_range.1, columns) {
            chart.draw_series(LineSeries::new(segment, s.colour.stroke_width(1)))?;
        }
    }
    Ok(())
}

/// The x and y ranges covering every finite sample of `series`, padded so that neither is empty.
fn ranges<'s, 'a: 's>(
    series: impl IntoIterator<Item = &'s Series<'a>>,
) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for (t, v) in s.points() {
            if t.is_finite() && v.is_finite() {
                x = (x.0.min(t), x.1.max(t));
                y = (y.0.min(v), y.1.max(v));
            }
        }
    }
    (pad_range(x, 0.0), pad_range(y, 0.05))
}

/// Makes `(lo, hi)` a non-empty finite range: a missing range becomes [-1, 1], a (nearly)
/// constant one is widened around its value, and otherwise `margin` of the span is added on each
/// side.
fn pad_range((lo, hi): (f64, f64), margin: f64) -> (f64, f64) {
    const LIMIT: f64 = f64::MAX / 4.0;
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return (-1.0, 1.0);
    }
    let (lo, hi) = (lo.clamp(-LIMIT, LIMIT), hi.clamp(-LIMIT, LIMIT));
    let span = hi - lo;
    let magnitude = lo.abs().max(hi.abs());
    if span <= magnitude * 1e-9 || span < 1e-200 {
        let mid = 0.5 * (lo + hi);
        let pad = if magnitude > 1e-200 {
            magnitude * 0.1
        } else {
            1.0
        };
        return (mid - pad, mid + pad);
    }
    (lo - span * margin, hi + span * margin)
}

/// A tick label with as many decimals as the axis span calls for.
fn format_tick(v: f64, span: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let step = span.abs() / 8.0;
    let magnitude = v.abs().max(span.abs());
    if magnitude >= 1e5 || (magnitude < 1e-3 && magnitude > 0.0) {
        if v.abs() <= step * 1e-6 {
            return "0".to_string();
        }
        let digits = if step > 0.0 && step.is_finite() {
            ((v.abs().log10().floor() - step.log10().floor()).max(0.0) as usize).min(6)
        } else {
            2
        };
        return format!("{v:.digits$e}");
    }
    let decimals = if step > 0.0 && step.is_finite() {
        (-step.log10().floor()).clamp(0.0, 10.0) as usize
    } else {
        3
    };
    let text = format!("{v:.decimals$}");
    // No "-0.000" for a tick at (numerically) zero.
    match text.strip_prefix('-') {
        Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_string(),
        _ => text,
    }
}

/// Ticks at the multiples of the smallest 1-2-5 step that gives at most `max` of them over
/// [lo, hi] (at least 2 on a non-empty range when `max` >= 4).
fn linear_ticks(lo: f64, hi: f64, max: usize) -> Vec<f64> {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return Vec::new();
    }
    let max = max.max(1) as i64;
    let magnitude = 10f64.powf((span / max as f64).log10().floor());
    let range = |step: f64| ((lo / step).ceil() as i64, (hi / step).floor() as i64);
    let step = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|s| {
            let (first, last) = range(*s);
            last - first < max
        })
        .unwrap_or(100.0 * magnitude);
    let (first, last) = range(step);
    (first..=last).map(|k| k as f64 * step).collect()
}

/// The ticks of a log10 axis over [lo, hi] (log10 units), as (labelled, grid only) positions:
/// every decade (every n-th past 8 decades), 1-2-5 within each decade up to 3 decades, and on
/// less than a decade 1-2-5 steps of the values themselves (1.5, 2, 2.5, ...), so never the odd
/// 10^0.2 = 1.58 a linear tick of the log10 would give.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return (Vec::new(), Vec::new());
    }
    let decades = (lo.floor() as i64)..=(hi.ceil() as i64);
    let at = |mantissas: &[f64], every: i64| -> Vec<f64> {
        decades
            .clone()
            .filter(|d| d.rem_euclid(every) == 0)
            .flat_map(|d| mantissas.iter().map(move |m| d as f64 + m.log10()))
            .filter(|e| *e >= lo - 1e-9 && *e <= hi + 1e-9)
            .collect()
    };
    const TWO_TO_NINE: [f64; 8] = [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
    if span > 8.0 {
        (at(&[1.0], (span / 8.0).ceil() as i64), at(&[1.0], 1))
    } else if span > 3.0 {
        (at(&[1.0], 1), at(&TWO_TO_NINE, 1))
    } else if span > 1.0 {
        (
            at(&[1.0, 2.0, 5.0], 1),
            at(&[3.0, 4.0, 6.0, 7.0, 8.0, 9.0], 1),
        )
    } else {
        let values = linear_ticks(10f64.powf(lo), 10f64.powf(hi), 6);
        let bold = values.into_iter().filter(|v| *v > 0.0).map(f64::log10);
        (bold.collect(), Vec::new())
    }
}

/// An f64 axis over `range` with the given ticks: `bold` labelled, `light` grid only. (plotters'
/// `WithKeyPoints` over f64 loses the label formatter `configure_mesh` requires; the labels
/// here always come from a formatter closure.)
struct TickedAxis {
    range: RangedCoordf64,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl TickedAxis {
    fn new(lo: f64, hi: f64, (bold, light): (Vec<f64>, Vec<f64>)) -> Self {
        TickedAxis {
            range: (lo..hi).into(),
            bold,
            light,
        }
    }
}

impl Ranged for TickedAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.range.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.light.clone()
        } else {
            self.bold.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.range.range()
    }
}

/// Whether the labels of log ticks `ticks` (log10 units) can all be plain decimals (every
/// value in [1e-3, 1e5)); one axis uses one form for all its labels.
fn log_labels_plain(ticks: &[f64]) -> bool {
    ticks.iter().all(|e| (-3.0 - 1e-9..5.0 - 1e-9).contains(e))
}

/// The label of the log tick at `e` (log10 units): the value to 6 significant digits in its
/// shortest form, a plain decimal (`0.02`, `5`, `1000`) or scientific (`2e-5`, `1e6`).
fn log_label(e: f64, plain: bool) -> String {
    let x = 10f64.powf(e);
    let x: f64 = format!("{x:.5e}").parse().unwrap_or(x);
    if plain {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Splits `points` into runs of finite samples and reduces every run to at most four points per
/// pixel column (the first, minimum, maximum and last sample of the column, in time order).
///
/// `columns` pixel columns span `[x0, x1]`; samples outside are clamped to the edge columns.
fn decimate(
    points: impl Iterator<Item = (f64, f64)>,
    x0: f64,
    x1: f64,
    columns: usize,
) -> Vec<Vec<(f64, f64)>> {
    let columns = columns.max(1);
    let width = x1 - x0;
    let scale = if width > 0.0 && width.is_finite() {
        columns as f64 / width
    } else {
        0.0
    };
    let column_of = |x: f64| -> usize {
        let c = ((x - x0) * scale).floor();
        if c.is_nan() || c < 0.0 {
            0
        } else {
            (c as usize).min(columns - 1)
        }
    };

    let mut segments = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    let mut bucket: Option<Bucket> = None;
    for (i, (x, y)) in points.enumerate() {
        if !(x.is_finite() && y.is_finite()) {
            if let Some(b) = bucket.take() {
                b.flush(&mut current);
            }
            if !current.is_empty() {
                segments.push(std::mem::take(&mut current));
            }
            continue;
        }
        let col = column_of(x);
        match &mut bucket {
            Some(b) if b.column == col => b.push(i, x, y),
            _ => {
                if let Some(b) = bucket.take() {
                    b.flush(&mut current);
                }
                bucket = Some(Bucket::new(col, i, x, y));
            }
        }
    }
    if let Some(b) = bucket.take() {
        b.flush(&mut current);
    }
    if !current.is_empty() {
        segments.push(current);
    }
    segments
}

/// The samples of one pixel column that survive decimation, each with its index.
struct Bucket {
    column: usize,
    first: (usize, f64, f64),
    min: (usize, f64, f64),
    max: (usize, f64, f64),
    last: (usize, f64, f64),
}

impl Bucket {
    fn new(column: usize, i: usize, x: f64, y: f64) -> Self {
        let p = (i, x, y);
        Bucket {
            column,
            first: p,
            min: p,
            max: p,
            last: p,
        }
    }

    fn push(&mut self, i: usize, x: f64, y: f64) {
        let p = (i, x, y);
        if y < self.min.2 {
            self.min = p;
        }
        if y > self.max.2 {
            self.max = p;
        }
        self.last = p;
    }

    fn flush(self, out: &mut Vec<(f64, f64)>) {
        let mut pts = [self.first, self.min, self.max, self.last];
        pts.sort_by_key(|p| p.0);
        let mut prev = None;
        for (i, x, y) in pts {
            if prev != Some(i) {
                out.push((x, y));
                prev = Some(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Instant;

    fn temp_dir(name: &str) -> PathBuf {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        std::env::temp_dir().join(format!(
            "lfc-plots-{name}-{}-{nanos}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ))
    }

    /// A run with `n_areas` areas and `steps + 1` samples at 1 ms, with a load step, noisy PV,
    /// gusty wind and (for `chatter > 0`) a fast square-wave component in the command.
    fn synthetic(controller: &str, n_areas: usize, steps: usize, gain: f64) -> RunTrace {
        let step_s = 1e-3;
        let time_s: Vec<f64> = (0..=steps).map(|k| k as f64 * step_s).collect();
        let areas = (0..n_areas)
            .map(|a| {
                let mut trace = AreaTrace::with_capacity(steps + 1);
                let phase = a as f64;
                for &t in &time_s {
                    let load = if t >= 1.0 { 0.01 * (a + 1) as f64 } else { 0.0 };
                    let df = -load
                        * gain
                        * (-(t - 1.0).max(0.0) / 2.0).exp()
                        * ((t - 1.0).max(0.0) * 3.0 + phase).cos();
                    let mut x = [0.0; STATE_DIM];
                    x[state_index::FREQUENCY] = df;
                    x[state_index::TIE_LINE] = 0.3 * df * (t * 0.7 + phase).sin();
                    trace.states.push(x);
                    let chatter = if (t * 500.0) as i64 % 2 == 0 {
                        1.0
                    } else {
                        -1.0
                    };
                    trace
                        .command_pu
                        .push(load * (1.0 - (-t / 3.0).exp()) + 0.002 * gain * chatter);
                    trace.load_pu.push(load);
                    trace
                        .pv_input_pu
                        .push(0.005 * (1.0 + (t * 1.3 + phase).sin()));
                    trace
                        .wind_input_pu
                        .push(0.004 * (t * 0.4).cos() + 0.001 * (t * 17.0).sin());
                }
                trace
            })
            .collect();
        RunTrace {
            scenario: "test".to_string(),
            controller: controller.to_string(),
            area_controllers: vec![],
            step_s,
            time_s,
            areas,
            network: vec![],
        }
    }

    fn png_size(path: &Path) -> (u32, u32) {
        let bytes = std::fs::read(path).expect("read png");
        assert!(bytes.len() > 24, "{} too short", path.display());
        assert_eq!(
            &bytes[..8],
            b"\x89PNG\r\n\x1a\n",
            "{} is not a PNG",
            path.display()
        );
        assert_eq!(&bytes[12..16], b"IHDR");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        (w, h)
    }

    fn check_files(dir: &Path, written: &[PathBuf]) {
        assert_eq!(written.len(), PLOT_FILES.len());
        for (path, name) in written.iter().zip(PLOT_FILES) {
            assert_eq!(path, &dir.join(name));
            assert!(path.is_file(), "{} missing", path.display());
            assert_eq!(png_size(path), (PLOT_WIDTH, PLOT_HEIGHT));
        }
    }

    #[test]
    fn renders_overlaid_traces() {
        let dir = temp_dir("overlay");
        let a = synthetic("gitsmc", 4, 20_000, 0.5);
        let b = synthetic("pi", 4, 20_000, 1.0);
        let written = write_plots(&dir, &[&a, &b]).expect("plots");
        check_files(&dir, &written);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn large_run_renders() {
        // Its speed is the decimation's (tested in decimation_keeps_extremes_and_breaks_at_nan:
        // at most four points per pixel column), not a wall-clock bound here.
        let dir = temp_dir("large");
        let traces: Vec<RunTrace> = ["gitsmc", "pi", "other"]
            .iter()
            .enumerate()
            .map(|(i, c)| synthetic(c, 4, 40_000, 0.5 + i as f64 * 0.3))
            .collect();
        let refs: Vec<&RunTrace> = traces.iter().collect();
        let start = Instant::now();
        let written = write_plots(&dir, &refs).expect("plots");
        let elapsed = start.elapsed();
        check_files(&dir, &written);
        eprintln!("3 traces x 4 areas x 40,001 samples: {elapsed:?}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn survives_nan_constant_and_odd_shapes() {
        let dir = temp_dir("edge");
        // Constant signals everywhere, NaN and infinities sprinkled in, mismatched lengths.
        let mut a = synthetic("constant", 3, 500, 0.0);
        for area in &mut a.areas {
            for (k, x) in area.states.iter_mut().enumerate() {
                x[state_index::FREQUENCY] = 0.25;
                x[state_index::TIE_LINE] = if k % 7 == 0 { f64::NAN } else { 0.0 };
            }
            area.command_pu.iter_mut().for_each(|v| *v = f64::NAN);
            area.load_pu.truncate(100);
            area.wind_input_pu[3] = f64::INFINITY;
            area.pv_input_pu[4] = f64::NEG_INFINITY;
        }
        a.time_s[10] = f64::NAN;
        // A single-sample trace with one area and an empty controller name.
        let mut b = synthetic("", 1, 0, 1.0);
        b.areas[0].states[0][state_index::FREQUENCY] = 1e300;
        let written = write_plots(&dir, &[&a, &b]).expect("plots");
        check_files(&dir, &written);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn any_number_of_areas() {
        for n in [1, 2, 3, 5, 9, 30] {
            let dir = temp_dir("areas");
            let a = synthetic("gitsmc", n, 200, 1.0);
            let written = write_plots(&dir, &[&a]).expect("plots");
            check_files(&dir, &written);
            std::fs::remove_dir_all(&dir).ok();
        }
    }

    #[test]
    fn rejects_empty_input() {
        let dir = temp_dir("empty");
        assert!(matches!(write_plots(&dir, &[]), Err(PlotError::NoTraces)));
        let a = synthetic("gitsmc", 2, 10, 1.0);
        let empty = RunTrace {
            controller: "pi".to_string(),
            ..RunTrace::default()
        };
        assert!(matches!(
            write_plots(&dir, &[&a, &empty]),
            Err(PlotError::EmptyTrace { index: 1, .. })
        ));
        let no_areas = RunTrace {
            time_s: vec![0.0, 1.0],
            ..RunTrace::default()
        };
        assert!(matches!(
            write_plots(&dir, &[&no_areas]),
            Err(PlotError::NoAreas)
        ));
        assert!(!dir.exists());
    }

    #[test]
    fn grid_is_ceil_sqrt() {
        let expected = [
            (1, 1),
            (2, 2),
            (3, 2),
            (4, 2),
            (5, 3),
            (9, 3),
            (10, 4),
            (17, 5),
        ];
        for (n, cols) in expected {
            assert_eq!(grid_columns(n), cols, "n = {n}");
        }
    }

    #[test]
    fn decimation_keeps_extremes_and_breaks_at_nan() {
        let n = 100_000;
        let points: Vec<(f64, f64)> = (0..n)
            .map(|k| {
                let y = match k {
                    50_000 => 10.0,
                    50_001 => -10.0,
                    60_000 => f64::NAN,
                    _ => (k % 2) as f64,
                };
                (k as f64, y)
            })
            .collect();
        let segments = decimate(points.iter().copied(), 0.0, (n - 1) as f64, 500);
        assert_eq!(segments.len(), 2);
        let total: usize = segments.iter().map(Vec::len).sum();
        assert!(total <= 4 * 501, "{total} points kept");
        let ys: Vec<f64> = segments.iter().flatten().map(|p| p.1).collect();
        assert!(ys.contains(&10.0) && ys.contains(&-10.0));
        assert!(ys.iter().all(|y| y.is_finite()));
        // Time order is preserved.
        for s in &segments {
            assert!(s.windows(2).all(|w| w[0].0 < w[1].0));
        }
        assert_eq!(segments[0].first(), Some(&(0.0, 0.0)));
        assert_eq!(segments[1].last(), Some(&((n - 1) as f64, 1.0)));
    }

    #[test]
    fn tick_labels() {
        assert_eq!(format_tick(0.0, 0.04), "0.000");
        assert_eq!(format_tick(-1e-18, 0.04), "0.000");
        assert_eq!(format_tick(0.01, 0.04), "0.010");
        assert_eq!(format_tick(20.0, 40.0), "20");
        assert_eq!(format_tick(2e-4, 8e-4), "2e-4");
        assert_eq!(format_tick(-1.5e-4, 4e-4), "-1.5e-4");
        assert_eq!(format_tick(1e-20, 8e-4), "0");
        assert_eq!(format_tick(2.5e6, 4e6), "2.5e6");
        assert_eq!(format_tick(f64::NAN, 1.0), "");
    }

    #[test]
    fn log_ticks_are_decades_or_1_2_5() {
        let labels = |lo: f64, hi: f64| {
            let (ticks, _) = log_ticks(lo, hi);
            let plain = log_labels_plain(&ticks);
            ticks
                .iter()
                .map(|e| log_label(*e, plain))
                .collect::<Vec<_>>()
        };
        // A margin axis from 0.05 s to 10 s: 1-2-5, one plain form.
        assert_eq!(
            labels(0.05f64.log10(), 1.0),
            ["0.05", "0.1", "0.2", "0.5", "1", "2", "5", "10"]
        );
        assert_eq!(labels(-3.2, 0.1), ["0.001", "0.01", "0.1", "1"]);
        assert_eq!(labels(-7.5, -4.2), ["1e-7", "1e-6", "1e-5"]);
        assert_eq!(labels(-7.0, -4.5).len(), 8);
        // Less than a decade (Monte Carlo ISE 1.5 .. 4): steps of the values.
        assert_eq!(
            labels(1.5f64.log10(), 4f64.log10()),
            ["1.5", "2", "2.5", "3", "3.5", "4"]
        );
        assert_eq!(
            labels(-40.0, 2.0),
            ["1e-36", "1e-30", "1e-24", "1e-18", "1e-12", "1e-6", "1e0"]
        );
        assert!(log_ticks(1.0, 1.0).0.is_empty());
        assert_eq!(
            labels(15.5f64.log10(), 121f64.log10()),
            ["20", "40", "60", "80", "100", "120"]
        );
        assert_eq!(
            labels(0.0083f64.log10(), 0.027f64.log10()),
            ["0.01", "0.015", "0.02", "0.025"]
        );
        assert_eq!(linear_ticks(0.0, 1.22, 10).len(), 7);
    }

    #[test]
    fn ranges_are_padded() {
        assert_eq!(
            pad_range((f64::INFINITY, f64::NEG_INFINITY), 0.05),
            (-1.0, 1.0)
        );
        let (lo, hi) = pad_range((0.0, 0.0), 0.05);
        assert!(lo < 0.0 && hi > 0.0);
        let (lo, hi) = pad_range((2.0, 2.0), 0.05);
        assert!(lo < 2.0 && hi > 2.0);
        let (lo, hi) = pad_range((-f64::MAX, f64::MAX), 0.05);
        assert!(lo.is_finite() && hi.is_finite() && lo < hi);
        assert_eq!(pad_range((0.0, 10.0), 0.0), (0.0, 10.0));
    }
}

// ---------------------------------------------------------------------------------------------
// Experiment figures: the sweep heat map, the margin bars and the Monte Carlo spread.

/// One panel of a heat map: `values[y][x]`, None for a cell drawn as unstable.
#[derive(Debug, Clone)]
pub struct HeatPanel {
    pub title: String,
    pub values: Vec<Vec<Option<f64>>>,
    /// `marked[y][x]`: a cell with a value to flag ([`HeatMap::mark_desc`] says why), drawn
    /// with a [`MARK_COLOUR`] border and a dagger after its value. Missing entries are false.
    pub marked: Vec<Vec<bool>>,
}

impl HeatPanel {
    /// Whether cell (x, y) has a value and is marked.
    fn is_marked(&self, x: usize, y: usize) -> bool {
        let has_value = self
            .values
            .get(y)
            .and_then(|r| r.get(x))
            .is_some_and(|v| v.is_some());
        has_value
            && self
                .marked
                .get(y)
                .and_then(|r| r.get(x))
                .copied()
                .unwrap_or(false)
    }

    fn marks_any(&self) -> bool {
        (0..self.values.len()).any(|y| (0..self.values[y].len()).any(|x| self.is_marked(x, y)))
    }
}

/// The border of a marked heat-map cell: no viridis colour is near it.
pub const MARK_COLOUR: RGBColor = RGBColor(230, 20, 60);

/// A grid of panels sharing one colour scale, the log10 of the values (ISE): one panel per
/// controller, x and y the grid's two axes. Unstable cells are grey with a cross. Cells show
/// their value when the grid is small enough to read.
pub struct HeatMap<'a> {
    pub title: String,
    pub x_desc: &'a str,
    pub x_labels: &'a [String],
    pub y_desc: &'a str,
    pub y_labels: &'a [String],
    pub colour_desc: &'a str,
    /// The legend of a marked cell, shown when a panel marks one.
    pub mark_desc: &'a str,
    pub panels: &'a [HeatPanel],
}

/// Perceptually ordered colour map (viridis, 9 anchors, linear in between), t in [0, 1].
fn viridis(t: f64) -> RGBColor {
    const ANCHORS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let pos = t * (ANCHORS.len() - 1) as f64;
    let i = (pos.floor() as usize).min(ANCHORS.len() - 2);
    let f = pos - i as f64;
    let lerp = |a: u8, b: u8| (f64::from(a) + f * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// Writes a heat map PNG (`PLOT_WIDTH` x `PLOT_HEIGHT`).
pub fn write_heat_map(path: &Path, map: &HeatMap<'_>) -> Result<(), PlotError> {
    if map.panels.is_empty() {
        return Err(PlotError::NoTraces);
    }
    ensure_font()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    draw_heat_map(path, map).map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn draw_heat_map(path: &Path, map: &HeatMap<'_>) -> Result<(), BoxError> {
    let logs: Vec<f64> = map
        .panels
        .iter()
        .flat_map(|p| p.values.iter().flatten())
        .filter_map(|v| v.filter(|v| v.is_finite() && *v > 0.0).map(f64::log10))
        .collect();
    let (lo, hi) = pad_range(
        (
            logs.iter().copied().fold(f64::INFINITY, f64::min),
            logs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ),
        0.0,
    );
    let colour_of = |v: f64| viridis((v.log10() - lo) / (hi - lo));
    let root = BitMapBackend::new(path, (PLOT_WIDTH, PLOT_HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(HEADER_PX + 14);
    // Title and the colour scale.
    {
        let (w, _) = header.dim_in_pixel();
        let title_style = TextStyle::from((FONT_FAMILY, 26).into_font()).color(&BLACK);
        let (tw, _) = header.estimate_text_size(&map.title, &title_style)?;
        header.draw_text(&map.title, &title_style, (centre(w, tw), 8))?;
        let text = TextStyle::from((FONT_FAMILY, 16).into_font()).color(&BLACK);
        let (bar_w, bar_x, bar_y) = (400i32, (w as i32 - 400) / 2, 48i32);
        for k in 0..bar_w {
            let c = viridis(f64::from(k) / f64::from(bar_w - 1));
            header.draw(&Rectangle::new(
                [(bar_x + k, bar_y), (bar_x + k + 1, bar_y + 16)],
                c.filled(),
            ))?;
        }
        // Ticks under the bar, labelled with the values (the bar is linear in their log10).
        let (ticks, _) = log_ticks(lo, hi);
        let plain = log_labels_plain(&ticks);
        let small = TextStyle::from((FONT_FAMILY, 13).into_font()).color(&BLACK);
        for e in ticks {
            let x = bar_x + ((e - lo) / (hi - lo) * f64::from(bar_w - 1)).round() as i32;
            header.draw(&PathElement::new(
                vec![(x, bar_y + 16), (x, bar_y + 21)],
                BLACK.stroke_width(1),
            ))?;
            let label = log_label(e, plain);
            let (lw, _) = header.estimate_text_size(&label, &small)?;
            header.draw_text(&label, &small, (x - lw as i32 / 2, bar_y + 23))?;
        }
        let left = format!("{} (log scale)", map.colour_desc);
        let (lw, _) = header.estimate_text_size(&left, &text)?;
        header.draw_text(&left, &text, (bar_x - lw as i32 - 10, bar_y))?;
        let (ux, uy) = (bar_x + bar_w + 40, bar_y);
        header.draw(&Rectangle::new(
            [(ux, uy), (ux + 16, uy + 16)],
            RGBColor(200, 200, 200).filled(),
        ))?;
        header.draw(&PathElement::new(
            vec![(ux, uy), (ux + 16, uy + 16)],
            BLACK.stroke_width(2),
        ))?;
        header.draw(&PathElement::new(
            vec![(ux + 16, uy), (ux, uy + 16)],
            BLACK.stroke_width(2),
        ))?;
        header.draw_text("unstable", &text, (ux + 24, uy))?;
        if map.panels.iter().any(HeatPanel::marks_any) {
            let (unstable_w, _) = header.estimate_text_size("unstable", &text)?;
            let mx = ux + 24 + unstable_w as i32 + 30;
            header.draw(&Rectangle::new(
                [(mx, uy), (mx + 16, uy + 16)],
                MARK_COLOUR.stroke_width(3),
            ))?;
            header.draw_text(map.mark_desc, &text, (mx + 24, uy))?;
        }
    }
    let n = map.panels.len();
    let cols = grid_columns(n);
    let rows = n.div_ceil(cols);
    let areas = body.split_evenly((rows, cols));
    let (nx, ny) = (map.x_labels.len().max(1), map.y_labels.len().max(1));
    let show_values = nx * ny <= 150;
    for (panel, area) in map.panels.iter().zip(&areas) {
        let (pw, ph) = area.dim_in_pixel();
        let scale = panel_scale(pw, ph);
        let px = |v: f64| (v * scale).round().max(1.0) as u32;
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FONT_FAMILY, px(20.0)))
            .margin(px(12.0))
            .x_label_area_size(px(48.0))
            .y_label_area_size(px(70.0))
            .build_cartesian_2d(0f64..nx as f64, 0f64..ny as f64)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(0)
            .y_labels(0)
            .x_desc(map.x_desc)
            .y_desc(map.y_desc)
            .axis_desc_style((FONT_FAMILY, px(16.0)))
            .draw()?;
        let value_style = TextStyle::from((FONT_FAMILY, px(13.0)).into_font());
        for (yi, row) in panel.values.iter().enumerate().take(ny) {
            for (xi, v) in row.iter().enumerate().take(nx) {
                let (x0, y0) = (xi as f64, yi as f64);
                let fill = match v {
                    Some(v) if v.is_finite() && *v > 0.0 => colour_of(*v),
                    Some(_) => RGBColor(255, 255, 255),
                    None => RGBColor(200, 200, 200),
                };
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    fill.filled(),
                )))?;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    WHITE.stroke_width(1),
                )))?;
                let marked = panel.is_marked(xi, yi);
                if marked {
                    let m = 0.04;
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x0 + m, y0 + m), (x0 + 1.0 - m, y0 + 1.0 - m)],
                        MARK_COLOUR.stroke_width(px(4.0)),
                    )))?;
                }
                match v {
                    None => {
                        let m = 0.2;
                        for (a, b) in [
                            ((x0 + m, y0 + m), (x0 + 1.0 - m, y0 + 1.0 - m)),
                            ((x0 + m, y0 + 1.0 - m), (x0 + 1.0 - m, y0 + m)),
                        ] {
                            chart.draw_series(std::iter::once(PathElement::new(
                                vec![a, b],
                                BLACK.stroke_width(2),
                            )))?;
                        }
                    }
                    Some(v) if show_values => {
                        let t = if v.is_finite() && *v > 0.0 {
                            (v.log10() - lo) / (hi - lo)
                        } else {
                            1.0
                        };
                        let ink = if t > 0.6 { BLACK } else { WHITE };
                        let label = format!("{v:.3}");
                        let label = if v.abs() >= 1e3 || v.abs() < 1e-2 {
                            format!("{v:.2e}")
                        } else {
                            label
                        };
                        let label = if marked {
                            format!("{label} \u{2020}")
                        } else {
                            label
                        };
                        let (cx, cy) = chart.backend_coord(&(x0 + 0.5, y0 + 0.5));
                        let style = value_style.color(&ink);
                        let (tw, th) = root.estimate_text_size(&label, &style)?;
                        root.draw_text(&label, &style, (cx - tw as i32 / 2, cy - th as i32 / 2))?;
                    }
                    Some(_) => {}
                }
            }
        }
        // Tick labels, centred on the cells, in backend pixels.
        let tick = TextStyle::from((FONT_FAMILY, px(14.0)).into_font()).color(&BLACK);
        for (xi, label) in map.x_labels.iter().enumerate() {
            let (cx, cy) = chart.backend_coord(&(xi as f64 + 0.5, 0.0));
            let (tw, _) = root.estimate_text_size(label, &tick)?;
            root.draw_text(label, &tick, (cx - tw as i32 / 2, cy + 6))?;
        }
        for (yi, label) in map.y_labels.iter().enumerate() {
            let (cx, cy) = chart.backend_coord(&(0.0, yi as f64 + 0.5));
            let (tw, th) = root.estimate_text_size(label, &tick)?;
            root.draw_text(label, &tick, (cx - tw as i32 - 6, cy - th as i32 / 2))?;
        }
    }
    root.present()?;
    Ok(())
}

/// One bar of a margin panel: the largest stable value, the smallest unstable one (the bracket)
/// and the text printed beside it.
#[derive(Debug, Clone)]
pub struct MarginBar {
    pub label: String,
    pub stable: Option<f64>,
    pub unstable: Option<f64>,
    pub text: String,
}

#[derive(Debug, Clone)]
pub struct MarginPanel {
    pub title: String,
    pub x_desc: String,
    /// Log10 axis (delays span orders of magnitude); values <= 0 are drawn at the axis floor.
    pub log_x: bool,
    pub bars: Vec<MarginBar>,
}

/// Horizontal bars, one per (controller, channel), each ending at the stable value with the
/// bracket [stable, unstable] drawn as a whisker; one panel per quantity, stacked.
pub fn write_margin_plot(
    path: &Path,
    title: &str,
    panels: &[MarginPanel],
) -> Result<(), PlotError> {
    if panels.is_empty() {
        return Err(PlotError::NoTraces);
    }
    ensure_font()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    draw_margins(path, title, panels).map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn draw_margins(path: &Path, title: &str, panels: &[MarginPanel]) -> Result<(), BoxError> {
    let root = BitMapBackend::new(path, (PLOT_WIDTH, PLOT_HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(50);
    let (w, _) = header.dim_in_pixel();
    let title_style = TextStyle::from((FONT_FAMILY, 26).into_font()).color(&BLACK);
    let (tw, _) = header.estimate_text_size(title, &title_style)?;
    header.draw_text(title, &title_style, (centre(w, tw), 10))?;
    let areas = body.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(&areas) {
        let values: Vec<f64> = panel
            .bars
            .iter()
            .flat_map(|b| [b.stable, b.unstable])
            .flatten()
            .filter(|v| v.is_finite() && (!panel.log_x || *v > 0.0))
            .collect();
        let map = |v: f64| -> f64 {
            if panel.log_x {
                v.max(1e-300).log10()
            } else {
                v
            }
        };
        let (mut lo, mut hi) = (
            values
                .iter()
                .copied()
                .map(map)
                .fold(f64::INFINITY, f64::min),
            values
                .iter()
                .copied()
                .map(map)
                .fold(f64::NEG_INFINITY, f64::max),
        );
        if panel.log_x {
            (lo, hi) = pad_range((lo - 0.5, hi + 0.8), 0.0);
        } else {
            // Room for the text beside a bar at the top value (loss: 1).
            (lo, hi) = (0.0, hi.max(1e-9) * 1.22);
        }
        let floor = lo;
        let n = panel.bars.len().max(1);
        let log = panel.log_x;
        let ticks = if log {
            log_ticks(lo, hi)
        } else {
            (linear_ticks(lo, hi, 10), linear_ticks(lo, hi, 50))
        };
        let plain = log_labels_plain(&ticks.0);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FONT_FAMILY, 20))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(230)
            .build_cartesian_2d(TickedAxis::new(lo, hi, ticks), 0f64..n as f64)?;
        let x_fmt = |v: &f64| {
            if log {
                log_label(*v, plain)
            } else {
                format_tick(*v, hi - lo)
            }
        };
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(0)
            .x_labels(10)
            .x_desc(panel.x_desc.as_str())
            .x_label_formatter(&x_fmt)
            .label_style((FONT_FAMILY, 14))
            .axis_desc_style((FONT_FAMILY, 16))
            .bold_line_style(BLACK.mix(0.15))
            .light_line_style(BLACK.mix(0.05))
            .draw()?;
        let text = TextStyle::from((FONT_FAMILY, 15).into_font()).color(&BLACK);
        for (i, bar) in panel.bars.iter().enumerate() {
            // First bar on top.
            let y = (n - 1 - i) as f64;
            let c = colour(i);
            if let Some(s) = bar.stable {
                let end = if log && s <= 0.0 { floor } else { map(s) };
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(floor, y + 0.25), (end.max(floor), y + 0.75)],
                    c.mix(0.8).filled(),
                )))?;
                if let Some(u) = bar.unstable {
                    let (a, b) = (end.max(floor), map(u).max(floor));
                    for seg in [
                        vec![(a, y + 0.5), (b, y + 0.5)],
                        vec![(b, y + 0.35), (b, y + 0.65)],
                    ] {
                        chart.draw_series(std::iter::once(PathElement::new(
                            seg,
                            BLACK.stroke_width(2),
                        )))?;
                    }
                }
            }
            let at = [bar.stable, bar.unstable]
                .into_iter()
                .flatten()
                .map(|v| if log && v <= 0.0 { floor } else { map(v) })
                .fold(floor, f64::max);
            let (tx, ty) = chart.backend_coord(&(at, y + 0.5));
            root.draw_text(&bar.text, &text, (tx + 8, ty - 8))?;
            let (lx, ly) = chart.backend_coord(&(lo, y + 0.5));
            let (lw, _) = root.estimate_text_size(&bar.label, &text)?;
            root.draw_text(&bar.label, &text, (lx - lw as i32 - 8, ly - 8))?;
        }
    }
    root.present()?;
    Ok(())
}

/// One controller's samples of one index in a spread panel.
#[derive(Debug, Clone)]
pub struct SpreadGroup {
    pub label: String,
    /// The stable samples' values.
    pub values: Vec<f64>,
    /// The nominal plant's value (drawn as a black diamond).
    pub nominal: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct SpreadPanel {
    pub title: String,
    pub y_desc: String,
    pub groups: Vec<SpreadGroup>,
}

/// Box plots on a log10 axis: box p5..p95, line at the median, whiskers min..max, every sample a
/// dot, the nominal a diamond; one panel per index.
pub fn write_spread_plot(
    path: &Path,
    title: &str,
    panels: &[SpreadPanel],
) -> Result<(), PlotError> {
    if panels.is_empty() {
        return Err(PlotError::NoTraces);
    }
    ensure_font()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    draw_spread(path, title, panels).map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn quantile(sorted: &[f64], p: f64) -> f64 {
    let pos = p * (sorted.len() - 1) as f64;
    let i = pos.floor() as usize;
    let f = pos - i as f64;
    if i + 1 < sorted.len() {
        sorted[i] + f * (sorted[i + 1] - sorted[i])
    } else {
        sorted[i]
    }
}

fn draw_spread(path: &Path, title: &str, panels: &[SpreadPanel]) -> Result<(), BoxError> {
    let root = BitMapBackend::new(path, (PLOT_WIDTH, PLOT_HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(50);
    let (w, _) = header.dim_in_pixel();
    let title_style = TextStyle::from((FONT_FAMILY, 24).into_font()).color(&BLACK);
    let (tw, _) = header.estimate_text_size(title, &title_style)?;
    header.draw_text(title, &title_style, (centre(w, tw), 10))?;
    let areas = body.split_evenly((1, panels.len()));
    for (panel, area) in panels.iter().zip(&areas) {
        let logs: Vec<f64> = panel
            .groups
            .iter()
            .flat_map(|g| g.values.iter().chain(g.nominal.iter()))
            .filter(|v| v.is_finite() && **v > 0.0)
            .map(|v| v.log10())
            .collect();
        let (lo, hi) = pad_range(
            (
                logs.iter().copied().fold(f64::INFINITY, f64::min),
                logs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ),
            0.08,
        );
        let n = panel.groups.len().max(1);
        let ticks = log_ticks(lo, hi);
        let plain = log_labels_plain(&ticks.0);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FONT_FAMILY, 20))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(0f64..n as f64, TickedAxis::new(lo, hi, ticks))?;
        let y_fmt = |v: &f64| log_label(*v, plain);
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_labels(8)
            .y_desc(panel.y_desc.as_str())
            .y_label_formatter(&y_fmt)
            .label_style((FONT_FAMILY, 13))
            .axis_desc_style((FONT_FAMILY, 15))
            .bold_line_style(BLACK.mix(0.15))
            .light_line_style(BLACK.mix(0.05))
            .draw()?;
        let text = TextStyle::from((FONT_FAMILY, 15).into_font()).color(&BLACK);
        for (i, g) in panel.groups.iter().enumerate() {
            let c = colour(i);
            let x = i as f64 + 0.5;
            let mut v: Vec<f64> = g
                .values
                .iter()
                .copied()
                .filter(|v| v.is_finite() && *v > 0.0)
                .map(f64::log10)
                .collect();
            v.sort_by(f64::total_cmp);
            if !v.is_empty() {
                let (mn, p5, med, p95, mx) = (
                    v[0],
                    quantile(&v, 0.05),
                    quantile(&v, 0.5),
                    quantile(&v, 0.95),
                    v[v.len() - 1],
                );
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x, mn), (x, mx)],
                    BLACK.stroke_width(1),
                )))?;
                for y in [mn, mx] {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(x - 0.08, y), (x + 0.08, y)],
                        BLACK.stroke_width(1),
                    )))?;
                }
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.2, p5), (x + 0.2, p95)],
                    c.mix(0.35).filled(),
                )))?;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.2, p5), (x + 0.2, p95)],
                    c.stroke_width(2),
                )))?;
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x - 0.2, med), (x + 0.2, med)],
                    c.stroke_width(3),
                )))?;
                // Samples, spread deterministically across the box.
                chart.draw_series(v.iter().enumerate().map(|(k, y)| {
                    let dx = ((k as f64 * 0.618_034) % 1.0 - 0.5) * 0.3;
                    Circle::new((x + dx, *y), 2, c.filled())
                }))?;
            }
            if let Some(nom) = g.nominal.filter(|v| v.is_finite() && *v > 0.0) {
                let y = nom.log10();
                let (cx, cy) = chart.backend_coord(&(x + 0.3, y));
                root.draw(&Polygon::new(
                    vec![(cx, cy - 7), (cx + 7, cy), (cx, cy + 7), (cx - 7, cy)],
                    BLACK.filled(),
                ))?;
            }
            let (lx, ly) = chart.backend_coord(&(x, lo));
            let (lw, _) = root.estimate_text_size(&g.label, &text)?;
            root.draw_text(&g.label, &text, (lx - lw as i32 / 2, ly + 8))?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod heat_map_tests {
    use super::*;

    /// Pixels of `colour` in the PNG at `path`.
    fn pixels_of(path: &Path, colour: RGBColor) -> usize {
        let img = image::open(path).expect("a PNG").to_rgb8();
        img.pixels()
            .filter(|p| p.0 == [colour.0, colour.1, colour.2])
            .count()
    }

    fn draw(dir: &Path, name: &str, marked: Vec<Vec<bool>>) -> (PathBuf, usize) {
        let labels = vec!["0".to_string(), "0.5".to_string()];
        let panels = [HeatPanel {
            title: "pi".into(),
            values: vec![vec![Some(1e-2), Some(2e-2)], vec![Some(1.5e-2), None]],
            marked,
        }];
        let path = dir.join(name);
        write_heat_map(
            &path,
            &HeatMap {
                title: "t".into(),
                x_desc: "delay",
                x_labels: &labels,
                y_desc: "loss",
                y_labels: &labels,
                colour_desc: "ISE",
                mark_desc: "\u{2020} marked",
                panels: &panels,
            },
        )
        .expect("heat map");
        let n = pixels_of(&path, MARK_COLOUR);
        (path, n)
    }

    /// A marked cell gets its border (and the legend its sample); an unmarked map has no pixel
    /// of the mark's colour, and a mark on an unstable cell (no value) draws nothing.
    #[test]
    fn marked_cells_and_only_they_are_drawn_in_the_mark_colour() {
        let dir = std::env::temp_dir().join(format!("lfc-heat-mark-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (_, none) = draw(&dir, "none.png", vec![]);
        assert_eq!(none, 0);
        let (_, unstable_only) = draw(&dir, "unstable.png", vec![vec![], vec![false, true]]);
        assert_eq!(unstable_only, 0);
        let (_, one) = draw(&dir, "one.png", vec![vec![false, false], vec![true, false]]);
        let (_, two) = draw(&dir, "two.png", vec![vec![false, true], vec![true, false]]);
        // The border of a cell is hundreds of pixels; the legend's square is 16 x 16.
        assert!(one > 500, "{one}");
        assert!(two > one + 400, "{one} then {two}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
