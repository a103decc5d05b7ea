//! SVG plots of a study result, drawn with plotters' SVG backend.
//!
//! What is drawn comes from the result's `plot` block (see [`PlotSpec`]), defaulting to the first
//! output against the first parameter, one line per value of the second grid parameter (a scatter
//! for Monte Carlo and evidence-uncertainty studies). A trend whose x and y match the plot's axes
//! is drawn as a black line with its equation and R² in the legend.

use plotters::prelude::*;

use crate::study::result::{eval_polynomial, unit_of, ColumnRole, StudyKind, StudyResult};
use crate::study::spec::{LegendPosition, PlotMode, PlotSpec};
use crate::units::{J_PER_FTLBF, MPS_PER_MPH, M_PER_FT};

/// Plot size, px.
pub const PLOT_SIZE: (u32, u32) = (900, 600);

/// Why a plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A named column is not in the table.
    #[error("no column \"{0}\" in the study's table")]
    UnknownColumn(String),
    /// The table has no column to put on an axis.
    #[error("the study's table has no {0} column to plot")]
    NoAxis(&'static str),
    /// No row has values in every plotted column.
    #[error("no finished run has values to plot")]
    NoData,
    /// A display unit that cannot be converted from the column's unit.
    #[error("cannot show {from} in {to}")]
    Unit {
        /// The column's unit.
        from: String,
        /// The requested display unit.
        to: String,
    },
    /// plotters failed.
    #[error("drawing failed: {0}")]
    Draw(String),
}

/// Factor and label to show a column of SI unit `si` in display unit `target`: `mph`/`kmh` for
/// m/s, `ft` for m, `ftlb` for J.
pub fn display_conversion(si: &str, target: &str) -> Option<(f64, &'static str)> {
    match (si, target) {
        ("m/s", "mph") => Some((1.0 / MPS_PER_MPH, "mph")),
        ("m/s", "kmh") => Some((3.6, "km/h")),
        ("m", "ft") => Some((1.0 / M_PER_FT, "ft")),
        ("J", "ftlb") => Some((1.0 / J_PER_FTLBF, "ft·lb")),
        _ => None,
    }
}

/// A readable name for a column: `yaw_rate_dps:car` → `yaw rate (car)`.
pub fn readable(column: &str) -> String {
    let mut parts = column.split(':');
    let base = parts.next().unwrap_or(column);
    let stem = ["_mps", "_dps", "_deg", "_kgm2", "_kg", "_m", "_s", "_j", "_percent"]
        .iter()
        .find_map(|s| base.strip_suffix(s))
        .unwrap_or(base)
        .replace('_', " ");
    let rest: Vec<&str> = parts.collect();
    if rest.is_empty() {
        stem
    } else {
        format!("{stem} ({})", rest.join(", ").replace('_', " "))
    }
}

/// One resolved axis: column index, display factor, display unit and label.
struct Axis {
    index: usize,
    factor: f64,
    unit: String,
    label: String,
}

fn axis(result: &StudyResult, name: &str, unit: Option<&str>, label: Option<&str>) -> Result<Axis, PlotError> {
    let index = result.column_index(name).ok_or_else(|| PlotError::UnknownColumn(name.to_string()))?;
    let si = unit_of(name);
    let (factor, unit) = match unit {
        Some(u) => display_conversion(si, u).ok_or_else(|| PlotError::Unit { from: si.into(), to: u.into() })?,
        None => (1.0, si),
    };
    let base = label.map_or_else(|| readable(name), str::to_string);
    let label = if unit.is_empty() { base } else { format!("{base} [{unit}]") };
    Ok(Axis { index, factor, unit: unit.to_string(), label })
}

/// `c0 + c1·x − c2·x²` with four decimals.
pub fn polynomial_text(coefficients: &[f64]) -> String {
    const POWERS: [&str; 6] = ["", "·x", "·x²", "·x³", "·x⁴", "·x⁵"];
    let mut out = String::new();
    for (k, c) in coefficients.iter().enumerate() {
        let power = POWERS.get(k).map_or_else(|| format!("·x^{k}"), |p| p.to_string());
        if k == 0 {
            out.push_str(&format!("{c:.4}"));
        } else {
            out.push_str(&format!(" {} {:.4}{power}", if *c < 0.0 { '−' } else { '+' }, c.abs()));
        }
    }
    out
}

fn short(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round())
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A padded range around `lo..hi`.
fn padded(lo: f64, hi: f64) -> std::ops::Range<f64> {
    if hi > lo {
        let pad = 0.05 * (hi - lo);
        (lo - pad)..(hi + pad)
    } else {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        (lo - pad)..(hi + pad)
    }
}

const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn draw_err<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

/// Draw the study result as an SVG document, following `result.plot` (defaults otherwise).
pub fn render_svg(result: &StudyResult) -> Result<String, PlotError> {
    let spec = result.plot.clone().unwrap_or_default();
    render_svg_with(result, &spec)
}

/// Draw the study result as an SVG document following `spec`.
pub fn render_svg_with(result: &StudyResult, spec: &PlotSpec) -> Result<String, PlotError> {
    let of_role = |role: ColumnRole| result.columns.iter().filter(move |c| c.role == role).map(|c| c.name.as_str());
    let params: Vec<&str> = of_role(ColumnRole::Parameter).collect();
    let outputs: Vec<&str> = of_role(ColumnRole::Output).chain(of_role(ColumnRole::ErrorPercent)).collect();
    let x_name = spec.x.as_deref().or(params.first().copied()).ok_or(PlotError::NoAxis("parameter"))?;
    let y_name = match (&spec.y, result.kind) {
        (Some(y), _) => y.as_str(),
        // Evidence uncertainty: the first two fitted parameters against each other when there are two.
        (None, StudyKind::EvidenceUncertainty) if params.len() >= 2 => params[1],
        (None, _) => outputs.first().copied().ok_or(PlotError::NoAxis("output"))?,
    };
    let series_name = match (&spec.series, result.kind) {
        (Some(s), _) => Some(s.as_str()),
        (None, StudyKind::Grid) => params.get(1).copied().filter(|s| *s != x_name),
        (None, _) => None,
    };
    let mode = spec.mode.unwrap_or(if result.kind == StudyKind::Grid { PlotMode::Line } else { PlotMode::Scatter });
    let x = axis(result, x_name, spec.x_unit.as_deref(), spec.x_label.as_deref())?;
    let y = axis(result, y_name, spec.y_unit.as_deref(), spec.y_label.as_deref())?;
    let series = series_name.map(|s| axis(result, s, spec.series_unit.as_deref(), None)).transpose()?;

    // Points grouped by series value, series in ascending order.
    let mut groups: Vec<(f64, Vec<(f64, f64)>)> = Vec::new();
    for row in &result.rows {
        let (Some(xv), Some(yv)) = (row[x.index], row[y.index]) else { continue };
        let key = match &series {
            Some(s) => match row[s.index] {
                Some(v) => v * s.factor,
                None => continue,
            },
            None => 0.0,
        };
        let point = (xv * x.factor, yv * y.factor);
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, pts)) => pts.push(point),
            None => groups.push((key, vec![point])),
        }
    }
    if groups.is_empty() {
        return Err(PlotError::NoData);
    }
    groups.sort_by(|a, b| a.0.total_cmp(&b.0));
    let all = groups.iter().flat_map(|g| g.1.iter());
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(a, b) in all {
        x_lo = x_lo.min(a);
        x_hi = x_hi.max(a);
        y_lo = y_lo.min(b);
        y_hi = y_hi.max(b);
    }
    let trend = result.trend.as_ref().filter(|t| t.x == x_name && t.y == y_name);
    let trend_points: Vec<(f64, f64)> = trend
        .map(|t| {
            let (lo, hi) = (x_lo / x.factor, x_hi / x.factor);
            (0..=100)
                .map(|k| lo + (hi - lo) * k as f64 / 100.0)
                .map(|xs| (xs * x.factor, eval_polynomial(&t.coefficients, xs) * y.factor))
                .collect()
        })
        .unwrap_or_default();
    for &(_, b) in &trend_points {
        y_lo = y_lo.min(b);
        y_hi = y_hi.max(b);
    }

    let title = spec.title.clone().or_else(|| result.name.clone()).unwrap_or_else(|| "crashfit study".to_string());
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, PLOT_SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(padded(x_lo, x_hi), padded(y_lo, y_hi))
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(x.label.as_str())
            .y_desc(y.label.as_str())
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(draw_err)?;
        let mut labelled = false;
        for (k, (key, mut pts)) in groups.into_iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let label = series.as_ref().map(|s| {
                let unit = if s.unit.is_empty() { String::new() } else { format!(" {}", s.unit) };
                format!("{} = {}{unit}", s.label.split(" [").next().unwrap_or(&s.label), short(key))
            });
            if mode == PlotMode::Line {
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                let drawn = chart
                    .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
                    .map_err(draw_err)?;
                if let Some(l) = &label {
                    drawn
                        .label(l.as_str())
                        .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], colour.stroke_width(2)));
                    labelled = true;
                }
            }
            let drawn = chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled()))).map_err(draw_err)?;
            if mode == PlotMode::Scatter {
                if let Some(l) = &label {
                    drawn.label(l.as_str()).legend(move |(a, b)| Circle::new((a + 10, b), 3, colour.filled()));
                    labelled = true;
                }
            }
        }
        if let Some(t) = trend {
            let label = format!("trend: y = {}  (R² = {:.4})", polynomial_text(&t.coefficients), t.r_squared);
            chart
                .draw_series(LineSeries::new(trend_points, BLACK.stroke_width(2)))
                .map_err(draw_err)?
                .label(label)
                .legend(|(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], BLACK.stroke_width(2)));
            labelled = true;
        }
        if labelled {
            chart
                .configure_series_labels()
                .position(match spec.legend.unwrap_or_default() {
                    LegendPosition::UpperLeft => SeriesLabelPosition::UpperLeft,
                    LegendPosition::UpperRight => SeriesLabelPosition::UpperRight,
                    LegendPosition::LowerLeft => SeriesLabelPosition::LowerLeft,
                    LegendPosition::LowerRight => SeriesLabelPosition::LowerRight,
                })
                .label_font(("sans-serif", 14))
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(180, 180, 180))
                .draw()
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}
