//! PNG plots with plotters, using the bundled DejaVu Sans font (Bitstream Vera licence, see
//! `assets/`), so plots render the same on any machine without system fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result};
use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font is a valid TTF; failing here is a build defect.
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            panic!("bundled DejaVu Sans font is not a valid TTF");
        }
    });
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
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .context("drawing the legend")?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
