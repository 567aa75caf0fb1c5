//! The messages tactus processes exchange over iceoryx2: `#[repr(C)]`, fixed-size, no pointers
//! or heap, each with a format version, a tick number and a `CLOCK_MONOTONIC` timestamp.
//! Every message is also [`Pod`] (no padding, any bit pattern valid: enums travel as integers),
//! so its bytes are its wire form: a bridge to another host sends them as they are, and a
//! receiver checks length and version before taking them.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::vocab::{ARM_JOINTS, ArmMode, NUM_JOINTS, Side};

/// Version of the message layouts below; bumped on any change so a bridge or recorder can tell.
pub const MESSAGE_VERSION: u16 = 4;

/// Most timed waypoints one [`TrajectoryGoal`] can carry.
pub const MAX_WAYPOINTS: usize = 64;

/// Most predicted beats one [`BeatEvent`] carries.
pub const MAX_BEATS: usize = 8;

/// Length of the human-readable text of a [`GoalStatus`].
pub const STATUS_TEXT_LEN: usize = 128;

/// When something happened: the control tick and the monotonic clock.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Pod, Zeroable)]
pub struct Stamp {
    /// Control tick (the robot's 1 ms step count; in lockstep the only clock).
    pub tick: u64,
    /// `CLOCK_MONOTONIC` \[ns\] when it was stamped (0 in lockstep runs).
    pub monotonic_ns: u64,
}

/// Bits of [`JointSample::faults`].
pub mod fault {
    /// The arm is holding because its commands timed out.
    pub const LEFT_HOLDING: u32 = 1 << 0;
    /// The arm is holding because its commands timed out.
    pub const RIGHT_HOLDING: u32 = 1 << 1;
    // Bit 2 is unused (it was a "robot state stopped advancing" bit that nothing set: the
    // interpolator counts ticks without a sample instead, and STATE_OLD covers a hardware
    // robot's states stopping).
    /// The robot's newest measured state is older than the stack's bound (a hardware robot
    /// whose states stopped arriving): commanding stops until fresh states come again.
    pub const STATE_OLD: u32 = 1 << 3;
    /// The robot's motors are disabled: it ignores commands.
    pub const ROBOT_DISABLED: u32 = 1 << 4;
    /// The robot's e-stop is asserted.
    pub const ROBOT_ESTOP: u32 = 1 << 5;
    /// The robot reports an error.
    pub const ROBOT_ERROR: u32 = 1 << 6;
    /// The robot's backend refused a command as unsafe (a jump, a limit): the arm holds, so
    /// the interpolator starts again from where it is (its goals planned again from there;
    /// not a fault that stops commanding).
    pub const COMMAND_REFUSED: u32 = 1 << 7;
    /// Another program commands the same arm (two commanders make it jump between their
    /// targets).
    pub const OTHER_COMMANDER: u32 = 1 << 8;
    /// Every bit defined above: a sample with another bit set comes from a robot speaking
    /// another version of the protocol, and is not used.
    pub const KNOWN: u32 = LEFT_HOLDING
        | RIGHT_HOLDING
        | STATE_OLD
        | ROBOT_DISABLED
        | ROBOT_ESTOP
        | ROBOT_ERROR
        | COMMAND_REFUSED
        | OTHER_COMMANDER;

    /// The holding bit of `side` ([`LEFT_HOLDING`] or [`RIGHT_HOLDING`]).
    pub const fn holding(side: crate::Side) -> u32 {
        match side {
            crate::Side::Left => LEFT_HOLDING,
            crate::Side::Right => RIGHT_HOLDING,
        }
    }

    /// The bits under which nothing may be commanded: the interpolator stops, reports the
    /// fault, and starts again from the measured position once the state is healthy.
    pub const BLOCKS_COMMANDS: u32 =
        STATE_OLD | ROBOT_DISABLED | ROBOT_ESTOP | ROBOT_ERROR | COMMAND_REFUSED | OTHER_COMMANDER;

    /// What the blocking bits in `faults` mean, for a message ("robot disabled, e-stop").
    pub fn describe(faults: u32) -> String {
        let names = [
            (STATE_OLD, "robot state too old"),
            (ROBOT_DISABLED, "robot disabled"),
            (ROBOT_ESTOP, "e-stop asserted"),
            (ROBOT_ERROR, "robot error"),
            (COMMAND_REFUSED, "a command was refused as unsafe"),
            (OTHER_COMMANDER, "another node commands the same arm"),
        ];
        let found: Vec<&str> = names
            .iter()
            .filter(|(bit, _)| faults & bit != 0)
            .map(|(_, name)| *name)
            .collect();
        if found.is_empty() {
            "healthy".to_string()
        } else {
            found.join(", ")
        }
    }
}

/// The robot's state at one tick. The robot (simulator or hardware backend) publishes it on the
/// robot-state service; the sampler re-stamps it and publishes it as the stack's sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct JointSample {
    /// [`MESSAGE_VERSION`].
    pub version: u16,
    /// [`ArmMode`] of each arm as `u8`.
    pub mode: [u8; 2],
    /// Fault and status bits ([`fault`]).
    pub faults: u32,
    /// The sampler's running count of published samples (0 on the robot-state service): a
    /// recorder that sees it jump has lost samples, whereas a jump in `robot.tick` alone means
    /// the sampler never got those robot ticks.
    pub sequence: u64,
    /// When the robot measured the state.
    pub robot: Stamp,
    /// When the sampler published it (equal to `robot` on the robot-state service).
    pub sampled: Stamp,
    /// Joint angles \[rad\], left s0..w2 then right.
    pub position: [f64; NUM_JOINTS],
    /// Joint velocities [rad/s].
    pub velocity: [f64; NUM_JOINTS],
    /// Joint efforts [N m].
    pub effort: [f64; NUM_JOINTS],
    /// Gripper openings [%], 0 closed … 100 open.
    pub gripper: [f64; 2],
}

impl Default for JointSample {
    fn default() -> Self {
        JointSample {
            version: MESSAGE_VERSION,
            mode: [0; 2],
            faults: 0,
            sequence: 0,
            robot: Stamp::default(),
            sampled: Stamp::default(),
            position: [0.0; NUM_JOINTS],
            velocity: [0.0; NUM_JOINTS],
            effort: [0.0; NUM_JOINTS],
            gripper: [0.0; 2],
        }
    }
}

impl JointSample {
    /// The seven angles of one arm.
    pub fn arm_position(&self, side: Side) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| self.position[side.joint_offset() + j])
    }

    /// The mode of one arm.
    pub fn arm_mode(&self, side: Side) -> ArmMode {
        if self.mode[side.index()] == ArmMode::ZeroGravity as u8 {
            ArmMode::ZeroGravity
        } else {
            ArmMode::Position
        }
    }
}

/// Bits of [`JointCommand::arms`] and [`TrajectoryGoal::arms`].
pub mod arm_bits {
    /// The left arm.
    pub const LEFT: u8 = 1;
    /// The right arm.
    pub const RIGHT: u8 = 2;
    /// Both arms.
    pub const BOTH: u8 = 3;

    /// The bit of one arm.
    pub const fn of(side: crate::Side) -> u8 {
        1 << side as u8
    }
}

/// What the interpolator tells the robot to do this tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct JointCommand {
    /// [`MESSAGE_VERSION`].
    pub version: u16,
    /// Which arms this command drives ([`arm_bits`]).
    pub arms: u8,
    /// Which grippers it sets ([`arm_bits`]).
    pub grippers: u8,
    /// Reserved, zero.
    pub reserved: u32,
    /// When the interpolator produced it.
    pub stamp: Stamp,
    /// The sample the command was computed from (for latency: sampler → interpolator → robot).
    pub sample: Stamp,
    /// Target angles \[rad\].
    pub position: [f64; NUM_JOINTS],
    /// Target velocities [rad/s] (feed-forward).
    pub velocity: [f64; NUM_JOINTS],
    /// Target accelerations [rad/s²] (for logging; Baxter's position mode ignores them).
    pub acceleration: [f64; NUM_JOINTS],
    /// Gripper targets [%].
    pub gripper: [f64; 2],
}

impl Default for JointCommand {
    fn default() -> Self {
        JointCommand {
            version: MESSAGE_VERSION,
            arms: 0,
            grippers: 0,
            reserved: 0,
            stamp: Stamp::default(),
            sample: Stamp::default(),
            position: [0.0; NUM_JOINTS],
            velocity: [0.0; NUM_JOINTS],
            acceleration: [0.0; NUM_JOINTS],
            gripper: [0.0; 2],
        }
    }
}

/// What a [`TrajectoryGoal`] asks for.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalKind {
    /// One target per arm, each with an arrival tick.
    Target = 0,
    /// Timed waypoints, passed through in order.
    Waypoints = 1,
    /// Renews the lease of an active goal; carries no motion.
    KeepAlive = 2,
    /// Stops the goal: decelerate within limits and hold.
    Cancel = 3,
    /// Sets the grippers of `arms` at `apply_tick`: `target[arm][0]` is the opening [%]
    /// (0 closed … 100 open). Independent of the arms' motion goals; the robot keeps the
    /// gripper there until told otherwise.
    Gripper = 4,
}

impl GoalKind {
    /// Decodes the `kind` byte.
    pub fn from_u8(v: u8) -> Option<GoalKind> {
        match v {
            0 => Some(GoalKind::Target),
            1 => Some(GoalKind::Waypoints),
            2 => Some(GoalKind::KeepAlive),
            3 => Some(GoalKind::Cancel),
            4 => Some(GoalKind::Gripper),
            _ => None,
        }
    }
}

/// One timed waypoint of both arms.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct GoalWaypoint {
    /// Tick at which the arms should pass through it.
    pub tick: u64,
    /// Joint angles \[rad\] of both arms (arms the goal does not drive are ignored).
    pub position: [f64; NUM_JOINTS],
}

/// A motion request to the interpolator.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct TrajectoryGoal {
    /// [`MESSAGE_VERSION`].
    pub version: u16,
    /// [`GoalKind`] as `u8`.
    pub kind: u8,
    /// Which arms the goal drives ([`arm_bits`]).
    pub arms: u8,
    /// With a lease, the sender must renew it (any message with this goal id) at least this
    /// often \[ticks\], else the arm decelerates and holds; 0 = no lease.
    pub lease_ticks: u32,
    /// Chosen by the sender; statuses carry it back. Ids are the sender's own: another
    /// sender's goal of the same id is a different goal.
    pub goal_id: u64,
    /// Who sent it: the receiving interpolator process sets it from the transport (iceoryx2's
    /// id of the publisher), whatever the sender wrote; 0 for goals of the process itself.
    pub sender: u128,
    /// When the sender sent it.
    pub stamp: Stamp,
    /// Tick from which the goal takes effect (0 = at once). Lockstep senders set it so that the
    /// outcome does not depend on when the message happened to arrive.
    pub apply_tick: u64,
    /// [`GoalKind::Target`]: tick of arrival per arm.
    pub arrival_tick: [u64; 2],
    /// [`GoalKind::Target`]: target angles per arm \[rad\].
    pub target: [[f64; ARM_JOINTS]; 2],
    /// [`GoalKind::Waypoints`]: how many of `waypoints` are used.
    pub waypoint_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// [`GoalKind::Waypoints`]: the waypoints, ticks strictly increasing.
    pub waypoints: [GoalWaypoint; MAX_WAYPOINTS],
}

impl TrajectoryGoal {
    /// A goal of `kind` with everything else zero.
    pub fn empty(kind: GoalKind, goal_id: u64) -> TrajectoryGoal {
        TrajectoryGoal {
            version: MESSAGE_VERSION,
            kind: kind as u8,
            arms: 0,
            lease_ticks: 0,
            goal_id,
            sender: 0,
            stamp: Stamp::default(),
            apply_tick: 0,
            arrival_tick: [0; 2],
            target: [[0.0; ARM_JOINTS]; 2],
            waypoint_count: 0,
            reserved: 0,
            waypoints: [GoalWaypoint {
                tick: 0,
                position: [0.0; NUM_JOINTS],
            }; MAX_WAYPOINTS],
        }
    }

    /// A goal moving `side` to `target`, arriving at `arrival_tick`.
    pub fn target(
        goal_id: u64,
        side: Side,
        target: [f64; ARM_JOINTS],
        arrival_tick: u64,
    ) -> TrajectoryGoal {
        let mut g = TrajectoryGoal::empty(GoalKind::Target, goal_id);
        g.add_target(side, target, arrival_tick);
        g
    }

    /// Adds (or replaces) the target of one arm.
    pub fn add_target(&mut self, side: Side, target: [f64; ARM_JOINTS], arrival_tick: u64) {
        self.arms |= arm_bits::of(side);
        self.target[side.index()] = target;
        self.arrival_tick[side.index()] = arrival_tick;
    }

    /// The used waypoints.
    pub fn used_waypoints(&self) -> &[GoalWaypoint] {
        &self.waypoints[..(self.waypoint_count as usize).min(MAX_WAYPOINTS)]
    }
}

/// Where a goal stands.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalState {
    /// Valid and planned; motion starts at its apply tick.
    Accepted = 0,
    /// Refused: `reason` and `text` say why; the arms keep their last safe motion.
    Rejected = 1,
    /// Moving.
    Active = 2,
    /// Arrived on the requested tick.
    Reached = 3,
    /// Cannot arrive in time within the limits; arrives `late_ms` late, as early as possible.
    Late = 4,
    /// Stopped before arriving (replaced, cancelled, lease lost, or a fault).
    Aborted = 5,
}

impl GoalState {
    /// Decodes the `state` byte.
    pub fn from_u8(v: u8) -> Option<GoalState> {
        use GoalState::*;
        [Accepted, Rejected, Active, Reached, Late, Aborted]
            .into_iter()
            .find(|s| *s as u8 == v)
    }

    /// Whether no further status follows for the goal.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            GoalState::Rejected | GoalState::Reached | GoalState::Aborted
        )
    }
}

/// Machine-readable reasons of [`GoalStatus`].
#[repr(u16)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalReason {
    /// Nothing to report.
    None = 0,
    /// A value is NaN or infinite.
    NotFinite = 1,
    /// A joint target is outside its position limits.
    OutOfRange = 2,
    /// The arrival or waypoint time has already passed.
    InThePast = 3,
    /// Waypoint times do not increase strictly.
    NonMonotonic = 4,
    /// The message itself is malformed (version, kind, arm bits, counts).
    Malformed = 5,
    /// Replaced by a newer goal.
    Replaced = 6,
    /// Cancelled by its sender.
    Cancelled = 7,
    /// The sender's lease ran out (it stopped renewing: likely dead).
    LeaseExpired = 8,
    /// Robot samples stopped; the interpolator stopped commanding.
    SamplesStale = 9,
    /// The trajectory generator found no solution.
    Planner = 10,
    /// The robot reported it cannot be commanded (disabled, e-stop, error, state too old); the
    /// interpolator stopped commanding.
    RobotNotReady = 11,
    /// The motion stalled (this process or the robot paused while the robot held the arm) and
    /// was planned again from the measured state; the goal goes on, perhaps late.
    Resumed = 12,
    /// A cancel named no goal of its sender that is moving or waiting (goal ids are per
    /// sender: one cannot cancel another's goal).
    NotFound = 13,
    /// The interpolator (re)started: goals sent before it did are unknown to it. Said to
    /// every client at once (goal id 0, sender 0), stamped with the monotonic time of the
    /// start, so a client can tell whether its goal was sent before.
    Restarted = 14,
    /// The interpolator has had no robot sample since it started, so it commands nothing yet;
    /// unlike the other refusals this passes by itself within milliseconds of a start, and a
    /// client may send the goal again.
    NoSampleYet = 15,
}

impl GoalReason {
    /// Decodes the `reason` field.
    pub fn from_u16(v: u16) -> GoalReason {
        use GoalReason::*;
        [
            NotFinite,
            OutOfRange,
            InThePast,
            NonMonotonic,
            Malformed,
            Replaced,
            Cancelled,
            LeaseExpired,
            SamplesStale,
            Planner,
            RobotNotReady,
            Resumed,
            NotFound,
            Restarted,
            NoSampleYet,
        ]
        .into_iter()
        .find(|r| *r as u16 == v)
        .unwrap_or(None)
    }
}

/// The interpolator's answer about a goal.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct GoalStatus {
    /// [`MESSAGE_VERSION`].
    pub version: u16,
    /// [`GoalState`] as `u8`.
    pub state: u8,
    /// Reserved, zero.
    pub reserved: u8,
    /// [`GoalReason`] as `u16`.
    pub reason: u16,
    /// Used bytes of `text`.
    pub text_len: u16,
    /// The goal this is about.
    pub goal_id: u64,
    /// The goal's sender ([`TrajectoryGoal::sender`]): a client reads the statuses of its own
    /// goals only.
    pub sender: u128,
    /// When the interpolator said it.
    pub stamp: Stamp,
    /// Planned arrival tick (for `Accepted`/`Late`), or the tick it arrived.
    pub arrival_tick: u64,
    /// How late the arrival is \[ms\] (for `Late`).
    pub late_ms: f64,
    /// UTF-8 explanation for people.
    pub text: [u8; STATUS_TEXT_LEN],
}

impl GoalStatus {
    /// A status with an explanation (truncated at a character boundary to fit).
    pub fn new(
        goal_id: u64,
        state: GoalState,
        reason: GoalReason,
        stamp: Stamp,
        text: &str,
    ) -> GoalStatus {
        let mut buf = [0u8; STATUS_TEXT_LEN];
        let mut len = text.len().min(STATUS_TEXT_LEN);
        while !text.is_char_boundary(len) {
            len -= 1;
        }
        buf[..len].copy_from_slice(&text.as_bytes()[..len]);
        GoalStatus {
            version: MESSAGE_VERSION,
            state: state as u8,
            reserved: 0,
            reason: reason as u16,
            text_len: len as u16,
            goal_id,
            sender: 0,
            stamp,
            arrival_tick: 0,
            late_ms: 0.0,
            text: buf,
        }
    }

    /// The explanation.
    pub fn text(&self) -> &str {
        let len = (self.text_len as usize).min(STATUS_TEXT_LEN);
        std::str::from_utf8(&self.text[..len]).unwrap_or("<invalid utf-8>")
    }

    /// Whether this is the interpolator's word that it (re)started. Each interpolator says it
    /// once, before it answers any goal: one heard after a status of the client's own goal
    /// means a new interpolator, and the client's goals are lost.
    pub fn is_restart(&self) -> bool {
        self.reason == GoalReason::Restarted as u16
    }

    /// The decoded state (`Aborted` for an unknown byte).
    pub fn goal_state(&self) -> GoalState {
        GoalState::from_u8(self.state).unwrap_or(GoalState::Aborted)
    }
}

/// Predicted beats for the dance conductor.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct BeatEvent {
    /// [`MESSAGE_VERSION`].
    pub version: u16,
    /// Used entries of `beats_ns`; 0 says the stream ended: no beats follow
    /// ([`BeatEvent::end_of_stream`]).
    pub count: u16,
    /// Confidence 0 … 1.
    pub confidence: f32,
    /// When the tracker published it.
    pub stamp: Stamp,
    /// Beat period \[ns\].
    pub period_ns: u64,
    /// Index of the first beat in `beats_ns` since the stream started (0, 1, 2, …).
    pub index: u64,
    /// The monotonic time \[ns\] of audio time zero of the stream, so a listener can put the
    /// beats back on the audio's own time line (e.g. to compare with ground truth).
    pub audio_origin_ns: u64,
    /// Times of the committed beat (first) and of the beats predicted after it at its period,
    /// on `CLOCK_MONOTONIC` \[ns\] (in lockstep: tick × 1 ms).
    pub beats_ns: [u64; MAX_BEATS],
}

impl BeatEvent {
    /// The tracker's last word: the music (file or microphone) ended at `stamp_ns`, so a
    /// listener on another machine knows to stop rather than dance on predictions.
    pub fn end_of_stream(stamp_ns: u64, audio_origin_ns: u64, index: u64) -> BeatEvent {
        BeatEvent {
            version: MESSAGE_VERSION,
            count: 0,
            confidence: 0.0,
            stamp: Stamp {
                tick: 0,
                monotonic_ns: stamp_ns,
            },
            period_ns: 0,
            index,
            audio_origin_ns,
            beats_ns: [0; MAX_BEATS],
        }
    }

    /// Whether this says the stream ended.
    pub fn is_end_of_stream(&self) -> bool {
        self.count == 0
    }
}

/// Lockstep clock: the simulator may step up to and including this tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
pub struct ClockGrant {
    /// [`MESSAGE_VERSION`].
    pub version: u16,
    /// Reserved, zero.
    pub reserved: [u16; 3],
    /// Last tick the simulator may produce; `u64::MAX` runs free.
    pub run_until_tick: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_text_is_truncated_at_a_char_boundary() {
        let long = "é".repeat(100);
        let s = GoalStatus::new(
            1,
            GoalState::Rejected,
            GoalReason::NotFinite,
            Stamp::default(),
            &long,
        );
        assert!(s.text().len() <= STATUS_TEXT_LEN);
        assert!(s.text().chars().all(|c| c == 'é'));
        assert_eq!(s.goal_state(), GoalState::Rejected);
        assert_eq!(GoalReason::from_u16(s.reason), GoalReason::NotFinite);
    }

    #[test]
    fn messages_are_plain_fixed_size() {
        // Layout is part of the protocol: a change must bump MESSAGE_VERSION.
        assert_eq!(std::mem::size_of::<Stamp>(), 16);
        assert_eq!(
            std::mem::size_of::<JointSample>(),
            8 + 8 + 32 + 3 * 14 * 8 + 16
        );
        assert_eq!(
            std::mem::size_of::<BeatEvent>(),
            8 + 16 + 3 * 8 + MAX_BEATS * 8
        );
        assert_eq!(std::mem::size_of::<GoalWaypoint>(), 8 + 14 * 8);
        assert!(std::mem::size_of::<TrajectoryGoal>() < 8 * 1024);
    }

    #[test]
    fn goal_builders_set_arm_bits() {
        let mut g = TrajectoryGoal::target(7, Side::Right, [0.1; 7], 1500);
        assert_eq!(g.arms, arm_bits::RIGHT);
        g.add_target(Side::Left, [0.2; 7], 1400);
        assert_eq!(g.arms, arm_bits::BOTH);
        assert_eq!(GoalKind::from_u8(g.kind), Some(GoalKind::Target));
        assert_eq!(g.arrival_tick, [1400, 1500]);
    }
}
