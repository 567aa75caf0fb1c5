//! PNG plots with plotters, using the bundled DejaVu Sans font (Bitstream Vera licence, see
//! `assets/`), so plots render the same on any machine without system fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result};
use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The legend of every figure here: a framed, mostly opaque white box at `position`.
fn draw_legend<'a, DB, CT>(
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

fn register_font() {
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
fn tempo_panel(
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

/// Beat tracker timeline: waveform, onset function and tempo over time, committed beats as
/// vertical lines (and the moment each was committed as a tick on the onset panel).
pub fn beat_timeline(path: &Path, title: &str, run: &tactus_beat::track::TrackRun) -> Result<()> {
    register_font();
    let end = run.duration_s.max(0.1);
    let root = BitMapBackend::new(path, (1400, 900)).into_drawing_area();
    root.fill(&WHITE).context("drawing the plot")?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .context("drawing the title")?;
    let panels = root.split_evenly((3, 1));
    let beat_color = RGBColor(200, 30, 30);

    let peak = run
        .envelope
        .iter()
        .map(|e| e.1.abs().max(e.2.abs()))
        .fold(0.01f32, f32::max);
    let mut wave = ChartBuilder::on(&panels[0])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..end, -peak..peak)
        .context("setting up the waveform panel")?;
    wave.configure_mesh()
        .y_desc("waveform")
        .label_style(("sans-serif", 14))
        .draw()
        .context("drawing the axes")?;
    wave.draw_series(
        run.envelope
            .iter()
            .map(|&(t, lo, hi)| PathElement::new(vec![(t, lo), (t, hi)], RGBColor(60, 90, 160))),
    )
    .context("drawing the waveform")?;
    wave.draw_series(run.beats.iter().map(|b| {
        PathElement::new(
            vec![(b.time_s, -peak), (b.time_s, peak)],
            beat_color.stroke_width(1),
        )
    }))
    .context("drawing the beats")?;

    let top = run.frames.iter().map(|f| f.onset).fold(0.01f32, f32::max);
    let mut onset = ChartBuilder::on(&panels[1])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..end, 0.0..top * 1.05)
        .context("setting up the onset panel")?;
    onset
        .configure_mesh()
        .y_desc("onset strength")
        .label_style(("sans-serif", 14))
        .draw()
        .context("drawing the axes")?;
    onset
        .draw_series(LineSeries::new(
            run.frames.iter().map(|f| (f.time_s, f.onset)),
            RGBColor(30, 120, 60),
        ))
        .context("drawing the onset function")?;
    onset
        .draw_series(
            run.beats.iter().map(|b| {
                PathElement::new(vec![(b.time_s, 0.0), (b.time_s, top)], beat_color.mix(0.6))
            }),
        )
        .context("drawing the beats")?
        .label("committed beat")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], beat_color));
    onset
        .draw_series(run.beats.iter().map(|b| {
            PathElement::new(
                vec![(b.emit_s, top * 0.9), (b.time_s, top * 0.9)],
                BLACK.stroke_width(2),
            )
        }))
        .context("drawing the notice")?
        .label("notice (commit → beat)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    draw_legend(&mut onset, SeriesLabelPosition::MiddleRight, 14)?;

    let curve: Vec<(f64, f64)> = run
        .frames
        .iter()
        .filter(|f| f.bpm > 0.0)
        .map(|f| (f.time_s, f.bpm))
        .collect();
    let intervals: Vec<(f64, f64)> = run
        .beats
        .windows(2)
        .map(|w| (w[1].time_s, 60.0 / (w[1].time_s - w[0].time_s)))
        .collect();
    tempo_panel(&panels[2], 0.0..end, &curve, &intervals, beat_color)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The dance timeline: beats (true and committed) with pose arrivals, joint angles, tempo.
pub fn dance_timeline(
    path: &Path,
    title: &str,
    run: &tactus_learners::landing::DanceRun,
    truth: Option<&[f64]>,
) -> Result<()> {
    register_font();
    let zero = run.audio_zero_tick;
    let end = run
        .trace
        .last()
        .map_or(run.duration_s, |t| (t.0 - zero) / 1000.0)
        .max(run.duration_s)
        .max(0.1);
    let start = run
        .trace
        .first()
        .map_or(0.0, |t| ((t.0 - zero) / 1000.0).min(0.0));
    let root = BitMapBackend::new(path, (1600, 1000)).into_drawing_area();
    root.fill(&WHITE).context("drawing the plot")?;
    let root = root
        .titled(&format!("tactus dance: {title}"), ("sans-serif", 22))
        .context("drawing the title")?;
    let (top, rest) = root.split_vertically(220);
    let (middle, bottom) = rest.split_vertically(560);
    let truth_color = RGBColor(150, 150, 150);
    let beat_color = RGBColor(200, 30, 30);
    let arrival_color = RGBColor(20, 120, 40);

    let mut beats = ChartBuilder::on(&top)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(start..end, 0.0..3.0)
        .context("setting up the beat panel")?;
    beats
        .configure_mesh()
        .disable_mesh()
        .y_labels(0)
        .y_desc("beats / arrivals")
        .label_style(("sans-serif", 14))
        .draw()
        .context("drawing the axes")?;
    if let Some(truth) = truth {
        beats
            .draw_series(
                truth
                    .iter()
                    .filter(|t| **t <= end)
                    .map(|&t| PathElement::new(vec![(t, 2.0), (t, 3.0)], truth_color)),
            )
            .context("drawing true beats")?
            .label("true beat")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], truth_color));
    }
    beats
        .draw_series(
            run.beats
                .iter()
                .map(|b| PathElement::new(vec![(b.0, 1.0), (b.0, 2.0)], beat_color)),
        )
        .context("drawing committed beats")?
        .label("committed beat")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], beat_color));
    beats
        .draw_series(run.moves.iter().filter_map(|m| {
            let t = (m.arrival_tick? as f64 - zero) / 1000.0;
            Some(TriangleMarker::new((t, 0.5), 7, arrival_color.filled()))
        }))
        .context("drawing arrivals")?
        .label("pose reached (all joints within 0.05 rad)")
        .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, arrival_color.filled()));
    draw_legend(&mut beats, SeriesLabelPosition::UpperRight, 13)?;

    let mut joints = ChartBuilder::on(&middle)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(start..end, -3.2..3.2)
        .context("setting up the joint panel")?;
    joints
        .configure_mesh()
        .y_desc("joint angle [rad]")
        .label_style(("sans-serif", 14))
        .draw()
        .context("drawing the axes")?;
    let names = tactus_ipc::joint_names();
    for j in 0..tactus_ipc::NUM_JOINTS {
        let color = Palette99::pick(j).to_rgba();
        joints
            .draw_series(LineSeries::new(
                run.trace.iter().map(|(t, q)| ((*t - zero) / 1000.0, q[j])),
                color.stroke_width(if j < 7 { 2 } else { 1 }),
            ))
            .context("drawing joint angles")?
            .label(names[j].clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    joints
        .draw_series(run.moves.iter().filter_map(|m| {
            let t = (m.arrival_tick? as f64 - zero) / 1000.0;
            Some(PathElement::new(
                vec![(t, -3.2), (t, 3.2)],
                arrival_color.mix(0.5),
            ))
        }))
        .context("drawing arrivals")?;
    draw_legend(&mut joints, SeriesLabelPosition::UpperLeft, 11)?;

    let curve: Vec<(f64, f64)> = run.beats.iter().map(|b| (b.0, b.2)).collect();
    tempo_panel(&bottom, start..end, &curve, &[], beat_color)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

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
