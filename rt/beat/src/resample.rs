//! Streaming conversion of any input rate to the analysis rate (rubato's FFT resampler).

use crate::BeatError;
use audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler};

/// Input frames per resampler call (about 12 ms at 44.1 kHz).
const CHUNK: usize = 512;

/// Mono resampler from `input_rate` to `output_rate`, fed with blocks of any size.
pub struct StreamResampler {
    inner: Fft<f32>,
    pending: Vec<f32>,
    filled: usize,
    output: Vec<f32>,
    delay_frames: usize,
}

impl StreamResampler {
    /// A resampler between the two rates (both must be positive).
    pub fn new(input_rate: u32, output_rate: u32) -> Result<Self, BeatError> {
        let inner = Fft::<f32>::new(
            input_rate as usize,
            output_rate as usize,
            CHUNK,
            1,
            FixedSync::Input,
        )
        .map_err(|e| BeatError::Resampler(e.to_string()))?;
        let output = vec![0.0; inner.output_frames_max()];
        let delay_frames = inner.output_delay();
        Ok(Self {
            pending: vec![0.0; inner.input_frames_max()],
            filled: 0,
            output,
            delay_frames,
            inner,
        })
    }

    /// Output frames by which the output lags the input.
    pub fn delay_frames(&self) -> usize {
        self.delay_frames
    }

    /// Resamples `input`, handing every completed block of output to `sink` with how many of
    /// `input`'s frames had been consumed when it completed.
    pub fn push(&mut self, input: &[f32], mut sink: impl FnMut(&[f32], usize)) {
        let total = input.len();
        let mut input = input;
        while !input.is_empty() {
            let need = self.inner.input_frames_next();
            let take = (need - self.filled).min(input.len());
            self.pending[self.filled..self.filled + take].copy_from_slice(&input[..take]);
            self.filled += take;
            input = &input[take..];
            if self.filled < need {
                break;
            }
            self.filled = 0;
            let frames_out = self.inner.output_frames_next();
            let result = {
                let buffer_in = InterleavedSlice::new(&self.pending[..need], 1, need);
                let buffer_out =
                    InterleavedSlice::new_mut(&mut self.output[..frames_out], 1, frames_out);
                match (buffer_in, buffer_out) {
                    (Ok(buffer_in), Ok(mut buffer_out)) => self
                        .inner
                        .process_into_buffer(&buffer_in, &mut buffer_out, None)
                        .ok(),
                    _ => None,
                }
            };
            // The buffers are sized from the resampler's own figures, so neither call can fail;
            // if one ever did, the block is dropped rather than the stream stopped.
            if let Some((_, written)) = result {
                sink(&self.output[..written], total - input.len());
            }
        }
    }
}
