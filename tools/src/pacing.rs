//! Real-speed playback: a file released block by block as a microphone would deliver it.

use tactus_beat::source::{AudioSource, Result, StreamSpec};

/// Plays another source at real speed: each block is released when its audio would have been
/// captured live, so a file drives the tracker exactly like a microphone does.
pub struct PacedSource<S: AudioSource> {
    inner: S,
    start_ns: Option<u64>,
    frames: u64,
    /// Frames after which the source ends (`--duration`), if any.
    limit_frames: Option<u64>,
}

impl<S: AudioSource> PacedSource<S> {
    /// Paces `inner`; the clock starts at the first block.
    pub fn new(inner: S) -> Self {
        Self {
            inner,
            start_ns: None,
            frames: 0,
            limit_frames: None,
        }
    }

    /// The same, ending after `seconds` of audio (the last block cut there), as a
    /// microphone opened for that long does; `None` plays the whole file.
    pub fn with_duration(mut self, seconds: Option<f64>) -> Self {
        let rate = f64::from(self.inner.spec().rate);
        self.limit_frames = seconds.map(|s| (s * rate).round().max(0.0) as u64);
        self
    }
}

impl<S: AudioSource> AudioSource for PacedSource<S> {
    fn spec(&self) -> StreamSpec {
        self.inner.spec()
    }

    fn next_block(&mut self, block: &mut Vec<f32>) -> Result<bool> {
        if tactus_rt::os::termination_requested()
            || self.limit_frames.is_some_and(|limit| self.frames >= limit)
            || !self.inner.next_block(block)?
        {
            return Ok(false);
        }
        let start = *self
            .start_ns
            .get_or_insert_with(tactus_rt::os::monotonic_ns);
        let spec = self.inner.spec();
        if let Some(limit) = self.limit_frames {
            let room = (limit - self.frames) as usize * spec.channels;
            block.truncate(room);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_beat::source::{RawFormat, RawSource};

    fn frames_played(duration: Option<f64>) -> usize {
        // A fifth of a second of silence at 8 kHz, mono (played at real speed).
        let silence = std::io::Cursor::new(vec![0u8; 2 * 1600]);
        let raw = RawSource::new(silence, RawFormat::S16le, 8000, 1).unwrap();
        let mut paced = PacedSource::new(raw).with_duration(duration);
        let mut block = Vec::new();
        let mut frames = 0;
        while paced.next_block(&mut block).unwrap() {
            frames += block.len();
        }
        frames
    }

    #[test]
    fn a_duration_ends_the_file_there() {
        assert_eq!(frames_played(Some(0.05)), 400);
        assert_eq!(frames_played(None), 1600);
        assert_eq!(frames_played(Some(5.0)), 1600);
    }
}
