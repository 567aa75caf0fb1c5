//! `tactus capture`: records every sample of a running stack (or the simulated teacher's
//! demonstrations) to MCAP: tick, time, 14 joints (position, velocity, effort), grippers and the
//! forward-kinematics pose of each hand, plus joint states Foxglove plays on Baxter's URDF.
//!
//! One thread drains the sample subscriber into an unbounded queue; the main thread computes FK
//! and writes (MCAP chunks, zstd), so a slow disk never costs a sample. Lost samples show as
//! jumps of the sampler's sequence number and are counted; robot ticks the sampler itself never
//! got (its own overruns) are counted apart.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use tactus_ipc::bus::{ClockTopic, SampleTopic};
use tactus_ipc::{Bus, ClockGrant, JointSample, MESSAGE_VERSION};
use tactus_rt::os;
use tactus_sim::BaxterModel;
use tactus_sim::teacher::{Task, TeacherConfig, demonstrate};

use crate::args::ModelArgs;
use tactus_record::{RecordedSample, Recorder};
use tactus_tasks::hand_poses;
use tactus_view::{RECORDED_FRAME_EVERY_TICKS, tool_frames};

/// Which arms a capture is about (recorded in the file; every joint is always recorded).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ArmChoice {
    /// The left arm.
    Left,
    /// The right arm.
    Right,
    /// Both arms.
    Both,
}

impl ArmChoice {
    fn name(self) -> &'static str {
        match self {
            ArmChoice::Left => "left",
            ArmChoice::Right => "right",
            ArmChoice::Both => "both",
        }
    }
}

/// Record every sample of the running stack (`tactus up`) to an MCAP file, or demonstrations
/// of the simulated teacher (`--teacher`).
#[derive(clap::Args, Debug)]
#[command(after_help = "Examples:\n  \
    tactus up --realtime &  tactus capture --out demo.mcap --duration 60\n  \
    tactus capture --teacher pick-and-place --demos 5 --out demos/\n  \
    tactus up --lockstep --paused &  tactus capture --lockstep --duration 600 --out long.mcap\n\n\
    The file holds /tactus/samples (tactus_msgs/msg/Sample: tick, time, sequence, joints, \
    grippers, both hand poses) and /joint_states (sensor_msgs/msg/JointState, for Foxglove's \
    plots and URDF panel). Ctrl-C ends a capture cleanly.")]
pub struct CaptureCmd {
    /// The MCAP file to write (with --teacher: the folder for demo_NN.mcap).
    #[arg(long, value_name = "PATH", default_value = "demo.mcap")]
    pub out: PathBuf,
    /// Replace recordings that exist already (without it, an existing one is an error).
    #[arg(long)]
    pub force: bool,
    /// Which arms the demonstration is about.
    #[arg(long, value_enum, default_value_t = ArmChoice::Both)]
    pub arm: ArmChoice,
    /// Stop after this many seconds of samples (default: until Ctrl-C).
    #[arg(long, value_name = "S", value_parser = crate::args::seconds)]
    pub duration: Option<f64>,
    /// Name prefix of the stack's iceoryx2 services.
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Drive a paused lockstep stack (`tactus up --lockstep --paused`): grant the robot ticks
    /// only as fast as samples are recorded, so none can be lost; as fast as the machine allows.
    #[arg(long)]
    pub lockstep: bool,
    /// Record demonstrations by the simulated teacher instead: pick-and-place or stack-cups.
    #[arg(long, value_name = "TASK")]
    pub teacher: Option<Task>,
    /// With --teacher: how many demonstrations.
    #[arg(long, default_value_t = 5)]
    pub demos: u32,
    /// With --teacher: every demonstration lasts this long [s] instead of the teacher's
    /// random 5–15 s.
    #[arg(long, value_name = "S", requires = "teacher", value_parser = crate::args::seconds)]
    pub demo_seconds: Option<f64>,
    /// With --teacher: seed of the first demonstration (demonstration k uses seed + k).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the capture's figures (samples, lost, robot ticks missed) as JSON here.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// Record the robot stack ROBOT on another machine over Zenoh instead: its bridge must
    /// send every sample (`tactus bridge --stack ROBOT --out samples`); times are moved onto
    /// this machine's clock, and lost samples are counted by sequence number as here.
    #[arg(long, value_name = "ROBOT", conflicts_with_all = ["lockstep", "teacher"])]
    pub zenoh: Option<String>,
    #[command(flatten)]
    pub zenoh_args: crate::zenoh_link::ZenohArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Counts what a capture saw.
#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    samples: u64,
    lost: u64,
    robot_ticks_missed: u64,
    first_tick: Option<u64>,
    last_tick: u64,
    last_sequence: Option<u64>,
    max_queue: usize,
}

impl Counts {
    fn see(&mut self, s: &JointSample) {
        if let Some(seq) = self.last_sequence {
            self.lost += s.sequence.saturating_sub(seq + 1);
            self.robot_ticks_missed += s
                .robot
                .tick
                .saturating_sub(self.last_tick + 1)
                .saturating_sub(s.sequence.saturating_sub(seq + 1));
        }
        self.first_tick.get_or_insert(s.robot.tick);
        self.last_tick = s.robot.tick;
        self.last_sequence = Some(s.sequence);
        self.samples += 1;
    }

    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "samples": self.samples,
            "lost": self.lost,
            "robot_ticks_missed": self.robot_ticks_missed,
            "first_tick": self.first_tick,
            "last_tick": self.last_tick,
            "max_queue": self.max_queue,
        })
    }
}

impl CaptureCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        os::install_termination_handler();
        let model = self.model.model()?;
        if let Some(task) = self.teacher {
            return self.capture_teacher(&model, task);
        }
        let (prefix, bridge) = match &self.zenoh {
            None => (self.prefix.clone(), None),
            Some(robot) => {
                let local = format!("tactus-capture-{}", std::process::id());
                let route = tactus_bridge::Route::parse(
                    &format!("samples:{robot}"),
                    tactus_bridge::Direction::In,
                )?;
                let bridge = crate::zenoh_link::BridgeThread::start(
                    "capture",
                    &local,
                    &local,
                    vec![route],
                    &self.zenoh_args,
                )?;
                (local, Some(bridge))
            }
        };
        let source = match &self.zenoh {
            None => format!("stack {:?}", self.prefix),
            Some(robot) => format!("stack {robot:?} over Zenoh"),
        };
        let info = BTreeMap::from([
            ("arm".to_string(), self.arm.name().to_string()),
            ("source".to_string(), source),
            ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ]);
        let mut recorder = Recorder::create(
            &self.out,
            tactus_ipc::joint_names().to_vec(),
            &[],
            self.force,
        )?
        .with_samples(&info)?
        .with_robot_description(&self.model.urdf_text()?, 0)?
        .with_transforms()?;
        let (tx, rx) = crossbeam_channel::unbounded::<JointSample>();
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let stop = stop.clone();
            let prefix = prefix.clone();
            let lockstep = self.lockstep;
            let ticks = self.duration.map(|d| (d * 1000.0).round() as u64);
            std::thread::Builder::new()
                .name("capture-reader".into())
                .spawn(move || read_samples(&prefix, lockstep, ticks, &stop, &tx))
                .context("starting the reader thread")?
        };
        let realtime_offset = tactus_ipc::clock::unix_minus_monotonic_ns();
        let mut counts = Counts::default();
        let mut last_report = os::monotonic_ns();
        eprintln!(
            "tactus capture: recording {} to {}; Ctrl-C ends",
            info["source"],
            self.out.display()
        );
        loop {
            let sample = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(s) => s,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                    if os::termination_requested() {
                        stop.store(true, Ordering::Relaxed);
                    }
                    if reader.is_finished() && rx.is_empty() {
                        break;
                    }
                    continue;
                }
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            };
            if counts.samples == 0 {
                eprintln!(
                    "tactus capture: receiving samples from robot tick {}",
                    sample.robot.tick
                );
            }
            counts.max_queue = counts.max_queue.max(rx.len() + 1);
            counts.see(&sample);
            let time_ns = if sample.sampled.monotonic_ns > 0 {
                sample
                    .sampled
                    .monotonic_ns
                    .saturating_add_signed(realtime_offset)
            } else {
                sample.robot.tick * 1_000_000
            };
            let recorded = RecordedSample {
                sample,
                hands: hand_poses(&model, &sample),
            };
            recorder.sample(&recorded, time_ns)?;
            if sample.robot.tick.is_multiple_of(RECORDED_FRAME_EVERY_TICKS) {
                recorder.transforms(&tool_frames(&model, &sample, time_ns), time_ns)?;
            }
            let now = os::monotonic_ns();
            if now - last_report > 5_000_000_000 {
                last_report = now;
                eprintln!(
                    "tactus capture: {} samples ({:.1} s), {} lost, queue {}",
                    counts.samples,
                    counts.samples as f64 / 1000.0,
                    counts.lost,
                    rx.len()
                );
            }
        }
        let read = reader
            .join()
            .map_err(|_| anyhow::anyhow!("the reader thread panicked"))?;
        if counts.samples == 0 {
            // Nothing heard: no empty recording left behind to block the next try (nor one
            // that --force would have replaced with nothing).
            recorder.discard()?;
            read?;
            bail!(
                "no samples arrived from {}: is `tactus up` running{}? Nothing was written",
                info["source"],
                if self.zenoh.is_some() {
                    ", with a bridge sending its samples (`tactus bridge --out samples`)"
                } else {
                    ""
                }
            );
        }
        recorder.finish()?;
        read?;
        if let Some(bridge) = bridge {
            bridge.finish("capture", self.zenoh_args.zenoh_status.as_deref())?;
        }
        eprintln!(
            "tactus capture: {} samples (ticks {}–{}), {} lost, {} robot ticks the sampler missed, \
             most queued {}; written to {}",
            counts.samples,
            counts.first_tick.unwrap_or(0),
            counts.last_tick,
            counts.lost,
            counts.robot_ticks_missed,
            counts.max_queue,
            self.out.display()
        );
        if let Some(path) = &self.stats {
            crate::dance::write_atomically(path, &serde_json::to_string_pretty(&counts.json())?)?;
        }
        Ok(())
    }

    /// Demonstrations of the simulated teacher, as the sampler would read them.
    fn capture_teacher(&self, model: &BaxterModel, task: Task) -> Result<()> {
        anyhow::ensure!(self.demos > 0, "--demos must be at least 1");
        let robot = self.model.config()?;
        let urdf = self.model.urdf_text()?;
        let mut teacher = TeacherConfig::default();
        if let Some(s) = self.demo_seconds {
            anyhow::ensure!(
                s.is_finite() && (2.0..=600.0).contains(&s),
                "--demo-seconds {s} must be 2 … 600"
            );
            teacher.duration_s = (s, s + 1e-6);
        }
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        for k in 0..self.demos {
            let seed = self.seed + u64::from(k);
            let demo = demonstrate(model, &robot, task, seed, &teacher)
                .with_context(|| format!("demonstration {} (seed {seed})", k + 1))?;
            let path = self.out.join(format!("demo_{:02}.mcap", k + 1));
            let info = BTreeMap::from([
                ("arm".to_string(), self.arm.name().to_string()),
                (
                    "source".to_string(),
                    format!("simulated teacher, {}, seed {seed}", task.name()),
                ),
                ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ]);
            let mut rec = Recorder::create(
                &path,
                tactus_ipc::joint_names().to_vec(),
                &[("/tactus/gripper_events", GRIPPER_EVENT_SCHEMA)],
                self.force,
            )?
            .with_samples(&info)?
            .with_robot_description(&urdf, 0)?
            .with_transforms()?;
            for (n, state) in demo.samples.iter().enumerate() {
                let mut sample = state.to_message(0);
                sample.sequence = n as u64;
                let time_ns = state.tick.0 * 1_000_000;
                rec.sample(
                    &RecordedSample {
                        sample,
                        hands: hand_poses(model, &sample),
                    },
                    time_ns,
                )?;
                if state.tick.0.is_multiple_of(RECORDED_FRAME_EVERY_TICKS) {
                    rec.transforms(&tool_frames(model, &sample, time_ns), time_ns)?;
                }
                for p in demo.presses.iter().filter(|p| p.sample == n) {
                    rec.json(
                        "/tactus/gripper_events",
                        time_ns,
                        &serde_json::json!({"tick": state.tick.0, "arm": p.side.name(), "event": format!("{:?}", p.event).to_lowercase()}),
                    )?;
                }
            }
            rec.finish()?;
            eprintln!(
                "[{}/{}] {}: {} task, seed {seed}, {} samples ({:.3} s), {} gripper events",
                k + 1,
                self.demos,
                path.display(),
                task.name(),
                demo.samples.len(),
                demo.samples.len() as f64 / 1000.0,
                demo.presses.len()
            );
        }
        Ok(())
    }
}

const GRIPPER_EVENT_SCHEMA: &str = r#"{"type":"object","properties":{"tick":{"type":"integer"},"arm":{"type":"string"},"event":{"type":"string"}}}"#;

/// The reader thread: drains the sample subscriber into `tx` until `ticks` samples, `stop`, or
/// termination; in lockstep it grants the robot its ticks as the samples come.
pub(crate) fn read_samples(
    prefix: &str,
    lockstep: bool,
    ticks: Option<u64>,
    stop: &AtomicBool,
    tx: &crossbeam_channel::Sender<JointSample>,
) -> Result<()> {
    const CHUNK: u64 = 500;
    let bus = Bus::new(prefix, &format!("tactus-capture-{}", std::process::id()))?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let grants = if lockstep {
        Some(bus.publisher::<ClockTopic>()?)
    } else {
        None
    };
    let mut first: Option<u64> = None;
    let mut granted = 0u64;
    let mut idle_since = os::monotonic_ns();
    let mut resent = idle_since;
    loop {
        if stop.load(Ordering::Relaxed) || os::termination_requested() {
            return Ok(());
        }
        let mut got = false;
        while let Some(s) = samples.next()? {
            got = true;
            let start = *first.get_or_insert(s.robot.tick);
            if ticks.is_some_and(|t| s.robot.tick >= start + t) {
                return Ok(());
            }
            if tx.send(s).is_err() {
                return Ok(());
            }
            if let Some(g) = &grants
                && s.robot.tick + CHUNK / 2 >= granted
            {
                granted = s.robot.tick + CHUNK;
                g.send(&ClockGrant {
                    version: MESSAGE_VERSION,
                    reserved: [0; 3],
                    run_until_tick: granted,
                })?;
            }
        }
        if got {
            idle_since = os::monotonic_ns();
            resent = idle_since;
        } else {
            // Start a paused stack with the first grant, and repeat the newest grant now and
            // then: a simulator that subscribed late must still get it.
            if let Some(g) = &grants
                && (granted == 0 || os::monotonic_ns() - resent > 50_000_000)
            {
                granted = granted.max(CHUNK);
                g.send(&ClockGrant {
                    version: MESSAGE_VERSION,
                    reserved: [0; 3],
                    run_until_tick: granted,
                })?;
                resent = os::monotonic_ns();
            }
            let idle = os::monotonic_ns() - idle_since;
            if first.is_some() && idle > 2_000_000_000 {
                eprintln!("tactus capture: samples stopped for 2 s; ending");
                return Ok(());
            }
            if first.is_none() && idle > 10_000_000_000 {
                bail!("no samples from stack {prefix:?} within 10 s: is `tactus up` running?");
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// Check a recording: what it holds, whether samples are missing, whether it is damaged.
#[derive(clap::Args, Debug)]
#[command(after_help = "Example:\n  tactus inspect demo.mcap --json\n\n\
    A truncated or corrupt file is read up to the damage; the damage is reported (exit status \
    0, the complete part is usable). A file that is not MCAP is an error.")]
pub struct InspectCmd {
    /// The MCAP file.
    pub file: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

impl InspectCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        let rec = tactus_record::read_recording(&self.file)?;
        let mut counts = Counts::default();
        for r in &rec.samples {
            counts.see(&r.sample);
        }
        let mut out = counts.json();
        out["file"] = self.file.display().to_string().into();
        out["info"] = serde_json::to_value(&rec.info)?;
        out["events"] = serde_json::to_value(
            rec.json
                .iter()
                .map(|(k, v)| (k.clone(), v.len()))
                .collect::<BTreeMap<_, _>>(),
        )?;
        out["damage"] = rec.damage.clone().into();
        if self.json {
            println!("{}", serde_json::to_string_pretty(&out)?);
        } else {
            println!(
                "{}: {} samples, ticks {}–{} ({:.3} s), {} lost, {} robot ticks the sampler missed",
                self.file.display(),
                counts.samples,
                counts.first_tick.unwrap_or(0),
                counts.last_tick,
                counts.samples as f64 / 1000.0,
                counts.lost,
                counts.robot_ticks_missed
            );
            for (k, v) in &rec.info {
                println!("  {k}: {v}");
            }
            for (topic, values) in &rec.json {
                println!("  {topic}: {} messages", values.len());
            }
        }
        if let Some(d) = &rec.damage {
            eprintln!("tactus inspect: warning: {d}");
        }
        Ok(())
    }
}
