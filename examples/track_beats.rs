//! Track the beats of an audio file with the library API: the file is decoded block by block
//! (`tactus_beat::source::FileSource`: WAV, FLAC, MP3, OGG) and streamed through the tracker
//! as live audio would be; every beat is printed when it is committed, with how far ahead of
//! the beat that was.
//!
//! `cargo run --example track_beats -- [FILE]` (default: the clip `tactus dance` plays).

use std::path::PathBuf;

use tactus_beat::TrackerConfig;
use tactus_beat::source::{AudioSource, FileSource};
use tactus_beat::track::{Keep, track};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/assets/music/funk_100-108.wav"
            ))
        });
    let mut source = FileSource::open(&path)?;
    let spec = source.spec();
    println!(
        "{}: {} Hz, {} channel(s)",
        path.display(),
        spec.rate,
        spec.channels
    );
    println!(
        "{:>9} {:>9} {:>7} {:>6}",
        "beat [s]", "notice", "BPM", "conf"
    );
    let run = track::<Box<dyn std::error::Error>>(
        &mut source,
        TrackerConfig::default(),
        Keep::default(),
        &mut |beat, _| {
            println!(
                "{:>9.3} {:>7.0}ms {:>7.1} {:>6.2}",
                beat.time_s,
                (beat.time_s - beat.emit_s) * 1000.0,
                60.0 / beat.period_s,
                beat.confidence
            );
            Ok(())
        },
    )?;
    println!("{} beats in {:.1} s", run.beats.len(), run.duration_s);
    for warning in &run.warnings {
        println!("warning: {warning}");
    }
    Ok(())
}
