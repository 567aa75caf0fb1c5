//! A whole input through the tracker: [`track`] streams an [`AudioSource`] block by block,
//! hands each beat to the caller as it commits, and keeps what was asked for (frame reports,
//! tempo features, a waveform envelope) for reports and plots.

use crate::source::{AudioError, AudioSource};
use crate::{Beat, BeatError, BeatTracker, FrameReport, TrackerConfig, TrackerEvent};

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
/// commits (and the source, for its clock). The first error of `on_beat`, the source or the
/// tracker's set-up ends the run.
pub fn track<E: From<AudioError> + From<BeatError>>(
    source: &mut dyn AudioSource,
    config: TrackerConfig,
    keep: Keep,
    on_beat: &mut dyn FnMut(&Beat, &dyn AudioSource) -> Result<(), E>,
) -> Result<TrackRun, E> {
    let spec = source.spec();
    let mut tracker = BeatTracker::new(spec.rate, config)?;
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
