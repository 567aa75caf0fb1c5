//! Beat phase: a cumulative beat score (Ellis's dynamic programme in BTrack's streaming form).
//!
//! `C(n) = (1 - α) o(n) + α max_v W(n - v) C(v)` with `v` one beat period back, give or take, and
//! `W` a log-Gaussian in the ratio of the gap to the period: a frame scores high when it has an
//! onset and a high-scoring frame one period earlier. Predicting a beat extends the recursion
//! into the future with no onsets and picks the best frame near where the next beat is expected.

/// Settings of the cumulative score.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhaseConfig {
    /// Weight of the past in the recursion (α).
    pub memory: f64,
    /// Tightness of the transition weighting (η): larger keeps beats closer to one period apart.
    pub tightness: f64,
    /// Tightness of the preference for the next beat one period after the last committed one.
    /// Looser (2) lets the beat score place each beat where the onsets put it: slightly better
    /// F on recordings, but the first seconds' beats come less evenly and the dance starts
    /// later (README, "Beat tracker").
    pub expectation_tightness: f64,
}

impl Default for PhaseConfig {
    fn default() -> Self {
        Self {
            memory: 0.9,
            tightness: 5.0,
            expectation_tightness: 4.0,
        }
    }
}

/// Ring length of the score history; must exceed twice the longest period plus the look-ahead.
const CAPACITY: usize = 1024;

/// Streaming cumulative beat score.
pub struct BeatScore {
    config: PhaseConfig,
    score: Vec<f64>,
    onset: Vec<f64>,
    frames: u64,
    weights: Vec<f64>,
    weights_period: f64,
    future: Vec<f64>,
}

impl BeatScore {
    /// An empty score.
    pub fn new(config: PhaseConfig) -> Self {
        Self {
            config,
            score: vec![0.0; CAPACITY],
            onset: vec![0.0; CAPACITY],
            frames: 0,
            weights: Vec::with_capacity(CAPACITY),
            weights_period: 0.0,
            future: vec![0.0; CAPACITY],
        }
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Largest period (frames) the score supports.
    pub fn max_period() -> f64 {
        (CAPACITY / 3) as f64
    }

    fn at(&self, frame: u64) -> f64 {
        self.score[(frame % CAPACITY as u64) as usize]
    }

    /// Transition weights for gaps `period/2 ..= 2 period`, cached per period.
    fn prepare_weights(&mut self, period: f64) {
        if (period - self.weights_period).abs() < 0.05 && !self.weights.is_empty() {
            return;
        }
        self.weights_period = period;
        self.weights.clear();
        let (lo, hi) = gap_range(period);
        for gap in lo..=hi {
            let z = self.config.tightness * (gap as f64 / period).ln();
            self.weights.push((-0.5 * z * z).exp());
        }
    }

    /// Appends the onset strength of the next frame, scored with beat period `period` (frames).
    pub fn push(&mut self, strength: f64, period: f64) {
        let period = period.clamp(4.0, Self::max_period());
        self.prepare_weights(period);
        let n = self.frames;
        let best = self.best_predecessor(n, period, n);
        let alpha = self.config.memory;
        let value = (1.0 - alpha) * strength + alpha * best;
        let slot = (n % CAPACITY as u64) as usize;
        self.score[slot] = value;
        self.onset[slot] = strength;
        self.frames += 1;
    }

    /// The best score one beat period (give or take) before frame `n`, weighted by how well
    /// the gap fits `period`, looking back at most `reach` frames (the transition weights must
    /// be prepared for `period`).
    fn best_predecessor(&self, n: u64, period: f64, reach: u64) -> f64 {
        let (lo, _) = gap_range(period);
        let mut best = 0.0f64;
        for (k, w) in self.weights.iter().enumerate() {
            let gap = (lo + k) as u64;
            if gap > reach {
                break;
            }
            best = best.max(w * self.at(n - gap));
        }
        best
    }

    /// Rebuilds the score of every held frame from its onset strength at beat period `period`
    /// (after an abrupt tempo change, so that the old beat grid is not extrapolated).
    pub fn rescore(&mut self, period: f64) {
        let period = period.clamp(4.0, Self::max_period());
        self.prepare_weights(period);
        let oldest = self.frames.saturating_sub(CAPACITY as u64);
        let alpha = self.config.memory;
        for n in oldest..self.frames {
            let best = self.best_predecessor(n, period, n - oldest);
            let slot = (n % CAPACITY as u64) as usize;
            self.score[slot] = (1.0 - alpha) * self.onset[slot] + alpha * best;
        }
    }

    /// Sum over `beats` grid points `last, last - period, ...` (fractional frames, all past)
    /// of the strongest onset within two frames of each; `None` when the oldest is no longer
    /// held or `last` is not yet past.
    pub fn grid_onsets(&self, last: f64, period: f64, beats: usize) -> Option<f64> {
        let oldest = last - (beats.saturating_sub(1)) as f64 * period - 2.0;
        let held_from = self.frames.saturating_sub(CAPACITY as u64) as f64;
        if oldest < held_from || last + 2.0 >= self.frames as f64 {
            return None;
        }
        let mut sum = 0.0;
        for k in 0..beats {
            let centre = (last - k as f64 * period).round() as u64;
            let mut best = 0.0f64;
            for frame in centre - 2..=centre + 2 {
                best = best.max(self.onset[(frame % CAPACITY as u64) as usize]);
            }
            sum += best;
        }
        Some(sum)
    }

    /// The frame in `[from, to]` (both past) with the highest score.
    pub fn best_recent(&self, from: u64, to: u64) -> Option<u64> {
        let to = to.min(self.frames.checked_sub(1)?);
        let from = from.max(self.frames.saturating_sub(CAPACITY as u64 - 1));
        (from..=to).max_by(|a, b| self.at(*a).total_cmp(&self.at(*b)))
    }

    /// Predicts the next beat: the best future frame in `[earliest, latest]` (frame numbers,
    /// fractional; `earliest` must be after the last pushed frame) given the expected beat
    /// position `expected`, returning the chosen (fractional) frame and its score.
    pub fn predict(
        &mut self,
        period: f64,
        expected: f64,
        earliest: f64,
        latest: f64,
    ) -> (f64, f64) {
        let period = period.clamp(4.0, Self::max_period());
        self.prepare_weights(period);
        let now = self.frames; // first future frame
        let first = earliest.ceil().max(now as f64) as u64;
        let last = (latest.floor() as u64).max(first);
        let horizon = ((last - now + 1) as usize).min(CAPACITY / 2);
        let (lo, _) = gap_range(period);
        let alpha = self.config.memory;
        for m in 0..horizon {
            let p = now + m as u64;
            let mut best = 0.0f64;
            for (k, w) in self.weights.iter().enumerate() {
                let gap = (lo + k) as u64;
                if gap > p {
                    break;
                }
                let v = p - gap;
                let c = if v >= now {
                    self.future[(v - now) as usize]
                } else if now - v < CAPACITY as u64 {
                    self.at(v)
                } else {
                    0.0
                };
                best = best.max(w * c);
            }
            self.future[m] = alpha * best;
        }
        let mut chosen = (first as f64, f64::MIN);
        let last_index = (now + horizon as u64 - 1).min(last);
        for p in first..=last_index {
            let ratio = (1.0 + (p as f64 - expected) / period).max(1e-3);
            let z = self.config.expectation_tightness * ratio.ln();
            let value = self.future[(p - now) as usize] * (-0.5 * z * z).exp();
            if value > chosen.1 {
                chosen = (p as f64, value);
            }
        }
        // Parabolic refinement to a fractional frame.
        let p = chosen.0 as u64;
        if p > first && p < last_index {
            let f = |q: u64| self.future[(q - now) as usize];
            let (a, b, c) = (f(p - 1), f(p), f(p + 1));
            let denom = a - 2.0 * b + c;
            if denom < 0.0 {
                let shift = (0.5 * (a - c) / denom).clamp(-0.5, 0.5);
                return (p as f64 + shift, chosen.1);
            }
        }
        chosen
    }
}

/// Candidate gaps back to the previous beat, in frames: half to twice the period.
fn gap_range(period: f64) -> (usize, usize) {
    let lo = (0.5 * period).round().max(1.0) as usize;
    let hi = (2.0 * period).round() as usize;
    (lo, hi.max(lo))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulse_train_predicts_the_next_pulse() {
        let mut score = BeatScore::new(PhaseConfig::default());
        let period = 50.0;
        for n in 0..503u64 {
            let strength = if n % 50 == 7 { 1.0 } else { 0.05 };
            score.push(strength, period);
        }
        // Last pulse at 457; next at 507, expected there.
        let (beat, _) = score.predict(period, 507.0, 503.0, 530.0);
        assert!((beat - 507.0).abs() <= 0.5, "{beat}");
        // A wrong expectation is corrected most of the way towards the evidence.
        let (beat, _) = score.predict(period, 512.0, 503.0, 530.0);
        assert!((506.0..=509.5).contains(&beat), "{beat}");
    }

    #[test]
    fn rescoring_at_the_right_period_recovers_a_grid_scored_at_a_wrong_one() {
        let mut score = BeatScore::new(PhaseConfig::default());
        // Pulses every 40 frames, scored as if the period were 62: the chain of scores breaks.
        for n in 0..600u64 {
            score.push(if n % 40 == 7 { 1.0 } else { 0.02 }, 62.0);
        }
        let wrong = score.at(567);
        score.rescore(40.0);
        assert!(score.at(567) > 1.5 * wrong, "{} vs {wrong}", score.at(567));
        assert_eq!(score.best_recent(560, 599), Some(567));
        let (beat, _) = score.predict(40.0, 607.0, 600.0, 620.0);
        assert!((beat - 607.0).abs() <= 0.5, "{beat}");
    }

    #[test]
    fn best_recent_finds_the_last_pulse() {
        let mut score = BeatScore::new(PhaseConfig::default());
        for n in 0..300u64 {
            score.push(if n % 40 == 13 { 1.0 } else { 0.0 }, 40.0);
        }
        assert_eq!(score.best_recent(260, 299), Some(293));
    }

    #[test]
    fn grid_onsets_sum_the_pulses_on_a_grid_and_not_between() {
        let mut score = BeatScore::new(PhaseConfig::default());
        for n in 0..500u64 {
            score.push(if n % 40 == 13 { 1.0 } else { 0.1 }, 40.0);
        }
        // Pulses at 493, 453, ...; one frame of jitter is tolerated.
        assert_eq!(score.grid_onsets(492.0, 40.0, 5), Some(5.0));
        assert_eq!(score.grid_onsets(473.0, 40.0, 5), Some(0.5));
        // Not yet past, or older than the history held: no answer.
        assert_eq!(score.grid_onsets(498.5, 40.0, 5), None);
        let mut long = BeatScore::new(PhaseConfig::default());
        for _ in 0..2000 {
            long.push(1.0, 40.0);
        }
        assert_eq!(long.grid_onsets(1990.0, 40.0, 30), None);
        assert!(long.grid_onsets(1990.0, 40.0, 20).is_some());
    }
}
