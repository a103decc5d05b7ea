//! SVG plot of an uncertainty report (`crashfit uncertainty --plot`, `GET
//! /v1/uncertainties/{id}/plot.svg`), drawn with plotters' SVG backend as the studies' plots are:
//! one histogram per sampled parameter over the kept draws of the sample table, its median (black)
//! and central credible interval (shaded, red edges) marked, and the joint scatter of the first two
//! impact speeds. When the diagnostics are not met the intervals are not drawn and each panel says
//! so, as the text summary withholds them.

use plotters::prelude::*;

use crate::study::plot::readable;
use crate::study::PlotError;
use crate::uncertainty::report::{ParamSummary, UncertaintyReport};

/// Size of one panel, px.
pub const PANEL_SIZE: (u32, u32) = (420, 300);
/// Panels per row.
pub const PANELS_PER_ROW: usize = 3;
/// Bars of each histogram.
pub const HISTOGRAM_BINS: usize = 30;

/// Bar colour of the histograms.
const BAR: RGBColor = RGBColor(31, 119, 180);
/// Colour of the credible interval's edges and shading.
const INTERVAL: RGBColor = RGBColor(214, 39, 40);

fn draw_err<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

/// Columns of the sample table that hold the fitted impact speeds (`speed_mps` entries of
/// `fit.vary`), in their order.
pub fn speed_columns(report: &UncertaintyReport) -> Vec<usize> {
    report
        .params
        .iter()
        .enumerate()
        .filter(|(_, p)| p.param == "speed_mps" && p.source == "fit")
        .map(|(i, _)| i)
        .collect()
}

/// Counts of `values` in `bins` equal bins over `lo..hi` (a value at `hi` falls in the last).
pub fn histogram(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<usize> {
    let mut counts = vec![0; bins];
    let width = (hi - lo) / bins as f64;
    for v in values.iter().filter(|v| v.is_finite()) {
        let k = if width > 0.0 { ((v - lo) / width).floor() as isize } else { 0 };
        counts[k.clamp(0, bins as isize - 1) as usize] += 1;
    }
    counts
}

/// The range a panel spans: the draws', widened to hold the interval and never empty.
fn span(values: &[f64], p: &ParamSummary) -> (f64, f64) {
    let (lo, hi) = values
        .iter()
        .filter(|v| v.is_finite())
        .fold((p.low.min(p.median), p.high.max(p.median)), |(a, b), &v| (a.min(v), b.max(v)));
    if hi > lo {
        (lo, hi)
    } else {
        let pad = if lo == 0.0 { 1.0 } else { 0.01 * lo.abs() };
        (lo - pad, hi + pad)
    }
}

/// The grid, ticks and axis labels every panel shares.
fn draw_mesh<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    x_desc: &str,
    y_desc: &str,
) -> Result<(), PlotError> {
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_labels(5)
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)
}

/// The axis label of a column: its readable name and unit.
fn label(column: &str) -> String {
    let unit = crate::study::result::unit_of(column);
    if unit.is_empty() {
        readable(column)
    } else {
        format!("{} [{unit}]", readable(column))
    }
}

/// Draw the report's histograms and speed–speed scatter as one SVG document.
pub fn render_svg(report: &UncertaintyReport) -> Result<String, PlotError> {
    let table = &report.samples;
    if table.rows.is_empty() || report.params.is_empty() {
        return Err(PlotError::NoData);
    }
    let speeds = speed_columns(report);
    let scatter = (speeds.len() >= 2).then(|| (speeds[0], speeds[1]));
    let panels = report.params.len() + usize::from(scatter.is_some());
    let columns = panels.min(PANELS_PER_ROW);
    let rows = panels.div_ceil(columns);
    let size = (PANEL_SIZE.0 * columns as u32, PANEL_SIZE.1 * rows as u32);
    let met = report.diagnostics.met;
    let column_values = |i: usize| -> Vec<f64> { table.rows.iter().map(|r| r[i]).collect() };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let areas = root.split_evenly((rows, columns));
        for (i, p) in report.params.iter().enumerate() {
            let values = column_values(i);
            let (lo, hi) = span(&values, p);
            let counts = histogram(&values, lo, hi, HISTOGRAM_BINS);
            let tallest = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
            let caption = if met {
                format!("median {:.4}, {}% [{:.4}, {:.4}]", p.median, report.credible_percent, p.low, p.high)
            } else {
                format!("median {:.4}; not converged, interval withheld", p.median)
            };
            let mut chart = ChartBuilder::on(&areas[i])
                .caption(caption, ("sans-serif", 14))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(lo..hi, 0.0..1.08 * tallest)
                .map_err(draw_err)?;
            draw_mesh(&mut chart, &label(&table.columns[i]), "draws")?;
            if met {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(p.low, 0.0), (p.high, 1.08 * tallest)],
                        INTERVAL.mix(0.12).filled(),
                    )))
                    .map_err(draw_err)?;
            }
            let width = (hi - lo) / HISTOGRAM_BINS as f64;
            chart
                .draw_series(counts.iter().enumerate().filter(|(_, &n)| n > 0).map(|(k, &n)| {
                    let x0 = lo + k as f64 * width;
                    Rectangle::new([(x0, 0.0), (x0 + width, n as f64)], BAR.mix(0.8).filled())
                }))
                .map_err(draw_err)?;
            let vertical = |x: f64| vec![(x, 0.0), (x, 1.08 * tallest)];
            if met {
                for edge in [p.low, p.high] {
                    chart.draw_series(LineSeries::new(vertical(edge), INTERVAL.stroke_width(2))).map_err(draw_err)?;
                }
            }
            chart.draw_series(LineSeries::new(vertical(p.median), BLACK.stroke_width(2))).map_err(draw_err)?;
        }
        if let Some((a, b)) = scatter {
            let (xs, ys) = (column_values(a), column_values(b));
            let (x_lo, x_hi) = span(&xs, &report.params[a]);
            let (y_lo, y_hi) = span(&ys, &report.params[b]);
            let mut chart = ChartBuilder::on(&areas[report.params.len()])
                .caption("impact speeds, joint draws", ("sans-serif", 14))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
                .map_err(draw_err)?;
            draw_mesh(&mut chart, &label(&table.columns[a]), &label(&table.columns[b]))?;
            chart
                .draw_series(
                    xs.iter()
                        .zip(&ys)
                        .filter(|(x, y)| x.is_finite() && y.is_finite())
                        .map(|(&x, &y)| Circle::new((x, y), 2, BAR.mix(0.35).filled())),
                )
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::histogram;

    #[test]
    fn histogram_counts_every_finite_draw_once() {
        let values = [0.0, 0.05, 0.5, 0.99, 1.0, f64::NAN];
        let counts = histogram(&values, 0.0, 1.0, 10);
        assert_eq!(counts.iter().sum::<usize>(), 5);
        assert_eq!((counts[0], counts[5], counts[9]), (2, 1, 2));
    }
}
