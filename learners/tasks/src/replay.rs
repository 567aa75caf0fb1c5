//! `tactus replay`: a learned task executed. The joint trajectory of the model folder goes to
//! the trajectory interpolator as timed waypoint goals (64 waypoints each, renewed before they
//! run out) and the gripper events as gripper goals, all keyed to the robot's ticks: on the
//! in-process lockstep stack with the simulated Baxter (deterministic), or over iceoryx2 to a
//! running stack. The report compares the executed gripper tip with the learned path and, for
//! a model learned from the simulated teacher, with the teacher's intended path.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use tactus_ipc::bus::{GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    ARM_JOINTS, Bus, GoalKind, GoalWaypoint, JointSample, MAX_WAYPOINTS, NUM_JOINTS, Side,
    TrajectoryGoal, arm_bits,
};
use tactus_learners::metrics::{distance_to_path, path_rmse};
use tactus_record::{RecordedSample, Recorder};
use tactus_rt::InterpConfig;
use tactus_rt::plan::slowdown_to_fit;
use tactus_rt::stack::LockstepStack;
use tactus_sim::teacher::{GripperEvent as TeacherEvent, TaskPath};
use tactus_sim::{BaxterModel, NEUTRAL, RobotConfig, SimBaxter, Tool};

use crate::model::{EventError, ModelDir, read_model_dir};
use crate::{TaskError, hand_poses};

/// How to replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// Time between the waypoints sent to the interpolator \[ms\] (1 … 1000).
    pub waypoint_ms: u64,
    /// Run this many times slower than demonstrated (default: as fast as the limits allow
    /// with 30 % to spare, never faster than demonstrated).
    pub slowdown: Option<f64>,
    /// Replay on the running stack with this prefix instead of the built-in simulation.
    pub stack: Option<String>,
    /// Seed of the built-in simulation's sensors.
    pub seed: u64,
    /// Record every sample (MCAP, as `tactus capture` writes).
    pub record: Option<PathBuf>,
    /// Replace an existing recording at `record` (else it is an error).
    pub replace_record: bool,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            waypoint_ms: 200,
            slowdown: None,
            stack: None,
            seed: 1,
            record: None,
            replace_record: false,
        }
    }
}

/// One arm's executed path against the teacher's intended one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VsIntended {
    /// The teacher's task.
    pub task: String,
    /// RMSE of the executed gripper tip to the intended path \[m\].
    pub path_rmse_m: f64,
    /// Largest distance \[m\].
    pub path_max_m: f64,
    /// Whether the gripper moved as the task does, in order.
    pub events_in_order: bool,
    /// Each grasp/release point's distance \[m\].
    pub grasp_release: Vec<EventError>,
}

/// One arm of a replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmReplay {
    /// "left" or "right".
    pub arm: String,
    /// Executed samples compared.
    pub samples: usize,
    /// RMSE to the learned path at the same time \[m\].
    pub vs_learned_same_time_rmse_m: f64,
    /// RMSE to the learned path anywhere along it \[m\].
    pub vs_learned_path_rmse_m: f64,
    /// Against the teacher's intended path (models learned from the simulated teacher).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vs_intended: Option<VsIntended>,
}

/// The replay report (`tactus replay --report`, `--json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// The model folder.
    pub model: String,
    /// Learned duration \[s\].
    pub duration_s: f64,
    /// Waypoint spacing \[ms\].
    pub waypoint_ms: u64,
    /// How much slower than learned it ran.
    pub slowdown: f64,
    /// Executed duration \[s\].
    pub executed_s: f64,
    /// Tick at which the learned trajectory started.
    pub start_tick: u64,
    /// Gripper goals sent.
    pub gripper_commands: usize,
    /// Goals the interpolator rejected or aborted (other than replaced), with the reason.
    pub goals_rejected: Vec<String>,
    /// Motions the stack had to take up again (a stall of the machine, the robot holding the
    /// arm, a command the robot refused), as the interpolator reported them: each can bend the
    /// executed path away from the learned one.
    pub disturbances: Vec<String>,
    /// Per learned arm.
    pub arms: Vec<ArmReplay>,
}

/// What one replay did: the executed gripper-tip positions per learned arm and the ticks of
/// the trajectory's start.
struct Executed {
    start_tick: u64,
    tips: Vec<Vec<Vec<f64>>>,
    /// Onsets of gripper motion: arm, closing, index into `tips`.
    gripper_onsets: Vec<(Side, bool, usize)>,
    /// For each executed tick, the learned sample it should match.
    learned_index: Vec<usize>,
    slowdown: f64,
    goals_rejected: Vec<String>,
    disturbances: Vec<String>,
}

/// Replays the model folder `model_dir` with `robot_model` (and `robot` for the built-in
/// simulation's settings) and returns the report (also when the interpolator rejected goals:
/// they are listed in it). Warnings (a slowdown below what the limits need) go to `warn`.
pub fn replay(
    model_dir: &Path,
    model: &BaxterModel,
    robot: &RobotConfig,
    options: &ReplayOptions,
    warn: &mut dyn FnMut(&str),
) -> Result<ReplayReport, TaskError> {
    if !(1..=1000).contains(&options.waypoint_ms) {
        return Err(TaskError::Replay(format!(
            "--waypoint-ms {} must be 1 … 1000",
            options.waypoint_ms
        )));
    }
    let m = read_model_dir(model_dir)?;
    let interp_config = InterpConfig::new(model.arm_limits(robot));
    let rate = (m.times.len() - 1) as f64 / m.times[m.times.len() - 1];
    let every = ((0.05 * rate).round() as usize).max(1);
    let needed = m
        .arms
        .iter()
        .map(|side| {
            let o = side.joint_offset();
            let path: Vec<[f64; ARM_JOINTS]> = m
                .joints
                .iter()
                .step_by(every)
                .map(|q| std::array::from_fn(|j| q[o + j]))
                .collect();
            slowdown_to_fit(
                &path,
                every as f64 / rate,
                &interp_config.limits[side.index()],
                0.7,
            )
        })
        .fold(1.0, f64::max);
    let slowdown = match options.slowdown {
        Some(s) if s.is_finite() && s > 0.0 => {
            if s < needed {
                warn(&format!(
                    "--slowdown {s} is below the {needed:.2} the limits need; \
                     the robot will lag behind the learned timing"
                ));
            }
            s
        }
        Some(s) => {
            return Err(TaskError::Replay(format!(
                "--slowdown {s} must be a positive number"
            )));
        }
        None => needed,
    };
    let mut recorder = match &options.record {
        Some(path) => {
            let info = BTreeMap::from([
                (
                    "source".to_string(),
                    format!("tactus replay {}", model_dir.display()),
                ),
                ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ]);
            Some(
                Recorder::create(
                    path,
                    tactus_ipc::joint_names().to_vec(),
                    &[],
                    options.replace_record,
                )?
                .with_samples(&info)?,
            )
        }
        None => None,
    };
    let mut schedule = Schedule {
        m: &m,
        model,
        slowdown,
        step_ticks: options.waypoint_ms,
        duration_ticks: (m.times[m.times.len() - 1] * slowdown * 1000.0).round() as u64,
        rate,
        goal_id: 1,
        first_tick: None,
        phase_start: None,
        settled_since: None,
        next_chunk: 0,
        start: StartMove::default(),
        events_sent: 0,
        last_gripper: None,
        gripper_motion: [None; 2],
        exec: Executed {
            start_tick: 0,
            tips: vec![Vec::new(); m.arms.len()],
            gripper_onsets: Vec::new(),
            learned_index: Vec::new(),
            slowdown,
            goals_rejected: Vec::new(),
            disturbances: Vec::new(),
        },
    };
    let mut record = |sample: &JointSample| -> Result<(), TaskError> {
        if let Some(rec) = recorder.as_mut() {
            rec.sample(
                &RecordedSample {
                    sample: *sample,
                    hands: hand_poses(model, sample),
                },
                sample.robot.tick * 1_000_000,
            )?;
        }
        Ok(())
    };
    let mut interrupted = false;
    let driven = (|| -> Result<(), TaskError> {
        match &options.stack {
            None => {
                let sim = SimBaxter::with_pose(
                    model.clone(),
                    robot.clone(),
                    options.seed,
                    [NEUTRAL, NEUTRAL],
                );
                let mut stack = LockstepStack::new(sim, interp_config)?;
                loop {
                    let sample = *stack.sample();
                    let (goals, done) = schedule.on_sample(&sample)?;
                    record(&sample)?;
                    if done {
                        break;
                    }
                    stack.step(&goals)?;
                    while let Some(status) = stack.pop_status() {
                        schedule.status(&status);
                    }
                    if tactus_rt::os::termination_requested() {
                        interrupted = true;
                        break;
                    }
                }
            }
            Some(prefix) => {
                let bus = Bus::new(prefix, &format!("tactus-replay-{}", std::process::id()))?;
                let goals_out = bus.publisher::<GoalTopic>()?;
                let samples = bus.subscriber::<SampleTopic>()?;
                let statuses = bus.subscriber::<StatusTopic>()?;
                let mut last_sample = std::time::Instant::now();
                let mut last_listener_check = std::time::Instant::now();
                // Whether the stack was ever seen: one that never ran is not one whose
                // interpolator died.
                let (mut heard_samples, mut heard_interpolator) = (false, false);
                let mut lease = Lease::default();
                'run: loop {
                    let mut got = false;
                    while let Some(sample) = samples.next()? {
                        got = true;
                        let (goals, done) = schedule.on_sample(&sample)?;
                        record(&sample)?;
                        for g in &goals {
                            goals_out.send(&lease.sending(g))?;
                        }
                        if done {
                            break 'run;
                        }
                    }
                    if let Some(keep) = lease.renewal() {
                        goals_out.send(&keep)?;
                    }
                    while let Some(status) = statuses.next()? {
                        if status.is_restart() && schedule.start.heard {
                            return Err(TaskError::Replay(format!(
                                "the interpolator of stack {prefix:?} restarted mid-replay (see \
                             `tactus up`'s output): the goals it had were lost and the arm \
                             stopped; replay again from the start"
                            )));
                        }
                        if status.sender == goals_out.id() {
                            schedule.status(&status);
                        }
                    }
                    if got {
                        heard_samples = true;
                        last_sample = std::time::Instant::now();
                    } else if last_sample.elapsed() > std::time::Duration::from_secs(5) {
                        return Err(TaskError::Replay(format!(
                            "no samples from stack {prefix:?} for 5 s: is `tactus up --realtime \
                         --prefix {prefix}` running?"
                        )));
                    }
                    if tactus_rt::os::termination_requested() {
                        // Stop the arm now rather than when the lease runs out.
                        if let Some(cancel) = lease.cancel() {
                            goals_out.send(&cancel)?;
                        }
                        interrupted = true;
                        break 'run;
                    }
                    // An interpolator that died leaves the robot holding while samples still
                    // flow: say so instead of reporting a replay that never moved.
                    if last_listener_check.elapsed() > std::time::Duration::from_millis(500) {
                        last_listener_check = std::time::Instant::now();
                        bus.cleanup_dead_nodes();
                        if bus.subscriber_count::<GoalTopic>()? > 0 {
                            heard_interpolator = true;
                        } else if heard_interpolator {
                            return Err(TaskError::Replay(format!(
                                "the interpolator of stack {prefix:?} stopped taking goals (did it \
                             die? see `tactus up`'s output); the robot holds where it is"
                            )));
                        } else if heard_samples {
                            return Err(TaskError::Replay(format!(
                                "stack {prefix:?} has no interpolator taking goals (see `tactus \
                             up`'s output); nothing was sent"
                            )));
                        } else {
                            return Err(TaskError::Replay(format!(
                                "no stack {prefix:?} is running (no samples, nothing takes its \
                             goals): is `tactus up --realtime --prefix {prefix}` running?"
                            )));
                        }
                    }
                    std::thread::sleep(std::time::Duration::from_micros(500));
                }
            }
        }
        Ok(())
    })();
    if let Err(e) = driven {
        // A replay that failed before the robot was heard (no such stack) leaves no empty
        // recording behind; one that failed later keeps what it recorded, partial.
        if let Some(rec) = recorder {
            rec.abandon()?;
        }
        return Err(e);
    }
    // Interrupted too: what was recorded until then is a complete recording.
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    if interrupted {
        return Err(TaskError::Interrupted);
    }
    Ok(report_of(
        model_dir,
        options.waypoint_ms,
        &m,
        &schedule.exec,
    ))
}

fn report_of(model_dir: &Path, waypoint_ms: u64, m: &ModelDir, exec: &Executed) -> ReplayReport {
    let arms = m
        .arms
        .iter()
        .enumerate()
        .map(|(a, side)| {
            let learned: Vec<Vec<f64>> = m
                .hands
                .iter()
                .map(|h| h[8 * a..8 * a + 3].to_vec())
                .collect();
            let tips = &exec.tips[a];
            let matched: Vec<Vec<f64>> = exec.learned_index[..tips.len()]
                .iter()
                .map(|&i| learned[i].clone())
                .collect();
            let coarse: Vec<Vec<f64>> = learned.iter().step_by(10).cloned().collect();
            let vs_intended = m.teacher_task.and_then(|task| {
                let path = TaskPath::of(task);
                let intended: Vec<Vec<f64>> = path.waypoints[side.index()]
                    .iter()
                    .map(|w| w.position.iter().copied().collect())
                    .collect();
                if intended.is_empty() {
                    return None;
                }
                let events: Vec<_> = path.waypoints[side.index()]
                    .iter()
                    .filter(|w| w.event != TeacherEvent::None)
                    .collect();
                let onsets: Vec<_> = exec
                    .gripper_onsets
                    .iter()
                    .filter(|o| o.0 == *side)
                    .collect();
                let grasp_release = onsets
                    .iter()
                    .zip(&events)
                    .map(|(o, w)| {
                        let q = &tips[o.2.min(tips.len() - 1)];
                        EventError {
                            event: if o.1 { "grasp" } else { "release" }.to_string(),
                            intended: None,
                            time_s: None,
                            error_m: (0..3)
                                .map(|k| (q[k] - w.position[k]).powi(2))
                                .sum::<f64>()
                                .sqrt(),
                        }
                    })
                    .collect();
                Some(VsIntended {
                    task: task.name().to_string(),
                    path_rmse_m: path_rmse(tips, &intended),
                    path_max_m: tips
                        .iter()
                        .map(|q| distance_to_path(q, &intended))
                        .fold(0.0, f64::max),
                    events_in_order: onsets.len() == events.len()
                        && onsets
                            .iter()
                            .zip(&events)
                            .all(|(o, w)| o.1 == (w.event == TeacherEvent::Grasp)),
                    grasp_release,
                })
            });
            ArmReplay {
                arm: side.name().to_string(),
                samples: tips.len(),
                vs_learned_same_time_rmse_m: tactus_learners::metrics::rmse(tips, &matched),
                vs_learned_path_rmse_m: path_rmse(tips, &coarse),
                vs_intended,
            }
        })
        .collect();
    let duration_s = m.times[m.times.len() - 1];
    ReplayReport {
        model: model_dir.display().to_string(),
        duration_s,
        waypoint_ms,
        slowdown: exec.slowdown,
        executed_s: duration_s * exec.slowdown,
        start_tick: exec.start_tick,
        gripper_commands: m.events.len(),
        goals_rejected: exec.goals_rejected.clone(),
        disturbances: exec.disturbances.clone(),
        arms,
    }
}

/// The lease of a replay's motion goals on a running stack \[ticks\]: if this process dies or
/// hangs for a second, the interpolator stops the arm within its limits.
const REPLAY_LEASE_TICKS: u32 = 1000;

/// Keeps the lease of the motion goal in progress on a running stack: every motion goal sent
/// carries the lease, a keep-alive goes out every 100 ms, and a cancel when interrupted.
#[derive(Default)]
struct Lease {
    /// The newest motion goal sent (it replaced those before it) and its arms.
    motion: Option<(u64, u8)>,
    renewed: Option<std::time::Instant>,
}

impl Lease {
    /// `goal` as it is sent: a motion goal with the lease (and remembered for renewal).
    fn sending(&mut self, goal: &TrajectoryGoal) -> TrajectoryGoal {
        let mut g = *goal;
        if matches!(
            GoalKind::from_u8(g.kind),
            Some(GoalKind::Target | GoalKind::Waypoints)
        ) {
            g.lease_ticks = REPLAY_LEASE_TICKS;
            self.motion = Some((g.goal_id, g.arms));
            self.renewed = Some(std::time::Instant::now());
        }
        g
    }

    /// The keep-alive due now, if any.
    fn renewal(&mut self) -> Option<TrajectoryGoal> {
        let (id, arms) = self.motion?;
        let due = self
            .renewed
            .is_none_or(|t| t.elapsed() >= std::time::Duration::from_millis(100));
        due.then(|| {
            self.renewed = Some(std::time::Instant::now());
            let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, id);
            keep.arms = arms;
            keep
        })
    }

    /// The cancel of the motion in progress, if any.
    fn cancel(&self) -> Option<TrajectoryGoal> {
        let (id, arms) = self.motion?;
        let mut cancel = TrajectoryGoal::empty(GoalKind::Cancel, id);
        cancel.arms = arms;
        Some(cancel)
    }
}

/// Ticks without a change after which a gripper counts as standing still \[ms\]: five of a
/// 100 Hz robot's state periods.
const GRIPPER_STILL_TICKS: u64 = 50;

/// Whether `status` ends its goal unreached: rejected, or aborted other than by a newer goal
/// replacing it.
fn refused_or_aborted(status: &tactus_ipc::GoalStatus) -> bool {
    match status.goal_state() {
        tactus_ipc::GoalState::Rejected => true,
        tactus_ipc::GoalState::Aborted => {
            tactus_ipc::GoalReason::from_u16(status.reason) != tactus_ipc::GoalReason::Replaced
        }
        _ => false,
    }
}

/// `goal N: its text`, as the report lists it.
fn described(status: &tactus_ipc::GoalStatus) -> String {
    format!("goal {}: {}", status.goal_id, status.text())
}

/// Ticks after which the move to the start posture is sent again while unanswered (200 ms).
const START_RESEND_TICKS: u64 = 200;

/// The move to the learned start posture, sent again every [`START_RESEND_TICKS`] until the
/// interpolator answers for it (over iceoryx2 a message sent before the connection is made is
/// lost, and a stack just started refuses goals until its first robot sample).
#[derive(Debug, Default)]
struct StartMove {
    /// Its goal id (0 until sent).
    id: u64,
    /// The tick it was last sent at.
    sent_tick: Option<u64>,
    /// Whether the interpolator answered for it (any status but a "no sample yet" refusal).
    heard: bool,
    /// The interpolator's reason, when it refused or aborted the move for good.
    refused: Option<String>,
}

impl StartMove {
    /// Whether to send it (again) at `tick`.
    fn due(&self, tick: u64) -> bool {
        !self.heard
            && self
                .sent_tick
                .is_none_or(|sent| tick >= sent + START_RESEND_TICKS)
    }

    /// Takes a status of the interpolator; `false` for a refusal of this move that is not
    /// final (no robot sample yet: sent again when due), which is no answer and no rejection.
    fn status(&mut self, status: &tactus_ipc::GoalStatus) -> bool {
        if self.id == 0 || status.goal_id != self.id {
            return true;
        }
        if status.goal_state() == tactus_ipc::GoalState::Rejected
            && tactus_ipc::GoalReason::from_u16(status.reason)
                == tactus_ipc::GoalReason::NoSampleYet
        {
            return false;
        }
        self.heard = true;
        if refused_or_aborted(status) {
            self.refused = Some(described(status));
        }
        true
    }
}

/// What to send when: the move to the start posture, then the learned trajectory as timed
/// waypoint goals renewed half-way and the gripper events as gripper goals, all keyed to the
/// robot's ticks, so the same schedule drives the in-process sim and a running stack.
struct Schedule<'a> {
    m: &'a ModelDir,
    model: &'a BaxterModel,
    slowdown: f64,
    step_ticks: u64,
    duration_ticks: u64,
    rate: f64,
    goal_id: u64,
    first_tick: Option<u64>,
    phase_start: Option<u64>,
    settled_since: Option<u64>,
    next_chunk: u64,
    start: StartMove,
    events_sent: usize,
    last_gripper: Option<[f64; 2]>,
    /// Per gripper: the tick of its last change of opening, and whether it was closing.
    gripper_motion: [Option<(u64, bool)>; 2],
    exec: Executed,
}

impl Schedule<'_> {
    fn next_id(&mut self) -> u64 {
        self.goal_id += 1;
        self.goal_id
    }

    /// The learned sample that execution tick `t` (from the trajectory's start) plays.
    fn learned_index(&self, t: u64) -> usize {
        (((t as f64 / 1000.0 / self.slowdown) * self.rate).round() as usize)
            .min(self.m.times.len() - 1)
    }

    /// Takes one robot sample; returns the goals to send now, and whether the replay is over.
    fn on_sample(&mut self, s: &JointSample) -> Result<(Vec<TrajectoryGoal>, bool), TaskError> {
        let tick = s.robot.tick;
        let first = *self.first_tick.get_or_insert(tick);
        let start = self.m.joints[0];
        let mut goals = Vec::new();
        let Some(t0) = self.phase_start else {
            if let Some(why) = &self.start.refused {
                return Err(TaskError::Replay(format!(
                    "the interpolator refused the move to the learned start posture: {why}"
                )));
            }
            if self.start.due(tick) {
                if tick == first {
                    self.start.id = self.next_id();
                }
                let mut g = TrajectoryGoal::empty(GoalKind::Target, self.start.id);
                for side in Side::BOTH {
                    let o = side.joint_offset();
                    // In the future even after the trip over the bus; the limits make it late.
                    g.add_target(side, std::array::from_fn(|j| start[o + j]), tick + 100);
                }
                goals.push(g);
                self.start.sent_tick = Some(tick);
                return Ok((goals, false));
            }
            let close = (0..NUM_JOINTS)
                .all(|j| (s.position[j] - start[j]).abs() < 0.01 && s.velocity[j].abs() < 0.05);
            self.settled_since = match (close, self.settled_since) {
                (true, None) => Some(tick),
                (true, since) => since,
                (false, _) => None,
            };
            if self.settled_since.is_some_and(|since| tick >= since + 500) {
                self.phase_start = Some(tick);
                self.exec.start_tick = tick;
            } else if tick > first + 30_000 {
                return Err(TaskError::Replay(
                    "the robot did not reach the learned start posture within 30 s".into(),
                ));
            }
            return Ok((goals, false));
        };
        let elapsed = tick - t0;
        // Each gripper event 200 ms ahead, applied at its own tick.
        while let Some(&(time, side, closes)) = self.m.events.get(self.events_sent) {
            let at = (time * self.slowdown * 1000.0).round() as u64;
            if at > elapsed + 200 {
                break;
            }
            let mut g = TrajectoryGoal::empty(GoalKind::Gripper, self.next_id());
            g.arms = arm_bits::of(side);
            g.target[side.index()][0] = if closes { 0.0 } else { 100.0 };
            g.apply_tick = t0 + at;
            goals.push(g);
            self.events_sent += 1;
        }
        if elapsed >= self.next_chunk && self.next_chunk <= self.duration_ticks {
            // Waypoints from the next step on, through at most 64 steps; renewed half-way so
            // the interpolator never runs out.
            let mut g = TrajectoryGoal::empty(GoalKind::Waypoints, self.next_id());
            g.arms = self
                .m
                .arms
                .iter()
                .fold(0u8, |b, side| b | arm_bits::of(*side));
            let mut count = 0;
            let mut at = (elapsed / self.step_ticks + 1) * self.step_ticks;
            while count < MAX_WAYPOINTS && at <= self.duration_ticks + self.step_ticks {
                let clamped = at.min(self.duration_ticks);
                g.waypoints[count] = GoalWaypoint {
                    tick: t0 + clamped,
                    position: self.m.joints[self.learned_index(clamped)],
                };
                count += 1;
                if clamped == self.duration_ticks {
                    break;
                }
                at += self.step_ticks;
            }
            g.waypoint_count = count as u32;
            goals.push(g);
            self.next_chunk = elapsed + self.step_ticks * (MAX_WAYPOINTS as u64 / 2);
        }
        if elapsed <= self.duration_ticks {
            for (a, side) in self.m.arms.iter().enumerate() {
                let f = self
                    .model
                    .arm(*side)
                    .fk(&s.arm_position(*side), Tool::Gripper);
                self.exec.tips[a].push(vec![f.pos.x, f.pos.y, f.pos.z]);
            }
            self.exec.learned_index.push(self.learned_index(elapsed));
        }
        let last = self.last_gripper.unwrap_or(s.gripper);
        for side in Side::BOTH {
            let i = side.index();
            if (s.gripper[i] - last[i]).abs() <= 1e-6 {
                continue;
            }
            let closing = s.gripper[i] < last[i];
            // A robot reporting at 100 Hz moves its gripper in steps 10 ms apart: one motion
            // is every change until the gripper stands still or turns.
            let onset = self.gripper_motion[i].is_none_or(|(at, was_closing)| {
                tick > at + GRIPPER_STILL_TICKS || closing != was_closing
            });
            if onset {
                let index = (elapsed as usize).min(self.exec.tips[0].len().saturating_sub(1));
                self.exec.gripper_onsets.push((side, closing, index));
            }
            self.gripper_motion[i] = Some((tick, closing));
        }
        self.last_gripper = Some(s.gripper);
        Ok((goals, elapsed > self.duration_ticks + 1000))
    }

    /// Notes a status of the interpolator (rejections and aborts other than replacement, and
    /// motions taken up again).
    fn status(&mut self, status: &tactus_ipc::GoalStatus) {
        if !self.start.status(status) {
            return;
        }
        if refused_or_aborted(status) {
            self.exec.goals_rejected.push(described(status));
        } else if tactus_ipc::GoalReason::from_u16(status.reason) == tactus_ipc::GoalReason::Resumed
        {
            self.exec.disturbances.push(described(status));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_ipc::{GoalReason, GoalState, GoalStatus, Stamp};

    fn status(id: u64, state: GoalState, reason: GoalReason, text: &str) -> GoalStatus {
        GoalStatus::new(id, state, reason, Stamp::default(), text)
    }

    /// The start move sent at tick 0 as goal 2.
    fn sent() -> StartMove {
        let mut start = StartMove::default();
        assert!(start.due(0));
        start.id = 2;
        start.sent_tick = Some(0);
        start
    }

    #[test]
    fn the_start_move_is_sent_again_until_answered_and_a_no_sample_refusal_is_no_answer() {
        let mut start = sent();
        assert!(!start.due(199));
        assert!(start.due(200));
        // A stack just started refuses it for want of a robot sample: sent again when due,
        // not listed as a rejection, not a refusal for good.
        let early = status(
            2,
            GoalState::Rejected,
            GoalReason::NoSampleYet,
            "no sample yet",
        );
        assert!(!start.status(&early));
        assert!(start.due(200));
        assert_eq!(start.refused, None);
        start.sent_tick = Some(200);
        // Another goal's status says nothing of it.
        assert!(start.status(&status(3, GoalState::Active, GoalReason::None, "moving")));
        assert!(start.due(400));
        assert!(start.status(&status(2, GoalState::Active, GoalReason::None, "moving")));
        assert!(!start.due(400));
        assert_eq!(start.refused, None);
        // A copy sent before the answer replacing the first is no refusal either.
        assert!(start.status(&status(
            2,
            GoalState::Aborted,
            GoalReason::Replaced,
            "replaced"
        )));
        assert_eq!(start.refused, None);
    }

    #[test]
    fn a_start_move_refused_for_good_is_named_at_once() {
        let mut start = sent();
        let refusal = status(
            2,
            GoalState::Rejected,
            GoalReason::RobotNotReady,
            "the robot is disabled",
        );
        assert!(start.status(&refusal));
        assert!(!start.due(1000), "not sent again");
        assert_eq!(
            start.refused.as_deref(),
            Some("goal 2: the robot is disabled")
        );
        let mut aborted = sent();
        aborted.status(&status(
            2,
            GoalState::Aborted,
            GoalReason::SamplesStale,
            "samples stopped",
        ));
        assert_eq!(aborted.refused.as_deref(), Some("goal 2: samples stopped"));
    }
}
