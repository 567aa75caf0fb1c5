//! Track the beats of a WAV file with the library API: the samples go through the streaming
//! tracker block by block, as live audio would, and every beat is printed when it is
//! committed — with how far ahead of the beat that was.
//!
//! `cargo run --example track_beats -- [FILE.wav]` (default: the clip `tactus dance` plays).

use tactus_beat::{BeatTracker, TrackerConfig, TrackerEvent};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/assets/music/funk_100-108.wav").to_string()
    });
    let mut reader = hound::WavReader::open(&path).map_err(|e| format!("{path}: {e}"))?;
    let spec = reader.spec();
    let channels = usize::from(spec.channels);
    let samples: Vec<f32> = match spec.sample_format {
        hound::SampleFormat::Float => reader.samples::<f32>().collect::<Result<_, _>>()?,
        hound::SampleFormat::Int => {
            let scale = 1.0 / (1u64 << (spec.bits_per_sample - 1)) as f32;
            reader
                .samples::<i32>()
                .map(|s| s.map(|v| v as f32 * scale))
                .collect::<Result<_, _>>()?
        }
    };
    println!(
        "{path}: {} Hz, {channels} channel(s), {:.1} s",
        spec.sample_rate,
        samples.len() as f64 / channels as f64 / f64::from(spec.sample_rate)
    );
    let mut tracker = BeatTracker::new(spec.sample_rate, TrackerConfig::default())?;
    println!(
        "{:>9} {:>9} {:>7} {:>6}",
        "beat [s]", "notice", "BPM", "conf"
    );
    // 512 frames per block, what a capture callback typically delivers.
    for block in samples.chunks(512 * channels) {
        tracker.push_interleaved(block, channels, &mut |event| {
            if let TrackerEvent::Beat(beat) = event {
                println!(
                    "{:>9.3} {:>7.0}ms {:>7.1} {:>6.2}",
                    beat.time_s,
                    (beat.time_s - beat.emit_s) * 1000.0,
                    60.0 / beat.period_s,
                    beat.confidence
                );
            }
        });
    }
    Ok(())
}
