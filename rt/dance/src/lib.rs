//! `tactus-dance`, the dance job as a library: the audio streams through the beat tracker,
//! whose `BeatEvent`s (the next beats, predicted ahead) drive the conductor
//! (`tactus_learners::conductor`); the conductor sends goals to the interpolator of a stack of
//! separate processes started by the stack library's supervisor. Two clocks:
//! - real time: the audio plays at real speed (a file as if heard live, or a microphone) and
//!   the stack runs on 1 kHz deadlines; beats travel over iceoryx2 from the listening thread
//!   to the conductor;
//! - lockstep: audio time is the tick (1 ms per tick); the runner feeds the tracker and grants
//!   the robot its ticks, so a run gives bit-identical results on any machine.
//!
//! What happened comes back as a [`DanceRun`] (`tactus_learners::landing` measures it), and,
//! when asked, as an MCAP recording (joint states, beats, moves).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Duration;

use tactus_beat::source::{AudioError, AudioSource};
use tactus_beat::track::{Keep, track};
use tactus_beat::{Beat, BeatError, BeatTracker, TrackerConfig, TrackerEvent};
use tactus_ipc::bus::{BeatTopic, ClockTopic, GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    BeatEvent, Bus, ClockGrant, GoalReason, GoalState, IpcError, JointSample, MAX_BEATS,
    MESSAGE_VERSION, Pub, Stamp, Sub, TrajectoryGoal,
};
use tactus_learners::conductor::{BeatGrid, Conductor, MoveRecord};
use tactus_learners::landing::{DanceRun, LoopLoad};
use tactus_record::{RecordError, Recorder};
use tactus_rt::driver::{WaitError, wait_for};
use tactus_rt::os;
use tactus_rt::stack::{
    ChildOutput, ProcessStats, Role, StackClock, StackConfig, StackError, Supervisor,
};

/// What can end a dance early.
#[derive(Debug, thiserror::Error)]
pub enum DanceError {
    /// The stack could not be started or stopped answering.
    #[error("robot stack: {0}")]
    Stack(String),
    /// The stack library failed.
    #[error(transparent)]
    StackLibrary(#[from] StackError),
    /// The bus failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The audio could not be read.
    #[error(transparent)]
    Audio(#[from] AudioError),
    /// The audio source could not be opened.
    #[error("{0}")]
    Source(Box<dyn std::error::Error + Send + Sync>),
    /// The tracker could not be set up.
    #[error("starting the beat tracker: {0}")]
    Beat(#[from] BeatError),
    /// The recording failed.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The URDF named for the robot could not be read (for the recording's robot description).
    #[error("reading the URDF {}: {source}", path.display())]
    Urdf {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// SIGINT/SIGTERM arrived.
    #[error("interrupted")]
    Interrupted,
}

/// Opens the audio once the stack is up (a microphone starts capturing when opened).
pub type SourceOpener = Box<
    dyn FnOnce() -> Result<Box<dyn AudioSource + Send>, Box<dyn std::error::Error + Send + Sync>>,
>;

/// Where the music comes from.
pub enum Music {
    /// Lockstep: the whole source is the clock (audio time = ticks), read as fast as the
    /// machine allows.
    Lockstep(Box<dyn AudioSource + Send>),
    /// Real time: a source that delivers at real speed (a paced file or a microphone),
    /// opened when the stack is ready.
    Live(SourceOpener),
    /// Real time, beats from elsewhere: a tracker on another machine whose `BeatEvent`s a
    /// bridge publishes on this dance's beat service, already on this host's clock. The
    /// dance lasts `duration_s` (or until interrupted).
    Remote,
}

/// What the dance says as it goes, for a running commentary.
pub enum DanceEvent<'a> {
    /// A move was chosen.
    Move(MoveEvent<'a>),
    /// No beat prediction for this long \[s\] while dancing: the arms finish their move and
    /// hold (the music stopped, or the link to the tracker dropped).
    BeatsLost {
        /// Seconds since the last prediction.
        silent_s: f64,
    },
    /// Predictions came again after a gap; dancing resumes once the tempo holds.
    BeatsBack {
        /// How long they were missing \[s\].
        gap_s: f64,
    },
    /// A remote tracker said its music ended: the last move lands and the dance ends.
    MusicEnded,
}

/// Everything a dance needs besides the conductor and the music.
#[derive(Debug, Clone)]
pub struct DanceSetup {
    /// The `tactus` binary the stack's processes run from.
    pub exe: PathBuf,
    /// Name prefix of the dance's iceoryx2 services.
    pub prefix: String,
    /// The robot model the stack loads.
    pub model: tactus_rt::stack::ModelSource,
    /// Which robot the stack drives (the simulator by default; a hardware robot dances in
    /// real time only).
    pub robot: tactus_rt::stack::RobotSettings,
    /// The beat tracker's settings.
    pub tracker: TrackerConfig,
    /// Stop after this many seconds of audio.
    pub duration_s: Option<f64>,
    /// Write an MCAP recording (joint states, beats, moves) here.
    pub recording: Option<PathBuf>,
    /// Replace an existing recording there (else it is an error).
    pub replace_recording: bool,
}

/// A move as it is chosen, for a running commentary.
pub struct MoveEvent<'a> {
    /// 1 for the first move.
    pub number: usize,
    /// Name of the pose left.
    pub from: &'a str,
    /// Name of the pose aimed at.
    pub to: &'a str,
    /// The beat it is aimed at [s of audio].
    pub beat_s: f64,
    /// The conductor's record of it.
    pub record: &'a MoveRecord,
}

/// What a dance produced.
pub struct DanceOutcome {
    /// The performance.
    pub run: DanceRun,
    /// Messages written to the recording, if one was made.
    pub recorded_messages: Option<u64>,
}

/// The recording's beat and move channels: the live view's (`tactus view`), so one Foxglove
/// layout opens both.
pub use tactus_record::channels::{BEAT_SCHEMA, BEATS_TOPIC, MOVE_SCHEMA, MOVES_TOPIC};

/// Dances `conductor` to `music` on a stack of its own (started here and stopped before this
/// returns, however it returns); `on_event` hears of every move as it is chosen, and of beats
/// lost and back.
pub fn dance(
    setup: &DanceSetup,
    conductor: Conductor,
    music: Music,
    on_event: &mut dyn FnMut(&DanceEvent<'_>),
) -> Result<DanceOutcome, DanceError> {
    let mut recorder = match &setup.recording {
        Some(path) => {
            let file = setup.model.urdf.as_deref();
            let urdf = tactus_sim::model::urdf_text(file).map_err(|source| DanceError::Urdf {
                path: file.map(Path::to_path_buf).unwrap_or_default(),
                source,
            })?;
            Some(
                Recorder::create(
                    path,
                    tactus_ipc::joint_names().to_vec(),
                    &[(BEATS_TOPIC, BEAT_SCHEMA), (MOVES_TOPIC, MOVE_SCHEMA)],
                    setup.replace_recording,
                )?
                .with_robot_description(&urdf, 0)?,
            )
        }
        None => None,
    };
    let realtime = !matches!(music, Music::Lockstep(_));
    let stack = match Stack::start(setup, realtime) {
        Ok(stack) => stack,
        Err(e) => {
            if let Some(rec) = recorder {
                rec.abandon()?;
            }
            return Err(e);
        }
    };
    let result = match music {
        Music::Lockstep(source) => run_lockstep(
            setup,
            source,
            conductor,
            &stack,
            recorder.as_mut(),
            on_event,
        ),
        Music::Live(open) => run_realtime(
            setup,
            Some(open),
            conductor,
            &stack,
            recorder.as_mut(),
            on_event,
        ),
        Music::Remote => run_realtime(setup, None, conductor, &stack, recorder.as_mut(), on_event),
    };
    // Stopping the stack before finishing the file: the robot's part is over.
    let stack_loops = stack.finish();
    let result = result.map(|mut run| {
        run.stack_loops = stack_loops;
        run
    });
    // Interrupted (Ctrl-C, SIGTERM, SIGHUP): what was recorded until then is finished as a
    // complete recording, not left partial.
    if matches!(result, Err(DanceError::Interrupted))
        && let Some(rec) = recorder.take()
    {
        rec.finish()?;
    }
    if result.is_err()
        && let Some(rec) = recorder.take()
    {
        // A dance that failed before the robot moved (no microphone, say) leaves no empty
        // recording behind; one that failed later keeps what it recorded, partial.
        rec.abandon()?;
    }
    let run = result?;
    let recorded_messages = match recorder {
        Some(rec) => {
            let messages = rec.messages();
            rec.finish()?;
            Some(messages)
        }
        None => None,
    };
    Ok(DanceOutcome {
        run,
        recorded_messages,
    })
}

/// The `BeatEvent` announcing `beat` and the beats predicted after it at its period, on the
/// monotonic clock given by `to_monotonic` (audio seconds → ns).
pub fn beat_event(beat: &Beat, to_monotonic: impl Fn(f64) -> u64) -> BeatEvent {
    let mut beats_ns = [0u64; MAX_BEATS];
    for (k, slot) in beats_ns.iter_mut().enumerate() {
        *slot = to_monotonic(beat.time_s + k as f64 * beat.period_s);
    }
    BeatEvent {
        version: MESSAGE_VERSION,
        count: MAX_BEATS as u16,
        confidence: beat.confidence as f32,
        stamp: Stamp {
            tick: 0,
            monotonic_ns: to_monotonic(beat.emit_s),
        },
        period_ns: (beat.period_s * 1e9) as u64,
        index: beat.index,
        audio_origin_ns: to_monotonic(0.0),
        beats_ns,
    }
}

/// A remote tracker's beat as the log keeps it (audio seconds from its `audio_origin_ns`).
fn remote_beat(event: &BeatEvent) -> Beat {
    let audio_s = |ns: u64| (ns as f64 - event.audio_origin_ns as f64) / 1e9;
    Beat {
        time_s: audio_s(event.beats_ns[0]),
        emit_s: audio_s(event.stamp.monotonic_ns),
        period_s: event.period_ns as f64 / 1e9,
        confidence: f64::from(event.confidence),
        index: event.index,
    }
}

/// The robot stack as child processes, started by the library's supervisor and stopped (its
/// services cleaned up) when the dance ends, however it ends.
struct Stack {
    supervisor: Supervisor,
    bus: Bus,
    /// What the stack was started with: in real time, its `stats_dir` is where its processes
    /// write their loop statistics as they stop.
    config: StackConfig,
}

impl Stack {
    fn start(setup: &DanceSetup, realtime: bool) -> Result<Stack, DanceError> {
        let bus = Bus::new(&setup.prefix, "tactus-dance")?;
        let mut config = StackConfig {
            prefix: setup.prefix.clone(),
            model: setup.model.clone(),
            robot: setup.robot.clone(),
            ..StackConfig::default()
        };
        if realtime {
            config.clock = StackClock::Realtime;
            config.stats_dir = Some(std::env::temp_dir().join(format!(
                "tactus-dance-{}-{}-stats",
                std::process::id(),
                setup.prefix
            )));
        } else {
            config.clock = StackClock::Lockstep;
            config.robot.paused = true;
        }
        let supervisor = Supervisor::start(&setup.exe, &config, ChildOutput::Null)?;
        Ok(Stack {
            supervisor,
            bus,
            config,
        })
    }

    /// Stops the stack and reads how its loops kept time (in real time; what a process did
    /// not write, having crashed, is left out).
    fn finish(mut self) -> Vec<LoopLoad> {
        self.supervisor.stop();
        let loads = Role::START_ORDER
            .iter()
            .filter_map(|&role| self.config.stats_file(role))
            .filter_map(|file| ProcessStats::read(&file).ok())
            .map(|s| LoopLoad {
                process: s.process,
                cycles: s.rt.cycles,
                overruns: s.rt.overruns,
                late_p99_ms: s.rt.lateness.p99_us / 1000.0,
                late_max_ms: s.rt.lateness.max_us / 1000.0,
            })
            .collect();
        // The folder goes with the stack (its Drop).
        loads
    }
}

impl Drop for Stack {
    /// Stops the stack on every way out, errors included.
    fn drop(&mut self) {
        self.supervisor.stop();
        self.bus.cleanup_dead_nodes();
        if let Some(dir) = &self.config.stats_dir {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// Waits for the stack's first sample.
fn first_sample(samples: &Sub<SampleTopic>) -> Result<JointSample, DanceError> {
    wait_for(Duration::from_secs(20), || samples.next()).map_err(|e| match e {
        WaitError::Timeout(_) => DanceError::Stack(
            "the robot stack sent no samples within 20 s (run `tactus up` alone to see why)".into(),
        ),
        other => DanceError::Stack(format!("waiting for the robot stack: {other}")),
    })
}

/// The monotonic clock on the robot's ticks, from the samples' stamps. A sample is stamped
/// when the sampler runs, which a loaded host delays (by 10 ms and more) but never advances:
/// the least stamp-minus-tick of the recent samples is the tick's own time, and beats mapped
/// with it do not move with the sampler's lateness (the newest sample's alone put two robots'
/// aims at one beat 8 ms apart on a busy VM). Samples of the last 1–2 s count, so a robot that
/// restarts its ticks is followed within 2 s.
#[derive(Debug, Clone, Copy)]
struct TickClock {
    /// Least (stamp − tick·1 ms) \[ns\] in the window under way, and in the one before.
    current: i64,
    previous: i64,
    /// Samples seen in the window under way.
    seen: u32,
}

impl TickClock {
    /// Samples per window.
    const WINDOW: u32 = 1000;

    fn new(tick: u64, monotonic_ns: u64) -> TickClock {
        let offset = Self::offset(tick, monotonic_ns);
        TickClock {
            current: offset,
            previous: offset,
            seen: 1,
        }
    }

    fn offset(tick: u64, monotonic_ns: u64) -> i64 {
        monotonic_ns as i64 - (tick as i64).saturating_mul(1_000_000)
    }

    /// Takes a sample's tick and stamp.
    fn observe(&mut self, tick: u64, monotonic_ns: u64) {
        if self.seen >= Self::WINDOW {
            self.previous = self.current;
            self.current = i64::MAX;
            self.seen = 0;
        }
        self.current = self.current.min(Self::offset(tick, monotonic_ns));
        self.seen += 1;
    }

    /// The tick (fractional) at monotonic time `ns`.
    fn tick_at(&self, ns: u64) -> f64 {
        (ns as i64 - self.current.min(self.previous)) as f64 / 1e6
    }
}

/// Records what the conductor hears and decides, for the report, the MCAP file and the plot.
struct Log<'a> {
    run: DanceRun,
    recorder: Option<&'a mut Recorder>,
    on_event: &'a mut dyn FnMut(&DanceEvent<'_>),
    reported_moves: usize,
    arrivals_recorded: usize,
    /// Whether the interpolator answered a goal of the dance: one that restarts after that
    /// lost them.
    answered: bool,
}

impl Log<'_> {
    fn beat(&mut self, beat: &Beat, time_ns: u64) -> Result<(), DanceError> {
        let bpm = 60.0 / beat.period_s;
        self.run.beats.push((beat.time_s, beat.emit_s, bpm));
        if let Some(rec) = self.recorder.as_deref_mut() {
            rec.json(
                BEATS_TOPIC,
                time_ns,
                &serde_json::json!({"beat_s": beat.time_s, "emit_s": beat.emit_s, "bpm": bpm, "confidence": beat.confidence}),
            )?;
        }
        Ok(())
    }

    fn sample(&mut self, s: &JointSample, time_ns: u64) -> Result<(), DanceError> {
        if s.robot.tick.is_multiple_of(10) {
            self.run.trace.push((s.robot.tick as f64, s.position));
        }
        if let Some(rec) = self.recorder.as_deref_mut() {
            rec.joint_state(s, time_ns)?;
        }
        Ok(())
    }

    /// Reports new moves and arrivals.
    fn moves(&mut self, conductor: &Conductor, time_ns: u64) -> Result<(), DanceError> {
        let zero = self.run.audio_zero_tick;
        while self.reported_moves < conductor.moves().len() {
            let m = &conductor.moves()[self.reported_moves];
            (self.on_event)(&DanceEvent::Move(MoveEvent {
                number: self.reported_moves + 1,
                from: conductor.pose_name(m.from),
                to: conductor.pose_name(m.to),
                beat_s: (m.beat_tick - zero) / 1000.0,
                record: m,
            }));
            self.reported_moves += 1;
        }
        while self.arrivals_recorded < conductor.moves().len() {
            let m = &conductor.moves()[self.arrivals_recorded];
            let Some(arrival) = m.arrival_tick else { break };
            if let Some(rec) = self.recorder.as_deref_mut() {
                rec.json(
                    MOVES_TOPIC,
                    time_ns,
                    &serde_json::json!({
                        "from": conductor.pose_name(m.from), "to": conductor.pose_name(m.to),
                        "beat_s": (m.beat_tick - zero) / 1000.0, "bpm": m.bpm,
                        "arrival_s": (arrival as f64 - zero) / 1000.0,
                        "landing_error_ms": arrival as f64 - m.beat_tick,
                    }),
                )?;
            }
            self.arrivals_recorded += 1;
        }
        Ok(())
    }
}

fn new_log<'a>(
    recorder: Option<&'a mut Recorder>,
    on_event: &'a mut dyn FnMut(&DanceEvent<'_>),
    conductor: &Conductor,
    zero: f64,
) -> Log<'a> {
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
            longest_loop_gap_ms: None,
            stack_loops: Vec::new(),
        },
        recorder,
        on_event,
        reported_moves: 0,
        arrivals_recorded: 0,
        answered: false,
    }
}

/// Notes the rejections and aborts among the statuses of the goals `goals` sent (other clients' goals
/// are theirs).
fn drain_statuses(
    statuses: &Sub<StatusTopic>,
    goals: &Pub<GoalTopic>,
    log: &mut Log<'_>,
) -> Result<(), DanceError> {
    while let Some(s) = statuses.next()? {
        if s.is_restart() && log.answered {
            log.run.rejections.push(s.text().to_string());
        }
        if s.sender != goals.id() {
            continue;
        }
        log.answered = true;
        // A goal the interpolator refused, or gave up (its lease ran out: the dance's loop
        // stalled); replacing a goal by a re-timed one is the conductor's own doing.
        let replaced = s.reason == GoalReason::Replaced as u16;
        if s.goal_state() == GoalState::Rejected
            || (s.goal_state() == GoalState::Aborted && !replaced)
        {
            log.run
                .rejections
                .push(format!("goal {}: {}", s.goal_id, s.text()));
        }
    }
    Ok(())
}

/// Lockstep: audio time is the tick. Per 10-tick step: feed the tracker the audio up to the
/// step's end, grant the robot those ticks, give the conductor every sample (and the beats
/// committed by then) in order, and send its goals to take effect after the step.
fn run_lockstep(
    setup: &DanceSetup,
    mut source: Box<dyn AudioSource + Send>,
    mut conductor: Conductor,
    stack: &Stack,
    recorder: Option<&mut Recorder>,
    on_event: &mut dyn FnMut(&DanceEvent<'_>),
) -> Result<DanceRun, DanceError> {
    const STEP: u64 = 10;
    let bus = &stack.bus;
    let grants = bus.publisher::<ClockTopic>()?;
    let goals = bus.publisher::<GoalTopic>()?;
    let beats_out = bus.publisher::<BeatTopic>()?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let statuses = bus.subscriber::<StatusTopic>()?;
    let spec = source.spec();
    let mut tracker = BeatTracker::new(spec.rate, setup.tracker.clone())?;
    let first = first_sample(&samples)?;
    // The interpolator must be listening before a goal is worth sending.
    wait_for(Duration::from_secs(20), || {
        bus.subscriber_count::<GoalTopic>()
            .map(|n| (n > 0).then_some(()))
    })
    .map_err(|e| DanceError::Stack(format!("the interpolator did not come up: {e}")))?;
    let mut log = new_log(recorder, on_event, &conductor, first.robot.tick as f64);
    let zero = first.robot.tick;
    let limit_ticks = setup.duration_s.map(|d| (d * 1000.0) as u64);
    let mut block = Vec::new();
    let mut pending: VecDeque<Beat> = VecDeque::new();
    let mut outgoing: Vec<TrajectoryGoal> = Vec::new();
    let mut granted = zero;
    let mut audio_end: Option<u64> = None;
    log.sample(&first, 0)?;
    loop {
        if os::termination_requested() {
            return Err(DanceError::Interrupted);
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
                let s = wait_for(Duration::from_secs(20), || samples.next()).map_err(|e| {
                    DanceError::Stack(format!("the robot stack stopped sending samples: {e}"))
                })?;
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
            log.moves(&conductor, now_ns)?;
        }
        for g in outgoing.drain(..) {
            goals.send(&g)?;
        }
        drain_statuses(&statuses, &goals, &mut log)?;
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
/// publishes `BeatEvent`s (or, without a source, a bridge publishes a remote tracker's); the
/// conductor polls samples and beats every half millisecond.
fn run_realtime(
    setup: &DanceSetup,
    open_source: Option<SourceOpener>,
    mut conductor: Conductor,
    stack: &Stack,
    recorder: Option<&mut Recorder>,
    on_event: &mut dyn FnMut(&DanceEvent<'_>),
) -> Result<DanceRun, DanceError> {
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
    .map_err(|e| DanceError::Stack(format!("the interpolator did not come up: {e}")))?;
    // Beats with audio times, for the log (the bus carries them on the monotonic clock).
    let (beat_tx, beat_rx) = std::sync::mpsc::channel::<Beat>();
    let listener = match open_source {
        Some(open) => {
            let source = open().map_err(DanceError::Source)?;
            let tracker_config = setup.tracker.clone();
            let prefix = setup.prefix.clone();
            Some(
                std::thread::Builder::new()
                    .name("listen".into())
                    .spawn(move || -> Result<f64, DanceError> {
                        let mut source = source;
                        let bus = Bus::new(&prefix, "tactus-dance-listen")?;
                        let publisher = bus.publisher::<BeatTopic>()?;
                        let run = track::<DanceError>(
                            source.as_mut(),
                            tracker_config,
                            Keep::default(),
                            &mut |beat, src| {
                                let clock = |t: f64| src.monotonic_ns_at(t).unwrap_or(0);
                                publisher.send(&beat_event(beat, clock))?;
                                let _ = beat_tx.send(*beat);
                                Ok(())
                            },
                        )?;
                        Ok(run.duration_s)
                    })
                    .map_err(|e| {
                        DanceError::Stack(format!("starting the listening thread: {e}"))
                    })?,
            )
        }
        None => None,
    };
    let remote = listener.is_none();
    let remote_end = setup
        .duration_s
        .map(|d| first.robot.tick + (d * 1000.0) as u64);
    let mut last_beat_ns: Option<u64> = None;
    let mut beats_lost = false;
    let mut last_index: Option<u64> = None;
    // The newest sample's tick and stamp (1 tick = 1 ms); the monotonic clock mapped to
    // ticks by the earliest-stamped of the recent samples.
    let mut clock = (first.robot.tick, first.sampled.monotonic_ns);
    let mut ticks = TickClock::new(first.robot.tick, first.sampled.monotonic_ns);
    let stale_ns = conductor.stale_ticks() * 1e6;
    let mut log = new_log(recorder, on_event, &conductor, f64::NAN);
    let realtime_offset = tactus_ipc::clock::unix_minus_monotonic_ns();
    let mut ended_at: Option<u64> = None;
    let mut duration_s = 0.0;
    let mut listener = listener;
    let mut last_turn_ns = os::monotonic_ns();
    let mut longest_gap_ns = 0u64;
    loop {
        let turn_ns = os::monotonic_ns();
        longest_gap_ns = longest_gap_ns.max(turn_ns - last_turn_ns);
        last_turn_ns = turn_ns;
        if os::termination_requested() {
            conductor.stop();
            if ended_at.is_none() {
                ended_at = Some(clock.0);
            }
        }
        while let Some(event) = beats_in.next()? {
            if event.is_end_of_stream() {
                if remote && ended_at.is_none() {
                    conductor.stop();
                    ended_at = Some(clock.0);
                    (log.on_event)(&DanceEvent::MusicEnded);
                }
                continue;
            }
            if log.run.audio_zero_tick.is_nan() && event.audio_origin_ns > 0 {
                log.run.audio_zero_tick = ticks.tick_at(event.audio_origin_ns);
            }
            if let Some(grid) = BeatGrid::from_event(&event, |ns| ticks.tick_at(ns)) {
                conductor.on_beats(grid);
            }
            let now_ns = os::monotonic_ns();
            if beats_lost {
                beats_lost = false;
                let gap_s = last_beat_ns.map_or(0.0, |t| (now_ns - t) as f64 / 1e9);
                (log.on_event)(&DanceEvent::BeatsBack { gap_s });
            }
            last_beat_ns = Some(now_ns);
            if remote && last_index.is_none_or(|k| event.index > k) && event.count > 0 {
                last_index = Some(event.index);
                log.beat(
                    &remote_beat(&event),
                    clock.1.saturating_add_signed(realtime_offset),
                )?;
            }
        }
        if let Some(t) = last_beat_ns {
            let silent_ns = os::monotonic_ns().saturating_sub(t);
            if !beats_lost && ended_at.is_none() && silent_ns as f64 > stale_ns {
                beats_lost = true;
                (log.on_event)(&DanceEvent::BeatsLost {
                    silent_s: silent_ns as f64 / 1e9,
                });
            }
        }
        if remote_end.is_some_and(|end| clock.0 >= end) && ended_at.is_none() {
            conductor.stop();
            ended_at = Some(clock.0);
        }
        while let Ok(beat) = beat_rx.try_recv() {
            log.beat(&beat, clock.1.saturating_add_signed(realtime_offset))?;
        }
        while let Some(s) = samples.next()? {
            clock = (s.robot.tick, s.sampled.monotonic_ns);
            ticks.observe(s.robot.tick, s.sampled.monotonic_ns);
            // Three ticks of headroom for the goal to reach the interpolator on time.
            if let Some(goal) = conductor.on_sample(&s, s.robot.tick + 3) {
                goals.send(&goal)?;
            }
            let time_ns = s
                .sampled
                .monotonic_ns
                .saturating_add_signed(realtime_offset);
            log.sample(&s, time_ns)?;
            log.moves(&conductor, time_ns)?;
        }
        drain_statuses(&statuses, &goals, &mut log)?;
        if listener.as_ref().is_some_and(|l| l.is_finished()) {
            let handle = listener.take().expect("checked");
            duration_s = handle
                .join()
                .map_err(|_| DanceError::Stack("the listening thread panicked".into()))??;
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
    if remote {
        duration_s = (clock.0 as f64 - log.run.audio_zero_tick) / 1000.0;
    }
    log.run.duration_s = duration_s;
    log.run.moves = conductor.moves().to_vec();
    log.run.correction_ms = conductor.correction();
    log.run.longest_loop_gap_ms = Some(longest_gap_ns as f64 / 1e6);
    Ok(log.run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tick_clock_takes_the_least_late_stamp_and_follows_a_restart() {
        // Tick N is due at 5 s + N ms; the sampler stamps 0.2 ms late, every 7th 12 ms late.
        let due = |tick: u64| 5_000_000_000 + tick * 1_000_000;
        let late = |tick: u64| {
            if tick.is_multiple_of(7) {
                12_000_000
            } else {
                200_000
            }
        };
        let mut clock = TickClock::new(100, due(100) + late(100));
        for tick in 101..3000 {
            clock.observe(tick, due(tick) + late(tick));
            // Beats 1 s ahead map to their tick within the least lateness.
            let t = clock.tick_at(due(tick + 1000));
            assert!(
                (t - (tick + 1000) as f64 + 0.2).abs() < 1e-9,
                "{t} at {tick}"
            );
        }
        // Ticks start again from 0 (the robot restarted) 60 s on: within two windows the
        // old ticks' offset is forgotten.
        let due2 = |tick: u64| 65_000_000_000 + tick * 1_000_000;
        for tick in 0..2 * u64::from(TickClock::WINDOW) {
            clock.observe(tick, due2(tick) + 200_000);
        }
        let t = clock.tick_at(due2(5000));
        assert!((t - 5000.0 + 0.2).abs() < 1e-9, "{t}");
    }
}
