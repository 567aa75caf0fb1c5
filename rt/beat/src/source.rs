//! Audio inputs for the beat tracker: files (symphonia) and raw PCM from any reader; the
//! `tactus` binary adds the live microphone (cpal) and real-speed pacing. All of them deliver
//! the same thing, interleaved `f32` blocks of [`BLOCK_FRAMES`] frames, so a file goes through
//! exactly the path live audio takes.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use symphonia::core::codecs::audio::{AudioDecoder, AudioDecoderOptions};
use symphonia::core::errors::Error as SymphoniaError;
use symphonia::core::formats::probe::Hint;
use symphonia::core::formats::{FormatOptions, FormatReader, TrackType};
use symphonia::core::io::MediaSourceStream;
use symphonia::core::meta::MetadataOptions;

/// Why audio could not be read.
#[derive(Debug, thiserror::Error)]
pub enum AudioError {
    /// The file could not be opened or read.
    #[error("cannot open {path}: {source}")]
    Open {
        /// The input.
        path: String,
        /// The failure.
        source: std::io::Error,
    },
    /// The input is not audio this crate decodes, or its stream is unusable.
    #[error("{0}")]
    Format(String),
    /// Reading failed mid-way.
    #[error("{what}: {source}")]
    Read {
        /// What was being read.
        what: String,
        /// The failure.
        source: std::io::Error,
    },
    /// A live device failed (raised by sources outside this crate).
    #[error("{0}")]
    Device(String),
}

/// Runs `f`, turning a panic inside it into an error about `path` while `doing` (the audio
/// decoders are a library's code on untrusted bytes: its bugs must not end the process).
fn contained<T>(path: &str, doing: &str, f: impl FnOnce() -> T) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
        .map_err(|panic| decoder_failed(path, doing, &*panic))
}

/// The error for a decoder's panic (its payload: the panic's message, if it has one).
fn decoder_failed(path: &str, doing: &str, panic: &(dyn std::any::Any + Send)) -> AudioError {
    let why = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".to_string());
    AudioError::Format(format!(
        "{path}: the audio decoder failed {doing} ({why}); the file is likely damaged"
    ))
}

/// Results of audio sources.
pub type Result<T, E = AudioError> = std::result::Result<T, E>;

/// Frames per block handed to the tracker: what a live capture callback typically delivers
/// (11.6 ms at 44.1 kHz).
pub const BLOCK_FRAMES: usize = 512;

/// Sample rate and channel count of a stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamSpec {
    /// Frames per second.
    pub rate: u32,
    /// Interleaved channels per frame.
    pub channels: usize,
}

/// A source of interleaved `f32` audio.
pub trait AudioSource {
    /// Rate and channels of the samples `next_block` delivers.
    fn spec(&self) -> StreamSpec;
    /// Fills `block` (cleared first) with up to [`BLOCK_FRAMES`] frames; `Ok(false)` at the end.
    fn next_block(&mut self, block: &mut Vec<f32>) -> Result<bool>;
    /// Problems met and survived so far (skipped packets, truncation), for the user.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
    /// `CLOCK_MONOTONIC` \[ns\] at which audio time `audio_s` was (or will be) heard, for live
    /// sources; `None` for sources that are not tied to the wall clock.
    fn monotonic_ns_at(&self, _audio_s: f64) -> Option<u64> {
        None
    }
}

/// A decoded audio file (WAV, FLAC, MP3, OGG/Vorbis and the rest symphonia reads).
pub struct FileSource {
    path: String,
    format: Box<dyn FormatReader>,
    decoder: Box<dyn AudioDecoder>,
    track_id: u32,
    spec: StreamSpec,
    pending: Vec<f32>,
    pending_pos: usize,
    skipped_packets: usize,
    truncated_at_s: Option<f64>,
    frames_out: u64,
    finished: bool,
}

impl FileSource {
    /// Opens and probes `path`; fails with a message naming the file when it is not audio.
    pub fn open(path: &Path) -> Result<Self> {
        let shown = path.display().to_string();
        let file = File::open(path).map_err(|source| AudioError::Open {
            path: shown.clone(),
            source,
        })?;
        let extension = path.extension().and_then(|e| e.to_str());
        Self::from_stream(shown.clone(), Box::new(file), extension)
    }

    /// Decodes audio held in memory (a clip built into the binary, a buffer received);
    /// `name` is what messages call it, its extension the format hint.
    pub fn from_bytes<B>(name: &str, bytes: B) -> Result<Self>
    where
        B: AsRef<[u8]> + Send + Sync + 'static,
    {
        let extension = Path::new(name).extension().and_then(|e| e.to_str());
        Self::from_stream(
            name.to_string(),
            Box::new(std::io::Cursor::new(bytes)),
            extension,
        )
    }

    fn from_stream(
        shown: String,
        mut source: Box<dyn symphonia::core::io::MediaSource>,
        extension: Option<&str>,
    ) -> Result<Self> {
        let bad_channels = check_wav_channels(&mut source)
            .map_err(|e| AudioError::Format(format!("{shown}: {e}")))?;
        if let Some(channels) = bad_channels {
            return Err(AudioError::Format(format!(
                "{shown}: its WAV header says {channels} channels: 1 to {MAX_CHANNELS} are supported"
            )));
        }
        let mss = MediaSourceStream::new(source, Default::default());
        let mut hint = Hint::new();
        if let Some(ext) = extension {
            hint.with_extension(ext);
        }
        let format = contained(&shown, "reading its header", || {
            symphonia::default::get_probe().probe(
                &hint,
                mss,
                FormatOptions::default(),
                MetadataOptions::default(),
            )
        })?
        .map_err(|e| {
            AudioError::Format(format!(
                "{shown} is not an audio file tactus can read (WAV, FLAC, MP3, OGG): {e}"
            ))
        })?;
        let track = format
            .default_track(TrackType::Audio)
            .ok_or_else(|| AudioError::Format(format!("{shown} has no audio track")))?;
        let params = track
            .codec_params
            .as_ref()
            .and_then(|p| p.audio())
            .ok_or_else(|| {
                AudioError::Format(format!("{shown}: the audio track has no codec parameters"))
            })?;
        let rate = params.sample_rate.ok_or_else(|| {
            AudioError::Format(format!("{shown}: the audio track has no sample rate"))
        })?;
        let channels = params.channels.as_ref().map_or(0, |c| c.count());
        let track_id = track.id;
        let decoder = symphonia::default::get_codecs()
            .make_audio_decoder(params, &AudioDecoderOptions::default())
            .map_err(|e| AudioError::Format(format!("{shown}: cannot decode its audio: {e}")))?;
        if rate == 0 {
            return Err(AudioError::Format(format!("{shown}: sample rate 0")));
        }
        if channels > MAX_CHANNELS {
            return Err(AudioError::Format(format!(
                "{shown}: {channels} channels: at most {MAX_CHANNELS} are supported"
            )));
        }
        Ok(Self {
            path: shown,
            format,
            decoder,
            track_id,
            spec: StreamSpec {
                rate,
                channels: channels.max(1),
            },
            pending: Vec::new(),
            pending_pos: 0,
            skipped_packets: 0,
            truncated_at_s: None,
            frames_out: 0,
            finished: false,
        })
    }

    /// Decodes packets until at least one block is pending or the stream ends. A panic in the
    /// decoder (a bug of the decoding library on this input) ends the stream with an error
    /// naming the file and where, instead of ending the process.
    fn refill(&mut self) -> Result<()> {
        if self.finished {
            return Ok(());
        }
        let at_s = self.decoded_s();
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.refill_unguarded())) {
            Ok(result) => result,
            Err(panic) => {
                // The decoder's state is unknown after it: nothing more is read.
                self.finished = true;
                Err(decoder_failed(
                    &self.path,
                    &format!("decoding at {at_s:.2} s"),
                    &*panic,
                ))
            }
        }
    }

    fn refill_unguarded(&mut self) -> Result<()> {
        let channels = self.spec.channels;
        while !self.finished && self.pending.len() - self.pending_pos < BLOCK_FRAMES * channels {
            let packet = match self.format.next_packet() {
                Ok(Some(packet)) => packet,
                Ok(None) => {
                    self.finished = true;
                    break;
                }
                Err(SymphoniaError::IoError(e))
                    if e.kind() == std::io::ErrorKind::UnexpectedEof =>
                {
                    self.truncated_at_s = Some(self.decoded_s());
                    self.finished = true;
                    break;
                }
                Err(SymphoniaError::DecodeError(_)) => {
                    self.skipped_packets += 1;
                    continue;
                }
                Err(e) => {
                    return Err(AudioError::Format(format!(
                        "{}: reading failed: {e}",
                        self.path
                    )));
                }
            };
            if packet.track_id != self.track_id {
                continue;
            }
            match self.decoder.decode(&packet) {
                Ok(buffer) => {
                    let got_channels = buffer.spec().channels().count().max(1);
                    if got_channels != channels || buffer.spec().rate() != self.spec.rate {
                        return Err(AudioError::Format(format!(
                            "{}: the stream changes format mid-way ({} ch {} Hz after {} ch {} Hz)",
                            self.path,
                            got_channels,
                            buffer.spec().rate(),
                            channels,
                            self.spec.rate
                        )));
                    }
                    if self.pending_pos > 0 {
                        self.pending.drain(..self.pending_pos);
                        self.pending_pos = 0;
                    }
                    let start = self.pending.len();
                    self.pending
                        .resize(start + buffer.samples_interleaved(), 0.0);
                    buffer.copy_to_slice_interleaved(&mut self.pending[start..]);
                }
                Err(SymphoniaError::DecodeError(_)) => self.skipped_packets += 1,
                Err(SymphoniaError::IoError(e))
                    if e.kind() == std::io::ErrorKind::UnexpectedEof =>
                {
                    self.truncated_at_s = Some(self.decoded_s());
                    self.finished = true;
                }
                Err(e) => {
                    return Err(AudioError::Format(format!(
                        "{}: decoding failed: {e}",
                        self.path
                    )));
                }
            }
        }
        Ok(())
    }

    fn decoded_s(&self) -> f64 {
        let pending_frames = (self.pending.len() - self.pending_pos) / self.spec.channels;
        (self.frames_out + pending_frames as u64) as f64 / f64::from(self.spec.rate)
    }
}

impl AudioSource for FileSource {
    fn spec(&self) -> StreamSpec {
        self.spec
    }

    fn next_block(&mut self, block: &mut Vec<f32>) -> Result<bool> {
        self.refill()?;
        block.clear();
        let channels = self.spec.channels;
        let available = (self.pending.len() - self.pending_pos) / channels;
        let frames = available.min(BLOCK_FRAMES);
        if frames == 0 {
            return Ok(false);
        }
        let end = self.pending_pos + frames * channels;
        block.extend_from_slice(&self.pending[self.pending_pos..end]);
        self.pending_pos = end;
        self.frames_out += frames as u64;
        Ok(true)
    }

    fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.skipped_packets > 0 {
            out.push(format!(
                "{}: {} corrupt packet(s) skipped",
                self.path, self.skipped_packets
            ));
        }
        if let Some(at) = self.truncated_at_s {
            out.push(format!(
                "{}: file is truncated; analysed the {at:.2} s before the cut",
                self.path
            ));
        }
        out
    }
}

/// Sample encodings accepted on stdin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RawFormat {
    /// Signed 16-bit little-endian.
    S16le,
    /// 32-bit float little-endian.
    F32le,
}

impl std::str::FromStr for RawFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "s16le" => Ok(RawFormat::S16le),
            "f32le" => Ok(RawFormat::F32le),
            _ => Err(format!("unknown raw format {s:?}; known: s16le, f32le")),
        }
    }
}

/// Raw interleaved PCM from a reader (stdin).
pub struct RawSource<R: Read> {
    reader: R,
    format: RawFormat,
    spec: StreamSpec,
    bytes: Vec<u8>,
    carry: usize,
    odd_tail: bool,
}

/// The most channels a raw PCM stream may have: far beyond any microphone array, and small
/// enough that a block of frames is a sane allocation.
pub const MAX_CHANNELS: usize = 64;

/// Bytes of a file's start searched for a WAV file's `fmt ` chunk.
const WAV_HEADER_SEARCH: u64 = 1 << 16;

/// When `source` is a RIFF/WAVE file whose `fmt ` chunk gives a channel count outside
/// 1..=[`MAX_CHANNELS`], that count; otherwise `None` (not WAV, no `fmt ` chunk in the first
/// 64 KiB, or a count that is fine). Leaves `source` at its start. Checked before symphonia
/// reads the header: its WAV reader multiplies the count in 16 bits and panics (debug builds) on
/// a huge one.
fn check_wav_channels<S: Read + Seek + ?Sized>(source: &mut S) -> std::io::Result<Option<u16>> {
    let mut head = Vec::new();
    Read::take(&mut *source, WAV_HEADER_SEARCH).read_to_end(&mut head)?;
    source.seek(SeekFrom::Start(0))?;
    if head.len() < 12 || &head[..4] != b"RIFF" || &head[8..12] != b"WAVE" {
        return Ok(None);
    }
    let mut at = 12usize;
    while at + 8 <= head.len() {
        let id = &head[at..at + 4];
        let size = u32::from_le_bytes([head[at + 4], head[at + 5], head[at + 6], head[at + 7]]);
        let body = at + 8;
        if id == b"fmt " {
            if body + 4 > head.len() {
                return Ok(None);
            }
            let channels = u16::from_le_bytes([head[body + 2], head[body + 3]]);
            let fine = (1..=MAX_CHANNELS).contains(&usize::from(channels));
            return Ok((!fine).then_some(channels));
        }
        // Chunks are padded to an even length.
        at = body
            .saturating_add(size as usize)
            .saturating_add(size as usize & 1);
    }
    Ok(None)
}

impl<R: Read> RawSource<R> {
    /// Raw PCM of the given encoding, rate and channel count.
    pub fn new(reader: R, format: RawFormat, rate: u32, channels: usize) -> Result<Self> {
        if rate == 0 || channels == 0 {
            return Err(AudioError::Format(
                "raw PCM needs a sample rate and channel count above zero".into(),
            ));
        }
        if channels > MAX_CHANNELS {
            return Err(AudioError::Format(format!(
                "raw PCM with {channels} channels: at most {MAX_CHANNELS} are supported"
            )));
        }
        Ok(Self {
            reader,
            format,
            spec: StreamSpec { rate, channels },
            bytes: Vec::new(),
            carry: 0,
            odd_tail: false,
        })
    }

    fn sample_bytes(&self) -> usize {
        match self.format {
            RawFormat::S16le => 2,
            RawFormat::F32le => 4,
        }
    }
}

impl<R: Read> AudioSource for RawSource<R> {
    fn spec(&self) -> StreamSpec {
        self.spec
    }

    fn next_block(&mut self, block: &mut Vec<f32>) -> Result<bool> {
        let frame_bytes = self.sample_bytes() * self.spec.channels;
        let want = BLOCK_FRAMES * frame_bytes;
        self.bytes.resize(want, 0);
        let mut filled = self.carry;
        while filled < want {
            match self.reader.read(&mut self.bytes[filled..want]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(AudioError::Read {
                        what: "reading raw PCM from stdin".into(),
                        source,
                    });
                }
            }
        }
        let whole = filled / frame_bytes * frame_bytes;
        if whole == 0 {
            self.odd_tail = filled > 0;
            return Ok(false);
        }
        block.clear();
        match self.format {
            RawFormat::S16le => block.extend(
                self.bytes[..whole]
                    .chunks_exact(2)
                    .map(|b| f32::from(i16::from_le_bytes([b[0], b[1]])) / 32768.0),
            ),
            RawFormat::F32le => block.extend(
                self.bytes[..whole]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ),
        }
        self.bytes.copy_within(whole..filled, 0);
        self.carry = filled - whole;
        Ok(true)
    }

    fn warnings(&self) -> Vec<String> {
        if self.odd_tail {
            vec!["stdin ended in the middle of a frame; the partial frame was dropped".into()]
        } else {
            Vec::new()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A 16-bit PCM WAV of `frames` frames of a ramp.
    fn wav(rate: u32, channels: u16, frames: usize) -> Vec<u8> {
        let data = frames * usize::from(channels) * 2;
        let mut out = Vec::with_capacity(44 + data);
        out.extend_from_slice(b"RIFF");
        out.extend_from_slice(&(36 + data as u32).to_le_bytes());
        out.extend_from_slice(b"WAVEfmt ");
        out.extend_from_slice(&16u32.to_le_bytes());
        out.extend_from_slice(&1u16.to_le_bytes());
        out.extend_from_slice(&channels.to_le_bytes());
        out.extend_from_slice(&rate.to_le_bytes());
        out.extend_from_slice(&(rate * u32::from(channels) * 2).to_le_bytes());
        out.extend_from_slice(&(channels * 2).to_le_bytes());
        out.extend_from_slice(&16u16.to_le_bytes());
        out.extend_from_slice(b"data");
        out.extend_from_slice(&(data as u32).to_le_bytes());
        for i in 0..frames * usize::from(channels) {
            out.extend_from_slice(&((i % 2000) as i16 * 10).to_le_bytes());
        }
        out
    }

    /// Reads `name` from `bytes` to its end (or 2000 blocks): an error or audio, never a
    /// panic, every block within its size.
    fn read_all(name: &str, bytes: Vec<u8>) {
        let Ok(mut source) = FileSource::from_bytes(name, bytes) else {
            return;
        };
        let spec = source.spec();
        assert!(spec.rate > 0 && (1..=MAX_CHANNELS).contains(&spec.channels));
        let mut block = Vec::new();
        for _ in 0..2000 {
            match source.next_block(&mut block) {
                Ok(true) => assert!(block.len() <= BLOCK_FRAMES * spec.channels),
                Ok(false) | Err(_) => break,
            }
        }
        let _ = source.warnings();
    }

    #[test]
    fn a_panic_in_the_decoder_is_an_error_naming_the_file() {
        let err = contained("song.mp3", "decoding at 1.50 s", || -> u32 {
            panic!("index out of bounds")
        })
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "song.mp3: the audio decoder failed decoding at 1.50 s (index out of bounds); the \
             file is likely damaged"
        );
        assert_eq!(contained("song.mp3", "x", || 7).unwrap(), 7);
    }

    #[test]
    fn a_wav_is_read_whole_and_a_wav_of_too_many_channels_is_refused() {
        let mut source = FileSource::from_bytes("ramp.wav", wav(8000, 2, 3000)).unwrap();
        assert_eq!(
            source.spec(),
            StreamSpec {
                rate: 8000,
                channels: 2
            }
        );
        let (mut block, mut frames) = (Vec::new(), 0);
        while source.next_block(&mut block).unwrap() {
            frames += block.len() / 2;
        }
        assert_eq!(frames, 3000);
        let err = FileSource::from_bytes("many.wav", wav(8000, 300, 10))
            .err()
            .expect("300 channels refused");
        // Read from the header before symphonia parses it (its reader overflows on huge counts).
        assert!(err.to_string().contains("300 channels"), "{err}");
        let err = FileSource::from_bytes("none.wav", wav(8000, 0, 10))
            .err()
            .expect("0 channels refused");
        assert!(err.to_string().contains("0 channels"), "{err}");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

        /// A WAV with bytes overwritten anywhere (header included) and cut anywhere.
        #[test]
        fn a_mutated_wav_is_an_error_or_audio_never_a_panic(
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..12),
            cut in any::<prop::sample::Index>(),
            channels in 1u16..4,
        ) {
            let mut bytes = wav(22_050, channels, 1500);
            for (at, byte) in &edits {
                let i = at.index(bytes.len());
                bytes[i] = *byte;
            }
            bytes.truncate(cut.index(bytes.len()) + 1);
            read_all("mutated.wav", bytes);
        }

        /// Random bytes behind the magic of each format tactus names (FLAC, MP3 with and
        /// without ID3, OGG, WAV), so each format's own reader takes them.
        #[test]
        fn random_bytes_behind_a_format_magic_are_an_error_or_audio_never_a_panic(
            format in 0usize..5,
            body in prop::collection::vec(any::<u8>(), 0..4096),
        ) {
            let (name, magic): (&str, &[u8]) = [
                ("x.flac", b"fLaC\x00\x00\x00\x22".as_slice()),
                ("x.mp3", b"\xff\xfb\x90\x64".as_slice()),
                ("x.mp3", b"ID3\x04\x00\x00\x00\x00\x00\x00".as_slice()),
                ("x.ogg", b"OggS\x00\x02".as_slice()),
                ("x.wav", b"RIFF\x24\x00\x00\x00WAVEfmt ".as_slice()),
            ][format];
            let mut bytes = magic.to_vec();
            bytes.extend_from_slice(&body);
            read_all(name, bytes);
        }

        /// Raw PCM: any bytes, any encoding, rate and channel count (zero and huge ones
        /// refused), read in blocks of whole frames.
        #[test]
        fn raw_pcm_of_any_bytes_and_any_shape_is_read_in_whole_frames(
            body in prop::collection::vec(any::<u8>(), 0..20_000),
            f32le in any::<bool>(),
            rate in prop_oneof![Just(0u32), 1u32..200_000, Just(u32::MAX)],
            channels in prop_oneof![Just(0usize), 1usize..80, Just(usize::MAX), Just(1usize << 63)],
        ) {
            let format = if f32le { RawFormat::F32le } else { RawFormat::S16le };
            let source = RawSource::new(std::io::Cursor::new(body.clone()), format, rate, channels);
            let Ok(mut source) = source else {
                prop_assert!(rate == 0 || channels == 0 || channels > MAX_CHANNELS);
                return Ok(());
            };
            let width = if f32le { 4 } else { 2 };
            let (mut block, mut samples) = (Vec::new(), 0usize);
            while source.next_block(&mut block).unwrap() {
                prop_assert_eq!(block.len() % channels, 0);
                prop_assert!(block.len() <= BLOCK_FRAMES * channels);
                samples += block.len();
            }
            let frame = width * channels;
            prop_assert_eq!(samples, body.len() / frame * channels);
            prop_assert_eq!(source.warnings().is_empty(), body.len() % frame == 0);
        }
    }
}
