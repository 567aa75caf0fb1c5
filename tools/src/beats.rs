//! `tactus beats`: run the streaming beat tracker over a file or raw PCM on stdin, printing each
//! beat the moment it is committed.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use tactus_beat::{Beat, BeatTracker, FrameReport, TrackerConfig, TrackerEvent};

use crate::audio::{AudioSource, FileSource, RawFormat, RawSource};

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
    /// Encoding of raw PCM on stdin.
    #[arg(long, value_enum, default_value_t = RawFormat::S16le)]
    pub raw: RawFormat,
    /// Sample rate of raw PCM on stdin.
    #[arg(long, default_value_t = 44_100)]
    pub rate: u32,
    /// Channels of raw PCM on stdin (interleaved).
    #[arg(long, default_value_t = 1)]
    pub channels: usize,
    #[command(flatten)]
    pub tracker: TrackerArgs,
}

/// Everything a run over one input produced.
pub struct TrackRun {
    /// Committed beats in order.
    pub beats: Vec<Beat>,
    /// One report per onset frame (only when asked for).
    pub frames: Vec<FrameReport>,
    /// The tempo model's features at every update (only when asked for).
    pub tempo_features: Option<FeatureLog>,
    /// Waveform envelope: (time s, min, max) per 10 ms (only when asked for).
    pub envelope: Vec<(f64, f32, f32)>,
    /// Seconds of audio consumed.
    pub duration_s: f64,
    /// Sample rate of the input.
    pub rate: u32,
    /// Channels of the input.
    pub channels: usize,
    /// Survived problems (corrupt packets, truncation, NaN samples).
    pub warnings: Vec<String>,
}

/// The tempo model's features over a run: the bins' tempi and, per update, its time and every
/// bin's features.
pub struct FeatureLog {
    /// Tempo of every bin, BPM.
    pub bpms: Vec<f64>,
    /// Per tempo update: seconds of audio consumed and the features, bin after bin.
    pub updates: Vec<(f64, Vec<f32>)>,
}

/// What a [`track`] run keeps besides the beats.
#[derive(Clone, Copy, Debug, Default)]
pub struct Keep {
    /// Every onset frame's report and the waveform envelope.
    pub frames: bool,
    /// Every tempo update's features.
    pub tempo_features: bool,
}

/// Streams a source through the tracker block by block, calling `on_beat` with each beat as it
/// commits (and the source, for its clock).
pub fn track(
    source: &mut dyn AudioSource,
    config: TrackerConfig,
    keep: Keep,
    on_beat: &mut dyn FnMut(&Beat, &dyn AudioSource) -> Result<()>,
) -> Result<TrackRun> {
    let spec = source.spec();
    let mut tracker = BeatTracker::new(spec.rate, config).context("starting the beat tracker")?;
    let keep_frames = keep.frames;
    if keep_frames {
        tracker = tracker.with_frame_reports();
    }
    if keep.tempo_features {
        tracker = tracker.with_tempo_features();
    }
    let mut run = TrackRun {
        beats: Vec::new(),
        frames: Vec::new(),
        tempo_features: None,
        envelope: Vec::new(),
        duration_s: 0.0,
        rate: spec.rate,
        channels: spec.channels,
        warnings: Vec::new(),
    };
    let mut block = Vec::new();
    let mut failure = None;
    let mut envelope = Envelope::new(spec.rate);
    while source.next_block(&mut block)? {
        if keep_frames {
            for frame in block.chunks(spec.channels) {
                let x = frame.iter().sum::<f32>() / spec.channels as f32;
                if let Some(point) = envelope.push(x) {
                    run.envelope.push(point);
                }
            }
        }
        let source_now: &dyn AudioSource = source;
        tracker.push_interleaved(&block, spec.channels, &mut |event| match event {
            TrackerEvent::Beat(beat) => {
                if failure.is_none()
                    && let Err(e) = on_beat(&beat, source_now)
                {
                    failure = Some(e);
                }
                run.beats.push(beat);
            }
            TrackerEvent::Frame(frame) => run.frames.push(frame),
            TrackerEvent::TempoFeatures(features) => {
                let log = run.tempo_features.get_or_insert_with(|| FeatureLog {
                    bpms: features.bpms.to_vec(),
                    updates: Vec::new(),
                });
                log.updates
                    .push((features.time_s, features.values.to_vec()));
            }
        });
        if let Some(e) = failure.take() {
            return Err(e);
        }
    }
    run.duration_s = tracker.consumed_s();
    run.warnings = source.warnings();
    if tracker.non_finite_samples() > 0 {
        run.warnings.push(format!(
            "{} NaN or infinite samples were replaced by silence",
            tracker.non_finite_samples()
        ));
    }
    Ok(run)
}

/// Min/max of the waveform over 10 ms spans, for plots.
struct Envelope {
    span: usize,
    rate: f64,
    lo: f32,
    hi: f32,
    in_span: usize,
    frames: u64,
}

impl Envelope {
    fn new(rate: u32) -> Self {
        Self {
            span: (rate / 100).max(1) as usize,
            rate: f64::from(rate),
            lo: f32::MAX,
            hi: f32::MIN,
            in_span: 0,
            frames: 0,
        }
    }

    /// Adds one sample; returns (end time s, min, max) when a span completes.
    fn push(&mut self, x: f32) -> Option<(f64, f32, f32)> {
        self.lo = self.lo.min(x);
        self.hi = self.hi.max(x);
        self.in_span += 1;
        self.frames += 1;
        if self.in_span < self.span {
            return None;
        }
        let point = (self.frames as f64 / self.rate, self.lo, self.hi);
        (self.lo, self.hi, self.in_span) = (f32::MAX, f32::MIN, 0);
        Some(point)
    }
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
        let mut source: Box<dyn AudioSource> = if input.as_os_str() == "-" {
            Box::new(RawSource::new(
                std::io::stdin().lock(),
                self.raw,
                self.rate,
                self.channels,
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
        let run = track(source.as_mut(), self.tracker.config()?, keep, &mut print)?;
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
    serde_json::json!({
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
    })
}
