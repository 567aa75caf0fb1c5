//! `tactus dance`: the robot dances to music, landing each move on a beat.
//!
//! The audio streams through the beat tracker, whose `BeatEvent`s (the next beats, predicted
//! ahead) drive the conductor; the conductor sends goals to the interpolator of a stack of
//! separate processes (simulated robot, sampler, interpolator). Two clocks:
//! - real time (default): the audio plays at real speed (a file as if heard live, or the
//!   microphone) and the stack runs on 1 kHz deadlines; beats travel over iceoryx2 from the
//!   listening thread to the conductor;
//! - `--lockstep`: audio time is the tick (1 ms per tick); the conductor feeds the tracker and
//!   grants the robot its ticks, so a run gives bit-identical results on any machine.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use tactus_beat::{Beat, BeatTracker, TrackerEvent};
use tactus_ipc::bus::{BeatTopic, ClockTopic, GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    Bus, ClockGrant, GoalState, JointSample, MESSAGE_VERSION, NUM_JOINTS, TrajectoryGoal,
};
use tactus_learners::dance::DancePolicy;
use tactus_rt::driver::{WaitError, wait_for};
use tactus_rt::os;

use super::{load_poses, move_table, write_atomically};
use crate::args::ModelArgs;
use crate::audio::{AudioSource, FileSource, PacedSource};
use crate::beats::TrackerArgs;
use crate::listen::beat_event;
use crate::mic::MicSource;
use tactus_learners::conductor::{BeatGrid, Conductor, ConductorConfig, MoveRecord, MoveStyle};
use tactus_learners::dance::policy_for_every_tempo;
use tactus_record::Recorder;
use tactus_rt::stack::{ChildOutput, StackClock, StackConfig, Supervisor};

/// The clip `tactus dance` plays when given no audio (generated; see `tools/assets/music`).
const BUNDLED_CLIP: &[u8] = include_bytes!("../../assets/music/funk_100-108.wav");
/// Its ground-truth beats.
const BUNDLED_BEATS: &str = include_str!("../../assets/music/funk_100-108.beats");
/// Its name in messages.
const BUNDLED_NAME: &str = "funk_100-108.wav (bundled)";

/// Make the simulated Baxter dance to music: each move lands on a predicted beat.
#[derive(Args, Debug)]
#[command(after_help = "Examples:\n  \
    tactus dance                                   # the bundled clip, real time; writes dance.mcap and dance.png\n  \
    tactus dance --audio song.wav                  # a file at real speed, as if heard live\n  \
    tactus dance --audio song.wav --lockstep --truth song.beats --report report.json\n  \
    tactus dance --mic                             # live from the default microphone\n  \
    tactus learn-dance --audio song.wav --out p.toml && tactus dance --audio song.wav --policy p.toml\n\n\
    Landing error: the time between the arms' arrival at each pose (every joint within 0.05 rad) \
    and the nearest ground-truth beat (--truth: one beat time in seconds per line). Without a \
    policy, one is learned first for every tempo class (about 0.1 s).")]
pub struct DanceCmd {
    /// Music to dance to (WAV, FLAC, MP3, OGG) [default: the bundled 20 s clip].
    #[arg(long, value_name = "FILE", conflicts_with = "mic")]
    pub audio: Option<PathBuf>,
    /// Dance to the microphone (`--device` picks one; `tactus listen --list-devices`).
    #[arg(long)]
    pub mic: bool,
    /// Capture device for --mic.
    #[arg(long, value_name = "NAME", requires = "mic")]
    pub device: Option<String>,
    /// Run everything in lockstep: as fast as the machine allows, deterministic.
    #[arg(long, conflicts_with = "mic")]
    pub lockstep: bool,
    /// A policy from `tactus learn-dance` [default: learn one for every tempo class].
    #[arg(long, value_name = "FILE")]
    pub policy: Option<PathBuf>,
    /// Pose library for the policy learned when none is given.
    #[arg(long, value_name = "FILE", conflicts_with = "policy")]
    pub poses: Option<PathBuf>,
    /// How a move fills its beats: `fill` leaves at once and flows, `snap` waits and strikes
    /// [possible values: fill, snap].
    #[arg(long, value_name = "STYLE", default_value = "fill")]
    pub style: MoveStyle,
    /// Ground-truth beat times (one per line, seconds) for the landing report [default for
    /// the bundled clip: its own].
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Write the landing report (JSON: moves, median_ms, p95_ms, max_ms, within_50ms, …).
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Write an MCAP recording (joint states, beats, moves) here.
    #[arg(long, value_name = "FILE", default_value = "dance.mcap")]
    pub record: PathBuf,
    /// Write no MCAP recording.
    #[arg(long)]
    pub no_record: bool,
    /// Draw the timeline (beats, joint angles, pose arrivals) into this PNG.
    #[arg(long, value_name = "PNG", default_value = "dance.png")]
    pub plot: PathBuf,
    /// Draw no timeline.
    #[arg(long)]
    pub no_plot: bool,
    /// Stop after this many seconds of audio.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Seed of the choice among equally good moves.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Name prefix of this dance's iceoryx2 services [default: unique per run].
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print no line per move.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// What a dance produced.
pub struct DanceRun {
    /// The moves, in order.
    pub moves: Vec<MoveRecord>,
    /// Committed beats on the audio time line: (beat s, emit s, BPM).
    pub beats: Vec<(f64, f64, f64)>,
    /// Joint angles every 10 ms: (tick, 14 angles).
    pub trace: Vec<(f64, [f64; NUM_JOINTS])>,
    /// The tick at audio time zero.
    pub audio_zero_tick: f64,
    /// Seconds of audio played.
    pub duration_s: f64,
    /// Goals the interpolator rejected, with its reason.
    pub rejections: Vec<String>,
    /// Poses of the policy, for labels.
    pub pose_names: Vec<String>,
    /// Correction the conductor ended with [ms].
    pub correction_ms: f64,
}

impl DanceCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        os::install_termination_handler();
        let model = self.model.model()?;
        let robot = self.model.config()?;
        let policy = match &self.policy {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                DancePolicy::from_toml(&text, &model)
                    .with_context(|| format!("in {}", path.display()))?
            }
            None => {
                let library = load_poses(self.poses.as_deref(), &model)?;
                let table = move_table(&library, &model, &robot)?;
                policy_for_every_tempo(&library, &table)?
            }
        };
        let truth = match (&self.truth, &self.audio, self.mic) {
            (Some(path), _, _) => Some(read_beats(path)?),
            (None, None, false) => Some(parse_beats(BUNDLED_BEATS, "the bundled beats")?),
            _ => None,
        };
        let config = ConductorConfig {
            style: self.style,
            seed: self.seed,
            ..ConductorConfig::default()
        };
        let conductor = Conductor::new(policy, model.arm_limits(&robot), config)?;
        let prefix = self
            .prefix
            .clone()
            .unwrap_or_else(|| format!("tactus-dance-{}", std::process::id()));
        let mut recorder = if self.no_record {
            None
        } else {
            Some(Recorder::create(
                &self.record,
                tactus_ipc::joint_names().to_vec(),
                &[
                    ("/tactus/beats", BEAT_SCHEMA),
                    ("/tactus/moves", MOVE_SCHEMA),
                ],
            )?)
        };
        let name = match (&self.audio, self.mic) {
            (Some(p), _) => p.display().to_string(),
            (None, true) => "microphone".to_string(),
            (None, false) => BUNDLED_NAME.to_string(),
        };
        let stack = Stack::start(&prefix, !self.lockstep, &self.model)?;
        let result = if self.lockstep {
            let source = self.open_source(false)?;
            run_lockstep(self, source, conductor, &stack, recorder.as_mut())
        } else {
            run_realtime(self, conductor, &stack, recorder.as_mut())
        };
        // Stopping the stack (its Drop) before reporting: the robot's part is over.
        drop(stack);
        let run = result?;
        if let Some(rec) = recorder {
            let messages = rec.messages();
            rec.finish()?;
            eprintln!(
                "tactus dance: recorded {messages} messages to {}",
                self.record.display()
            );
        }
        for r in &run.rejections {
            eprintln!("tactus dance: warning: the interpolator rejected a goal: {r}");
        }
        let report = landing_report(&run, truth.as_deref(), &name);
        print_summary(&report);
        if let Some(path) = &self.report {
            write_atomically(path, &serde_json::to_string_pretty(&report)?)?;
            eprintln!("tactus dance: report written to {}", path.display());
        }
        if !self.no_plot {
            crate::plot::dance_timeline(&self.plot, &name, &run, truth.as_deref())?;
            eprintln!("tactus dance: timeline drawn to {}", self.plot.display());
        }
        Ok(())
    }

    /// The audio to dance to; `paced` plays a file at real speed.
    fn open_source(&self, paced: bool) -> Result<Box<dyn AudioSource + Send>> {
        if self.mic {
            let mic = MicSource::open(self.device.as_deref(), self.duration)?;
            eprintln!(
                "tactus dance: listening to {}; Ctrl-C stops",
                mic.describe()
            );
            return Ok(Box::new(mic));
        }
        let file = match &self.audio {
            Some(path) => FileSource::open(path)?,
            None => FileSource::from_bytes("funk_100-108.wav", BUNDLED_CLIP)?,
        };
        Ok(if paced {
            Box::new(PacedSource::new(file))
        } else {
            Box::new(file)
        })
    }

    fn say_move(&self, conductor: &Conductor, number: usize, m: &MoveRecord, audio_zero: f64) {
        if self.quiet {
            return;
        }
        let beat_s = (m.beat_tick - audio_zero) / 1000.0;
        println!(
            "move {:>3}: {:>22} → {:<22} on the beat at {:7.3} s ({:5.1} BPM{})",
            number,
            conductor.pose_name(m.from),
            conductor.pose_name(m.to),
            beat_s,
            m.bpm,
            if m.late { ", too far: late" } else { "" }
        );
    }
}

const BEAT_SCHEMA: &str = r#"{"type":"object","properties":{"beat_s":{"type":"number"},"emit_s":{"type":"number"},"bpm":{"type":"number"},"confidence":{"type":"number"}}}"#;
const MOVE_SCHEMA: &str = r#"{"type":"object","properties":{"from":{"type":"string"},"to":{"type":"string"},"beat_s":{"type":"number"},"bpm":{"type":"number"},"arrival_s":{"type":"number"}}}"#;

/// Reads ground-truth beats: one time in seconds per line (further columns ignored).
pub fn read_beats(path: &Path) -> Result<Vec<f64>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_beats(&text, &path.display().to_string())
}

fn parse_beats(text: &str, name: &str) -> Result<Vec<f64>> {
    let mut beats = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let Some(first) = line.split_whitespace().next() else {
            continue;
        };
        if first.starts_with('#') {
            continue;
        }
        let t: f64 = first
            .parse()
            .with_context(|| format!("{name} line {}: {first:?} is not a time", n + 1))?;
        if !t.is_finite() || t < 0.0 || beats.last().is_some_and(|&p| t <= p) {
            bail!("{name} line {}: beat times must increase from 0", n + 1);
        }
        beats.push(t);
    }
    if beats.is_empty() {
        bail!("{name} holds no beat times");
    }
    Ok(beats)
}

/// The robot stack as child processes, started by the library's supervisor and stopped (its
/// services cleaned up) when the dance ends, however it ends.
struct Stack {
    supervisor: Supervisor,
    bus: Bus,
    prefix: String,
}

impl Stack {
    fn start(prefix: &str, realtime: bool, model: &ModelArgs) -> Result<Stack> {
        let bus = Bus::new(prefix, "tactus-dance").context("joining the iceoryx2 bus")?;
        let mut config = StackConfig {
            prefix: prefix.to_string(),
            model: model.source(),
            ..StackConfig::default()
        };
        if realtime {
            config.clock = StackClock::Realtime;
        } else {
            config.clock = StackClock::Lockstep;
            config.robot.paused = true;
        }
        let supervisor = Supervisor::start(&Supervisor::current_exe()?, &config, ChildOutput::Null)
            .context("starting the robot stack")?;
        Ok(Stack {
            supervisor,
            bus,
            prefix: prefix.to_string(),
        })
    }
}

impl Drop for Stack {
    /// Stops the stack on every way out, errors included.
    fn drop(&mut self) {
        self.supervisor.stop();
        self.bus.cleanup_dead_nodes();
    }
}

/// Waits for the stack's first sample.
fn first_sample(samples: &tactus_ipc::Sub<SampleTopic>) -> Result<JointSample> {
    wait_for(Duration::from_secs(20), || samples.next()).map_err(|e| match e {
        WaitError::Timeout(_) => anyhow::anyhow!(
            "the robot stack sent no samples within 20 s (run `tactus up` alone to see why)"
        ),
        other => anyhow::Error::new(other).context("waiting for the robot stack"),
    })
}

/// Records what the conductor hears and decides, for the report, the MCAP file and the plot.
struct Log<'a> {
    run: DanceRun,
    recorder: Option<&'a mut Recorder>,
    reported_moves: usize,
    arrivals_recorded: usize,
}

impl Log<'_> {
    fn beat(&mut self, beat: &Beat, time_ns: u64) -> Result<()> {
        let bpm = 60.0 / beat.period_s;
        self.run.beats.push((beat.time_s, beat.emit_s, bpm));
        if let Some(rec) = self.recorder.as_deref_mut() {
            rec.json(
                "/tactus/beats",
                time_ns,
                &serde_json::json!({"beat_s": beat.time_s, "emit_s": beat.emit_s, "bpm": bpm, "confidence": beat.confidence}),
            )?;
        }
        Ok(())
    }

    fn sample(&mut self, s: &JointSample, time_ns: u64) -> Result<()> {
        if s.robot.tick.is_multiple_of(10) {
            self.run.trace.push((s.robot.tick as f64, s.position));
        }
        if let Some(rec) = self.recorder.as_deref_mut() {
            rec.joint_state(s, time_ns)?;
        }
        Ok(())
    }

    /// Reports new moves and arrivals.
    fn moves(&mut self, cmd: &DanceCmd, conductor: &Conductor, time_ns: u64) -> Result<()> {
        let zero = self.run.audio_zero_tick;
        while self.reported_moves < conductor.moves().len() {
            let m = &conductor.moves()[self.reported_moves];
            cmd.say_move(conductor, self.reported_moves + 1, m, zero);
            self.reported_moves += 1;
        }
        while self.arrivals_recorded < conductor.moves().len() {
            let m = &conductor.moves()[self.arrivals_recorded];
            let Some(arrival) = m.arrival_tick else { break };
            if let Some(rec) = self.recorder.as_deref_mut() {
                rec.json(
                    "/tactus/moves",
                    time_ns,
                    &serde_json::json!({
                        "from": conductor.pose_name(m.from), "to": conductor.pose_name(m.to),
                        "beat_s": (m.beat_tick - zero) / 1000.0, "bpm": m.bpm,
                        "arrival_s": (arrival as f64 - zero) / 1000.0,
                    }),
                )?;
            }
            self.arrivals_recorded += 1;
        }
        Ok(())
    }
}

fn new_log<'a>(recorder: Option<&'a mut Recorder>, conductor: &Conductor, zero: f64) -> Log<'a> {
    Log {
        run: DanceRun {
            moves: Vec::new(),
            beats: Vec::new(),
            trace: Vec::new(),
            audio_zero_tick: zero,
            duration_s: 0.0,
            rejections: Vec::new(),
            pose_names: (0..conductor.pose_count())
                .map(|k| conductor.pose_name(k).to_string())
                .collect(),
            correction_ms: 0.0,
        },
        recorder,
        reported_moves: 0,
        arrivals_recorded: 0,
    }
}

fn drain_statuses(statuses: &tactus_ipc::Sub<StatusTopic>, log: &mut Log<'_>) -> Result<()> {
    while let Some(s) = statuses.next()? {
        if s.goal_state() == GoalState::Rejected {
            log.run.rejections.push(s.text().to_string());
        }
    }
    Ok(())
}

/// Lockstep: audio time is the tick. Per 10-tick step: feed the tracker the audio up to the
/// step's end, grant the robot those ticks, give the conductor every sample (and the beats
/// committed by then) in order, and send its goals to take effect after the step.
fn run_lockstep(
    cmd: &DanceCmd,
    mut source: Box<dyn AudioSource + Send>,
    mut conductor: Conductor,
    stack: &Stack,
    recorder: Option<&mut Recorder>,
) -> Result<DanceRun> {
    const STEP: u64 = 10;
    let bus = &stack.bus;
    let grants = bus.publisher::<ClockTopic>()?;
    let goals = bus.publisher::<GoalTopic>()?;
    let beats_out = bus.publisher::<BeatTopic>()?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let statuses = bus.subscriber::<StatusTopic>()?;
    let spec = source.spec();
    let mut tracker =
        BeatTracker::new(spec.rate, cmd.tracker.config()?).context("starting the beat tracker")?;
    let first = first_sample(&samples)?;
    // The interpolator must be listening before a goal is worth sending.
    wait_for(Duration::from_secs(20), || {
        bus.subscriber_count::<GoalTopic>()
            .map(|n| (n > 0).then_some(()))
    })
    .context("the interpolator did not come up")?;
    let mut log = new_log(recorder, &conductor, first.robot.tick as f64);
    let zero = first.robot.tick;
    let limit_ticks = cmd.duration.map(|d| (d * 1000.0) as u64);
    let mut block = Vec::new();
    let mut pending: VecDeque<Beat> = VecDeque::new();
    let mut outgoing: Vec<TrajectoryGoal> = Vec::new();
    let mut granted = zero;
    let mut audio_end: Option<u64> = None;
    log.sample(&first, 0)?;
    loop {
        if os::termination_requested() {
            bail!("interrupted");
        }
        let next = granted + STEP;
        while audio_end.is_none() && tracker.consumed_s() * 1000.0 < (next - zero) as f64 {
            let more = source.next_block(&mut block)?;
            let past_limit = limit_ticks.is_some_and(|l| tracker.consumed_s() * 1000.0 >= l as f64);
            if !more || past_limit {
                audio_end = Some(zero + (tracker.consumed_s() * 1000.0).ceil() as u64);
                conductor.stop();
                break;
            }
            tracker.push_interleaved(&block, spec.channels, &mut |ev| {
                if let TrackerEvent::Beat(b) = ev {
                    pending.push_back(b);
                }
            });
        }
        grants.send(&ClockGrant {
            version: MESSAGE_VERSION,
            reserved: [0; 3],
            run_until_tick: next,
        })?;
        for n in granted + 1..=next {
            let sample = loop {
                let s = wait_for(Duration::from_secs(20), || samples.next())
                    .context("the robot stack stopped sending samples")?;
                if s.robot.tick >= n {
                    break s;
                }
            };
            let now_ns = (n - zero) * 1_000_000;
            while pending
                .front()
                .is_some_and(|b| zero as f64 + b.emit_s * 1000.0 <= n as f64)
            {
                let beat = pending.pop_front().expect("checked");
                let to_ns = |t: f64| ((zero as f64 + t * 1000.0).max(0.0) * 1e6) as u64;
                let event = beat_event(&beat, to_ns);
                beats_out.send(&event)?;
                if let Some(grid) = BeatGrid::from_event(&event, |ns| ns as f64 / 1e6) {
                    conductor.on_beats(grid);
                }
                log.beat(&beat, now_ns)?;
            }
            if let Some(goal) = conductor.on_sample(&sample, next + 1) {
                outgoing.push(goal);
            }
            log.sample(&sample, now_ns)?;
            log.moves(cmd, &conductor, now_ns)?;
        }
        for g in outgoing.drain(..) {
            goals.send(&g)?;
        }
        drain_statuses(&statuses, &mut log)?;
        granted = next;
        if let Some(end) = audio_end {
            // Let the last move land (or give up 8 s after the music).
            if (conductor.idle() && granted > end) || granted > end + 8000 {
                break;
            }
        }
    }
    log.run.duration_s = tracker.consumed_s();
    log.run.moves = conductor.moves().to_vec();
    log.run.correction_ms = conductor.correction();
    Ok(log.run)
}

/// Real time: a listening thread streams the audio (at real speed) through the tracker and
/// publishes `BeatEvent`s; the conductor polls samples and beats every half millisecond.
fn run_realtime(
    cmd: &DanceCmd,
    mut conductor: Conductor,
    stack: &Stack,
    recorder: Option<&mut Recorder>,
) -> Result<DanceRun> {
    let bus = &stack.bus;
    let goals = bus.publisher::<GoalTopic>()?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let statuses = bus.subscriber::<StatusTopic>()?;
    let beats_in = bus.subscriber::<BeatTopic>()?;
    let first = first_sample(&samples)?;
    wait_for(Duration::from_secs(20), || {
        bus.subscriber_count::<GoalTopic>()
            .map(|n| (n > 0).then_some(()))
    })
    .context("the interpolator did not come up")?;
    let source = cmd.open_source(true)?;
    let tracker_config = cmd.tracker.config()?;
    let prefix = stack.prefix.clone();
    // Beats with audio times, for the log (the bus carries them on the monotonic clock).
    let (beat_tx, beat_rx) = std::sync::mpsc::channel::<Beat>();
    let listener = std::thread::Builder::new()
        .name("listen".into())
        .spawn(move || -> Result<f64> {
            let mut source = source;
            let bus = Bus::new(&prefix, "tactus-dance-listen")?;
            let publisher = bus.publisher::<BeatTopic>()?;
            let run = crate::beats::track(
                source.as_mut(),
                tracker_config,
                crate::beats::Keep::default(),
                &mut |beat, src| {
                    let clock = |t: f64| src.monotonic_ns_at(t).unwrap_or(0);
                    publisher
                        .send(&beat_event(beat, clock))
                        .context("publishing a beat")?;
                    let _ = beat_tx.send(*beat);
                    Ok(())
                },
            )?;
            Ok(run.duration_s)
        })
        .context("starting the listening thread")?;
    // Ticks and the monotonic clock, from the newest sample (1 tick = 1 ms).
    let mut clock = (first.robot.tick, first.sampled.monotonic_ns);
    let to_tick = |c: (u64, u64), ns: u64| c.0 as f64 + (ns as f64 - c.1 as f64) / 1e6;
    let mut log = new_log(recorder, &conductor, f64::NAN);
    let realtime_offset = realtime_minus_monotonic();
    let mut ended_at: Option<u64> = None;
    let mut duration_s = 0.0;
    let mut listener = Some(listener);
    loop {
        if os::termination_requested() {
            conductor.stop();
            if ended_at.is_none() {
                ended_at = Some(clock.0);
            }
        }
        while let Some(event) = beats_in.next()? {
            if log.run.audio_zero_tick.is_nan() && event.audio_origin_ns > 0 {
                log.run.audio_zero_tick = to_tick(clock, event.audio_origin_ns);
            }
            if let Some(grid) = BeatGrid::from_event(&event, |ns| to_tick(clock, ns)) {
                conductor.on_beats(grid);
            }
        }
        while let Ok(beat) = beat_rx.try_recv() {
            log.beat(&beat, clock.1.saturating_add_signed(realtime_offset))?;
        }
        while let Some(s) = samples.next()? {
            clock = (s.robot.tick, s.sampled.monotonic_ns);
            // Three ticks of headroom for the goal to reach the interpolator on time.
            if let Some(goal) = conductor.on_sample(&s, s.robot.tick + 3) {
                goals.send(&goal)?;
            }
            let time_ns = s
                .sampled
                .monotonic_ns
                .saturating_add_signed(realtime_offset);
            log.sample(&s, time_ns)?;
            log.moves(cmd, &conductor, time_ns)?;
        }
        drain_statuses(&statuses, &mut log)?;
        if listener.as_ref().is_some_and(|l| l.is_finished()) {
            let handle = listener.take().expect("checked");
            duration_s = handle
                .join()
                .map_err(|_| anyhow::anyhow!("the listening thread panicked"))??;
            conductor.stop();
            ended_at = Some(clock.0);
        }
        if let Some(end) = ended_at
            && ((conductor.idle() && clock.0 > end) || clock.0 > end + 8000)
        {
            break;
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    if let Some(handle) = listener {
        // Interrupted: the source sees the termination request and ends.
        duration_s = handle.join().ok().and_then(|r| r.ok()).unwrap_or(0.0);
    }
    if log.run.audio_zero_tick.is_nan() {
        log.run.audio_zero_tick = first.robot.tick as f64;
    }
    log.run.duration_s = duration_s;
    log.run.moves = conductor.moves().to_vec();
    log.run.correction_ms = conductor.correction();
    Ok(log.run)
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC [ns], to stamp recordings with wall-clock time.
fn realtime_minus_monotonic() -> i64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    wall - os::monotonic_ns() as i64
}

/// Median, 95th percentile and maximum of `v` (sorted in place).
fn spread(v: &mut [f64]) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let x = p * (v.len() - 1) as f64;
        let (i, f) = (x.floor() as usize, x.fract());
        v[i] + f * (v[(i + 1).min(v.len() - 1)] - v[i])
    };
    (q(0.5), q(0.95), v[v.len() - 1])
}

/// The landing report: per move, the arrival against the nearest true beat (with `truth`)
/// and against the beat it was aimed at.
pub fn landing_report(run: &DanceRun, truth: Option<&[f64]>, name: &str) -> serde_json::Value {
    let zero = run.audio_zero_tick;
    let mut to_truth = Vec::new();
    let mut to_aim = Vec::new();
    let mut signed = Vec::new();
    let mut per_move = Vec::new();
    let mut missed = 0;
    let mut after_music = 0;
    // A move still in flight when the music ends lands in silence: it has no beat to land on.
    let last_beat = truth
        .and_then(|b| b.last().copied())
        .unwrap_or(f64::INFINITY)
        .min(run.duration_s);
    for m in &run.moves {
        let Some(arrival) = m.arrival_tick else {
            missed += 1;
            continue;
        };
        let t = (arrival as f64 - zero) / 1000.0;
        let period = 60.0 / m.bpm;
        if t > last_beat + 0.5 * period {
            after_music += 1;
            continue;
        }
        let aim = (m.beat_tick - zero) / 1000.0;
        to_aim.push((t - aim).abs() * 1000.0);
        let truth_error = truth.map(|beats| {
            let nearest = beats
                .iter()
                .copied()
                .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()))
                .unwrap_or(f64::NAN);
            (t - nearest) * 1000.0
        });
        if let Some(e) = truth_error {
            to_truth.push(e.abs());
            signed.push(e);
        }
        per_move.push(serde_json::json!({
            "from": run.pose_names[m.from], "to": run.pose_names[m.to], "bpm": m.bpm,
            "aimed_s": aim, "planned_entry_s": (m.planned_entry_tick - zero) / 1000.0, "arrival_s": t, "error_ms": truth_error, "retimed": m.retimed, "late": m.late,
        }));
    }
    let landed = to_aim.len();
    let (aim_median, aim_p95, aim_max) = spread(&mut to_aim);
    let mut out = serde_json::json!({
        "audio": name,
        "moves": landed,
        "moves_not_landed": missed,
        "moves_after_music": after_music,
        "duration_s": run.duration_s,
        "beats_committed": run.beats.len(),
        "vs_aimed_beat": {"median_ms": aim_median, "p95_ms": aim_p95, "max_ms": aim_max},
        "correction_ms": run.correction_ms,
        "rejected_goals": run.rejections.len(),
        "per_move": per_move,
    });
    if truth.is_some() {
        let within = to_truth.iter().filter(|e| **e <= 50.0).count() as f64 / landed.max(1) as f64;
        let mean_signed = signed.iter().sum::<f64>() / signed.len().max(1) as f64;
        let (median, p95, max) = spread(&mut to_truth);
        out["median_ms"] = median.into();
        out["p95_ms"] = p95.into();
        out["max_ms"] = max.into();
        out["within_50ms"] = within.into();
        out["mean_signed_ms"] = mean_signed.into();
    }
    out
}

fn print_summary(r: &serde_json::Value) {
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    println!(
        "danced {} moves to {} ({:.1} s, {} beats committed)",
        r["moves"],
        r["audio"].as_str().unwrap_or("?"),
        f(&r["duration_s"]),
        r["beats_committed"]
    );
    if r.get("median_ms").is_some() {
        println!(
            "landing error vs the true beats: median {:.1} ms, p95 {:.1} ms, max {:.1} ms; {:.0} % within 50 ms",
            f(&r["median_ms"]),
            f(&r["p95_ms"]),
            f(&r["max_ms"]),
            100.0 * f(&r["within_50ms"])
        );
    }
    println!(
        "landing vs the predicted beat aimed at: median {:.1} ms, p95 {:.1} ms, max {:.1} ms",
        f(&r["vs_aimed_beat"]["median_ms"]),
        f(&r["vs_aimed_beat"]["p95_ms"]),
        f(&r["vs_aimed_beat"]["max_ms"])
    );
}
