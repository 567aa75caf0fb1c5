//! The streaming beat tracker on generated music: accuracy at several sample rates and channel
//! counts, beats committed ahead of time, a tempo change followed, strict causality, and bad
//! input (silence, noise, NaN, very short input) handled without panics.

use tactus_beat::{Beat, BeatTracker, FrameReport, TrackerConfig, TrackerEvent};

mod common;
use common::drums::{Noise, beat_times, f_measure, render, render_sixteenths};

/// Runs `samples` (interleaved, `channels`) through a tracker in 512-frame blocks.
fn run(samples: &[f32], rate: u32, channels: usize) -> (Vec<Beat>, Vec<FrameReport>, BeatTracker) {
    run_with(samples, rate, channels, TrackerConfig::default())
}

/// The same with other settings.
fn run_with(
    samples: &[f32],
    rate: u32,
    channels: usize,
    config: TrackerConfig,
) -> (Vec<Beat>, Vec<FrameReport>, BeatTracker) {
    let mut tracker = BeatTracker::new(rate, config).unwrap().with_frame_reports();
    let mut beats = Vec::new();
    let mut frames = Vec::new();
    for block in samples.chunks(512 * channels) {
        tracker.push_interleaved(block, channels, &mut |e| match e {
            TrackerEvent::Beat(b) => beats.push(b),
            TrackerEvent::Frame(f) => frames.push(f),
            TrackerEvent::TempoFeatures(_) => {}
        });
    }
    (beats, frames, tracker)
}

fn times(beats: &[Beat]) -> Vec<f64> {
    beats.iter().map(|b| b.time_s).collect()
}

#[test]
fn steady_groove_is_tracked_at_every_common_rate() {
    let truth = beat_times(|_| 120.0, 0.5, 20.0);
    for rate in [16_000, 22_050, 44_100, 48_000] {
        let mono = render(&truth, rate, 20.0, 7);
        let (beats, _, _) = run(&mono, rate, 1);
        let f = f_measure(&truth, &times(&beats), 5.0);
        assert!(f >= 0.95, "{rate} Hz: F = {f:.3}");
    }
}

#[test]
fn stereo_input_is_mixed_down() {
    let truth = beat_times(|_| 100.0, 0.3, 20.0);
    let mono = render(&truth, 44_100, 20.0, 3);
    let stereo: Vec<f32> = mono.iter().flat_map(|&x| [x, 0.5 * x]).collect();
    let (beats, _, _) = run(&stereo, 44_100, 2);
    let f = f_measure(&truth, &times(&beats), 5.0);
    assert!(f >= 0.95, "F = {f:.3}");
}

#[test]
fn every_beat_is_committed_ahead_with_the_minimum_notice() {
    let truth = beat_times(|_| 132.0, 0.2, 15.0);
    let (beats, _, _) = run(&render(&truth, 22_050, 15.0, 11), 22_050, 1);
    let config = TrackerConfig::default();
    assert!(beats.len() > 20);
    for pair in beats.windows(2) {
        assert!(pair[1].time_s > pair[0].time_s, "beats out of order");
    }
    for b in &beats {
        let notice = b.time_s - b.emit_s;
        assert!(
            notice >= config.min_notice_s - 1e-9 && notice <= config.commit_ahead_s + 0.05,
            "beat {:.3} committed {notice:.3} s ahead",
            b.time_s
        );
    }
}

#[test]
fn a_tempo_step_is_followed_within_three_seconds() {
    let change = 12.0;
    let bpm = |t: f64| if t < change { 100.0 } else { 140.0 };
    let truth = beat_times(bpm, 0.4, 26.0);
    let (beats, frames, _) = run(&render(&truth, 22_050, 26.0, 5), 22_050, 1);
    let late: Vec<_> = frames
        .iter()
        .filter(|f| f.time_s > change + 3.0 && (f.bpm / 140.0 - 1.0).abs() > 0.04)
        .map(|f| (f.time_s, f.bpm))
        .collect();
    assert!(
        late.is_empty(),
        "still off after the change: {:?}",
        &late[..late.len().min(5)]
    );
    let before = f_measure(&truth, &times(&beats), 5.0);
    assert!(before >= 0.85, "F = {before:.3}");
}

/// Seconds after `change` until every later committed beat lies within 70 ms of a true beat.
fn seconds_to_regain_the_grid(truth: &[f64], beats: &[Beat], change: f64) -> f64 {
    let off = |b: &Beat| {
        truth
            .iter()
            .map(|t| (t - b.time_s).abs())
            .fold(f64::INFINITY, f64::min)
            > 0.07
    };
    let end = truth.last().unwrap() + 0.2;
    beats
        .iter()
        .filter(|b| b.time_s > change && b.time_s < end && off(b))
        .map(|b| b.time_s - change)
        .fold(0.0, f64::max)
}

#[test]
fn after_a_tempo_step_the_beats_are_back_on_the_grid_within_two_seconds() {
    for (before, after, seed) in [(100.0, 140.0, 5), (150.0, 110.0, 8)] {
        let change = 12.0;
        let truth = beat_times(|t| if t < change { before } else { after }, 0.4, 26.0);
        let (beats, _, _) = run(&render(&truth, 22_050, 26.0, seed), 22_050, 1);
        for pair in beats.windows(2) {
            let gap = pair[1].time_s - pair[0].time_s;
            assert!(
                gap >= 0.4 * pair[1].period_s,
                "{before} → {after} BPM: beats {:.3} and {:.3} are too close",
                pair[0].time_s,
                pair[1].time_s
            );
        }
        let regained = seconds_to_regain_the_grid(&truth, &beats, change);
        assert!(
            regained <= 2.0,
            "{before} → {after} BPM: a beat {regained:.2} s after the change is off the grid"
        );
    }
}

/// Median offset \[ms\] of the beats committed after 8 s from the nearest true beat (those
/// within 70 ms of one).
fn median_offset_ms(truth: &[f64], beats: &[Beat]) -> f64 {
    let mut offsets: Vec<f64> = beats
        .iter()
        .filter(|b| b.time_s > 8.0)
        .map(|b| {
            let nearest = truth
                .iter()
                .min_by(|x, y| (*x - b.time_s).abs().total_cmp(&(*y - b.time_s).abs()))
                .unwrap();
            1000.0 * (b.time_s - nearest)
        })
        .filter(|o| o.abs() < 70.0)
        .collect();
    assert!(
        offsets.len() > 20,
        "only {} beats on the grid",
        offsets.len()
    );
    offsets.sort_by(f64::total_cmp);
    offsets[offsets.len() / 2]
}

#[test]
fn beats_in_a_tempo_ramp_are_placed_as_well_as_at_a_steady_tempo() {
    let seconds = 26.0;
    let steady = beat_times(|_| 112.0, 0.3, seconds);
    let (beats, _, _) = run(&render(&steady, 22_050, seconds, 4), 22_050, 1);
    let baseline = median_offset_ms(&steady, &beats);
    for (from, to, seed) in [(90.0, 135.0, 4), (140.0, 95.0, 6)] {
        let truth = beat_times(|t| from + (to - from) * t / seconds, 0.3, seconds);
        let (beats, _, _) = run(&render(&truth, 22_050, seconds, seed), 22_050, 1);
        let median = median_offset_ms(&truth, &beats);
        eprintln!("{from} → {to} BPM: median offset {median:+.1} ms (steady {baseline:+.1})");
        assert!(
            (median - baseline).abs() <= 8.0,
            "{from} → {to} BPM: median offset {median:+.1} ms, at a steady tempo {baseline:+.1} ms"
        );
    }
}

#[test]
fn a_beat_grid_half_a_beat_off_is_moved_onto_the_beats() {
    // The groove jumps by half a beat at 8 s: the grid the tracker has locked onto now falls
    // between the beats, and looking for each beat near one period after the last keeps it there.
    let jump = 8.0;
    let mut truth = beat_times(|_| 120.0, 0.25, jump);
    let after = beat_times(|_| 120.0, jump, 24.0);
    truth.extend(&after);
    let audio = render(&truth, 22_050, 24.0, 4);
    let regained = |config: TrackerConfig| {
        let (beats, _, _) = run_with(&audio, 22_050, 1, config);
        seconds_to_regain_the_grid(&truth, &beats, jump)
    };
    let moved = regained(TrackerConfig::default());
    let stuck = regained(TrackerConfig {
        offbeat_ratio: 0.0,
        ..TrackerConfig::default()
    });
    eprintln!("back on the beats {moved:.2} s after the jump ({stuck:.2} s without the check)");
    assert!(
        moved <= 5.0,
        "a beat {moved:.2} s after the jump is off the grid"
    );
    assert!(
        stuck > moved + 2.0,
        "without the check: {stuck:.2} s; the test shows nothing"
    );
}

#[test]
fn a_beat_grid_a_quarter_beat_off_is_moved_onto_the_beats() {
    // An even stream of sixteenths whose beats are only accented (30 % louder) is held back
    // or pushed on by a quarter beat (125 ms at 120 BPM) at 8 s: the grid the tracker holds now
    // falls on the sixteenths beside the beats, where there are onsets too, and looking for each
    // beat near one period after the last keeps it there.
    const ACCENT: f32 = 1.3;
    let jump = 8.0;
    for shift in [0.125, -0.125] {
        let mut truth = beat_times(|_| 120.0, 0.25, jump);
        let resumed = truth.last().unwrap() + 0.5 + shift;
        truth.extend(beat_times(|_| 120.0, resumed, 24.0));
        let audio = render_sixteenths(&truth, 22_050, 24.0, ACCENT);
        let scores = |config: TrackerConfig| {
            let estimate = times(&run_with(&audio, 22_050, 1, config).0);
            let before: Vec<f64> = estimate.iter().copied().filter(|t| *t < jump).collect();
            let truth_before: Vec<f64> = truth.iter().copied().filter(|t| *t < jump).collect();
            let locked = f_measure(&truth_before, &before, 3.0);
            (locked, f_measure(&truth, &estimate, jump + 7.0))
        };
        let (locked, moved) = scores(TrackerConfig::default());
        let (locked_without, stuck) = scores(TrackerConfig {
            offbeat_ratio: 0.0,
            ..TrackerConfig::default()
        });
        eprintln!(
            "shifted {shift:+.3} s: F {moved:.2} from 7 s after ({stuck:.2} without the check)"
        );
        assert!(
            locked >= 0.95 && locked_without >= 0.95,
            "not on the beats before the shift: F {locked:.2} ({locked_without:.2} without the check)"
        );
        assert!(
            moved >= 0.9,
            "shifted {shift:+.3} s: F {moved:.2} from 7 s after, off the grid"
        );
        assert!(
            stuck <= 0.5,
            "shifted {shift:+.3} s: F {stuck:.2} without the check; the test shows nothing"
        );
    }
}

#[test]
fn beats_committed_before_a_cut_do_not_depend_on_what_follows() {
    let truth = beat_times(|t| 110.0 + t, 0.1, 20.0);
    let audio = render(&truth, 44_100, 20.0, 9);
    let (full, _, _) = run(&audio, 44_100, 1);
    let cut_s = 11.3;
    let (prefix, _, _) = run(&audio[..(cut_s * 44_100.0) as usize], 44_100, 1);
    let committed: Vec<&Beat> = full.iter().filter(|b| b.emit_s <= cut_s).collect();
    assert!(committed.len() > 10);
    assert_eq!(committed.len(), prefix.len());
    for (a, b) in committed.iter().zip(&prefix) {
        assert_eq!(**a, *b);
    }
}

#[test]
fn silence_gives_no_beats_and_music_after_it_does() {
    let rate = 22_050;
    let (beats, _, _) = run(&vec![0.0; 20 * rate as usize], rate, 1);
    assert!(beats.is_empty(), "{} beats in silence", beats.len());

    let truth = beat_times(|_| 120.0, 10.0, 25.0);
    let mut audio = render(&truth, rate, 25.0, 2);
    audio[..10 * rate as usize].fill(0.0);
    let (beats, _, _) = run(&audio, rate, 1);
    assert!(
        beats.iter().all(|b| b.time_s > 10.0),
        "a beat in the silent part"
    );
    assert!(f_measure(&truth, &times(&beats), 15.0) >= 0.9);
}

#[test]
fn noise_clipping_nan_and_tiny_inputs_do_not_panic() {
    let rate = 44_100;
    let mut noise = Noise::new(42);
    let white: Vec<f32> = (0..10 * rate).map(|_| 0.5 * noise.next()).collect();
    run(&white, rate, 1);

    let truth = beat_times(|_| 120.0, 0.5, 12.0);
    let clipped: Vec<f32> = render(&truth, rate, 12.0, 4)
        .iter()
        .map(|x| (x * 20.0).clamp(-1.0, 1.0))
        .collect();
    let (beats, _, _) = run(&clipped, rate, 1);
    assert!(f_measure(&truth, &times(&beats), 5.0) >= 0.9);

    let mut with_nan = render(&truth, rate, 12.0, 4);
    for x in with_nan.iter_mut().step_by(997) {
        *x = f32::NAN;
    }
    with_nan[5] = f32::INFINITY;
    let (beats, _, tracker) = run(&with_nan, rate, 1);
    assert!(tracker.non_finite_samples() > 500);
    assert!(beats.iter().all(|b| b.time_s.is_finite()));

    let (beats, _, _) = run(&render(&truth, rate, 0.5, 1), rate, 1);
    assert!(beats.is_empty());
    let (beats, _, _) = run(&[], rate, 1);
    assert!(beats.is_empty());
    for channels in [1, 3, 6] {
        run(&vec![0.1; 1000 * channels], 8_000, channels);
    }
}

#[test]
fn bad_settings_and_rates_are_refused_with_a_reason() {
    assert!(BeatTracker::new(0, TrackerConfig::default()).is_err());
    assert!(BeatTracker::new(10_000_000, TrackerConfig::default()).is_err());
    let mut config = TrackerConfig::default();
    config.tempo.min_bpm = 300.0;
    let err = BeatTracker::new(44_100, config).err().unwrap();
    assert!(err.to_string().contains("min_bpm"), "{err}");
    let config = TrackerConfig {
        commit_ahead_s: 0.01,
        ..TrackerConfig::default()
    };
    assert!(BeatTracker::new(44_100, config).is_err());
    let mut config = TrackerConfig::default();
    config.tempo.model_temperature = f64::NAN;
    let err = BeatTracker::new(44_100, config).err().unwrap();
    assert!(err.to_string().contains("model_temperature"), "{err}");
    let config = TrackerConfig {
        offbeat_ratio: -1.0,
        ..TrackerConfig::default()
    };
    let err = BeatTracker::new(44_100, config).err().unwrap();
    assert!(err.to_string().contains("offbeat_ratio"), "{err}");
}

#[test]
fn beats_in_free_time_have_low_confidence_and_it_returns_with_the_pulse() {
    // A groove at 120 BPM, 10 s of drums at random times (gaps of 0.15-0.9 s: no pulse),
    // then the groove again.
    let rate = 22_050;
    let mut noise = Noise::new(11);
    let mut hits = beat_times(|_| 120.0, 0.5, 10.0);
    let mut t = 10.0;
    while t < 20.0 {
        hits.push(t);
        t += 0.525 + 0.375 * f64::from(noise.next());
    }
    hits.extend(beat_times(|_| 120.0, 20.0, 32.0));
    let audio = render(&hits, rate, 32.0, 5);
    let (beats, _, _) = run(&audio, rate, 1);
    let confidence_in = |from: f64, to: f64| -> Vec<f64> {
        beats
            .iter()
            .filter(|b| (from..to).contains(&b.time_s))
            .map(|b| b.confidence)
            .collect()
    };
    let sure = |c: &[f64]| c.iter().filter(|&&c| c >= 0.5).count() as f64 / c.len() as f64;
    let before = confidence_in(5.0, 10.0);
    let free = confidence_in(13.0, 20.0);
    let after = confidence_in(25.0, 32.0);
    assert!(sure(&before) >= 0.9, "in time before: {before:.2?}");
    assert!(
        !free.is_empty() && sure(&free) == 0.0,
        "free time: {free:.2?}"
    );
    assert!(sure(&after) >= 0.9, "in time after: {after:.2?}");
    // The tempo model's belief alone does not see it: it stays sure of some tempo.
    let tempo_only = TrackerConfig {
        clear_pulse_ratio: 1.0,
        irregular_intervals: 0.0,
        ..TrackerConfig::default()
    };
    let (beats, _, _) = run_with(&audio, rate, 1, tempo_only);
    let free: Vec<f64> = beats
        .iter()
        .filter(|b| (13.0..20.0).contains(&b.time_s))
        .map(|b| b.confidence)
        .collect();
    assert!(sure(&free) > 0.5, "tempo alone in free time: {free:.2?}");
}

#[test]
fn loud_knocks_between_the_beats_do_not_take_the_grid_with_the_onset_cap() {
    // A room's transients (a door, a dropped glass): a 20 ms burst every 2.7 s, between the
    // beats at phases that wander, peaking over ten times as loud as the drums.
    let truth = beat_times(|_| 120.0, 0.25, 30.0);
    let mut audio = render(&truth, 22_050, 30.0, 6);
    let mut noise = Noise::new(99);
    let mut at = 4.1;
    while at < 30.0 {
        let start = (at * 22_050.0) as usize;
        for (k, x) in audio[start..].iter_mut().take(441).enumerate() {
            *x += 12.0 * (-(k as f32) / 90.0).exp() * noise.next();
        }
        at += 2.7;
    }
    let peak = audio.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    audio.iter_mut().for_each(|x| *x /= peak);
    let f = |config: TrackerConfig| {
        let (beats, _, _) = run_with(&audio, 22_050, 1, config);
        f_measure(&truth, &times(&beats), 8.0)
    };
    let capped = f(TrackerConfig {
        onset_cap: 3.0,
        ..TrackerConfig::default()
    });
    let uncapped = f(TrackerConfig::default());
    eprintln!("F with the cap {capped:.3}, without {uncapped:.3}");
    assert!(capped >= 0.9, "F {capped:.3} with the cap");
    assert!(
        capped > uncapped + 0.05,
        "without the cap F {uncapped:.3}: the test shows nothing"
    );
}
