//! Time lines: the beat tracker over one input, and a dance.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

use super::{draw_legend, register_font, tempo_panel};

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
