//! Generated test music for the beat tracker: kick, snare, hi-hat and a bass pad on a tempo
//! curve, rendered deterministically at any sample rate (the evaluation corpus stays out of the
//! tests, as its licence and the acceptance rules require).

/// Small deterministic noise source (xorshift64*).
pub struct Noise(u64);

impl Noise {
    /// A source seeded with `seed` (non-zero).
    pub fn new(seed: u64) -> Self {
        Self(seed.max(1))
    }
    /// Next value in [-1, 1).
    pub fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }
}

/// Beat times from `start` to `end` seconds for a tempo curve `bpm(t)`.
pub fn beat_times(bpm: impl Fn(f64) -> f64, start: f64, end: f64) -> Vec<f64> {
    let mut beats = Vec::new();
    let mut t = start;
    while t < end {
        beats.push(t);
        t += 60.0 / bpm(t);
    }
    beats
}

/// Renders a rock groove on `beats` (kick on 1 and 3, snare on 2 and 4, hi-hat on every eighth,
/// a sustained bass on each bar) into mono samples at `rate` for `seconds`.
pub fn render(beats: &[f64], rate: u32, seconds: f64, seed: u64) -> Vec<f32> {
    let n = (seconds * f64::from(rate)) as usize;
    let mut out = vec![0.0f32; n];
    let mut noise = Noise::new(seed);
    let sr = f64::from(rate);
    let mut add =
        |at: f64, len_s: f64, f: &mut dyn FnMut(f64) -> f32| mix_in(&mut out, rate, at, len_s, f);
    for (k, &b) in beats.iter().enumerate() {
        let next = beats.get(k + 1).copied().unwrap_or(b + 0.5);
        if k % 2 == 0 {
            // Kick: a sine sweeping down from 120 to 50 Hz.
            let mut phase = 0.0f64;
            add(b, 0.3, &mut |t| {
                let f = 50.0 + 70.0 * (-t / 0.03).exp();
                phase += std::f64::consts::TAU * f / sr;
                (0.8 * (-t / 0.12).exp() * phase.sin()) as f32
            });
        } else {
            // Snare: a noise burst over a 190 Hz body.
            add(b, 0.25, &mut |t| {
                let body = (std::f64::consts::TAU * 190.0 * t).sin() * (-t / 0.05).exp();
                (0.25 * body) as f32 + 0.35 * (-t / 0.07).exp() as f32 * noise.next()
            });
        }
        if k % 4 == 0 {
            // Bass note through the bar, a soft onset.
            let bar = 4.0 * (next - b);
            add(b, bar, &mut |t| {
                let env = (t / 0.02).min(1.0) * (-t / 1.5).exp();
                (0.15 * env * (std::f64::consts::TAU * 55.0 * t).sin()) as f32
            });
        }
        for hat in [b, 0.5 * (b + next)] {
            let mut last = 0.0f32;
            add(hat, 0.05, &mut |t| {
                let x = noise.next();
                let high = x - last;
                last = x;
                0.12 * (-t / 0.012).exp() as f32 * high
            });
        }
    }
    out
}

/// Share of `truth` beats after `from_s` matched one-to-one by `estimate` within ±70 ms, and
/// the F-measure of the two sequences over that span.
pub fn f_measure(truth: &[f64], estimate: &[f64], from_s: f64) -> f64 {
    let truth: Vec<f64> = truth.iter().copied().filter(|t| *t >= from_s).collect();
    let estimate: Vec<f64> = estimate.iter().copied().filter(|t| *t >= from_s).collect();
    if truth.is_empty() || estimate.is_empty() {
        return 0.0;
    }
    let mut used = vec![false; estimate.len()];
    let mut hits = 0usize;
    for t in &truth {
        if let Some((i, _)) = estimate
            .iter()
            .enumerate()
            .filter(|(i, e)| !used[*i] && (**e - t).abs() <= 0.07)
            .min_by(|a, b| (a.1 - t).abs().total_cmp(&(b.1 - t).abs()))
        {
            used[i] = true;
            hits += 1;
        }
    }
    let precision = hits as f64 / estimate.len() as f64;
    let recall = hits as f64 / truth.len() as f64;
    if hits == 0 {
        0.0
    } else {
        2.0 * precision * recall / (precision + recall)
    }
}

/// Renders an ostinato of plucked notes on every sixteenth of `beats` (an arpeggio over four
/// pitches), the note on each beat `accent` times as loud as the others, into mono samples at
/// `rate` for `seconds`: music whose only beat cue is a mild accent in an even stream of notes.
pub fn render_sixteenths(beats: &[f64], rate: u32, seconds: f64, accent: f32) -> Vec<f32> {
    const PITCHES_HZ: [f64; 4] = [262.0, 330.0, 392.0, 523.0];
    let n = (seconds * f64::from(rate)) as usize;
    let mut out = vec![0.0f32; n];
    for (k, &b) in beats.iter().enumerate() {
        let next = beats.get(k + 1).copied().unwrap_or(b + 0.5);
        for s in 0..4 {
            let at = b + (next - b) * s as f64 / 4.0;
            let level = if s == 0 { 0.2 * accent } else { 0.2 };
            let f = PITCHES_HZ[(k + s) % 4];
            mix_in(&mut out, rate, at, 0.25, &mut |t| {
                let tone = (std::f64::consts::TAU * f * t).sin()
                    + 0.4 * (std::f64::consts::TAU * 2.0 * f * t).sin();
                level * ((-t / 0.06).exp() * tone) as f32
            });
        }
    }
    out
}

/// Adds `len_s` seconds of the sound `f(seconds since its start)` into `out` (at `rate`) from
/// `at` seconds on, cut off at the end of `out`.
fn mix_in(out: &mut [f32], rate: u32, at: f64, len_s: f64, f: &mut dyn FnMut(f64) -> f32) {
    let sr = f64::from(rate);
    let start = (at * sr) as usize;
    for i in 0..(len_s * sr) as usize {
        if let Some(slot) = out.get_mut(start + i) {
            *slot += f(i as f64 / sr);
        }
    }
}
