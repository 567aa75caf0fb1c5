//! A small causal recurrent network that says, frame by frame, how much the onsets sound like
//! a beat: one GRU layer over the rise of every filter of the onset detector's bank, then one
//! logistic output.
//!
//! The spectral flux counts every onset alike: in a dembow or a bossa nova the snares and the
//! anticipated bass between the beats are as strong as the kick on them, and the phase has
//! nothing to tell the beat from the off-beat. Which sounds, in which order, mark a beat is
//! what a network learns from music with known beats (generated here: the weights come from
//! `scripts/train_beat_net.py`). The tracker weights the flux by it for its phase
//! (`TrackerConfig::phase_onsets`); the tempo keeps the flux alone.
//!
//! Per frame: 3 × HIDDEN × (INPUTS + HIDDEN) multiply-adds on fixed arrays, no allocation.

use crate::beat_net_weights::{
    HIDDEN, HIDDEN_BIAS, HIDDEN_WEIGHTS, INPUT_BIAS, INPUT_WEIGHTS, INPUTS, OUTPUT_BIAS,
    OUTPUT_WEIGHTS,
};

/// Inputs the network takes per frame: one rise per filter of the onset detector's bank.
pub const BEAT_NET_INPUTS: usize = INPUTS;

/// The network's state over a stream (its hidden units); starts at rest.
#[derive(Clone, Debug)]
pub struct BeatNet {
    hidden: [f32; HIDDEN],
}

impl Default for BeatNet {
    fn default() -> Self {
        Self::new()
    }
}

impl BeatNet {
    /// A network at rest (as before the first frame of a stream).
    pub fn new() -> Self {
        Self {
            hidden: [0.0; HIDDEN],
        }
    }

    /// Takes the next frame's rise per filter and returns the beat activation, in (0, 1).
    pub fn step(&mut self, rise: &[f32; INPUTS]) -> f32 {
        let h = &self.hidden;
        // Row `row` of the gates' input and recurrent parts.
        let input = |row: usize| INPUT_BIAS[row] + dot(&INPUT_WEIGHTS[row], rise);
        let recurrent = |row: usize| dot(&HIDDEN_WEIGHTS[row], h);
        let mut next = [0.0f32; HIDDEN];
        for (j, unit) in next.iter_mut().enumerate() {
            let (r, z, n) = (j, HIDDEN + j, 2 * HIDDEN + j);
            let reset = sigmoid(input(r) + HIDDEN_BIAS[r] + recurrent(r));
            let update = sigmoid(input(z) + HIDDEN_BIAS[z] + recurrent(z));
            let candidate = (input(n) + reset * (HIDDEN_BIAS[n] + recurrent(n))).tanh();
            *unit = (1.0 - update) * candidate + update * h[j];
        }
        self.hidden = next;
        sigmoid(OUTPUT_BIAS + dot(&OUTPUT_WEIGHTS, &self.hidden))
    }
}

fn dot<const N: usize>(a: &[f32; N], b: &[f32; N]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::beat_net_weights::REFERENCE_OUTPUTS;

    #[test]
    fn the_inference_matches_the_trained_network() {
        let mut net = BeatNet::new();
        for (t, &expected) in REFERENCE_OUTPUTS.iter().enumerate() {
            let rise: [f32; INPUTS] = std::array::from_fn(|i| ((7 * t + 3 * i) % 11) as f32 / 10.0);
            let got = net.step(&rise);
            assert!(
                (got - expected).abs() < 1e-4,
                "frame {t}: {got} against PyTorch's {expected}"
            );
        }
    }

    #[test]
    fn silence_gives_a_steady_activation_and_a_reset_state_repeats_itself() {
        let mut net = BeatNet::new();
        let quiet = [0.0; INPUTS];
        let first: Vec<f32> = (0..200).map(|_| net.step(&quiet)).collect();
        assert!(first.iter().all(|a| a.is_finite() && *a > 0.0 && *a < 1.0));
        let settled = first[199];
        assert!((first[198] - settled).abs() < 1e-4, "{first:?}");
        let mut again = BeatNet::new();
        assert_eq!(again.step(&quiet), first[0]);
    }
}
