//! Learning-from-demonstration figures.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

use super::{draw_legend, register_font};

/// What a learning-from-demonstration figure shows (like the thesis's figures 4.x):
/// demonstrations with their key-points, the ordered centroids, and the generalised path.
pub struct LfdFigure<'a> {
    /// Title above the panels.
    pub title: &'a str,
    /// Coordinate names, one per column of the points (e.g. "x [m]").
    pub names: &'a [&'a str],
    /// Spatial views: pairs of coordinate indices (horizontal, vertical).
    pub views: &'a [(usize, usize)],
    /// Each demonstration: times [s] and points.
    pub demos: &'a [(Vec<f64>, Vec<Vec<f64>>)],
    /// Key-point sample indices of each demonstration.
    pub keypoints: &'a [Vec<usize>],
    /// Ordered centroids: time on the generalised time line [s] and point.
    pub centroids: &'a [(f64, Vec<f64>)],
    /// The generalised path: times [s] and points.
    pub generalised: (&'a [f64], &'a [Vec<f64>]),
}

/// Draws an [`LfdFigure`]: the spatial views side by side on top, each coordinate over
/// normalised time (0 = start, 1 = end of each path) below.
pub fn lfd_figure(path: &Path, fig: &LfdFigure<'_>) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (1500, 1000)).into_drawing_area();
    root.fill(&WHITE).context("drawing the plot")?;
    let root = root
        .titled(fig.title, ("sans-serif", 22))
        .context("drawing the title")?;
    let (top, bottom) = root.split_vertically(560);
    let demo_color = RGBColor(170, 170, 190);
    let key_color = RGBColor(40, 90, 200);
    let centroid_color = RGBColor(220, 120, 0);
    let learned_color = RGBColor(200, 20, 40);
    let range = |c: usize| {
        let all = fig
            .demos
            .iter()
            .flat_map(|d| d.1.iter())
            .chain(fig.generalised.1)
            .map(|p| p[c]);
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let pad = ((hi - lo) * 0.05).max(1e-6);
        (lo - pad)..(hi + pad)
    };
    let views = top.split_evenly((1, fig.views.len().max(1)));
    for (area, &(cx, cy)) in views.iter().zip(fig.views) {
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(range(cx), range(cy))
            .context("setting up a spatial view")?;
        chart
            .configure_mesh()
            .x_desc(fig.names[cx])
            .y_desc(fig.names[cy])
            .label_style(("sans-serif", 13))
            .draw()
            .context("drawing the axes")?;
        for (k, (_, points)) in fig.demos.iter().enumerate() {
            let s = chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p[cx], p[cy])),
                    demo_color,
                ))
                .context("drawing a demonstration")?;
            if k == 0 {
                s.label("demonstrations")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], demo_color));
            }
        }
        chart
            .draw_series(
                fig.demos
                    .iter()
                    .zip(fig.keypoints)
                    .flat_map(|(d, ks)| ks.iter().map(move |&i| (d.1[i][cx], d.1[i][cy])))
                    .map(|p| Circle::new(p, 3, key_color.filled())),
            )
            .context("drawing key-points")?
            .label("key-points")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, key_color.filled()));
        chart
            .draw_series(LineSeries::new(
                fig.generalised.1.iter().map(|p| (p[cx], p[cy])),
                learned_color.stroke_width(3),
            ))
            .context("drawing the generalised path")?
            .label("generalised")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], learned_color.stroke_width(3))
            });
        chart
            .draw_series(
                fig.centroids
                    .iter()
                    .map(|(_, p)| TriangleMarker::new((p[cx], p[cy]), 7, centroid_color.filled())),
            )
            .context("drawing centroids")?
            .label("ordered centroids")
            .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, centroid_color.filled()));
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
    }
    let coords = bottom.split_evenly((1, fig.names.len().max(1)));
    let end = fig.generalised.0.last().copied().unwrap_or(1.0).max(1e-9);
    for (c, area) in coords.iter().enumerate().take(fig.names.len()) {
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..1.0, range(c))
            .context("setting up a coordinate panel")?;
        chart
            .configure_mesh()
            .x_desc("normalised time")
            .y_desc(fig.names[c])
            .label_style(("sans-serif", 13))
            .draw()
            .context("drawing the axes")?;
        for (times, points) in fig.demos {
            let d = times.last().copied().unwrap_or(1.0).max(1e-9);
            chart
                .draw_series(LineSeries::new(
                    times.iter().zip(points).map(|(t, p)| (t / d, p[c])),
                    demo_color,
                ))
                .context("drawing a demonstration")?;
        }
        chart
            .draw_series(LineSeries::new(
                fig.generalised
                    .0
                    .iter()
                    .zip(fig.generalised.1)
                    .map(|(t, p)| (t / end, p[c])),
                learned_color.stroke_width(3),
            ))
            .context("drawing the generalised path")?;
        chart
            .draw_series(
                fig.centroids
                    .iter()
                    .map(|(t, p)| TriangleMarker::new((t / end, p[c]), 6, centroid_color.filled())),
            )
            .context("drawing centroids")?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
