//! PNG plots with plotters, using the bundled DejaVu Sans font (Bitstream Vera licence, see
//! `assets/`), so plots render the same on any machine without system fonts.

use std::path::Path;
use std::sync::Once;

mod lfd;
mod timelines;

pub use lfd::{LfdFigure, lfd_figure};
pub use timelines::{beat_timeline, dance_timeline};

use anyhow::{Context, Result};
use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// The legend of every figure here: a framed, mostly opaque white box at `position`.
pub(crate) fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font_size: u32,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate,
    DrawingAreaErrorKind<DB::ErrorType>: std::error::Error + Send + Sync + 'static,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", font_size))
        .draw()
        .context("drawing the legend")
}

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font is a valid TTF; failing here is a build defect.
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            panic!("bundled DejaVu Sans font is not a valid TTF");
        }
    });
}

/// A tempo-over-time panel: `curve` (time s, BPM) as a line, `marks` as dots in `mark_color`,
/// the BPM axis fitted to the curve.
pub(crate) fn tempo_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    time: std::ops::Range<f64>,
    curve: &[(f64, f64)],
    marks: &[(f64, f64)],
    mark_color: RGBColor,
) -> Result<()> {
    let (lo, hi) = curve.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    let (lo, hi) = if lo <= hi {
        (lo * 0.9, hi * 1.1)
    } else {
        (40.0, 240.0)
    };
    let mut tempo = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(time, lo..hi)
        .context("setting up the tempo panel")?;
    tempo
        .configure_mesh()
        .x_desc("audio time [s]")
        .y_desc("tempo [BPM]")
        .label_style(("sans-serif", 14))
        .draw()
        .context("drawing the axes")?;
    tempo
        .draw_series(LineSeries::new(
            curve.iter().copied(),
            RGBColor(120, 40, 160).stroke_width(2),
        ))
        .context("drawing the tempo")?;
    tempo
        .draw_series(
            marks
                .iter()
                .map(|&p| Circle::new(p, 3, mark_color.filled())),
        )
        .context("drawing beat intervals")?;
    Ok(())
}

/// One named series of (x, count) histogram buckets.
pub struct HistogramSeries<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Bucket lower edges [µs] and counts.
    pub buckets: &'a [(f64, u64)],
    /// Line colour.
    pub color: RGBColor,
}

/// Draws latency histograms (log count over µs) into a PNG.
pub fn latency_histogram(path: &Path, title: &str, series: &[HistogramSeries<'_>]) -> Result<()> {
    register_font();
    let max_x = series
        .iter()
        .flat_map(|s| s.buckets.iter().map(|b| b.0))
        .fold(10.0f64, f64::max)
        * 1.05;
    let max_count = series
        .iter()
        .flat_map(|s| s.buckets.iter().map(|b| b.1))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).context("drawing the plot")?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (1.0f64..max_x.max(2.0)).log_scale(),
            (0.5f64..max_count * 2.0).log_scale(),
        )
        .context("setting up the plot")?;
    chart
        .configure_mesh()
        .x_desc("wake-up lateness [µs]")
        .y_desc("cycles")
        .label_style(("sans-serif", 15))
        .draw()
        .context("drawing the axes")?;
    for s in series {
        let color = s.color;
        // One stick per non-empty bucket: empty stretches stay empty instead of being bridged.
        chart
            .draw_series(s.buckets.iter().map(move |&(x, c)| {
                PathElement::new(
                    vec![(x.max(1.0), 0.5), (x.max(1.0), c as f64)],
                    color.mix(0.7).stroke_width(2),
                )
            }))
            .context("drawing a series")?
            .label(s.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::MiddleRight, 16)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
