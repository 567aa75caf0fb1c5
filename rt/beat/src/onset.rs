//! Onset strength: log-compressed, log-frequency spectral flux ("SuperFlux" style).
//!
//! The thesis used Duxbury's complex-domain detection function. A log-magnitude flux over a
//! semitone-spaced filter bank, compared against a frequency-max-filtered earlier frame, is what
//! the well-known trackers use instead: the log makes it level-independent, the filter bank
//! weights bass and treble alike, and the max filter suppresses vibrato and beating partials that
//! the complex domain mistakes for onsets.

use crate::beat_net::{BEAT_NET_INPUTS, BeatNet};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// Sample rate the analysis runs at; every input is resampled to it.
pub const ANALYSIS_RATE: u32 = 22_050;
/// Analysis frame length in samples (46 ms).
pub const FRAME_LEN: usize = 1024;
/// Hop between frames in samples (9.98 ms, ~100 frames per second).
pub const HOP: usize = 220;
/// Frames per second of the onset function.
pub const FRAME_RATE: f64 = ANALYSIS_RATE as f64 / HOP as f64;

const BANDS_PER_OCTAVE: f64 = 12.0;
const LOW_HZ: f64 = 30.0;
const HIGH_HZ: f64 = 10_500.0;
const LOG_MUL: f32 = 1.0;
/// Bands of [`OnsetFrame::bands`]: bass, low-mid, ... treble.
pub const ONSET_BANDS: usize = 6;
/// Upper edges of those bands, Hz (the last one runs to the top of the filter bank).
pub const ONSET_BAND_EDGES_HZ: [f64; ONSET_BANDS - 1] = [120.0, 250.0, 500.0, 1500.0, 4000.0];
/// Upper edge of the bass bands of [`OnsetFrame::low_strength`], Hz.
pub const DEFAULT_LOW_BAND_HZ: f64 = 200.0;
/// How many frames back the flux compares against (10 ms at 100 fps).
const FLUX_LAG: usize = 1;

/// One triangular filter of the bank: first FFT bin and its weights.
struct Band {
    start: usize,
    centre: usize,
    weights: Vec<f32>,
}

/// One analysed frame of the onset function.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnsetFrame {
    /// Frame number since the start (0-based).
    pub index: u64,
    /// Onset strength (non-negative, level-independent).
    pub strength: f32,
    /// The same over the bass bands only (below the detector's low-band edge): kick drum and
    /// bass notes, which mark the beat more often than the subdivisions do.
    pub low_strength: f32,
    /// The flux of each of [`ONSET_BAND_EDGES_HZ`]'s bands (lowest first; they sum to
    /// `strength`), for looking at what marks the beats (`tactus beats --json`).
    pub bands: [f32; ONSET_BANDS],
    /// Loudness of the frame in dB relative to full scale (-120 for digital silence).
    pub level_db: f32,
    /// How much this frame's onsets sound like a beat, in (0, 1), by the beat network
    /// ([`OnsetDetector::with_beat_net`]); `None` without it.
    pub activation: Option<f32>,
}

/// Streaming onset detector at [`ANALYSIS_RATE`]; feed samples, get one [`OnsetFrame`] per hop.
pub struct OnsetDetector {
    fft: Arc<dyn Fft<f32>>,
    window: Vec<f32>,
    ring: Vec<f32>,
    ring_pos: usize,
    since_hop: usize,
    frames: u64,
    spectrum: Vec<Complex32>,
    scratch: Vec<Complex32>,
    bands: Vec<Band>,
    /// The last `FLUX_LAG + 1` log band vectors, newest at `history_pos`.
    history: Vec<Vec<f32>>,
    history_pos: usize,
    /// Bands whose centre lies below the low-band edge (the first `low_bands` of `bands`).
    low_bands: usize,
    /// The onset band ([`ONSET_BAND_EDGES_HZ`]) each filter of the bank belongs to.
    band_of_filter: Vec<usize>,
    /// This frame's rise of each filter of the bank (what the beat network takes).
    rise: Vec<f32>,
    /// The beat network, when asked for.
    net: Option<BeatNet>,
}

impl Default for OnsetDetector {
    fn default() -> Self {
        Self::new()
    }
}

impl OnsetDetector {
    /// A detector with empty history (the signal before the first sample counts as silence).
    pub fn new() -> Self {
        Self::with_low_band_hz(DEFAULT_LOW_BAND_HZ)
    }

    /// The same, with the bass bands of [`OnsetFrame::low_strength`] ending at `low_band_hz`.
    pub fn with_low_band_hz(low_band_hz: f64) -> Self {
        let fft = FftPlanner::<f32>::new().plan_fft_forward(FRAME_LEN);
        let scratch = vec![Complex32::default(); fft.get_inplace_scratch_len()];
        let window = (0..FRAME_LEN)
            .map(|i| {
                let x = std::f64::consts::TAU * i as f64 / FRAME_LEN as f64;
                (0.5 - 0.5 * x.cos()) as f32
            })
            .collect();
        let bands = filter_bank();
        let history = (0..=FLUX_LAG).map(|_| vec![0.0; bands.len()]).collect();
        let bin_hz = f64::from(ANALYSIS_RATE) / FRAME_LEN as f64;
        let low_bands = bands
            .iter()
            .take_while(|b| (b.centre as f64 * bin_hz) < low_band_hz)
            .count();
        let band_of_filter = bands
            .iter()
            .map(|b| {
                let hz = b.centre as f64 * bin_hz;
                ONSET_BAND_EDGES_HZ
                    .iter()
                    .filter(|&&edge| hz >= edge)
                    .count()
            })
            .collect();
        Self {
            fft,
            window,
            ring: vec![0.0; FRAME_LEN],
            ring_pos: 0,
            since_hop: 0,
            frames: 0,
            spectrum: vec![Complex32::default(); FRAME_LEN],
            scratch,
            history,
            history_pos: 0,
            low_bands,
            rise: vec![0.0; bands.len()],
            bands,
            band_of_filter,
            net: None,
        }
    }

    /// The same, with the beat network run on every frame ([`OnsetFrame::activation`]).
    pub fn with_beat_net(mut self) -> Self {
        assert_eq!(
            self.bands.len(),
            BEAT_NET_INPUTS,
            "the beat network was trained on another filter bank"
        );
        self.net = Some(BeatNet::new());
        self
    }

    /// Number of frames produced so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Each filter's rise in the latest frame, lowest filter first: what the beat network
    /// takes, and what `scripts/train_beat_net.py` computes again in numpy to train it.
    pub fn rise(&self) -> &[f32] {
        &self.rise
    }

    /// Feeds samples at [`ANALYSIS_RATE`]; calls `on_frame` for every completed hop with the
    /// frame and how many of `samples` had been consumed when it completed.
    pub fn push(&mut self, samples: &[f32], mut on_frame: impl FnMut(OnsetFrame, usize)) {
        for (i, &x) in samples.iter().enumerate() {
            self.ring[self.ring_pos] = x;
            self.ring_pos = (self.ring_pos + 1) % FRAME_LEN;
            self.since_hop += 1;
            if self.since_hop == HOP {
                self.since_hop = 0;
                let frame = self.analyse();
                on_frame(frame, i + 1);
            }
        }
    }

    fn analyse(&mut self) -> OnsetFrame {
        let mut energy = 0.0f64;
        for i in 0..FRAME_LEN {
            let x = self.ring[(self.ring_pos + i) % FRAME_LEN];
            energy += f64::from(x) * f64::from(x);
            self.spectrum[i] = Complex32::new(x * self.window[i], 0.0);
        }
        self.fft
            .process_with_scratch(&mut self.spectrum, &mut self.scratch);
        let rms = (energy / FRAME_LEN as f64).sqrt();
        let level_db = if rms > 1e-6 {
            (20.0 * rms.log10()) as f32
        } else {
            -120.0
        };

        let newest = (self.history_pos + 1) % self.history.len();
        let previous = (newest + self.history.len() - FLUX_LAG) % self.history.len();
        let (current, reference) = two_rows(&mut self.history, newest, previous);
        for (value, band) in current.iter_mut().zip(&self.bands) {
            let mut sum = 0.0f32;
            for (k, w) in band.weights.iter().enumerate() {
                sum += w * self.spectrum[band.start + k].norm();
            }
            *value = (1.0 + LOG_MUL * sum).log10();
        }
        let mut flux = 0.0f32;
        let mut low_flux = 0.0f32;
        let mut band_flux = [0.0f32; ONSET_BANDS];
        let last = current.len() - 1;
        for b in 0..current.len() {
            if b == self.low_bands {
                low_flux = flux;
            }
            let lo = b.saturating_sub(1);
            let hi = (b + 1).min(last);
            let mut reference_max = reference[lo];
            for r in &reference[lo + 1..=hi] {
                reference_max = reference_max.max(*r);
            }
            let rise = (current[b] - reference_max).max(0.0);
            self.rise[b] = rise;
            flux += rise;
            band_flux[self.band_of_filter[b]] += rise;
        }
        if self.low_bands >= current.len() {
            low_flux = flux;
        }
        self.history_pos = newest;
        let rise = &self.rise;
        let activation = self.net.as_mut().map(|net| {
            net.step(
                rise[..]
                    .try_into()
                    .expect("with_beat_net checked the bank's width"),
            )
        });
        let index = self.frames;
        self.frames += 1;
        OnsetFrame {
            index,
            strength: flux,
            low_strength: low_flux,
            bands: band_flux,
            level_db,
            activation,
        }
    }
}

/// Mutable access to one row and shared access to another of a set of rows.
fn two_rows(rows: &mut [Vec<f32>], write: usize, read: usize) -> (&mut [f32], &[f32]) {
    debug_assert_ne!(write, read);
    if write < read {
        let (a, b) = rows.split_at_mut(read);
        (&mut a[write], &b[0])
    } else {
        let (a, b) = rows.split_at_mut(write);
        (&mut b[0], &a[read])
    }
}

/// Triangular filters with centres a semitone apart from `LOW_HZ` to `HIGH_HZ`; filters that would
/// fall between the same FFT bins are merged, so every band covers at least one bin of its own.
fn filter_bank() -> Vec<Band> {
    let bin_hz = f64::from(ANALYSIS_RATE) / FRAME_LEN as f64;
    let octaves = (HIGH_HZ / LOW_HZ).log2();
    let count = (octaves * BANDS_PER_OCTAVE).floor() as usize;
    let mut centres: Vec<usize> = Vec::new();
    for i in 0..=count + 1 {
        let hz = LOW_HZ * 2f64.powf(i as f64 / BANDS_PER_OCTAVE);
        let bin = (hz / bin_hz).round() as usize;
        if centres.last() != Some(&bin) {
            centres.push(bin);
        }
    }
    centres
        .windows(3)
        .map(|w| {
            let (lo, mid, hi) = (w[0], w[1], w[2]);
            let weights: Vec<f32> = (lo..=hi)
                .map(|k| {
                    if k <= mid {
                        if mid == lo {
                            1.0
                        } else {
                            (k - lo) as f32 / (mid - lo) as f32
                        }
                    } else {
                        (hi - k) as f32 / (hi - mid) as f32
                    }
                })
                .collect();
            // Each filter passes a flat spectrum at unit gain, whatever its width.
            let sum: f32 = weights.iter().sum();
            Band {
                start: lo,
                centre: mid,
                weights: weights.iter().map(|w| w / sum).collect(),
            }
        })
        .collect()
}

/// Onset peaks whose heights [`OnsetCap`] remembers.
pub const CAP_PEAKS: usize = 32;
/// Peaks held before [`OnsetCap`] caps anything.
const CAP_MIN_PEAKS: usize = 8;
/// The quantile of the remembered peak heights the cap is a multiple of.
const CAP_QUANTILE: f64 = 0.9;

/// Caps a lone transient far louder than the music (a door, a dropped glass, a knock on the
/// microphone) at a multiple of the recent onset peaks' 90th percentile, so that one frame
/// cannot hold the beat score for many beats. Causal (the cap comes from peaks already heard)
/// and allocation-free.
#[derive(Clone, Debug)]
pub struct OnsetCap {
    multiple: f32,
    peaks: [f32; CAP_PEAKS],
    count: usize,
    previous: [f32; 2],
    cap: f32,
}

impl OnsetCap {
    /// A cap at `multiple` times the recent peaks' 90th percentile; 0 caps nothing.
    pub fn new(multiple: f32) -> OnsetCap {
        OnsetCap {
            multiple,
            peaks: [0.0; CAP_PEAKS],
            count: 0,
            previous: [0.0; 2],
            cap: f32::INFINITY,
        }
    }

    /// The next frame's onset strength, capped; a peak of the uncapped strength (at the frame
    /// before) is remembered first.
    pub fn apply(&mut self, strength: f32) -> f32 {
        if self.multiple <= 0.0 {
            return strength;
        }
        let [before, last] = self.previous;
        if last > before && last >= strength && last > 0.0 {
            self.peaks[self.count % CAP_PEAKS] = last;
            self.count += 1;
            let held = self.count.min(CAP_PEAKS);
            if held >= CAP_MIN_PEAKS {
                let mut sorted = self.peaks;
                let sorted = &mut sorted[..held];
                sorted.sort_unstable_by(f32::total_cmp);
                let at = ((held as f64 * CAP_QUANTILE) as usize).min(held - 1);
                self.cap = self.multiple * sorted[at];
            }
        }
        self.previous = [last, strength];
        strength.min(self.cap)
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_lone_transient_is_capped_and_the_music_is_not() {
        let mut cap = OnsetCap::new(2.0);
        // Music: a peak every 10 frames, heights 1 to 1.9, silence between.
        let music = |n: usize| {
            if n.is_multiple_of(10) {
                1.0 + (n / 10 % 10) as f32 * 0.1
            } else {
                0.0
            }
        };
        for n in 0..400 {
            assert_eq!(cap.apply(music(n)), music(n), "frame {n}");
        }
        // A knock 100 times the music: held to twice the peaks' 90th percentile (1.9 or 1.8).
        let knocked = cap.apply(100.0);
        assert!((3.59..=3.81).contains(&knocked), "{knocked}");
        // And the music after it is untouched: one peak of 100 does not move the percentile.
        for n in 401..600 {
            assert_eq!(cap.apply(music(n)), music(n), "frame {n}");
        }
    }

    #[test]
    fn nothing_is_capped_before_enough_peaks_or_when_off() {
        let mut cap = OnsetCap::new(2.0);
        for n in 0..(2 * CAP_MIN_PEAKS - 2) {
            let s = if n.is_multiple_of(2) { 1.0 } else { 0.0 };
            assert_eq!(cap.apply(s), s);
        }
        assert_eq!(cap.apply(50.0), 50.0, "too few peaks yet");
        let mut off = OnsetCap::new(0.0);
        for n in 0..100usize {
            let s = if n.is_multiple_of(2) { 1.0 } else { 0.0 };
            off.apply(s);
        }
        assert_eq!(off.apply(1e6), 1e6);
    }

    use super::*;

    fn run(signal: &[f32]) -> Vec<OnsetFrame> {
        let mut detector = OnsetDetector::new();
        let mut frames = Vec::new();
        detector.push(signal, |f, _| frames.push(f));
        frames
    }

    #[test]
    fn bank_covers_the_spectrum_without_empty_bands() {
        let bank = filter_bank();
        assert!(bank.len() > 60, "{} bands", bank.len());
        for band in &bank {
            assert!(band.start + band.weights.len() <= FRAME_LEN / 2 + 1);
            assert!((band.weights.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn the_beat_net_takes_one_rise_per_filter_of_the_bank() {
        assert_eq!(filter_bank().len(), BEAT_NET_INPUTS);
        let mut detector = OnsetDetector::new().with_beat_net();
        let mut frames = Vec::new();
        let click: Vec<f32> = (0..ANALYSIS_RATE as usize)
            .map(|i| if i % 5512 == 0 { 1.0 } else { 0.0 })
            .collect();
        detector.push(&click, |f, _| frames.push(f));
        assert!(
            frames
                .iter()
                .all(|f| f.activation.is_some_and(|a| a > 0.0 && a < 1.0))
        );
        assert!(run(&click).iter().all(|f| f.activation.is_none()));
    }

    #[test]
    fn silence_has_no_onsets() {
        let frames = run(&vec![0.0; ANALYSIS_RATE as usize]);
        assert_eq!(frames.len(), ANALYSIS_RATE as usize / HOP);
        assert!(
            frames
                .iter()
                .all(|f| f.strength == 0.0 && f.level_db == -120.0)
        );
    }

    #[test]
    fn a_click_gives_one_peak_at_the_click() {
        let mut signal = vec![0.0f32; ANALYSIS_RATE as usize];
        let at = 11_025;
        for (i, s) in signal[at..at + 200].iter_mut().enumerate() {
            *s = 0.8 * (-(i as f32) / 40.0).exp() * if i % 2 == 0 { 1.0 } else { -1.0 };
        }
        let frames = run(&signal);
        let peak = frames
            .iter()
            .max_by(|a, b| a.strength.total_cmp(&b.strength))
            .unwrap();
        // Frame n ends at sample (n + 1) * HOP; the click must lie inside the peak frame.
        let end = (peak.index as usize + 1) * HOP;
        assert!(
            end > at && end - at <= FRAME_LEN,
            "peak frame ends at {end}"
        );
        let others = frames
            .iter()
            .filter(|f| (f.index as i64 - peak.index as i64).abs() > 5)
            .map(|f| f.strength)
            .fold(0.0f32, f32::max);
        assert!(
            others < 0.05 * peak.strength,
            "{others} vs {}",
            peak.strength
        );
    }

    #[test]
    fn steady_tone_gives_no_onsets_after_its_start() {
        let signal: Vec<f32> = (0..ANALYSIS_RATE as usize)
            .map(|i| 0.5 * (std::f32::consts::TAU * 440.0 * i as f32 / ANALYSIS_RATE as f32).sin())
            .collect();
        let frames = run(&signal);
        let start: f32 = frames[..10].iter().map(|f| f.strength).sum();
        let later = frames[20..]
            .iter()
            .map(|f| f.strength)
            .fold(0.0f32, f32::max);
        assert!(later < 0.01 * start, "{later} vs {start}");
    }

    fn burst(hz: f32) -> Vec<f32> {
        let mut signal = vec![0.0f32; ANALYSIS_RATE as usize];
        // A 20 ms raised-cosine attack and no end keep the energy near the tone's frequency.
        for (i, x) in signal[8_000..].iter_mut().enumerate() {
            let attack = (i as f32 / 441.0).min(1.0);
            let envelope = 0.5 - 0.5 * (std::f32::consts::PI * attack).cos();
            *x = 0.5
                * envelope
                * (std::f32::consts::TAU * hz * i as f32 / ANALYSIS_RATE as f32).sin();
        }
        signal
    }

    #[test]
    fn bass_and_treble_onsets_land_in_their_bands() {
        for (hz, band) in [
            (70.0, 0),
            (180.0, 1),
            (700.0, 3),
            (6_000.0, ONSET_BANDS - 1),
        ] {
            let frames = run(&burst(hz));
            let peak = frames
                .iter()
                .max_by(|a, b| a.strength.total_cmp(&b.strength))
                .unwrap();
            let total: f32 = peak.bands.iter().sum();
            assert!(
                (total - peak.strength).abs() <= 1e-4 * peak.strength,
                "{hz} Hz"
            );
            let loudest = (0..ONSET_BANDS)
                .max_by(|&a, &b| peak.bands[a].total_cmp(&peak.bands[b]))
                .unwrap();
            assert_eq!(loudest, band, "{hz} Hz: {:?}", peak.bands);
            if hz < 150.0 {
                assert!(peak.low_strength > 0.9 * peak.strength, "{hz} Hz");
            } else if hz > 1_000.0 {
                assert!(peak.low_strength < 0.05 * peak.strength, "{hz} Hz");
            }
        }
    }
}
