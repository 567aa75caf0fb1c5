//! The streaming tracker: resampler → onset function → tempo model → cumulative beat score →
//! beats committed ahead of time.

use crate::BeatError;
use crate::onset::{
    ANALYSIS_RATE, FRAME_LEN, FRAME_RATE, HOP, ONSET_BANDS, OnsetCap, OnsetDetector, OnsetFrame,
};
use crate::phase::{BeatScore, PhaseConfig};
use crate::resample::StreamResampler;
use crate::tempo::{TempoConfig, TempoEstimate, TempoEstimator};

/// Settings of the whole tracker; the defaults are what the evaluation in the README measured.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// Tempo model.
    pub tempo: TempoConfig,
    /// Phase model.
    pub phase: PhaseConfig,
    /// A beat is committed once it is expected within this many seconds of the audio consumed.
    pub commit_ahead_s: f64,
    /// A beat is never committed with less notice than this (seconds); one that would be is
    /// skipped, since an actuator could not act on it.
    pub min_notice_s: f64,
    /// Seconds of audio heard before the first beat is committed.
    pub warmup_s: f64,
    /// The tempo is re-estimated every this many onset frames (~10 ms each).
    pub tempo_every_frames: usize,
    /// Frames quieter than this (dBFS) count as silence; no beats are committed in silence.
    pub silence_db: f32,
    /// Seconds of silence after which the tracker stops committing beats.
    pub silence_hold_s: f64,
    /// Constant added to every beat time, so that beats fall where listeners put them. The
    /// detector's peak comes ~5 ms after a note's start, and people who annotate (or tap) beats
    /// put them later than the start of the notes: with 0 offset, committed beats fell a median
    /// 4 ms after the notes' starts on generated music, but 16 ms before the annotators' beats
    /// on the GTZAN excerpts and 4 ms before on `real/` (madmom's offline tracker, trained on
    /// annotations, is 11 ms after the note starts). The default, +7.5 ms, aims at the
    /// annotators: the dance's landing median on GTZAN 20 -> 14 ms, F unchanged (0.779 -> 0.783
    /// GTZAN, 0.888 `real/`, 0.982 -> 0.980 generated).
    pub onset_offset_s: f64,
    /// On an abrupt tempo change (the estimate moving by more than 6 % in one update) rebuild
    /// the beat score at the new period and find the phase afresh, instead of extrapolating the
    /// old beat grid.
    pub rephase_on_change: bool,
    /// The tempo estimate trails a tempo that keeps changing (a ramp, an accelerando) by about
    /// this long (seconds): beats are placed with the period extrapolated this far along the
    /// estimate's own smoothed trend; 0 disables it.
    pub trend_lead_s: f64,
    /// When the onsets of the last few seconds fall halfway between the committed beats, or a
    /// quarter of a beat either way, this many times more strongly than on them (summed over
    /// the beats, for a second in a row), the beat grid moves there; 0 never moves it. A
    /// quarter beat catches a grid that a held note, or a ritardando the tempo estimate did not
    /// follow, left on the sixteenths beside the beats (GTZAN F 0.783 -> 0.791, the other dev
    /// folders within 0.004).
    pub offbeat_ratio: f64,
    /// How much more strongly (ratio) the onsets of the last few seconds must fall on the
    /// beat grid than on the grid's average phase for a committed beat to have full
    /// confidence: at 1 (onsets anywhere, free tempo, no pulse) the confidence is 0, from this
    /// ratio on it is the tempo model's. See [`Beat::confidence`].
    pub clear_pulse_ratio: f64,
    /// The median change (absolute log-ratio) between successive intervals of the last
    /// 7 committed beats at which a beat's confidence falls to 0 (it starts
    /// to fall at a third of this): in free time the committed beats follow whatever onsets
    /// come, and their intervals jump; in time, even with rubato or a tempo step, they change
    /// little from one to the next. 0 disables it.
    pub irregular_intervals: f64,
    /// What the beat phase (beat score, off-beat check, pulse clarity) follows: the onset
    /// strength alone (`flux`), or weighted by the beat network's activation (`net`: onsets
    /// that sound like a beat count, the snares and anticipated bass notes between the beats
    /// less). The tempo follows the onsets either way. `net` tracks generated Latin grooves far
    /// better and recordings worse (README, "Beat tracker").
    pub phase_onsets: PhaseOnsets,
    /// With `phase_onsets = "net"`, the onset strength is weighted by the activation to this
    /// power (1: times the activation; nearer 0, the smaller the network's say).
    pub phase_net_power: f32,
    /// Caps each frame's onset strength, for the beat phase (beat score, off-beat check, pulse
    /// clarity; the tempo keeps it whole), at this many times the 90th percentile of the last
    /// [`CAP_PEAKS`](crate::CAP_PEAKS) onset peaks; 0 caps nothing. A lone transient far
    /// louder than the music (a door, a dropped glass, a knock on the microphone) otherwise
    /// holds the beat score's chain for some 15 beats, and in a room with such noises the grid
    /// follows them. Off by default: it costs the clean recordings (README, "Beat tracker").
    pub onset_cap: f32,
}

/// The onsets the beat phase follows ([`TrackerConfig::phase_onsets`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PhaseOnsets {
    /// The onset strength (spectral flux) alone.
    Flux,
    /// The onset strength times the beat network's activation ([`crate::BeatNet`]).
    Net,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            tempo: TempoConfig::default(),
            phase: PhaseConfig::default(),
            commit_ahead_s: 0.25,
            min_notice_s: 0.12,
            warmup_s: 3.0,
            tempo_every_frames: 8,
            silence_db: -60.0,
            silence_hold_s: 1.0,
            onset_offset_s: 0.0075,
            rephase_on_change: true,
            trend_lead_s: 2.0,
            offbeat_ratio: 1.2,
            clear_pulse_ratio: 2.5,
            irregular_intervals: 0.15,
            phase_onsets: PhaseOnsets::Flux,
            phase_net_power: 1.0,
            onset_cap: 0.0,
        }
    }
}

/// A beat the tracker has committed to; final once reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Beat {
    /// Beat time, seconds of audio from the start of the input.
    pub time_s: f64,
    /// Seconds of audio consumed when the beat was committed (`emit_s < time_s`).
    pub emit_s: f64,
    /// Beat period at the time of commitment, seconds.
    pub period_s: f64,
    /// How sure the tracker is of this beat (0..1): the tempo model's belief in its tempo
    /// (posterior mass within 4 %) times how clearly the onsets of the last few seconds fall on
    /// the beat grid rather than anywhere (see [`TrackerConfig::clear_pulse_ratio`]) times how
    /// regular the last committed intervals are ([`TrackerConfig::irregular_intervals`]). Low
    /// in free time or a passage without a pulse; a dancer should wait for it to return.
    pub confidence: f64,
    /// Running number of committed beats (0-based).
    pub index: u64,
}

/// The tracker's view of one onset frame, for tempo curves and plots.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameReport {
    /// Time of the frame, seconds of audio.
    pub time_s: f64,
    /// Onset strength.
    pub onset: f32,
    /// Onset strength per phase band (see [`OnsetFrame::bands`]).
    pub bands: [f32; ONSET_BANDS],
    /// Loudness, dBFS.
    pub level_db: f32,
    /// Current tempo estimate, BPM (0 before the first estimate).
    pub bpm: f64,
    /// Tempo confidence (0..1).
    pub confidence: f64,
    /// The beat network's activation (with `phase_onsets = "net"`; see
    /// [`OnsetFrame::activation`]).
    pub activation: Option<f32>,
}

/// The tempo model's per-bin features at one tempo update, for training its likelihood.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TempoFeatures<'a> {
    /// Seconds of audio consumed at the update.
    pub time_s: f64,
    /// Tempo of every bin, BPM.
    pub bpms: &'a [f64],
    /// [`FEATURES`](crate::tempo::FEATURES) values per bin, bins in the order of `bpms`.
    pub values: &'a [f32],
}

/// What [`BeatTracker::push`] reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrackerEvent<'a> {
    /// A newly committed beat.
    Beat(Beat),
    /// One analysed frame (only when frame reports are enabled).
    Frame(FrameReport),
    /// One tempo update's features (only when feature reports are enabled).
    TempoFeatures(TempoFeatures<'a>),
}

/// Streaming beat tracker for mono or interleaved audio at any sample rate.
///
/// Strictly causal: everything reported after a call to `push` depends only on the samples
/// pushed so far. Allocation-free after construction.
///
/// ```
/// use tactus_beat::{BeatTracker, TrackerConfig, TrackerEvent};
///
/// // Eight seconds of clicks at 120 BPM (a 10 ms burst every 0.5 s), 22.05 kHz mono.
/// let rate = 22_050;
/// let audio: Vec<f32> = (0..8 * rate)
///     .map(|n| if n % (rate / 2) < rate / 100 { ((n as f32) * 0.7).sin() } else { 0.0 })
///     .collect();
/// let mut tracker = BeatTracker::new(rate as u32, TrackerConfig::default()).unwrap();
/// let mut beats = Vec::new();
/// for block in audio.chunks(512) {
///     tracker.push_interleaved(block, 1, &mut |event| {
///         if let TrackerEvent::Beat(beat) = event {
///             // Committed ahead of time: the beat is still to come when it is reported.
///             assert!(beat.time_s > beat.emit_s);
///             beats.push(beat.time_s);
///         }
///     });
/// }
/// let period = beats[beats.len() - 1] - beats[beats.len() - 2];
/// assert!((period - 0.5).abs() < 0.02, "{period}");
/// ```
pub struct BeatTracker {
    input_rate: u32,
    input_consumed: u64,
    resampler: Option<StreamResampler>,
    onset: OnsetDetector,
    analysis: Analysis,
    /// Downmix and clean-up buffer (one block).
    staged: Vec<f32>,
    non_finite: u64,
}

/// Everything downstream of the onset function (split out so that the onset detector's
/// callback can borrow it).
struct Analysis {
    config: TrackerConfig,
    tempo: TempoEstimator,
    score: BeatScore,
    estimate: Option<TempoEstimate>,
    /// Analysis-clock seconds of frame 0's nominal time.
    frame0_s: f64,
    last_beat_frame: Option<f64>,
    /// The last committed beat, kept across a re-phase so that no beat is committed twice.
    last_committed_frame: Option<f64>,
    /// Exponential moving average of the estimated log-period.
    log_period_mean: f64,
    /// Smoothed rate of change of the estimated log-period, per second.
    period_trend: f64,
    last_loud_frame: Option<u64>,
    committed: u64,
    report_frames: bool,
    report_features: bool,
    /// Tempo updates in a row the committed grid has looked off by the same fraction of a beat.
    offbeat_streak: u32,
    /// How many quarter beats (1 to 3) before the committed grid the onsets last fell more
    /// strongly than on it; 0 when they did not.
    offbeat_quarters: u32,
    /// Frames of the last committed beats, oldest first (up to [`REGULARITY_BEATS`] - 1).
    recent_beats: heapless::Vec<f64, { REGULARITY_BEATS - 1 }>,
    /// Caps transients for the phase ([`TrackerConfig::onset_cap`]).
    onset_cap: OnsetCap,
}

const DOWNMIX_BLOCK: usize = 1024;
/// Time constant of each of the tempo-trend smoothers, seconds.
const TREND_SMOOTHING_S: f64 = 1.0;
/// A tempo estimate that moves by more than this (log-ratio) in one update changed abruptly: a
/// step, not a ramp or jitter.
const ABRUPT_CHANGE: f64 = 0.06;
/// Seconds of onsets the off-beat check compares (at least 4 and at most 16 beats).
const OFFBEAT_WINDOW_S: f64 = 5.0;
/// Consecutive tempo updates (~80 ms each) the off-beat check must fail before the grid moves.
const OFFBEAT_UPDATES: u32 = 12;
/// Largest log-period trend believed, per second (a tempo halving in 7 s).
const MAX_TREND: f64 = 0.1;
/// Grid phases (evenly spaced over one period) whose onsets the pulse clarity averages.
const CLARITY_PHASES: usize = 8;
/// Committed beats (the newest included) whose intervals the regularity of a beat compares.
const REGULARITY_BEATS: usize = 7;

impl TrackerConfig {
    /// Checks every setting as [`BeatTracker::new`] does, without building a tracker: a
    /// program that hands the settings to another process says what is wrong up front.
    pub fn validate(&self) -> Result<(), BeatError> {
        validate(self)
    }
}

impl BeatTracker {
    /// A tracker for audio at `input_rate` samples per second.
    pub fn new(input_rate: u32, config: TrackerConfig) -> Result<Self, BeatError> {
        if !(1000..=768_000).contains(&input_rate) {
            return Err(BeatError::SampleRate(input_rate));
        }
        validate(&config)?;
        let resampler = if input_rate == ANALYSIS_RATE {
            None
        } else {
            Some(StreamResampler::new(input_rate, ANALYSIS_RATE)?)
        };
        let delay = resampler.as_ref().map_or(0, StreamResampler::delay_frames);
        // Frame n covers analysis samples [(n + 1) HOP - FRAME_LEN, (n + 1) HOP); its nominal
        // time is its centre, less the resampler's delay.
        let frame0_s = (HOP as f64 - FRAME_LEN as f64 / 2.0 - delay as f64)
            / f64::from(ANALYSIS_RATE)
            + config.onset_offset_s;
        let tempo = TempoEstimator::new(FRAME_RATE, &config.tempo, config.tempo_every_frames);
        let score = BeatScore::new(config.phase.clone());
        let mut onset = OnsetDetector::with_low_band_hz(config.tempo.low_band_hz);
        if config.phase_onsets == PhaseOnsets::Net {
            onset = onset.with_beat_net();
        }
        let onset_cap = OnsetCap::new(config.onset_cap);
        Ok(Self {
            input_rate,
            input_consumed: 0,
            resampler,
            onset,
            analysis: Analysis {
                config,
                tempo,
                score,
                estimate: None,
                frame0_s,
                last_beat_frame: None,
                last_committed_frame: None,
                log_period_mean: 0.0,
                period_trend: 0.0,
                last_loud_frame: None,
                committed: 0,
                report_frames: false,
                report_features: false,
                offbeat_streak: 0,
                offbeat_quarters: 0,
                recent_beats: heapless::Vec::new(),
                onset_cap,
            },
            staged: vec![0.0; DOWNMIX_BLOCK],
            non_finite: 0,
        })
    }

    /// Also report every analysed frame as [`TrackerEvent::Frame`].
    pub fn with_frame_reports(mut self) -> Self {
        self.analysis.report_frames = true;
        self
    }

    /// Also report every tempo update's features as [`TrackerEvent::TempoFeatures`].
    pub fn with_tempo_features(mut self) -> Self {
        self.analysis.report_features = true;
        self
    }

    /// Sample rate of the input.
    pub fn input_rate(&self) -> u32 {
        self.input_rate
    }

    /// Seconds of audio consumed so far.
    pub fn consumed_s(&self) -> f64 {
        self.input_consumed as f64 / f64::from(self.input_rate)
    }

    /// Frames that were NaN or infinite (in any channel) and were replaced by silence.
    pub fn non_finite_samples(&self) -> u64 {
        self.non_finite
    }

    /// Current tempo estimate, if one has been made.
    pub fn tempo(&self) -> Option<TempoEstimate> {
        self.analysis.estimate
    }

    /// Feeds interleaved samples with `channels` channels (their mean is analysed).
    pub fn push_interleaved(
        &mut self,
        samples: &[f32],
        channels: usize,
        sink: &mut dyn FnMut(TrackerEvent),
    ) {
        if channels <= 1 {
            self.push(samples, sink);
        } else {
            self.push_staged(samples, channels, sink);
        }
    }

    /// Feeds mono samples; committed beats (and frame reports) go to `sink` as they happen.
    pub fn push(&mut self, samples: &[f32], sink: &mut dyn FnMut(TrackerEvent)) {
        if samples.iter().all(|x| x.is_finite()) {
            self.push_finite(samples, sink);
        } else {
            self.push_staged(samples, 1, sink);
        }
    }

    /// Mixes `samples` down to mono and replaces non-finite frames by silence, block by block
    /// through the preallocated staging buffer, then analyses them.
    fn push_staged(
        &mut self,
        samples: &[f32],
        channels: usize,
        sink: &mut dyn FnMut(TrackerEvent),
    ) {
        let mut staged = std::mem::take(&mut self.staged);
        for block in samples.chunks(DOWNMIX_BLOCK * channels) {
            let frames = block.len() / channels;
            for (out, frame) in staged.iter_mut().zip(block.chunks_exact(channels)) {
                let mean = frame.iter().sum::<f32>() / channels as f32;
                *out = if mean.is_finite() {
                    mean
                } else {
                    self.non_finite += 1;
                    0.0
                };
            }
            self.push_finite(&staged[..frames], sink);
        }
        self.staged = staged;
    }

    fn push_finite(&mut self, samples: &[f32], sink: &mut dyn FnMut(TrackerEvent)) {
        let base = self.input_consumed;
        let rate = f64::from(self.input_rate);
        let Self {
            resampler,
            onset,
            analysis,
            ..
        } = self;
        match resampler {
            Some(resampler) => resampler.push(samples, |out, consumed| {
                let emit_s = (base + consumed as u64) as f64 / rate;
                onset.push(out, |frame, _| analysis.on_frame(frame, emit_s, sink));
            }),
            None => onset.push(samples, |frame, consumed| {
                let emit_s = (base + consumed as u64) as f64 / rate;
                analysis.on_frame(frame, emit_s, sink);
            }),
        }
        self.input_consumed += samples.len() as u64;
    }
}

impl Analysis {
    /// Moves the beat grid by a half or a quarter of a beat when the recent onsets have kept
    /// falling there rather than on the committed beats (a phase locked off the beats stays
    /// there: each next beat is looked for near one period after the last).
    fn check_offbeat(&mut self, now: u64, period: f64) {
        let ratio = self.config.offbeat_ratio;
        let Some(committed) = self.last_committed_frame.filter(|_| ratio > 0.0) else {
            self.offbeat_streak = 0;
            return;
        };
        let (last, beats) = past_grid(committed, period, now);
        let on = self.score.grid_onsets(last, period, beats);
        // The grid shifted 1, 2 or 3 quarter beats earlier (3 is a quarter beat later).
        let shift = |quarters: u32| 0.25 * f64::from(quarters) * period;
        let best = (1..=3u32)
            .filter_map(|quarters| {
                let off = self
                    .score
                    .grid_onsets(last - shift(quarters), period, beats)?;
                Some((off, quarters))
            })
            .reduce(|strongest, other| {
                if other.0 > strongest.0 {
                    other
                } else {
                    strongest
                }
            });
        let off_grid = match (on, best) {
            (Some(on), Some((off, quarters))) if off > ratio * on => Some(quarters),
            _ => None,
        };
        self.offbeat_streak = match off_grid {
            Some(quarters) if quarters == self.offbeat_quarters => self.offbeat_streak + 1,
            Some(_) => 1,
            None => 0,
        };
        self.offbeat_quarters = off_grid.unwrap_or(0);
        if self.offbeat_streak >= OFFBEAT_UPDATES {
            // The next beat is looked for one period after the shifted grid's last point.
            self.last_beat_frame = Some(committed - shift(self.offbeat_quarters));
            self.offbeat_streak = 0;
        }
    }

    /// How many times more strongly the onsets of the last [`OFFBEAT_WINDOW_S`] fell on the
    /// grid through `beat` at `period` than at the average of [`CLARITY_PHASES`] phases of it
    /// (1 for onsets anywhere, up to `CLARITY_PHASES` for a lone pulse on the grid); `None`
    /// before enough onsets are held.
    fn pulse_clarity(&self, beat: f64, period: f64, now: u64) -> Option<f64> {
        let (last, beats) = past_grid(beat, period, now);
        let on = self.score.grid_onsets(last, period, beats)?;
        let mut total = 0.0;
        for k in 0..CLARITY_PHASES {
            let shift = k as f64 * period / CLARITY_PHASES as f64;
            total += self.score.grid_onsets(last - shift, period, beats)?;
        }
        let mean = total / CLARITY_PHASES as f64;
        Some(if mean > 0.0 { on / mean } else { 1.0 })
    }

    /// The median absolute log-ratio of successive intervals of the recent committed beats
    /// and `beat`; `None` with fewer than four beats.
    fn interval_changes(&self, beat: f64) -> Option<f64> {
        let mut frames = [0.0; REGULARITY_BEATS];
        let held = self.recent_beats.len();
        frames[..held].copy_from_slice(&self.recent_beats);
        frames[held] = beat;
        let frames = &frames[..=held];
        if frames.len() < 4 {
            return None;
        }
        let mut changes = [0.0f64; REGULARITY_BEATS];
        let count = frames.len() - 2;
        for k in 0..count {
            let (a, b) = (frames[k + 1] - frames[k], frames[k + 2] - frames[k + 1]);
            changes[k] = (b.max(1e-9) / a.max(1e-9)).ln().abs();
        }
        let changes = &mut changes[..count];
        changes.sort_unstable_by(f64::total_cmp);
        Some(if count % 2 == 1 {
            changes[count / 2]
        } else {
            0.5 * (changes[count / 2 - 1] + changes[count / 2])
        })
    }

    /// The confidence of a beat committed at `beat` (see [`Beat::confidence`]).
    fn beat_confidence(&self, tempo: f64, beat: f64, period: f64, now: u64) -> f64 {
        let clear = self.config.clear_pulse_ratio;
        let pulse = if clear <= 1.0 {
            1.0
        } else {
            // Unknown (too little heard yet) counts as unclear.
            self.pulse_clarity(beat, period, now)
                .map_or(0.0, |clarity| {
                    ((clarity - 1.0) / (clear - 1.0)).clamp(0.0, 1.0)
                })
        };
        let irregular = self.config.irregular_intervals;
        let regular = match self.interval_changes(beat) {
            Some(change) if irregular > 0.0 => {
                let from = irregular / 3.0;
                (1.0 - (change - from) / (irregular - from)).clamp(0.0, 1.0)
            }
            _ => 1.0,
        };
        tempo * pulse * regular
    }

    fn frame_time(&self, frame: f64) -> f64 {
        self.frame0_s + frame * HOP as f64 / f64::from(ANALYSIS_RATE)
    }

    fn time_frame(&self, time_s: f64) -> f64 {
        (time_s - self.frame0_s) * f64::from(ANALYSIS_RATE) / HOP as f64
    }

    fn on_frame(&mut self, frame: OnsetFrame, emit_s: f64, sink: &mut dyn FnMut(TrackerEvent)) {
        let weight = frame
            .activation
            .map_or(1.0, |a| a.powf(self.config.phase_net_power));
        let strength = f64::from(self.onset_cap.apply(frame.strength) * weight);
        self.tempo.push(frame.strength, frame.low_strength);
        let history_s = self.tempo.history_s();
        if history_s >= 1.5
            && frame
                .index
                .is_multiple_of(self.config.tempo_every_frames as u64)
        {
            let previous = self.estimate;
            let estimate = self.tempo.update();
            self.estimate = Some(estimate);
            self.check_offbeat(frame.index, estimate.period_frames);
            if self.report_features {
                sink(TrackerEvent::TempoFeatures(TempoFeatures {
                    time_s: emit_s,
                    bpms: self.tempo.bpms(),
                    values: self.tempo.features(),
                }));
            }
            let jump = previous.map_or(0.0, |p| (estimate.period_frames / p.period_frames).ln());
            let log_period = estimate.period_frames.ln();
            let abrupt = jump.abs() > ABRUPT_CHANGE;
            if abrupt && self.config.rephase_on_change {
                self.score.rescore(estimate.period_frames);
                self.last_beat_frame = None;
            }
            // While the history fills, the estimate converges: that is no trend.
            let warming = history_s < self.config.tempo.window_s - 1.0 / FRAME_RATE;
            if previous.is_none() || warming || abrupt {
                self.log_period_mean = log_period;
                self.period_trend = 0.0;
            } else {
                // On a steady ramp the moving average trails by the slope times its time
                // constant; that lag, smoothed again, is the slope.
                let interval_s = self.config.tempo_every_frames as f64 / FRAME_RATE;
                let a = interval_s / TREND_SMOOTHING_S;
                self.log_period_mean += a * (log_period - self.log_period_mean);
                let slope = ((log_period - self.log_period_mean) / TREND_SMOOTHING_S)
                    .clamp(-MAX_TREND, MAX_TREND);
                self.period_trend += a * (slope - self.period_trend);
            }
        }
        let period = self
            .estimate
            .map_or(60.0 * FRAME_RATE / self.config.tempo.prior_bpm, |e| {
                e.period_frames * (self.period_trend * self.config.trend_lead_s).exp()
            });
        self.score.push(strength, period);
        if frame.level_db > self.config.silence_db {
            self.last_loud_frame = Some(frame.index);
        }
        let hold = (self.config.silence_hold_s * FRAME_RATE) as u64;
        let loud = self
            .last_loud_frame
            .is_some_and(|last| frame.index - last <= hold);
        if self.report_frames {
            sink(TrackerEvent::Frame(FrameReport {
                time_s: self.frame_time(frame.index as f64),
                onset: frame.strength,
                bands: frame.bands,
                level_db: frame.level_db,
                bpm: self.estimate.map_or(0.0, |e| e.bpm),
                confidence: self.estimate.map_or(0.0, |e| e.confidence),
                activation: frame.activation,
            }));
        }
        let Some(estimate) = self.estimate else {
            return;
        };
        if !loud {
            self.last_beat_frame = None;
            return;
        }
        if emit_s < self.config.warmup_s {
            return;
        }
        let now = frame.index;
        let expected = match self.last_beat_frame {
            Some(last) => last + period,
            None => {
                let from = now.saturating_sub(period.round() as u64);
                let Some(best) = self.score.best_recent(from, now) else {
                    return;
                };
                let mut expected = best as f64 + period;
                // After a re-phase: not within half a period of a beat already committed.
                if let Some(committed) = self.last_committed_frame {
                    while expected < committed + 0.5 * period {
                        expected += period;
                    }
                }
                expected
            }
        };
        let earliest_frame = self.time_frame(emit_s + self.config.min_notice_s);
        let mut expected = expected;
        // A beat that can no longer be announced in time is skipped.
        while expected + 0.25 * period < earliest_frame {
            expected += period;
        }
        if self.frame_time(expected) - emit_s > self.config.commit_ahead_s {
            return;
        }
        let not_before = self
            .last_committed_frame
            .map_or(f64::MIN, |c| c + 0.5 * period);
        let earliest = earliest_frame
            .max(expected - 0.25 * period)
            .max(not_before)
            .max(now as f64 + 1.0);
        let latest = (expected + 0.25 * period).max(earliest);
        let (beat, _) = self.score.predict(period, expected, earliest, latest);
        self.last_beat_frame = Some(beat);
        self.last_committed_frame = Some(beat);
        let time_s = self.frame_time(beat);
        let confidence = self.beat_confidence(estimate.confidence, beat, period, now);
        if self.recent_beats.is_full() {
            self.recent_beats.remove(0);
        }
        let _ = self.recent_beats.push(beat);
        let event = Beat {
            time_s,
            emit_s,
            period_s: period / FRAME_RATE,
            confidence,
            index: self.committed,
        };
        self.committed += 1;
        sink(TrackerEvent::Beat(event));
    }
}

/// The grid through `beat` at `period` over the last [`OFFBEAT_WINDOW_S`] before frame `now`:
/// its latest point already heard (with the two frames its onset is looked for in) and how many
/// points (4 to 16) it has.
fn past_grid(beat: f64, period: f64, now: u64) -> (f64, usize) {
    let mut last = beat;
    while last + 2.0 >= now as f64 {
        last -= period;
    }
    let beats = (OFFBEAT_WINDOW_S * FRAME_RATE / period)
        .round()
        .clamp(4.0, 16.0) as usize;
    (last, beats)
}

fn validate(config: &TrackerConfig) -> Result<(), BeatError> {
    let t = &config.tempo;
    let max_bpm_period = 60.0 * FRAME_RATE / t.min_bpm;
    let checks: [(bool, &str); 17] = [
        (
            t.min_bpm >= 20.0 && t.min_bpm < t.max_bpm,
            "tempo range: need 20 <= min_bpm < max_bpm",
        ),
        (
            t.max_bpm <= 400.0,
            "tempo range: max_bpm must be at most 400",
        ),
        (
            max_bpm_period <= BeatScore::max_period(),
            "min_bpm too slow for the beat score's history",
        ),
        (
            t.window_s >= 2.0 && t.window_s <= 10.0,
            "tempo window must be 2-10 s",
        ),
        (
            config.min_notice_s >= 0.0 && config.commit_ahead_s >= config.min_notice_s,
            "need 0 <= min_notice_s <= commit_ahead_s",
        ),
        (
            config.commit_ahead_s <= 2.0,
            "commit_ahead_s must be at most 2 s",
        ),
        (
            config.tempo_every_frames >= 1,
            "tempo_every_frames must be at least 1",
        ),
        (
            config.phase.memory > 0.0 && config.phase.memory < 1.0,
            "phase memory must lie in (0, 1)",
        ),
        (
            t.model_temperature.is_finite() && t.model_temperature > 0.0,
            "model_temperature must be a positive number",
        ),
        (
            (40.0..=1000.0).contains(&t.low_band_hz),
            "low_band_hz must be 40-1000 Hz",
        ),
        (
            config.offbeat_ratio.is_finite() && config.offbeat_ratio >= 0.0,
            "offbeat_ratio must be 0 (off) or more",
        ),
        (
            config.clear_pulse_ratio.is_finite() && config.clear_pulse_ratio >= 1.0,
            "clear_pulse_ratio must be 1 (confidence from the tempo alone) or more",
        ),
        (
            config.irregular_intervals.is_finite() && config.irregular_intervals >= 0.0,
            "irregular_intervals must be 0 (off) or more",
        ),
        (
            (0.0..=4.0).contains(&config.phase_net_power),
            "phase_net_power must be 0 (the flux alone) to 4",
        ),
        (
            config.onset_cap == 0.0 || (1.0..=100.0).contains(&config.onset_cap),
            "onset_cap must be 0 (off) or 1-100",
        ),
        (
            (0.0..=60.0).contains(&t.level_memory_s),
            "level_memory_s must be 0 (off) to 60 s",
        ),
        (
            t.level_majority > 0.0 && t.level_majority <= 1.0,
            "level_majority must lie in (0, 1]",
        ),
    ];
    for (ok, what) in checks {
        if !ok {
            return Err(BeatError::Config(what.to_string()));
        }
    }
    Ok(())
}
