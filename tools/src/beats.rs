//! `tactus beats`: run the streaming beat tracker over a file or raw PCM on stdin, printing each
//! beat the moment it is committed.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use tactus_beat::{Beat, TrackerConfig};

use tactus_beat::source::{AudioSource, FileSource, RawFormat, RawSource};
use tactus_beat::track::{Keep, TrackRun, track};

/// Settings read from a TOML file (every field optional), or the defaults without one.
pub fn settings_or_default<T: serde::de::DeserializeOwned + Default>(
    path: Option<&std::path::Path>,
) -> Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("in {}", path.display()))
}

/// Tracker settings a user may want to change.
#[derive(Args, Debug, Clone, Default)]
pub struct TrackerArgs {
    /// TOML with any of the tracker's settings (`tactus beats --print-config` shows them all
    /// with their defaults); the options below override it.
    #[arg(long, value_name = "TOML")]
    pub tracker_config: Option<PathBuf>,
    /// Slowest tempo considered, BPM [default: 50].
    #[arg(long)]
    pub min_bpm: Option<f64>,
    /// Fastest tempo considered, BPM [default: 220].
    #[arg(long)]
    pub max_bpm: Option<f64>,
    /// Commit each beat once it is expected within this many seconds [default: 0.25].
    #[arg(long, value_name = "S")]
    pub commit_ahead: Option<f64>,
    /// Never commit a beat with less notice than this, seconds [default: 0.12].
    #[arg(long, value_name = "S")]
    pub min_notice: Option<f64>,
}

impl TrackerArgs {
    /// The tracker configuration these arguments describe.
    pub fn config(&self) -> Result<TrackerConfig> {
        let mut config: TrackerConfig = settings_or_default(self.tracker_config.as_deref())?;
        if let Some(v) = self.min_bpm {
            config.tempo.min_bpm = v;
        }
        if let Some(v) = self.max_bpm {
            config.tempo.max_bpm = v;
        }
        if let Some(v) = self.commit_ahead {
            config.commit_ahead_s = v;
        }
        if let Some(v) = self.min_notice {
            config.min_notice_s = v;
        }
        config.validate().context("tracker settings")?;
        Ok(config)
    }
}

/// Prints one committed beat per line: the beat time in seconds, then the emit time (seconds of
/// audio consumed when the beat was committed; always earlier than the beat).
#[derive(Args, Debug)]
#[command(
    after_help = "Examples:\n  tactus beats song.wav\n  tactus beats song.flac --json > beats.json\n  \
    tactus beats song.mp3 --plot song.png\n  sox song.wav -t raw -e signed -b 16 -c 1 -r 44100 - | \
    tactus beats - --raw s16le --rate 44100 --channels 1"
)]
pub struct BeatsCmd {
    /// Audio file (WAV, FLAC, MP3, OGG), or `-` for raw PCM on stdin (see --raw).
    #[arg(required_unless_present = "print_config")]
    pub input: Option<PathBuf>,
    /// Print every tracker setting with its default value (TOML) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Print one JSON object instead: beats, tempo curve and confidence.
    #[arg(long)]
    pub json: bool,
    /// Also draw waveform, onset function, beats and tempo over time into this PNG.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Also write the tempo model's features at every tempo update into this file, for
    /// training its likelihood (`scripts/train_tempo_model.py` reads it): a JSON header line
    /// (feature names, bin tempi), then per update the time and every bin's features as
    /// little-endian f32.
    #[arg(long, value_name = "FILE")]
    pub tempo_features: Option<PathBuf>,
    /// Encoding of raw PCM on stdin [possible values: s16le, f32le].
    #[arg(long, value_name = "FORMAT", default_value = "s16le")]
    pub raw: RawFormat,
    /// Sample rate of raw PCM on stdin.
    #[arg(long, default_value_t = 44_100)]
    pub rate: u32,
    /// Channels of raw PCM on stdin (interleaved).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=tactus_beat::source::MAX_CHANNELS as i64))]
    pub channels: u16,
    #[command(flatten)]
    pub tracker: TrackerArgs,
}

impl BeatsCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        if self.print_config {
            print!("{}", toml::to_string(&self.tracker.config()?)?);
            return Ok(());
        }
        let Some(input) = &self.input else {
            bail!("no input given");
        };
        // Settings first: a bad one is refused before anything is written.
        let config = self.tracker.config()?;
        let mut source: Box<dyn AudioSource> = if input.as_os_str() == "-" {
            Box::new(RawSource::new(
                std::io::stdin().lock(),
                self.raw,
                self.rate,
                usize::from(self.channels),
            )?)
        } else {
            Box::new(FileSource::open(input)?)
        };
        let stdout = std::io::stdout();
        let mut out = stdout.lock();
        let streaming = !self.json;
        if streaming {
            writeln!(out, "# beat_s emit_s")?;
        }
        let mut print = |beat: &Beat, _: &dyn AudioSource| -> Result<()> {
            if streaming {
                writeln!(out, "{:.4} {:.4}", beat.time_s, beat.emit_s)?;
                out.flush()?;
            }
            Ok(())
        };
        let keep = Keep {
            frames: self.json || self.plot.is_some(),
            tempo_features: self.tempo_features.is_some(),
        };
        let run = track(source.as_mut(), config, keep, &mut print)?;
        for warning in &run.warnings {
            eprintln!("tactus beats: warning: {warning}");
        }
        if run.duration_s == 0.0 {
            bail!("{}: no audio in the input", input.display());
        }
        if self.json {
            let json = run_json(&run);
            writeln!(out, "{}", serde_json::to_string_pretty(&json)?)?;
        }
        if let Some(path) = &self.plot {
            crate::plot::beat_timeline(path, &input.display().to_string(), &run)
                .with_context(|| format!("drawing {}", path.display()))?;
        }
        if let Some(path) = &self.tempo_features {
            write_tempo_features(path, &run)
                .with_context(|| format!("writing tempo features to {}", path.display()))?;
        }
        Ok(())
    }
}

/// Writes a run's tempo features: a JSON header line, then per update its time and features
/// as little-endian f32.
fn write_tempo_features(path: &std::path::Path, run: &TrackRun) -> Result<()> {
    let (bpms, updates) = run
        .tempo_features
        .as_ref()
        .map_or((&[][..], &[][..]), |log| {
            (log.bpms.as_slice(), log.updates.as_slice())
        });
    let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let header = serde_json::json!({
        "features": tactus_beat::FEATURE_NAMES,
        "bpms": bpms,
        "updates": updates.len(),
    });
    writeln!(file, "{header}")?;
    for (time_s, values) in updates {
        file.write_all(&(*time_s as f32).to_le_bytes())?;
        for v in values {
            file.write_all(&v.to_le_bytes())?;
        }
    }
    file.flush()?;
    Ok(())
}

fn run_json(run: &TrackRun) -> serde_json::Value {
    let beats: Vec<_> = run
        .beats
        .iter()
        .map(|b| {
            serde_json::json!({
                "time_s": b.time_s, "emit_s": b.emit_s, "period_s": b.period_s,
                "confidence": b.confidence,
            })
        })
        .collect();
    // The tempo curve at 10 frames per second is plenty for plotting and reading.
    let tempo: Vec<_> = run
        .frames
        .iter()
        .step_by(10)
        .filter(|f| f.bpm > 0.0)
        .map(|f| serde_json::json!({"time_s": f.time_s, "bpm": f.bpm, "confidence": f.confidence}))
        .collect();
    let mut json = serde_json::json!({
        "sample_rate": run.rate,
        "channels": run.channels,
        "duration_s": run.duration_s,
        "beats": beats,
        "tempo": tempo,
        "onset": {
            "frame_rate": tactus_beat::FRAME_RATE,
            "first_time_s": run.frames.first().map_or(0.0, |f| f.time_s),
            "strength": run.frames.iter().map(|f| f.onset).collect::<Vec<_>>(),
            "bands": (0..tactus_beat::ONSET_BANDS)
                .map(|b| run.frames.iter().map(|f| f.bands[b]).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
            "band_edges_hz": tactus_beat::ONSET_BAND_EDGES_HZ,
        },
        "warnings": run.warnings,
    });
    // With the beat network on, what it made of each frame (`phase_onsets = "net"`).
    if run.frames.iter().any(|f| f.activation.is_some()) {
        json["onset"]["activation"] = run.frames.iter().map(|f| f.activation).collect();
    }
    json
}
