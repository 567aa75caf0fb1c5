//! Beat period: autocorrelation of the recent onset function through a comb filter bank
//! (Davies & Plumbley, as in the thesis), followed over time by a forward-filtered tempo HMM
//! (BTrack's idea, with a small chance of an abrupt jump so that tempo changes are followed).

use crate::onset::DEFAULT_LOW_BAND_HZ;
use crate::tempo_model;
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// Settings of the tempo model.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TempoConfig {
    /// Slowest tempo considered, beats per minute.
    pub min_bpm: f64,
    /// Fastest tempo considered, beats per minute.
    pub max_bpm: f64,
    /// Tempo bins per octave (log-spaced).
    pub bins_per_octave: usize,
    /// Length of the analysed onset history, seconds.
    pub window_s: f64,
    /// Time constant of the exponential weighting of that history, seconds (recent onsets
    /// count more, so a tempo change shows sooner); 0 weights the window evenly.
    pub decay_s: f64,
    /// Time constant of the short memory that notices tempo changes, seconds.
    pub short_decay_s: f64,
    /// Share of the short memory in the tempo evidence (0..1).
    pub short_weight: f64,
    /// Tempo updates in a row the short memory must prefer a new tempo before half of the
    /// belief moves to it.
    pub change_updates: u32,
    /// How much stronger (ratio) the short memory's evidence for the new tempo must be than for
    /// the current one.
    pub change_margin: f64,
    /// Centre of the log-normal tempo preference, BPM (the tempo listeners tap most often).
    pub prior_bpm: f64,
    /// Width of the tempo preference, octaves (one standard deviation).
    pub prior_octaves: f64,
    /// Standard deviation of the tempo drift per second, octaves.
    pub drift_octaves_per_s: f64,
    /// Probability per second of an abrupt tempo change to any tempo.
    pub jump_per_s: f64,
    /// Exponent sharpening the comb-filter evidence.
    pub evidence_power: f64,
    /// Exponent compressing the thresholded onsets before autocorrelation (below 1 evens out
    /// strong and weak onsets, so a steady pulse of unequal drums reads as one pulse).
    pub onset_power: f64,
    /// Share of the onset spectrum's harmonic comb in the evidence (0 = autocorrelation only).
    /// The autocorrelation comb favours slower metrical levels (its lags include every bar),
    /// the spectrum's comb faster ones (its frequencies include every subdivision); their
    /// geometric blend peaks at the beat.
    pub spectrum_weight: f64,
    /// Upper edge of the bass bands whose onsets the tempo model reads apart, Hz.
    pub low_band_hz: f64,
    /// How the evidence of a tempo update becomes a likelihood over the tempo bins.
    pub likelihood: Likelihood,
    /// Scale of the learned log-likelihood per update: successive updates share most of their
    /// audio, so their evidence is not independent and is counted at this fraction.
    pub model_temperature: f64,
    /// Seconds of tempo updates the metrical-level memory holds (0 = no memory). Once the
    /// history is full, the estimate stays at the metrical level it holds, following its drift,
    /// while the belief's best bin sits at another level of it (×2, ×½, ×3, ×⅓, ×3/2, ×2/3):
    /// a chorus with denser hi-hats does not move the beat to the eighths. It moves to the
    /// other level when `level_majority` of the updates the memory holds were there (so a level
    /// held only briefly gives way as easily); a tempo change that is no metrical relative is
    /// taken at once.
    pub level_memory_s: f64,
    /// Share of the level memory's updates at another level that moves the estimate there
    /// (0..1].
    pub level_majority: f64,
}

impl Default for TempoConfig {
    fn default() -> Self {
        Self {
            min_bpm: 50.0,
            max_bpm: 220.0,
            bins_per_octave: 60,
            window_s: 6.0,
            decay_s: 3.0,
            short_decay_s: 0.5,
            short_weight: 0.5,
            change_updates: 3,
            change_margin: 1.5,
            prior_bpm: 120.0,
            prior_octaves: 0.8,
            drift_octaves_per_s: 0.04,
            jump_per_s: 0.3,
            evidence_power: 2.0,
            onset_power: 1.0,
            spectrum_weight: 0.5,
            low_band_hz: DEFAULT_LOW_BAND_HZ,
            likelihood: Likelihood::Learned,
            model_temperature: 0.15,
            level_memory_s: 20.0,
            level_majority: 0.5,
        }
    }
}

/// Current tempo belief.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TempoEstimate {
    /// Beat period in onset frames (fractional).
    pub period_frames: f64,
    /// Tempo in beats per minute.
    pub bpm: f64,
    /// Posterior probability mass within ±4 % of the estimate (0..1).
    pub confidence: f64,
}

/// Tempo estimator over a stream of onset strengths.
pub struct TempoEstimator {
    frame_rate: f64,
    history: Vec<f32>,
    /// Bass-band onset strengths, aligned with `history`.
    low_history: Vec<f32>,
    /// One history in time order (scratch of `detrend`).
    linear: Vec<f32>,
    /// Bins the comb evidence is computed over beyond the tempo range at each end (a third of
    /// the slowest tempo to three times the fastest), so every tempo's metrical relatives exist.
    margin: usize,
    /// Periods of the extended bins, frames.
    ext_periods: Vec<f64>,
    /// Log comb evidence over the extended bins, per [`Comb`] pass.
    comb: [Vec<f64>; COMBS],
    /// Features of every tempo bin, `FEATURES` per bin.
    features: Vec<f32>,
    likelihood: Likelihood,
    model_temperature: f64,
    bins_per_octave: usize,
    history_pos: usize,
    filled: usize,
    fft_forward: Arc<dyn Fft<f32>>,
    fft_inverse: Arc<dyn Fft<f32>>,
    buffer: Vec<Complex32>,
    scratch: Vec<Complex32>,
    detrended: Vec<f32>,
    acf: Vec<f32>,
    /// Magnitude spectrum of the weighted onset history (bins of `fft_len`).
    spectrum: Vec<f32>,
    spectrum_weight: f64,
    bpms: Vec<f64>,
    prior: Vec<f64>,
    evidence: Vec<f64>,
    posterior: Vec<f64>,
    predicted: Vec<f64>,
    drift_kernel: Vec<f64>,
    evidence_power: f64,
    onset_power: f32,
    /// Weights of the long and the short memory (by [`Memory`]).
    decay: [DecayTable; 2],
    /// Share of the short memory in the evidence.
    short_weight: f64,
    /// Short-memory evidence times the tempo preference, for the change detector.
    short_evidence: Vec<f64>,
    change_candidate: usize,
    change_streak: u32,
    change_updates: u32,
    change_margin: f64,
    /// Probability of an abrupt tempo change between two updates.
    jump: f64,
    /// Which metrical level the estimate holds, and how often the belief preferred others.
    level: LevelMemory,
}

impl TempoEstimator {
    /// An estimator for onset frames arriving at `frame_rate` per second.
    /// The tempo is re-estimated every `update_every` frames.
    pub fn new(frame_rate: f64, config: &TempoConfig, update_every: usize) -> Self {
        let window = (config.window_s * frame_rate).round() as usize;
        let octaves = (config.max_bpm / config.min_bpm).log2();
        let count = (octaves * config.bins_per_octave as f64).round() as usize + 1;
        let bpms: Vec<f64> = (0..count)
            .map(|i| config.min_bpm * 2f64.powf(i as f64 / config.bins_per_octave as f64))
            .collect();
        let margin = (3f64.log2() * config.bins_per_octave as f64).round() as usize;
        let ext_periods: Vec<f64> = (0..count + 2 * margin)
            .map(|i| {
                let octave = (i as f64 - margin as f64) / config.bins_per_octave as f64;
                60.0 * frame_rate / (config.min_bpm * 2f64.powf(octave))
            })
            .collect();
        let prior: Vec<f64> = bpms
            .iter()
            .map(|b| {
                let z = (b / config.prior_bpm).log2() / config.prior_octaves;
                (-0.5 * z * z).exp()
            })
            .collect();
        let max_lag = window;
        let fft_len = (window + max_lag).next_power_of_two();
        let mut planner = FftPlanner::<f32>::new();
        let fft_forward = planner.plan_fft_forward(fft_len);
        let fft_inverse = planner.plan_fft_inverse(fft_len);
        let scratch_len = fft_forward
            .get_inplace_scratch_len()
            .max(fft_inverse.get_inplace_scratch_len());
        let uniform = 1.0 / count as f64;
        let interval_s = update_every.max(1) as f64 / frame_rate;
        Self {
            frame_rate,
            history: vec![0.0; window],
            low_history: vec![0.0; window],
            linear: vec![0.0; window],
            margin,
            ext_periods,
            comb: std::array::from_fn(|_| vec![0.0; count + 2 * margin]),
            features: vec![0.0; count * FEATURES],
            likelihood: config.likelihood,
            model_temperature: config.model_temperature,
            bins_per_octave: config.bins_per_octave,
            history_pos: 0,
            filled: 0,
            fft_forward,
            fft_inverse,
            buffer: vec![Complex32::default(); fft_len],
            scratch: vec![Complex32::default(); scratch_len],
            detrended: vec![0.0; window],
            acf: vec![0.0; max_lag],
            spectrum: vec![0.0; fft_len / 2 + 1],
            spectrum_weight: config.spectrum_weight.clamp(0.0, 1.0),
            bpms,
            prior,
            evidence: vec![0.0; count],
            posterior: vec![uniform; count],
            predicted: vec![0.0; count],
            drift_kernel: drift_kernel(
                config.drift_octaves_per_s,
                config.bins_per_octave,
                interval_s,
            ),
            evidence_power: config.evidence_power,
            onset_power: config.onset_power as f32,
            decay: [
                DecayTable::new(
                    if config.decay_s > 0.0 {
                        config.decay_s * frame_rate
                    } else {
                        f64::INFINITY
                    },
                    window,
                    max_lag,
                ),
                DecayTable::new(config.short_decay_s.max(0.1) * frame_rate, window, max_lag),
            ],
            short_weight: config.short_weight.clamp(0.0, 1.0),
            short_evidence: vec![0.0; count],
            change_candidate: 0,
            change_streak: 0,
            change_updates: config.change_updates.max(1),
            change_margin: config.change_margin,
            jump: (config.jump_per_s * interval_s).min(0.5),
            level: LevelMemory::new(
                (config.level_memory_s.max(0.0) / interval_s).round() as usize,
                config.level_majority.clamp(0.0, 1.0),
            ),
        }
    }

    /// Appends one onset strength and its bass-band part.
    pub fn push(&mut self, strength: f32, low_strength: f32) {
        self.history[self.history_pos] = strength;
        self.low_history[self.history_pos] = low_strength;
        self.history_pos = (self.history_pos + 1) % self.history.len();
        self.filled = (self.filled + 1).min(self.history.len());
    }

    /// Seconds of onset history held (up to the window length).
    pub fn history_s(&self) -> f64 {
        self.filled as f64 / self.frame_rate
    }

    /// Re-estimates the tempo from the history (call every `update_every` frames).
    pub fn update(&mut self) -> TempoEstimate {
        // Long memory for stability, short memory to notice a tempo change within a few beats;
        // their evidence is blended geometrically.
        self.detrend(Band::Full);
        self.correlate(Memory::Long);
        self.comb_logs(Comb::LongFullAcf, Comb::LongFullSpectrum, Bins::Extended);
        self.correlate(Memory::Short);
        // Only the long memory's evidence is read at the metrical relatives.
        self.comb_logs(Comb::ShortFullAcf, Comb::ShortFullSpectrum, Bins::Tempo);
        self.detrend(Band::Low);
        self.correlate(Memory::Long);
        self.comb_logs(Comb::LongLowAcf, Comb::LongLowSpectrum, Bins::Extended);
        self.fill_features();
        self.combine_evidence();
        self.forward_step();
        let best = argmax(&self.posterior);
        let settled = self.filled == self.history.len();
        let best = match self.level.observe(self.bpms[best], settled) {
            Some(held_bpm) => self.best_near(held_bpm),
            None => best,
        };
        let estimate = self.estimate_at(best);
        self.level.follow(estimate.bpm);
        estimate
    }

    /// The bin of most belief within the same-level tolerance of `bpm`.
    fn best_near(&self, bpm: f64) -> usize {
        let centre = (bpm / self.bpms[0]).log2() * self.bins_per_octave as f64;
        let reach = SAME_LEVEL_OCTAVES * self.bins_per_octave as f64;
        let last = self.bpms.len() - 1;
        let lo = (centre - reach).floor().clamp(0.0, last as f64) as usize;
        let hi = (centre + reach).ceil().clamp(0.0, last as f64) as usize;
        lo + argmax(&self.posterior[lo..=hi])
    }

    /// The adaptively thresholded onset history of `band` into `detrended`.
    fn detrend(&mut self, band: Band) {
        let history = match band {
            Band::Full => &self.history,
            Band::Low => &self.low_history,
        };
        let n = history.len();
        let start = if self.filled == n {
            self.history_pos
        } else {
            0
        };
        let valid = self.filled;
        // The ring in time order, so the sums below read contiguous memory.
        let (newer, older) = history.split_at(start);
        let linear = &mut self.linear[..valid];
        linear[..older.len().min(valid)].copy_from_slice(&older[..older.len().min(valid)]);
        if valid > older.len() {
            linear[older.len()..].copy_from_slice(&newer[..valid - older.len()]);
        }
        // Adaptive threshold: subtract a moving mean over ±8 frames and half-wave rectify, so
        // the correlation sees peaks, not the level of the music.
        const HALF: usize = 8;
        for i in 0..valid {
            let lo = i.saturating_sub(HALF);
            let hi = (i + HALF + 1).min(valid);
            let mut sum = 0.0f32;
            for x in &linear[lo..hi] {
                sum += x;
            }
            let mean = sum / (hi - lo) as f32;
            let peak = (linear[i] - mean).max(0.0);
            self.detrended[i] = if self.onset_power == 1.0 {
                peak
            } else {
                peak.powf(self.onset_power)
            };
        }
    }

    /// Unbiased autocorrelation of the detrended history under `memory`'s weighting (and the
    /// magnitude spectrum of the weighted history).
    fn correlate(&mut self, memory: Memory) {
        let valid = self.filled;
        let table = &mut self.decay[memory as usize];
        table.prepare(valid);
        // Amplitude weight exp(-age / 2T): each lag product then carries exp(-mean age / T).
        for (i, slot) in self.buffer.iter_mut().enumerate() {
            let value = if i < valid {
                self.detrended[i] * table.amplitude[valid - 1 - i]
            } else {
                0.0
            };
            *slot = Complex32::new(value, 0.0);
        }
        self.fft_forward
            .process_with_scratch(&mut self.buffer, &mut self.scratch);
        for (i, c) in self.buffer.iter_mut().enumerate() {
            let power = c.norm_sqr();
            if i < self.spectrum.len() {
                self.spectrum[i] = power.sqrt();
            }
            *c = Complex32::new(power, 0.0);
        }
        self.fft_inverse
            .process_with_scratch(&mut self.buffer, &mut self.scratch);
        let zero = self.buffer[0].re.max(f32::MIN_POSITIVE);
        for (lag, value) in self.acf.iter_mut().enumerate() {
            *value = if lag < valid {
                self.buffer[lag].re / zero * table.unbias[lag]
            } else {
                0.0
            };
        }
    }

    /// Comb filter bank over the extended bins: log of the mean autocorrelation at the first
    /// four harmonics of each period (each the maximum over a tolerance growing with the
    /// harmonic) into `acf_out`, and log of the onset spectrum's harmonic comb into `spec_out`.
    fn comb_logs(&mut self, acf_out: Comb, spec_out: Comb, bins: Bins) {
        let usable = (self.filled as f64 * 0.67) as usize;
        let range = match bins {
            Bins::Extended => 0..self.ext_periods.len(),
            Bins::Tempo => self.margin..self.margin + self.bpms.len(),
        };
        for i in range {
            let period = self.ext_periods[i];
            let mut sum = 0.0f64;
            let mut count = 0.0f64;
            for k in 1..=4usize {
                let centre = period * k as f64;
                let tol = (k as f64).min(3.0);
                let lo = (centre - tol).floor().max(1.0) as usize;
                let hi = (centre + tol).ceil() as usize;
                if hi >= usable.min(self.acf.len()) {
                    break;
                }
                let mut best = f32::MIN;
                for lag in lo..=hi {
                    best = best.max(self.acf[lag]);
                }
                sum += f64::from(best);
                count += 1.0;
            }
            let acf_comb = if count > 0.0 {
                (sum / count).max(1e-6)
            } else {
                1e-6
            };
            self.comb[acf_out as usize][i] = acf_comb.ln();
            self.comb[spec_out as usize][i] = self.spectrum_comb(period).ln();
        }
    }

    /// The features of every tempo bin: its own log comb evidence, its log tempo and square,
    /// and the long-memory evidence of its metrical relatives (half, double, third, triple).
    fn fill_features(&mut self) {
        let octave = self.bins_per_octave as isize;
        // The margin is exactly a triple's bin offset (log2 3 octaves).
        let triple = self.margin as isize;
        let relatives = [-octave, octave, -triple, triple];
        let own = [
            Comb::LongFullAcf,
            Comb::LongFullSpectrum,
            Comb::LongLowAcf,
            Comb::LongLowSpectrum,
            Comb::ShortFullAcf,
            Comb::ShortFullSpectrum,
        ];
        for (j, row) in self.features.chunks_exact_mut(FEATURES).enumerate() {
            let i = j + self.margin;
            for (slot, comb) in row.iter_mut().zip(own) {
                *slot = self.comb[comb as usize][i] as f32;
            }
            let z = (self.bpms[j] / 120.0).log2();
            row[Z] = z as f32;
            row[Z2] = (z * z) as f32;
            for (r, offset) in relatives.iter().enumerate() {
                let at = (i as isize + offset) as usize;
                for (c, comb) in own[..4].iter().enumerate() {
                    row[8 + 4 * r + c] = self.comb[*comb as usize][at] as f32;
                }
            }
        }
        // Evidence as its log ratio to the update's best bin: how a tempo compares with the
        // others, whatever the loudness or density of the music.
        for f in (0..FEATURES).filter(|&f| f != Z && f != Z2) {
            let best = self
                .features
                .iter()
                .skip(f)
                .step_by(FEATURES)
                .fold(f32::MIN, |a, &b| a.max(b));
            for value in self.features.iter_mut().skip(f).step_by(FEATURES) {
                *value -= best;
            }
        }
    }

    /// Log tempo evidence of every bin (the comb likelihood's before its tempo preference and
    /// sharpening) and the short memory's evidence, for the change detector.
    fn combine_evidence(&mut self) {
        let spectrum = self.spectrum_weight;
        let long = 1.0 - self.short_weight;
        for j in 0..self.bpms.len() {
            let i = j + self.margin;
            let at = |c: Comb| self.comb[c as usize][i];
            let long_log =
                (1.0 - spectrum) * at(Comb::LongFullAcf) + spectrum * at(Comb::LongFullSpectrum);
            let short_log =
                (1.0 - spectrum) * at(Comb::ShortFullAcf) + spectrum * at(Comb::ShortFullSpectrum);
            self.short_evidence[j] = short_log.exp() * self.prior[j];
            self.evidence[j] = match self.likelihood {
                Likelihood::Comb => long * long_log + self.short_weight * short_log,
                Likelihood::Learned => {
                    let row = &self.features[j * FEATURES..(j + 1) * FEATURES];
                    learned_score(row) * self.model_temperature
                }
            };
        }
    }

    /// The features of the last update, [`FEATURES`] per tempo bin (for training the model).
    pub fn features(&self) -> &[f32] {
        &self.features
    }

    /// Tempo of every bin, BPM.
    pub fn bpms(&self) -> &[f64] {
        &self.bpms
    }

    /// Mean onset-spectrum magnitude at the first four harmonics of the tempo of `period`.
    fn spectrum_comb(&self, period: f64) -> f64 {
        let bins_per_cycle = self.buffer.len() as f64 / period;
        let mut sum = 0.0f64;
        let mut count = 0.0f64;
        for k in 1..=4 {
            let bin = (k as f64 * bins_per_cycle).floor() as usize;
            if bin + 1 >= self.spectrum.len() {
                break;
            }
            sum += f64::from(self.spectrum[bin].max(self.spectrum[bin + 1]));
            count += 1.0;
        }
        if count > 0.0 {
            (sum / count).max(1e-9)
        } else {
            1e-9
        }
    }

    fn forward_step(&mut self) {
        let count = self.posterior.len();
        let jump = self.jump;
        let half = self.drift_kernel.len() / 2;
        for j in 0..count {
            let mut acc = 0.0;
            for (d, w) in self.drift_kernel.iter().enumerate() {
                let i = j as isize + d as isize - half as isize;
                if i >= 0 && (i as usize) < count {
                    acc += w * self.posterior[i as usize];
                }
            }
            self.predicted[j] = (1.0 - jump) * acc + jump / count as f64;
        }
        let max_evidence = self.evidence.iter().cloned().fold(f64::MIN, f64::max);
        let mut total = 0.0;
        for j in 0..count {
            let relative = self.evidence[j] - max_evidence;
            let likelihood = match self.likelihood {
                Likelihood::Learned => relative.exp() + 1e-3,
                Likelihood::Comb => self.prior[j] * ((self.evidence_power * relative).exp() + 1e-3),
            };
            self.posterior[j] = self.predicted[j] * likelihood;
            total += self.posterior[j];
        }
        if total > 0.0 && total.is_finite() {
            for p in &mut self.posterior {
                *p /= total;
            }
        } else {
            let uniform = 1.0 / count as f64;
            self.posterior.fill(uniform);
        }
        self.detect_change();
    }

    /// When the short memory has preferred one clearly different tempo (less than
    /// [`MAX_CHANGE`] away, so not another metrical level such as an octave or a triple) for
    /// `change_updates` updates in a row, [`CHANGE_SHARE`] of the belief moves there: an abrupt
    /// tempo change is taken up without waiting for the long memory to forget.
    fn detect_change(&mut self) {
        let current = argmax(&self.posterior);
        let short = argmax(&self.short_evidence);
        let ratio = (self.bpms[short] / self.bpms[current]).log2();
        let near = |r: f64| (ratio.abs() - r.log2()).abs() < 0.05;
        // A 3:2 pair is as often two metrical levels of one tempo (the beat and the eighths of
        // triple time) as a real change: it must be preferred twice as long, and the whole
        // evidence (the learned likelihood's metrical judgement) must prefer it too. (4:3 is
        // not held back: a 150 -> 110 step is near it and must be followed at once.)
        let metrical = near(1.5);
        let clearer =
            self.short_evidence[short] > self.change_margin * self.short_evidence[current];
        let agreed = !metrical || self.evidence[short] >= self.evidence[current];
        let different = ratio.abs() > 0.11 && ratio.abs() < MAX_CHANGE.log2() && clearer && agreed;
        if different && self.change_candidate.abs_diff(short) <= 2 {
            self.change_streak += 1;
        } else {
            self.change_candidate = short;
            self.change_streak = u32::from(different);
        }
        let needed = if metrical {
            2 * self.change_updates
        } else {
            self.change_updates
        };
        if self.change_streak >= needed {
            let half = self.drift_kernel.len() / 2;
            for p in &mut self.posterior {
                *p *= 1.0 - CHANGE_SHARE;
            }
            for (d, w) in self.drift_kernel.iter().enumerate() {
                let i = short as isize + d as isize - half as isize;
                if i >= 0 && (i as usize) < self.posterior.len() {
                    self.posterior[i as usize] += CHANGE_SHARE * w;
                }
            }
            self.change_streak = 0;
        }
    }

    /// The estimate at bin `best` of the belief.
    fn estimate_at(&self, best: usize) -> TempoEstimate {
        // Refine between bins with a parabola through the log-posterior.
        let refined = if best > 0 && best + 1 < self.posterior.len() {
            let (a, b, c) = (
                self.posterior[best - 1].max(1e-300).ln(),
                self.posterior[best].max(1e-300).ln(),
                self.posterior[best + 1].max(1e-300).ln(),
            );
            let denom = a - 2.0 * b + c;
            if denom < 0.0 {
                (best as f64 + 0.5 * (a - c) / denom).clamp(best as f64 - 0.5, best as f64 + 0.5)
            } else {
                best as f64
            }
        } else {
            best as f64
        };
        let step = (self.bpms[1] / self.bpms[0]).ln();
        let bpm = self.bpms[0] * (refined * step).exp();
        let near: f64 = self
            .bpms
            .iter()
            .zip(&self.posterior)
            .filter(|(b, _)| (**b / bpm - 1.0).abs() <= 0.04)
            .map(|(_, p)| p)
            .sum();
        TempoEstimate {
            period_frames: 60.0 * self.frame_rate / bpm,
            bpm,
            confidence: near,
        }
    }
}

/// Index of the largest value (the first of equals; 0 for an empty slice).
fn argmax(values: &[f64]) -> usize {
    values
        .iter()
        .enumerate()
        .fold((0, f64::MIN), |a, (i, &x)| if x > a.1 { (i, x) } else { a })
        .0
}

/// Tempo ratios within this many octaves of each other are one metrical level.
const SAME_LEVEL_OCTAVES: f64 = 0.11;
/// A tempo ratio within this many octaves of a metrical ratio is that relative.
const RELATIVE_OCTAVES: f64 = 0.08;
/// The metrical relatives of a held level the memory counts: double, half, triple, third,
/// three halves, two thirds.
const RELATIVES: [f64; 6] = [2.0, 0.5, 3.0, 1.0 / 3.0, 1.5, 2.0 / 3.0];

/// The metrical level the estimate holds, with a ring of whether each of the last updates'
/// best bin was at another level of it (one of [`RELATIVES`]).
struct LevelMemory {
    /// Tempo of the held level, BPM (`None` until the first estimate).
    held_bpm: Option<f64>,
    /// Per update, whether its best bin was at another level; allocated once.
    elsewhere: Vec<bool>,
    next: usize,
    filled: usize,
    /// Updates in the ring whose best bin was at another level.
    elsewhere_count: usize,
    /// Share of the ring's updates at other levels that makes the estimate move.
    majority: f64,
}

impl LevelMemory {
    /// A memory of `updates` tempo updates (0: off) that moves when `majority` of those it
    /// holds were at another level (so a level held only briefly is given up as easily).
    fn new(updates: usize, majority: f64) -> Self {
        Self {
            held_bpm: None,
            elsewhere: vec![false; updates],
            next: 0,
            filled: 0,
            elsewhere_count: 0,
            majority,
        }
    }

    /// Takes the best bin's tempo `best_bpm` of an update: `None` when the estimate is to be
    /// read there, or the held level's tempo when it is to be read near that instead.
    fn observe(&mut self, best_bpm: f64, settled: bool) -> Option<f64> {
        let held = match self.held_bpm {
            Some(held) if settled && !self.elsewhere.is_empty() => held,
            _ => {
                self.forget();
                return None;
            }
        };
        let ratio = (best_bpm / held).log2();
        if ratio.abs() < SAME_LEVEL_OCTAVES {
            self.record(false);
            return None;
        }
        if !RELATIVES
            .iter()
            .any(|r| (ratio - r.log2()).abs() < RELATIVE_OCTAVES)
        {
            // A change of tempo, not of level: the belief's change detector took it up.
            self.forget();
            return None;
        }
        self.record(true);
        if self.elsewhere_count as f64 >= self.majority * self.filled as f64 {
            self.forget();
            None
        } else {
            Some(held)
        }
    }

    /// Follows the level's drift: the estimate read is `bpm`.
    fn follow(&mut self, bpm: f64) {
        self.held_bpm = Some(bpm);
    }

    fn record(&mut self, elsewhere: bool) {
        if self.filled == self.elsewhere.len() {
            self.elsewhere_count -= usize::from(self.elsewhere[self.next]);
        } else {
            self.filled += 1;
        }
        self.elsewhere[self.next] = elsewhere;
        self.elsewhere_count += usize::from(elsewhere);
        self.next = (self.next + 1) % self.elsewhere.len();
    }

    fn forget(&mut self) {
        self.filled = 0;
        self.next = 0;
        self.elsewhere_count = 0;
    }
}

/// The learned log-likelihood of one tempo bin from its features (up to a constant shared by
/// all bins): `v · tanh(W x + b) + u · x`, the weights of [`tempo_model`].
fn learned_score(features: &[f32]) -> f64 {
    let mut score = 0.0f32;
    for h in 0..tempo_model::HIDDEN {
        let mut a = tempo_model::HIDDEN_BIAS[h];
        for (w, x) in tempo_model::HIDDEN_WEIGHTS[h].iter().zip(features) {
            a += w * x;
        }
        score += tempo_model::OUTPUT_WEIGHTS[h] * a.tanh();
    }
    for (u, x) in tempo_model::LINEAR_WEIGHTS.iter().zip(features) {
        score += u * x;
    }
    f64::from(score)
}

/// Which memory an autocorrelation weighs the history with.
#[derive(Clone, Copy)]
enum Memory {
    Long = 0,
    Short = 1,
}

/// One memory's weights, tabulated (they are the same at every update once the history is
/// full, and exponentials at every lag of every update were a third of the tracker's time).
struct DecayTable {
    /// Weighting time constant in frames (infinite for an even window).
    decay_frames: f64,
    /// Amplitude weight by age in frames, exp(-age / 2T).
    amplitude: Vec<f32>,
    /// Unbiasing factor of each lag, for `valid` frames of history.
    unbias: Vec<f32>,
    /// Lags of the autocorrelation.
    lags: usize,
    valid: usize,
}

impl DecayTable {
    /// Tables for a history of up to `window` frames and `lags` lags, allocated here once.
    fn new(decay_frames: f64, window: usize, lags: usize) -> Self {
        Self {
            decay_frames,
            amplitude: Vec::with_capacity(window),
            unbias: Vec::with_capacity(lags),
            lags,
            valid: usize::MAX,
        }
    }

    /// Fills the tables for `valid` (at most `window`) frames of history, within the capacity
    /// allocated at construction.
    fn prepare(&mut self, valid: usize) {
        if valid == self.valid {
            return;
        }
        self.valid = valid;
        let half_decay = 2.0 * self.decay_frames;
        self.amplitude.clear();
        self.amplitude
            .extend((0..valid).map(|age| (-(age as f64) / half_decay).exp() as f32));
        let norm_zero = weight_sum(0, valid, self.decay_frames);
        self.unbias.clear();
        self.unbias.extend((0..self.lags.min(valid)).map(|lag| {
            let unbias = norm_zero / weight_sum(lag, valid, self.decay_frames);
            unbias as f32
        }));
    }
}

/// Which onset function an autocorrelation reads.
#[derive(Clone, Copy)]
enum Band {
    Full,
    Low,
}

/// Which bins a comb pass fills.
#[derive(Clone, Copy)]
enum Bins {
    /// The tempo range and its metrical relatives beyond it.
    Extended,
    /// The tempo range only.
    Tempo,
}

/// One log comb evidence array: memory, band and comb kind.
#[derive(Clone, Copy)]
enum Comb {
    LongFullAcf,
    LongFullSpectrum,
    LongLowAcf,
    LongLowSpectrum,
    ShortFullAcf,
    ShortFullSpectrum,
}
const COMBS: usize = 6;

/// Largest tempo ratio the change detector takes for a change of tempo rather than of
/// metrical level (songs that change tempo rarely change it by nearly a factor of two; the
/// long memory still follows one that does).
const MAX_CHANGE: f64 = 1.85;
/// Share of the tempo belief moved to a new tempo when the change detector fires.
const CHANGE_SHARE: f64 = 0.8;

/// Features per tempo bin of the learned likelihood.
pub const FEATURES: usize = 24;
const _: () = assert!(
    FEATURES == tempo_model::INPUTS,
    "tempo_model.rs was trained on other features"
);
/// Index of the log tempo feature, and of its square.
const Z: usize = 6;
const Z2: usize = 7;

/// How tempo evidence becomes a likelihood.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Likelihood {
    /// The small network of [`tempo_model`] over every bin's [`FEATURE_NAMES`], trained on
    /// generated clips (`scripts/train_tempo_model.py`): it weighs the bass bands and the
    /// metrical relatives, and so picks the level listeners tap more often.
    Learned,
    /// The hand-set comb evidence (autocorrelation × spectrum, long × short memory) sharpened
    /// by `evidence_power`, times the log-normal preference `prior_bpm` / `prior_octaves`.
    Comb,
}

/// What each feature of a tempo bin is (`lf` long memory full band, `ll` long memory bass
/// bands, `sf` short memory full band; `acf` autocorrelation comb, `spec` spectrum comb; all
/// logs; `z` = log2(bpm / 120); `half_`, `double_`, `third_`, `triple_`: the same at that
/// metrical relative of the bin's tempo).
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "lf_acf",
    "lf_spec",
    "ll_acf",
    "ll_spec",
    "sf_acf",
    "sf_spec",
    "z",
    "z2",
    "half_lf_acf",
    "half_lf_spec",
    "half_ll_acf",
    "half_ll_spec",
    "double_lf_acf",
    "double_lf_spec",
    "double_ll_acf",
    "double_ll_spec",
    "third_lf_acf",
    "third_lf_spec",
    "third_ll_acf",
    "third_ll_spec",
    "triple_lf_acf",
    "triple_lf_spec",
    "triple_ll_acf",
    "triple_ll_spec",
];

/// Sum over the `valid - lag` products at `lag` of the exponential weights (closed form), so the
/// weighted autocorrelation can be unbiased like the plain one.
fn weight_sum(lag: usize, valid: usize, decay_frames: f64) -> f64 {
    if !decay_frames.is_finite() {
        return (valid - lag) as f64;
    }
    let q = (-1.0 / decay_frames).exp();
    let l = lag as f64;
    (l / (2.0 * decay_frames)).exp() * (q.powf(l) - q.powf(valid as f64)) / (1.0 - q)
}

/// A normalised Gaussian over bin offsets for `seconds` of drift.
fn drift_kernel(octaves_per_s: f64, bins_per_octave: usize, seconds: f64) -> Vec<f64> {
    let sigma = (octaves_per_s * seconds.sqrt() * bins_per_octave as f64).max(0.3);
    let half = (3.0 * sigma).ceil() as isize;
    let mut kernel: Vec<f64> = (-half..=half)
        .map(|d| (-0.5 * (d as f64 / sigma).powi(2)).exp())
        .collect();
    let sum: f64 = kernel.iter().sum();
    for k in &mut kernel {
        *k /= sum;
    }
    kernel
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An estimator fed a click every `period` frames (bass and treble alike), updated at the end.
    fn clicks(period: usize, config: &TempoConfig) -> (TempoEstimator, TempoEstimate) {
        let (tempo, estimates) = click_sections(&[(1000, period)], config);
        (tempo, *estimates.last().unwrap())
    }

    /// An estimator fed clicks at `sections`' (frames, period) in turn (bass and treble alike),
    /// with its estimate at every update (every 8 frames from frame 150).
    fn click_sections(
        sections: &[(usize, usize)],
        config: &TempoConfig,
    ) -> (TempoEstimator, Vec<TempoEstimate>) {
        let mut tempo = TempoEstimator::new(100.0, config, 8);
        let mut estimates = Vec::new();
        let mut n = 0;
        for &(frames, period) in sections {
            for i in 0..frames {
                let click = if i % period == 0 { 1.0 } else { 0.01 };
                tempo.push(click, 0.5 * click);
                if n % 8 == 0 && n >= 150 {
                    estimates.push(tempo.update());
                }
                n += 1;
            }
        }
        (tempo, estimates)
    }

    #[test]
    fn features_compare_each_tempo_with_the_best() {
        let (tempo, _) = clicks(50, &TempoConfig::default());
        let bins = tempo.bpms().len();
        assert_eq!(tempo.features().len(), bins * FEATURES);
        for f in 0..FEATURES {
            let column = tempo.features().iter().skip(f).step_by(FEATURES);
            let best = column.clone().fold(f32::MIN, |a, &b| a.max(b));
            assert!(
                column.clone().all(|v| v.is_finite()),
                "{}",
                FEATURE_NAMES[f]
            );
            if f != Z && f != Z2 {
                assert_eq!(best, 0.0, "{}", FEATURE_NAMES[f]);
            }
        }
    }

    #[test]
    fn the_level_memory_holds_the_beat_through_a_passage_at_double_time() {
        // 100 BPM for 12 s, then 5 s of clicks twice as fast (a chorus in eighths), then 100
        // BPM again; then 20 s in eighths, long enough for the memory to move.
        let sections = [(1200, 60), (500, 30), (800, 60), (2000, 30)];
        let memory = TempoConfig {
            level_memory_s: 20.0,
            level_majority: 0.5,
            ..TempoConfig::default()
        };
        let no_memory = TempoConfig {
            level_memory_s: 0.0,
            ..memory.clone()
        };
        // At the level (the belief wavers by a few per cent as the clicks change).
        let near = |bpm: f64, target: f64| (bpm / target - 1.0).abs() < 0.06;
        let bpms = |config| -> Vec<f64> {
            click_sections(&sections, config)
                .1
                .iter()
                .map(|e| e.bpm)
                .collect()
        };
        let plain = bpms(&no_memory);
        let held = bpms(&memory);
        // Updates are every 80 ms from 1.5 s; the passage is 12-17 s, the last section from 25 s.
        let update = |t: f64| ((t - 1.5) / 0.08) as usize;
        assert!(
            plain[update(14.5)..update(17.0)]
                .iter()
                .any(|&b| near(b, 200.0)),
            "without memory the estimate follows the passage to 200 BPM"
        );
        let strays: Vec<(f64, f64)> = (update(8.0)..update(25.0))
            .filter(|&u| !near(held[u], 100.0))
            .map(|u| (1.5 + 0.08 * u as f64, held[u]))
            .collect();
        assert!(
            strays.is_empty(),
            "with memory it stays at 100 BPM; (time, BPM) off it: {strays:?}"
        );
        assert!(
            held[update(39.0)..].iter().all(|&b| near(b, 200.0)),
            "a level that lasts moves it: {:?}",
            &held[update(39.0)..]
        );
    }

    #[test]
    fn both_likelihoods_find_a_plain_pulse() {
        for likelihood in [Likelihood::Learned, Likelihood::Comb] {
            for (period, bpm) in [(50, 120.0), (60, 100.0), (40, 150.0)] {
                let config = TempoConfig {
                    likelihood,
                    ..TempoConfig::default()
                };
                let (_, estimate) = clicks(period, &config);
                assert!(
                    (estimate.bpm / bpm - 1.0).abs() < 0.03,
                    "{likelihood:?}: {bpm} BPM read as {:.1}",
                    estimate.bpm
                );
            }
        }
    }
}
