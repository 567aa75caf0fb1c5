//! What the view makes of the stack's messages, without any I/O: which samples become joint
//! states and tool frames (downsampled on the robot's tick grid), beats, moves with their
//! landing error, each loop's timing per window, and log lines for faults and goal statuses.
//! The server ([`crate::server`]) only feeds messages in and sends what comes out.

use std::collections::VecDeque;

use foxglove::schemas::{FrameTransforms, Log, log::Level};
use serde::Serialize;
use tactus_ipc::{
    BeatEvent, GoalKind, GoalReason, GoalState, GoalStatus, JointCommand, JointSample, NUM_JOINTS,
    Side, Stamp, TrajectoryGoal, arm_bits, fault,
};
use tactus_record::HandPose;
use tactus_record::channels::{timestamp, tool_frame, tool_transforms};
use tactus_sim::{BaxterModel, Tool};

/// How the stack's stamps become the Unix times Foxglove shows: in real time a stamp's
/// `CLOCK_MONOTONIC` time plus the offset measured when the view started; in lockstep (no
/// monotonic time in the stamps) the view's start plus the tick in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeBase {
    /// Unix time minus monotonic time \[ns\].
    pub monotonic_to_unix_ns: i128,
    /// Unix time of lockstep tick 0 \[ns\].
    pub lockstep_origin_unix_ns: u64,
}

impl TimeBase {
    /// The Unix time of `stamp` \[ns\].
    pub fn unix_ns(&self, stamp: &Stamp) -> u64 {
        if stamp.monotonic_ns > 0 {
            (stamp.monotonic_ns as i128 + self.monotonic_to_unix_ns).max(0) as u64
        } else {
            self.lockstep_origin_unix_ns + stamp.tick * tactus_ipc::TICK_NS
        }
    }
}

/// Seconds of `stamp` on the stack's own clock (monotonic, or ticks in lockstep).
pub fn stack_seconds(stamp: &Stamp) -> f64 {
    if stamp.monotonic_ns > 0 {
        stamp.monotonic_ns as f64 * 1e-9
    } else {
        stamp.tick as f64 * tactus_ipc::TICK_S
    }
}

/// Seconds of a time in nanoseconds on the stack's clock (a beat time: monotonic ns, or tick
/// × 1 ms in lockstep, which is the same number).
fn ns_seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// Ticks per timing window (0.1 s).
pub const LOOP_WINDOW_TICKS: u64 = 100;

/// One process's loop timing over a window, as [`tactus_record::channels::LOOP_SCHEMA`] says.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopReport {
    /// `robot`, `sampler` or `interp`.
    pub process: &'static str,
    /// The window's length \[s\] on the tick clock.
    pub window_s: f64,
    /// Ticks with a message in the window.
    pub ticks: u64,
    /// Ticks of the window without one (the loop did not run or its message was lost).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub missed_ticks: Option<u64>,
    /// Median lateness against the process's best tick so far \[µs\] (real time only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lateness_us_p50: Option<f64>,
    /// Largest lateness in the window \[µs\].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lateness_us_max: Option<f64>,
}

/// A loop's timing as its messages' stamps show it. Lateness is measured against the loop's
/// own best tick (the smallest `monotonic − tick × 1 ms` seen), since the stamps do not say
/// when tick 0 was due: it is the wake-up lateness up to a constant the best tick absorbs.
#[derive(Debug)]
pub struct LoopTiming {
    process: &'static str,
    count_missed: bool,
    best_offset_ns: Option<i64>,
    lateness_ns: Vec<u64>,
    window_start: Option<u64>,
    last_tick: Option<u64>,
    ticks: u64,
    missed: u64,
}

impl LoopTiming {
    /// The timing of `process`; `count_missed`: whether a gap in its ticks is its own miss.
    pub fn new(process: &'static str, count_missed: bool) -> LoopTiming {
        LoopTiming {
            process,
            count_missed,
            best_offset_ns: None,
            lateness_ns: Vec::with_capacity(LOOP_WINDOW_TICKS as usize),
            window_start: None,
            last_tick: None,
            ticks: 0,
            missed: 0,
        }
    }

    /// Takes the stamp of the process's message for one tick; returns the report of the
    /// window that this tick closed, if it closed one.
    pub fn add(&mut self, stamp: &Stamp) -> Option<LoopReport> {
        let tick = stamp.tick;
        if self.last_tick.is_some_and(|last| tick <= last) {
            // A repeated or older tick (a restarted process): start over.
            if self.last_tick.is_some_and(|last| tick < last) {
                *self = LoopTiming::new(self.process, self.count_missed);
            } else {
                return None;
            }
        }
        let mut report = None;
        let start = *self.window_start.get_or_insert(tick);
        if tick >= start + LOOP_WINDOW_TICKS {
            report = Some(self.report());
            self.window_start = Some(tick - (tick - start) % LOOP_WINDOW_TICKS);
            self.ticks = 0;
            self.missed = 0;
            self.lateness_ns.clear();
        }
        if let Some(last) = self.last_tick {
            self.missed += tick - last - 1;
        }
        self.last_tick = Some(tick);
        self.ticks += 1;
        if stamp.monotonic_ns > 0 {
            let offset = stamp.monotonic_ns as i64 - (tick * tactus_ipc::TICK_NS) as i64;
            let best = self.best_offset_ns.map_or(offset, |b| b.min(offset));
            self.best_offset_ns = Some(best);
            self.lateness_ns.push((offset - best) as u64);
        }
        report
    }

    fn report(&mut self) -> LoopReport {
        let (p50, max) = if self.lateness_ns.is_empty() {
            (None, None)
        } else {
            self.lateness_ns.sort_unstable();
            let n = self.lateness_ns.len();
            (
                Some(self.lateness_ns[n / 2] as f64 * 1e-3),
                Some(self.lateness_ns[n - 1] as f64 * 1e-3),
            )
        };
        LoopReport {
            process: self.process,
            window_s: LOOP_WINDOW_TICKS as f64 * tactus_ipc::TICK_S,
            ticks: self.ticks,
            missed_ticks: self.count_missed.then_some(self.missed),
            lateness_us_p50: p50,
            lateness_us_max: max,
        }
    }
}

/// A beat as [`tactus_record::channels::BEAT_SCHEMA`] says, on the stack's clock.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BeatReport {
    /// The committed beat \[s\].
    pub beat_s: f64,
    /// When the tracker said it \[s\].
    pub emit_s: f64,
    /// Tempo \[BPM\].
    pub bpm: f64,
    /// The tracker's confidence, 0 … 1.
    pub confidence: f64,
    /// The beat's number since the stream started.
    pub index: u64,
}

/// A timed target goal that arrived, as [`tactus_record::channels::MOVE_SCHEMA`] says.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MoveReport {
    /// The sender's goal id.
    pub goal_id: u64,
    /// Target angles \[rad\], left s0 … w2 then right (the arms it did not drive: 0).
    pub target: Vec<f64>,
    /// The tick it was aimed at (a beat, for a dance) \[s\].
    pub beat_s: f64,
    /// The tempo when it arrived \[BPM\] (absent before any beat).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bpm: Option<f64>,
    /// When the interpolator said it arrived \[s\].
    pub arrival_s: f64,
    /// Arrival − aim \[ms\].
    pub landing_error_ms: f64,
}

/// Target goals waiting for their arrival, at most [`MoveBook::CAPACITY`] (the oldest
/// forgotten), so that a sender that never hears back cannot grow the view.
#[derive(Debug, Default)]
struct MoveBook {
    pending: VecDeque<(u128, TrajectoryGoal)>,
}

impl MoveBook {
    const CAPACITY: usize = 256;

    fn goal(&mut self, sender: u128, goal: &TrajectoryGoal) {
        match GoalKind::from_u8(goal.kind) {
            Some(GoalKind::Target) => {
                self.forget(sender, goal.goal_id);
                if self.pending.len() == Self::CAPACITY {
                    self.pending.pop_front();
                }
                self.pending.push_back((sender, *goal));
            }
            Some(GoalKind::Cancel) => {
                self.forget(sender, goal.goal_id);
            }
            _ => {}
        }
    }

    fn forget(&mut self, sender: u128, goal_id: u64) -> Option<TrajectoryGoal> {
        let at = self
            .pending
            .iter()
            .position(|(s, g)| *s == sender && g.goal_id == goal_id)?;
        self.pending.remove(at).map(|(_, g)| g)
    }
}

/// A message the server sends, with the Unix time it is stamped with.
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    /// A joint state (`sensor_msgs/msg/JointState`, CDR) and the tool frames of the same sample.
    Joints {
        /// The CDR bytes.
        joint_state: Vec<u8>,
        /// Both hands and grippers in `base`.
        transforms: FrameTransforms,
        /// The sample's Unix time \[ns\].
        unix_ns: u64,
    },
    /// A beat.
    Beat(BeatReport, u64),
    /// A move that arrived.
    Move(MoveReport, u64),
    /// A loop's timing window.
    Loop(LoopReport, u64),
    /// A fault or goal status.
    Log(Log, u64),
}

/// The view's reading of the stack.
pub struct ViewState {
    time: TimeBase,
    every_ticks: u64,
    next_joint_tick: u64,
    model: BaxterModel,
    names: [String; NUM_JOINTS],
    robot: LoopTiming,
    sampler: LoopTiming,
    interp: LoopTiming,
    moves: MoveBook,
    bpm: Option<f64>,
    faults: u32,
    last_sequence: Option<u64>,
    lost: u64,
    joints_watched: bool,
}

impl ViewState {
    /// A view of a stack whose robot is `model`, sending joint states every `every_ticks`
    /// robot ticks (1 = every sample, 10 = 100 Hz).
    pub fn new(time: TimeBase, every_ticks: u64, model: BaxterModel) -> ViewState {
        ViewState {
            time,
            every_ticks: every_ticks.max(1),
            next_joint_tick: 0,
            model,
            names: tactus_ipc::joint_names(),
            robot: LoopTiming::new("robot", false),
            sampler: LoopTiming::new("sampler", true),
            interp: LoopTiming::new("interp", true),
            moves: MoveBook::default(),
            bpm: None,
            faults: 0,
            last_sequence: None,
            lost: 0,
            joints_watched: true,
        }
    }

    /// Whether anyone takes the joint states and tool frames: while no one does, they are
    /// not made (the forward kinematics and the encoding are most of the view's work at
    /// 1000 Hz); the grid goes on, so a client that subscribes gets the next one on it.
    pub fn watch_joints(&mut self, watched: bool) {
        self.joints_watched = watched;
    }

    /// Samples the view missed (gaps in the sampler's sequence numbers: it fell behind).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// A sample of the sampler.
    pub fn on_sample(&mut self, s: &JointSample, out: &mut Vec<Outgoing>) {
        if let Some(last) = self.last_sequence
            && s.sequence > last
        {
            self.lost += s.sequence - last - 1;
        }
        self.last_sequence = Some(s.sequence);
        let unix_ns = self.time.unix_ns(&s.sampled);
        for (timing, stamp) in [(&mut self.robot, &s.robot), (&mut self.sampler, &s.sampled)] {
            if let Some(r) = timing.add(&Stamp {
                tick: s.robot.tick,
                monotonic_ns: stamp.monotonic_ns,
            }) {
                out.push(Outgoing::Loop(r, unix_ns));
            }
        }
        let blocking = s.faults & fault::BLOCKS_COMMANDS;
        if blocking != self.faults & fault::BLOCKS_COMMANDS {
            let (level, message) = if blocking == 0 {
                (Level::Info, "robot healthy again".to_string())
            } else {
                (
                    Level::Error,
                    format!("robot: {}", fault::describe(blocking)),
                )
            };
            out.push(Outgoing::Log(
                log(level, "robot", message, unix_ns),
                unix_ns,
            ));
        }
        self.faults = s.faults;
        if s.robot.tick < self.next_joint_tick
            && self.next_joint_tick - s.robot.tick <= self.every_ticks
        {
            return;
        }
        self.next_joint_tick = s.robot.tick - s.robot.tick % self.every_ticks + self.every_ticks;
        if !self.joints_watched {
            return;
        }
        out.push(Outgoing::Joints {
            joint_state: tactus_record::joint_state_cdr(&self.names, s, unix_ns),
            transforms: tool_frames(&self.model, s, unix_ns),
            unix_ns,
        });
    }

    /// A command of the interpolator to the robot.
    pub fn on_command(&mut self, c: &JointCommand, out: &mut Vec<Outgoing>) {
        if let Some(r) = self.interp.add(&c.stamp) {
            out.push(Outgoing::Loop(r, self.time.unix_ns(&c.stamp)));
        }
    }

    /// A goal to the interpolator from `sender` (the transport's id of its publisher, as the
    /// interpolator's statuses carry it).
    pub fn on_goal(&mut self, sender: u128, goal: &TrajectoryGoal) {
        self.moves.goal(sender, goal);
    }

    /// A status of the interpolator.
    pub fn on_status(&mut self, st: &GoalStatus, out: &mut Vec<Outgoing>) {
        let unix_ns = self.time.unix_ns(&st.stamp);
        let state = st.goal_state();
        let reason = GoalReason::from_u16(st.reason);
        if st.is_restart() {
            let text = format!("interpolator (re)started: {}", st.text());
            out.push(Outgoing::Log(
                log(Level::Warning, "interp", text, unix_ns),
                unix_ns,
            ));
            return;
        }
        let level = match state {
            GoalState::Accepted | GoalState::Active | GoalState::Reached => Level::Info,
            GoalState::Late => Level::Warning,
            GoalState::Rejected => Level::Error,
            GoalState::Aborted => match reason {
                GoalReason::Replaced | GoalReason::Cancelled => Level::Info,
                _ => Level::Warning,
            },
        };
        let mut text = format!("goal {} {:?}", st.goal_id, state).to_lowercase();
        if reason != GoalReason::None {
            text.push_str(&format!(" ({reason:?})"));
        }
        if !st.text().is_empty() {
            text.push_str(": ");
            text.push_str(st.text());
        }
        out.push(Outgoing::Log(log(level, "interp", text, unix_ns), unix_ns));
        if state.is_final()
            && let Some(goal) = self.moves.forget(st.sender, st.goal_id)
            && state == GoalState::Reached
        {
            let aimed = (0..2)
                .filter(|&i| goal.arms & arm_bits::of(Side::BOTH[i]) != 0)
                .map(|i| goal.arrival_tick[i])
                .max()
                .unwrap_or(0);
            let mut target = vec![0.0; NUM_JOINTS];
            for side in Side::BOTH {
                if goal.arms & arm_bits::of(side) != 0 {
                    target[side.joint_offset()..side.joint_offset() + tactus_ipc::ARM_JOINTS]
                        .copy_from_slice(&goal.target[side.index()]);
                }
            }
            out.push(Outgoing::Move(
                MoveReport {
                    goal_id: goal.goal_id,
                    target,
                    beat_s: aimed as f64 * tactus_ipc::TICK_S,
                    bpm: self.bpm,
                    arrival_s: st.arrival_tick as f64 * tactus_ipc::TICK_S,
                    landing_error_ms: (st.arrival_tick as f64 - aimed as f64)
                        * tactus_ipc::TICK_S
                        * 1e3,
                },
                unix_ns,
            ));
        }
    }

    /// A prediction of the beat tracker.
    pub fn on_beat(&mut self, b: &BeatEvent, out: &mut Vec<Outgoing>) {
        if b.count == 0 || b.period_ns == 0 {
            return;
        }
        let bpm = 60e9 / b.period_ns as f64;
        self.bpm = Some(bpm);
        let unix_ns = self.time.unix_ns(&b.stamp);
        out.push(Outgoing::Beat(
            BeatReport {
                beat_s: ns_seconds(b.beats_ns[0]),
                emit_s: stack_seconds(&b.stamp),
                bpm,
                confidence: b.confidence as f64,
                index: b.index,
            },
            unix_ns,
        ));
    }
}

/// Every this many robot ticks a recording holds the tool frames (100 Hz), as the live view
/// sends them by default.
pub const RECORDED_FRAME_EVERY_TICKS: u64 = 10;

/// Both hands' and grippers' frames in `base` for `sample`'s joints, stamped `time_ns`
/// (forward kinematics of `model`).
pub fn tool_frames(model: &BaxterModel, sample: &JointSample, time_ns: u64) -> FrameTransforms {
    let mut poses = Vec::with_capacity(4);
    for side in Side::BOTH {
        let q = sample.arm_position(side);
        for (tool, name) in [(Tool::Hand, "hand"), (Tool::Gripper, "gripper")] {
            let frame = model.arm(side).fk(&q, tool);
            let r = tactus_sim::frame::canonical(frame.quaternion());
            poses.push((
                tool_frame(side, name),
                HandPose {
                    position: [frame.pos.x, frame.pos.y, frame.pos.z],
                    orientation: [r.i, r.j, r.k, r.w],
                },
            ));
        }
    }
    tool_transforms(&poses, time_ns)
}

fn log(level: Level, name: &str, message: String, unix_ns: u64) -> Log {
    Log {
        timestamp: Some(timestamp(unix_ns)),
        level: level as i32,
        message,
        name: name.into(),
        file: String::new(),
        line: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> TimeBase {
        TimeBase {
            monotonic_to_unix_ns: 1_000_000_000_000,
            lockstep_origin_unix_ns: 5_000_000_000,
        }
    }

    fn sample(tick: u64, sequence: u64) -> JointSample {
        let mut s = JointSample {
            sequence,
            ..JointSample::default()
        };
        s.robot.tick = tick;
        s.sampled.tick = tick;
        s.position[3] = tick as f64 * 1e-3;
        s
    }

    fn joints(out: &[Outgoing]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                Outgoing::Joints { unix_ns, .. } => Some(*unix_ns),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn joint_states_are_sent_on_the_tick_grid_and_a_late_sample_takes_its_slot() {
        let mut v = ViewState::new(base(), 10, BaxterModel::builtin());
        let mut out = Vec::new();
        for tick in (0..40).filter(|t| *t != 20) {
            v.on_sample(&sample(tick, tick), &mut out);
        }
        let ms: Vec<u64> = joints(&out)
            .iter()
            .map(|ns| (ns - 5_000_000_000) / 1_000_000)
            .collect();
        // Tick 20 never came: tick 21 stands in for it; the grid goes on at 30.
        assert_eq!(ms, vec![0, 10, 21, 30]);
        assert_eq!(v.lost(), 1, "the sampler's sequence jumped once");
    }

    #[test]
    fn no_joint_states_are_made_while_no_one_watches_and_the_grid_goes_on() {
        let mut v = ViewState::new(base(), 10, BaxterModel::builtin());
        let mut out = Vec::new();
        for tick in 0..15 {
            v.on_sample(&sample(tick, tick), &mut out);
        }
        v.watch_joints(false);
        for tick in 15..35 {
            v.on_sample(&sample(tick, tick), &mut out);
        }
        v.watch_joints(true);
        for tick in 35..45 {
            v.on_sample(&sample(tick, tick), &mut out);
        }
        let ms: Vec<u64> = joints(&out)
            .iter()
            .map(|ns| (ns - 5_000_000_000) / 1_000_000)
            .collect();
        assert_eq!(ms, vec![0, 10, 40]);
    }

    #[test]
    fn every_sample_at_full_rate_with_hand_and_gripper_frames() {
        let mut v = ViewState::new(base(), 1, BaxterModel::builtin());
        let mut out = Vec::new();
        for tick in 0..5 {
            v.on_sample(&sample(tick, tick), &mut out);
        }
        assert_eq!(joints(&out).len(), 5);
        let Outgoing::Joints { transforms, .. } = &out[0] else {
            panic!("joints first")
        };
        let names: Vec<_> = transforms
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "tactus/left_hand",
                "tactus/left_gripper",
                "tactus/right_hand",
                "tactus/right_gripper"
            ]
        );
        // The gripper's tip is beyond the flange.
        let z = |i: usize| transforms.transforms[i].translation.as_ref().unwrap();
        assert!((z(0).x - z(1).x).abs() + (z(0).y - z(1).y).abs() + (z(0).z - z(1).z).abs() > 0.05);
    }

    #[test]
    fn a_loop_window_counts_missed_ticks_and_lateness_against_the_best_tick() {
        let mut t = LoopTiming::new("sampler", true);
        let mut reports = Vec::new();
        for tick in 1000..1201u64 {
            if tick == 1050 || tick == 1051 {
                continue;
            }
            let late_us = if tick == 1010 { 300 } else { 20 };
            let stamp = Stamp {
                tick,
                monotonic_ns: 7_000_000_000 + tick * 1_000_000 + late_us * 1000,
            };
            reports.extend(t.add(&stamp));
        }
        assert_eq!(reports.len(), 2);
        let first = &reports[0];
        assert_eq!(first.ticks, 98);
        assert_eq!(first.missed_ticks, Some(2));
        assert_eq!(first.lateness_us_p50, Some(0.0));
        assert_eq!(first.lateness_us_max, Some(280.0));
        assert_eq!(reports[1].missed_ticks, Some(0));
        assert_eq!(reports[1].ticks, 100);
    }

    #[test]
    fn lockstep_windows_have_no_lateness() {
        let mut t = LoopTiming::new("interp", true);
        let r: Vec<_> = (0..=100)
            .filter_map(|tick| {
                t.add(&Stamp {
                    tick,
                    monotonic_ns: 0,
                })
            })
            .collect();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].lateness_us_p50, None);
        let json = serde_json::to_value(&r[0]).unwrap();
        assert!(json.get("lateness_us_p50").is_none(), "{json}");
    }

    #[test]
    fn a_reached_target_goal_is_a_move_with_its_landing_error() {
        let mut v = ViewState::new(base(), 10, BaxterModel::builtin());
        let goal = TrajectoryGoal::target(7, Side::Left, [0.1; 7], 2000);
        v.on_goal(42, &goal);
        let mut out = Vec::new();
        let mut beat = BeatEvent {
            version: tactus_ipc::MESSAGE_VERSION,
            count: 1,
            confidence: 0.9,
            stamp: Stamp {
                tick: 1500,
                monotonic_ns: 0,
            },
            period_ns: 500_000_000,
            index: 3,
            audio_origin_ns: 0,
            beats_ns: [0; tactus_ipc::MAX_BEATS],
        };
        beat.beats_ns[0] = 2_000_000_000;
        v.on_beat(&beat, &mut out);
        let mut reached = GoalStatus::new(
            7,
            GoalState::Reached,
            GoalReason::None,
            Stamp {
                tick: 2004,
                monotonic_ns: 0,
            },
            "",
        );
        reached.arrival_tick = 2004;
        // Another sender's goal 7 is not this one.
        let mut other = reached;
        other.sender = 1;
        v.on_status(&other, &mut out);
        assert!(!out.iter().any(|o| matches!(o, Outgoing::Move(..))));
        reached.sender = 42;
        v.on_status(&reached, &mut out);
        let moves: Vec<_> = out
            .iter()
            .filter_map(|o| match o {
                Outgoing::Move(m, _) => Some(m),
                _ => None,
            })
            .collect();
        assert_eq!(moves.len(), 1);
        assert_eq!(moves[0].beat_s, 2.0);
        assert_eq!(moves[0].arrival_s, 2.004);
        assert!((moves[0].landing_error_ms - 4.0).abs() < 1e-9);
        assert_eq!(moves[0].bpm, Some(120.0));
        assert_eq!(moves[0].target[0], 0.1);
        assert_eq!(moves[0].target[7], 0.0);
        let Outgoing::Beat(b, _) = &out[0] else {
            panic!("the beat first")
        };
        assert_eq!((b.beat_s, b.emit_s, b.index), (2.0, 1.5, 3));
    }

    #[test]
    fn a_fault_is_logged_once_when_it_comes_and_once_when_it_goes() {
        let mut v = ViewState::new(base(), 10, BaxterModel::builtin());
        let mut out = Vec::new();
        for tick in 0..30 {
            let mut s = sample(tick, tick);
            if (10..20).contains(&tick) {
                s.faults = fault::ROBOT_ESTOP;
            }
            v.on_sample(&s, &mut out);
        }
        let logs: Vec<_> = out
            .iter()
            .filter_map(|o| match o {
                Outgoing::Log(l, _) => Some((l.level, l.message.clone())),
                _ => None,
            })
            .collect();
        assert_eq!(
            logs,
            vec![
                (Level::Error as i32, "robot: e-stop asserted".to_string()),
                (Level::Info as i32, "robot healthy again".to_string())
            ]
        );
    }

    /// The saved layout reads only channels the view serves and recordings hold.
    #[test]
    fn the_saved_layout_names_only_served_channels() {
        use tactus_record::channels::*;
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../../assets/foxglove-layout.json")).unwrap();
        let served = [
            JOINT_STATES_TOPIC,
            ROBOT_DESCRIPTION_TOPIC,
            TRANSFORMS_TOPIC,
            BEATS_TOPIC,
            MOVES_TOPIC,
            LOOP_TOPIC,
            LOG_TOPIC,
        ];
        // Every topic a panel reads: plot series (`/topic.field…`), layer and panel topics.
        fn walk(v: &serde_json::Value, named: &mut Vec<String>) {
            match v {
                serde_json::Value::Object(m) => {
                    for (k, v) in m {
                        if let (true, Some(s)) = (
                            ["value", "topic", "jointStatesTopic", "topicToRender"]
                                .contains(&k.as_str()),
                            v.as_str(),
                        ) {
                            named.push(s.split(['.', '{']).next().unwrap().to_string());
                        }
                        walk(v, named);
                    }
                }
                serde_json::Value::Array(a) => a.iter().for_each(|v| walk(v, named)),
                _ => {}
            }
        }
        let mut named = Vec::new();
        walk(&layout, &mut named);
        assert!(named.len() > 20, "{named:?}");
        for topic in &named {
            assert!(served.contains(&topic.as_str()), "the layout reads {topic}");
        }
        for topic in [
            JOINT_STATES_TOPIC,
            ROBOT_DESCRIPTION_TOPIC,
            BEATS_TOPIC,
            MOVES_TOPIC,
            LOG_TOPIC,
        ] {
            assert!(named.iter().any(|t| t == topic), "the layout shows {topic}");
        }
    }

    #[test]
    fn the_move_book_is_bounded() {
        let mut book = MoveBook::default();
        let mut g = TrajectoryGoal::target(0, Side::Left, [0.0; 7], 10);
        for id in 0..1000 {
            g.goal_id = id;
            book.goal(1, &g);
        }
        assert_eq!(book.pending.len(), MoveBook::CAPACITY);
        assert!(book.forget(1, 0).is_none(), "the oldest were forgotten");
        assert!(book.forget(1, 999).is_some());
    }
}
