//! Real-speed playback: a file released block by block as a microphone would deliver it.

use tactus_beat::source::{AudioSource, Result, StreamSpec};

/// Plays another source at real speed: each block is released when its audio would have been
/// captured live, so a file drives the tracker exactly like a microphone does.
pub struct PacedSource<S: AudioSource> {
    inner: S,
    start_ns: Option<u64>,
    frames: u64,
}

impl<S: AudioSource> PacedSource<S> {
    /// Paces `inner`; the clock starts at the first block.
    pub fn new(inner: S) -> Self {
        Self {
            inner,
            start_ns: None,
            frames: 0,
        }
    }
}

impl<S: AudioSource> AudioSource for PacedSource<S> {
    fn spec(&self) -> StreamSpec {
        self.inner.spec()
    }

    fn next_block(&mut self, block: &mut Vec<f32>) -> Result<bool> {
        if tactus_rt::os::termination_requested() || !self.inner.next_block(block)? {
            return Ok(false);
        }
        let start = *self
            .start_ns
            .get_or_insert_with(tactus_rt::os::monotonic_ns);
        let spec = self.inner.spec();
        self.frames += (block.len() / spec.channels) as u64;
        // A block is available once its last sample has been "captured".
        let due = start + (self.frames as f64 / f64::from(spec.rate) * 1e9) as u64;
        tactus_rt::os::sleep_until(due);
        Ok(true)
    }

    fn warnings(&self) -> Vec<String> {
        self.inner.warnings()
    }

    fn monotonic_ns_at(&self, audio_s: f64) -> Option<u64> {
        self.start_ns.map(|s| s + (audio_s * 1e9).max(0.0) as u64)
    }
}
