//! Live capture with cpal. The capture callback only copies samples into a lock-free ring
//! (rtrb) and never blocks; a full ring drops the whole callback buffer and counts it as an
//! overrun. The analysis side pulls blocks from the ring like from any other [`AudioSource`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Result, anyhow, bail};
use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, SampleFormat, SizedSample};
use tactus_rt::os;

use tactus_beat::source::{AudioError, AudioSource, BLOCK_FRAMES, StreamSpec};

/// Seconds of audio the ring between callback and analysis holds.
const RING_S: f64 = 2.0;

/// One capture device as listed by `tactus listen --list-devices`.
pub struct DeviceInfo {
    /// Identifier to pass to `--device` (host:name).
    pub id: String,
    /// Human-readable description.
    pub description: String,
    /// Default input configuration, or why there is none.
    pub default_config: std::result::Result<String, String>,
    /// Whether this is the host's default input device.
    pub is_default: bool,
}

/// Runs `f` with standard error sent to /dev/null: ALSA's plugins and JACK print screens of
/// their own diagnostics ("ALSA lib confmisc.c … Cannot get card index", "jack server is not
/// running") while devices are probed, before any line of tactus's. What tactus has to say
/// comes back as errors and is printed afterwards. `TACTUS_AUDIO_DEBUG=1` keeps the
/// libraries' output, for debugging a sound set-up.
fn without_library_noise<T>(f: impl FnOnce() -> T) -> T {
    if std::env::var_os("TACTUS_AUDIO_DEBUG").is_some() {
        return f();
    }
    // SAFETY: dup/open/dup2/close on the process's own descriptors; fd 2 is restored when
    // `_restore` drops, on return and on unwinding alike.
    unsafe {
        let saved = libc::dup(2);
        let null = libc::open(c"/dev/null".as_ptr(), libc::O_WRONLY | libc::O_CLOEXEC);
        if saved < 0 || null < 0 {
            if saved >= 0 {
                libc::close(saved);
            }
            return f();
        }
        libc::dup2(null, 2);
        libc::close(null);
        struct Restore(i32);
        impl Drop for Restore {
            fn drop(&mut self) {
                // SAFETY: puts the saved descriptor back as fd 2 and closes the copy.
                unsafe {
                    libc::dup2(self.0, 2);
                    libc::close(self.0);
                }
            }
        }
        let _restore = Restore(saved);
        f()
    }
}

/// Every input device of the default host.
pub fn list_devices() -> Result<Vec<DeviceInfo>> {
    without_library_noise(list_devices_noisy)
}

fn list_devices_noisy() -> Result<Vec<DeviceInfo>> {
    let host = cpal::default_host();
    let default_id = host
        .default_input_device()
        .and_then(|d| d.id().ok())
        .map(|id| id.to_string());
    let devices = host
        .input_devices()
        .map_err(|e| anyhow!("cannot list audio input devices: {e}"))?;
    Ok(devices
        .map(|device| {
            let id = device
                .id()
                .map_or_else(|_| "unknown".to_string(), |id| id.to_string());
            DeviceInfo {
                is_default: default_id.as_deref() == Some(id.as_str()),
                description: device
                    .description()
                    .map_or_else(|_| String::new(), |d| d.to_string()),
                default_config: device
                    .default_input_config()
                    .map(|c| {
                        format!(
                            "{} Hz, {} ch, {:?}",
                            c.sample_rate(),
                            c.channels(),
                            c.sample_format()
                        )
                    })
                    .map_err(|e| e.to_string()),
                id,
            }
        })
        .collect())
}

impl std::fmt::Display for DeviceInfo {
    /// `id [default] - description`, then the default configuration on an indented line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.id)?;
        if self.is_default {
            write!(f, " [default]")?;
        }
        if !self.description.is_empty() {
            write!(f, " - {}", self.description)?;
        }
        match &self.default_config {
            Ok(c) => write!(f, "\n    {c}"),
            Err(e) => write!(f, "\n    cannot capture: {e}"),
        }
    }
}

/// The device list for error messages, indented.
fn device_list_text() -> String {
    match list_devices() {
        Ok(devices) if devices.is_empty() => "  (no input devices found)".to_string(),
        Ok(devices) => devices
            .iter()
            .map(|d| format!("  {}", d.to_string().replace('\n', "\n  ")))
            .collect::<Vec<_>>()
            .join("\n"),
        Err(e) => format!("  ({e})"),
    }
}

/// Live audio from a capture device.
pub struct MicSource {
    _stream: cpal::Stream,
    consumer: rtrb::Consumer<f32>,
    spec: StreamSpec,
    overrun_frames: Arc<AtomicU64>,
    stream_errors: Arc<AtomicU64>,
    frames_read: u64,
    limit_frames: Option<u64>,
    /// Smallest (monotonic now - audio time read) seen: maps audio time to the monotonic clock.
    clock_offset_ns: Option<i64>,
    device_id: String,
}

impl MicSource {
    /// Opens `device` (an id or description from `--list-devices`, or the default input device)
    /// and starts capturing; stops after `duration_s` seconds of audio when given.
    pub fn open(device: Option<&str>, duration_s: Option<f64>) -> Result<Self> {
        without_library_noise(|| MicSource::open_noisy(device, duration_s))
    }

    fn open_noisy(device: Option<&str>, duration_s: Option<f64>) -> Result<Self> {
        let host = cpal::default_host();
        let chosen = match device {
            Some(wanted) => host
                .input_devices()
                .map_err(|e| anyhow!("cannot list audio input devices: {e}"))?
                .find(|d| {
                    let id = d.id().map(|id| id.to_string()).unwrap_or_default();
                    let name = d
                        .description()
                        .map(|d| d.name().to_string())
                        .unwrap_or_default();
                    id == wanted
                        || id.split_once(':').is_some_and(|(_, n)| n == wanted)
                        || name == wanted
                })
                .ok_or_else(|| {
                    anyhow!(
                        "no audio input device named {wanted:?}; input devices:\n{}\n\
                         (or analyse a file instead: tactus beats FILE)",
                        device_list_text()
                    )
                })?,
            None => host.default_input_device().ok_or_else(|| {
                anyhow!(
                    "no default audio input device; input devices:\n{}\n\
                     pick one with --device, or analyse a file instead: tactus beats FILE",
                    device_list_text()
                )
            })?,
        };
        let device_id = chosen
            .id()
            .map_or_else(|_| "unknown".to_string(), |id| id.to_string());
        let config = chosen.default_input_config().map_err(|e| {
            anyhow!(
                "audio input device {device_id} cannot capture: {e}; input devices:\n{}\n\
                 pick another with --device, or analyse a file instead: tactus beats FILE",
                device_list_text()
            )
        })?;
        let spec = StreamSpec {
            rate: config.sample_rate(),
            channels: usize::from(config.channels()).max(1),
        };
        let capacity = ((f64::from(spec.rate) * RING_S) as usize * spec.channels)
            .max(4 * BLOCK_FRAMES * spec.channels);
        let (producer, consumer) = rtrb::RingBuffer::<f32>::new(capacity);
        let overrun_frames = Arc::new(AtomicU64::new(0));
        let stream_errors = Arc::new(AtomicU64::new(0));
        let stream_config: cpal::StreamConfig = config.into();
        let stream = match config.sample_format() {
            SampleFormat::F32 => build::<f32>(
                &chosen,
                &stream_config,
                producer,
                &overrun_frames,
                &stream_errors,
            ),
            SampleFormat::I16 => build::<i16>(
                &chosen,
                &stream_config,
                producer,
                &overrun_frames,
                &stream_errors,
            ),
            SampleFormat::I32 => build::<i32>(
                &chosen,
                &stream_config,
                producer,
                &overrun_frames,
                &stream_errors,
            ),
            SampleFormat::U16 => build::<u16>(
                &chosen,
                &stream_config,
                producer,
                &overrun_frames,
                &stream_errors,
            ),
            SampleFormat::U8 => build::<u8>(
                &chosen,
                &stream_config,
                producer,
                &overrun_frames,
                &stream_errors,
            ),
            SampleFormat::I8 => build::<i8>(
                &chosen,
                &stream_config,
                producer,
                &overrun_frames,
                &stream_errors,
            ),
            other => {
                bail!("audio input device {device_id}: sample format {other:?} is not supported")
            }
        }
        .map_err(|e| anyhow!("cannot open audio input device {device_id}: {e}"))?;
        stream
            .play()
            .map_err(|e| anyhow!("cannot start audio input device {device_id}: {e}"))?;
        Ok(Self {
            _stream: stream,
            consumer,
            spec,
            overrun_frames,
            stream_errors,
            frames_read: 0,
            limit_frames: duration_s.map(|d| (d * f64::from(spec.rate)) as u64),
            clock_offset_ns: None,
            device_id,
        })
    }

    /// The device and its stream format, for "capturing …" messages.
    pub fn describe(&self) -> String {
        let spec = self.spec();
        format!(
            "{} ({} Hz, {} ch)",
            self.device_id, spec.rate, spec.channels
        )
    }

    /// Frames dropped because the analysis fell behind.
    pub fn overrun_frames(&self) -> u64 {
        self.overrun_frames.load(Ordering::Relaxed)
    }
}

fn build<T>(
    device: &cpal::Device,
    config: &cpal::StreamConfig,
    mut producer: rtrb::Producer<f32>,
    overruns: &Arc<AtomicU64>,
    errors: &Arc<AtomicU64>,
) -> std::result::Result<cpal::Stream, cpal::Error>
where
    T: SizedSample + Send + 'static,
    f32: FromSample<T>,
{
    let channels = usize::from(config.channels).max(1);
    let overruns = Arc::clone(overruns);
    let errors = Arc::clone(errors);
    device.build_input_stream(
        *config,
        move |data: &[T], _: &cpal::InputCallbackInfo| {
            // Whole buffers only, so channels stay aligned when one has to be dropped.
            if producer.slots() < data.len() {
                overruns.fetch_add((data.len() / channels) as u64, Ordering::Relaxed);
                return;
            }
            for &sample in data {
                // Cannot fail: the free slots were checked above and only this side pushes.
                let _ = producer.push(<f32 as FromSample<T>>::from_sample_(sample));
            }
        },
        move |_err| {
            errors.fetch_add(1, Ordering::Relaxed);
        },
        None,
    )
}

impl AudioSource for MicSource {
    fn spec(&self) -> StreamSpec {
        self.spec
    }

    fn next_block(&mut self, block: &mut Vec<f32>) -> Result<bool, AudioError> {
        let want = BLOCK_FRAMES * self.spec.channels;
        loop {
            if os::termination_requested() {
                return Ok(false);
            }
            if self
                .limit_frames
                .is_some_and(|limit| self.frames_read >= limit)
            {
                return Ok(false);
            }
            if self.consumer.slots() >= want {
                break;
            }
            // A block is ~11 ms of audio; polling every 2 ms adds at most that much latency.
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        block.clear();
        let chunk = self
            .consumer
            .read_chunk(want)
            .map_err(|e| AudioError::Device(format!("audio ring: {e}")))?;
        let (a, b) = chunk.as_slices();
        block.extend_from_slice(a);
        block.extend_from_slice(b);
        chunk.commit_all();
        self.frames_read += BLOCK_FRAMES as u64;
        let audio_ns = (self.frames_read as f64 / f64::from(self.spec.rate) * 1e9) as i64;
        let offset = os::monotonic_ns() as i64 - audio_ns;
        self.clock_offset_ns = Some(self.clock_offset_ns.map_or(offset, |o| o.min(offset)));
        Ok(true)
    }

    fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let overruns = self.overrun_frames();
        if overruns > 0 {
            out.push(format!(
                "{}: {overruns} frames ({:.3} s) dropped because the analysis fell behind",
                self.device_id,
                overruns as f64 / f64::from(self.spec.rate)
            ));
        }
        let errors = self.stream_errors.load(Ordering::Relaxed);
        if errors > 0 {
            out.push(format!(
                "{}: {errors} stream errors reported by the driver",
                self.device_id
            ));
        }
        out
    }

    fn monotonic_ns_at(&self, audio_s: f64) -> Option<u64> {
        self.clock_offset_ns
            .map(|offset| (offset + (audio_s * 1e9) as i64).max(0) as u64)
    }
}
