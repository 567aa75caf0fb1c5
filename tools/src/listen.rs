//! `tactus listen`: the live beat tracker. Captures the microphone (or plays a file at real
//! speed), prints tempo and beats as they are committed, and publishes `BeatEvent`s for the
//! dance conductor.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use tactus_beat::Beat;
use tactus_ipc::bus::{BeatTopic, Bus, Pub};
use tactus_rt::os;

use crate::beats::TrackerArgs;
use crate::mic::{MicSource, list_devices};
use crate::pacing::PacedSource;
use tactus_beat::source::{AudioSource, FileSource};
use tactus_beat::track::{Keep, track};
use tactus_dance::beat_event;

/// Listen live: print tempo and beats as they are committed and publish them over iceoryx2.
#[derive(Args, Debug)]
#[command(
    after_help = "Examples:\n  tactus listen --list-devices\n  tactus listen\n  \
    tactus listen --device pulse --duration 60\n  tactus listen --file song.wav   \
    # a file at real speed, as if heard live\n  \
    tactus listen --zenoh --stack stage --zenoh-listen tcp/0.0.0.0:7447   # for robots elsewhere"
)]
pub struct ListenCmd {
    /// List the audio input devices and exit.
    #[arg(long)]
    pub list_devices: bool,
    /// Capture device (an id or name from --list-devices) instead of the default one.
    #[arg(long, value_name = "NAME", conflicts_with = "file")]
    pub device: Option<String>,
    /// Play this audio file at real speed instead of capturing (same path as live audio).
    #[arg(long, value_name = "FILE")]
    pub file: Option<PathBuf>,
    /// Stop after this many seconds of audio.
    #[arg(long, value_name = "S", value_parser = crate::args::seconds)]
    pub duration: Option<f64>,
    /// Do not publish BeatEvents over iceoryx2.
    #[arg(long, conflicts_with = "zenoh")]
    pub no_publish: bool,
    /// Publish the beats over Zenoh too, for robots on other machines (`tactus dance --beats
    /// zenoh --from STACK` there), with this host's clock for them to measure.
    #[arg(long)]
    pub zenoh: bool,
    /// This tracker's name in Zenoh keys (`tactus/<stack>/beats/predicted`) [default: the
    /// prefix].
    #[arg(long, value_name = "NAME", requires = "zenoh")]
    pub stack: Option<String>,
    #[command(flatten)]
    pub zenoh_args: crate::zenoh_link::ZenohArgs,
    /// Name prefix of the stack's iceoryx2 services.
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    #[command(flatten)]
    pub tracker: TrackerArgs,
}

impl ListenCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        if self.list_devices {
            let devices = list_devices()?;
            if devices.is_empty() {
                println!("no audio input devices found");
            }
            for d in devices {
                println!("{d}");
            }
            return Ok(());
        }
        os::install_termination_handler();
        let mut source: Box<dyn AudioSource> = match &self.file {
            Some(path) => {
                Box::new(PacedSource::new(FileSource::open(path)?).with_duration(self.duration))
            }
            None => {
                let mic = MicSource::open(self.device.as_deref(), self.duration)?;
                eprintln!("tactus listen: capturing {}; Ctrl-C stops", mic.describe());
                Box::new(mic)
            }
        };
        let bus = if self.no_publish {
            None
        } else {
            Some(Bus::new(&self.prefix, "listen").context("joining the iceoryx2 bus")?)
        };
        let publisher: Option<Pub<BeatTopic>> = bus
            .as_ref()
            .map(|bus| bus.publisher::<BeatTopic>().context("publishing beats"))
            .transpose()?;
        let bridge = if self.zenoh {
            let stack = self.stack.clone().unwrap_or_else(|| self.prefix.clone());
            let route = tactus_bridge::Route::parse("beats", tactus_bridge::Direction::Out)?;
            Some(crate::zenoh_link::BridgeThread::start(
                "listen",
                &stack,
                &self.prefix,
                vec![route],
                &self.zenoh_args,
            )?)
        } else {
            None
        };
        let config = self.tracker.config()?;
        let mut on_beat = |beat: &Beat, source: &dyn AudioSource| -> Result<()> {
            let clock = |t: f64| source.monotonic_ns_at(t).unwrap_or(0);
            println!(
                "beat {:9.3} s  (committed {:.3} s ahead)  {:6.1} BPM  confidence {:.2}",
                beat.time_s,
                beat.time_s - beat.emit_s,
                60.0 / beat.period_s,
                beat.confidence
            );
            if let Some(p) = &publisher {
                p.send(&beat_event(beat, clock))
                    .context("publishing a beat")?;
            }
            Ok(())
        };
        let run = track(source.as_mut(), config, Keep::default(), &mut on_beat)?;
        if let Some(p) = &publisher {
            // Listeners elsewhere stop dancing when the music does.
            let end = tactus_ipc::BeatEvent::end_of_stream(
                os::monotonic_ns(),
                source.monotonic_ns_at(0.0).unwrap_or(0),
                run.beats.len() as u64,
            );
            p.send(&end).context("publishing the end of the stream")?;
        }
        if let Some(bridge) = bridge {
            bridge.finish("listen", self.zenoh_args.zenoh_status.as_deref())?;
        }
        for warning in &run.warnings {
            eprintln!("tactus listen: warning: {warning}");
        }
        eprintln!(
            "tactus listen: {:.1} s of audio, {} beats committed",
            run.duration_s,
            run.beats.len()
        );
        Ok(())
    }
}
