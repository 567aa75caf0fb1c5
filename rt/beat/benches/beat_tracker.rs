//! Speed of the streaming beat tracker: 30 s of generated music at 44.1 kHz stereo (the
//! resampler included) and at the analysis rate, pushed in 512-frame blocks as live audio
//! arrives. cpuRTF = time per run / 30 s; the goal is at most 0.005. The last cases run the
//! analysis rate without the metrical-level memory and with the beat network
//! (`phase_onsets = "net"`), so their costs show side by side.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use tactus_beat::{BeatTracker, PhaseOnsets, TrackerConfig, TrackerEvent};

#[path = "../tests/common/drums.rs"]
#[allow(dead_code)]
mod drums;

const SECONDS: f64 = 30.0;

fn track(audio: &[f32], rate: u32, channels: usize, config: &TrackerConfig) -> usize {
    let mut tracker = BeatTracker::new(rate, config.clone()).unwrap();
    let mut beats = 0;
    for block in audio.chunks(512 * channels) {
        tracker.push_interleaved(block, channels, &mut |e| {
            if let TrackerEvent::Beat(_) = e {
                beats += 1;
            }
        });
    }
    beats
}

fn bench(c: &mut Criterion) {
    let truth = drums::beat_times(|t| 96.0 + t, 0.2, SECONDS);
    let mut group = c.benchmark_group("beat_tracker_30s");
    group.sample_size(20);
    let mut no_level_memory = TrackerConfig::default();
    no_level_memory.tempo.level_memory_s = 0.0;
    let beat_net = TrackerConfig {
        phase_onsets: PhaseOnsets::Net,
        ..TrackerConfig::default()
    };
    let cases = [
        (44_100u32, 2usize, TrackerConfig::default(), ""),
        (22_050, 1, TrackerConfig::default(), ""),
        (22_050, 1, no_level_memory, "_no_level_memory"),
        (22_050, 1, beat_net, "_beat_net"),
    ];
    for (rate, channels, config, label) in cases {
        let mono = drums::render(&truth, rate, SECONDS, 1);
        let audio: Vec<f32> = mono
            .iter()
            .flat_map(|&x| std::iter::repeat_n(x, channels))
            .collect();
        group.bench_function(format!("{rate}Hz_{channels}ch{label}"), |b| {
            b.iter(|| black_box(track(black_box(&audio), rate, channels, &config)))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
