//! The trajectory interpolator's step function: goals in, one joint command per tick out, every
//! command inside the position, velocity, acceleration and jerk limits.
//!
//! Trajectories come from Ruckig's algorithm (`rsruckig`): time-optimal under velocity,
//! acceleration and jerk limits, stretched to arrive exactly on the requested tick when that is
//! feasible, all joints of an arm (and both arms of one goal) synchronised. A new goal starts from
//! the current commanded position, velocity and acceleration, so replacing a goal mid-motion is
//! continuous. Waypoint lists are followed segment by segment through each point at its tick.
//!
//! Safety rules (the design's; README "The real-time stack"): a goal with NaN/inf, a joint
//! outside its range, an arrival in the past or non-increasing waypoint times is rejected with the reason and the arm keeps its
//! motion; a goal whose sender stops renewing its lease is stopped (decelerate within limits,
//! hold); when robot samples stop for more than `sample_timeout_ticks` the interpolator stops
//! commanding and reports the fault. A stall (no sample for more than `max_tick_gap` ticks:
//! the clock jumping between two steps, or ticks counted without one) stops the commands
//! until samples are back; then after a short stall the motion goes on from the last
//! command (a target planned again to its own arrival tick, a path's points later by the
//! stall), and a long one, or a robot that says it held a moving arm or refused a command, has
//! the motion planned again from its measured state and velocity; after a fault the arm
//! starts from its measured position and velocity. Goals that go on are told [`GoalReason::Resumed`]; none of this makes
//! the command jump. The step allocates nothing, takes no lock and makes no system call
//! (tested with a counting allocator).

use core::fmt::Write as _;

use heapless::{Deque, String as FixedString, Vec as FixedVec};
use rsruckig::prelude::*;
pub use tactus_ipc::ArmLimits;
use tactus_ipc::{
    ARM_JOINTS, ArmMode, GoalKind, GoalReason, GoalState, GoalStatus, JOINT_SUFFIXES, JointCommand,
    JointSample, MAX_WAYPOINTS, MESSAGE_VERSION, Side, Stamp, TICK_S, TrajectoryGoal, arm_bits,
    fault,
};

/// Settings of the interpolator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InterpConfig {
    /// Limits per arm (left, right).
    pub limits: [ArmLimits; 2],
    /// Ticks without a new robot sample after which commanding stops.
    pub sample_timeout_ticks: u64,
    /// The most ticks without a sample (the clock advancing between two steps, or ticks
    /// counted without one) while the motion carries on along its trajectory. Beyond it this
    /// process, the sampler or the robot stalled, and the robot tracked its last command and
    /// slowed down meanwhile: sampling the trajectory on would command the progress of the
    /// whole stall at once, so commands stop until samples are back, and each moving arm is
    /// then planned again from its measured position and velocity ([`GoalReason::Resumed`]).
    /// The robot's guard uses the same bound ([`tactus_ipc::MAX_COMMAND_GAP_TICKS`]): the
    /// first command after such a gap starts a new run at the measured position.
    pub max_tick_gap: u64,
}

impl InterpConfig {
    /// The interpolator within `limits` (left, right), stopping after 20 ticks without samples
    /// and starting again from the measured state after a stall of more than
    /// [`tactus_ipc::MAX_COMMAND_GAP_TICKS`].
    pub fn new(limits: [ArmLimits; 2]) -> InterpConfig {
        InterpConfig {
            limits,
            sample_timeout_ticks: 20,
            max_tick_gap: tactus_ipc::MAX_COMMAND_GAP_TICKS,
        }
    }
}

/// Statuses waiting to be published.
const STATUS_QUEUE: usize = 64;
/// Goals of one sender that may wait for their apply tick: a sender flooding far-future
/// goals fills its own share, never the others'.
pub const PENDING_PER_SENDER: usize = 4;
/// Goals waiting for their apply tick: every sender the goal topic admits has its share.
const PENDING_GOALS: usize =
    PENDING_PER_SENDER * <tactus_ipc::bus::GoalTopic as tactus_ipc::bus::Topic>::QOS.publishers;
/// Goals that arrived but were deferred to a later tick by the solve budget.
pub const GOAL_INTAKE: usize = 16;
/// Most Ruckig solves one goal can take: a two-arm waypoint goal plans each arm's first
/// segment with up to four options and the chosen one again (5 per arm), and stops an arm it
/// replaces (1).
pub const MAX_SOLVES_PER_GOAL: u32 = 11;
/// Ruckig solves the goals of one tick may use. A goal is taken only while its worst case
/// still fits, so at least two of the heaviest goals are taken per tick; the rest wait in the
/// intake, in order, for the next tick.
pub const GOAL_SOLVE_BUDGET: u32 = 2 * MAX_SOLVES_PER_GOAL;
/// The bound on Ruckig solves in any one tick: the goals' budget, a lease stop per arm, and
/// per arm a waypoint segment (5) with the stop of a goal whose segment cannot be planned (2).
pub const MAX_SOLVES_PER_TICK: u32 = GOAL_SOLVE_BUDGET + 2 + 2 * (5 + 2);
/// Joint speeds below this [rad/s] on every joint of an arm are sensor noise on a standing
/// arm (the simulator's is 0.002 rad/s): restarting from the measured state holds such an
/// arm rather than "stopping" it from noise (a stop from 0.02 rad/s moves it 0.1 mrad).
const STILL_RAD_S: f64 = 0.02;
/// A stall (no command sent) longer than this \[ticks\] plans the motion again from the measured
/// state; a shorter one (beyond the guard's gap) goes on from the last command, which the
/// robot tracked meanwhile. (Planning from the measurement after each of the many short
/// stalls of a loaded machine, the arm a state old and slowed a little, cost a replay seconds.)
const RESUME_FROM_MEASURED_TICKS: u64 = 50;
/// After a stall, a waypoint less than this far ahead \[ticks\] is passed by: the arm, slowed
/// meanwhile, reaches it only with a burst or a stop (found: ~60 ms lost at every stall of a
/// replay on a loaded machine); the plan aims at the next point.
const RESUME_LEAD_TICKS: u64 = 100;
/// Ticks a gripper goal's opening is repeated in the commands (a lost command is not fatal).
const GRIPPER_COMMAND_TICKS: u64 = 50;

type Text = FixedString<{ tactus_ipc::STATUS_TEXT_LEN }>;

#[derive(Debug, Clone, Copy)]
struct WaypointPlan {
    next: usize,
    count: usize,
    ticks: [u64; MAX_WAYPOINTS],
    position: [[f64; ARM_JOINTS]; MAX_WAYPOINTS],
}

/// A goal's identity: its sender's id with the sender's own goal id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct GoalKey {
    sender: u128,
    id: u64,
}

impl GoalKey {
    /// No goal (an arm without one).
    const NONE: GoalKey = GoalKey { sender: 0, id: 0 };

    fn of(goal: &TrajectoryGoal) -> GoalKey {
        GoalKey {
            sender: goal.sender,
            id: goal.goal_id,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct ActiveGoal {
    key: GoalKey,
    lease_ticks: u64,
    renewed: u64,
    started: bool,
    /// A target goal's target for this arm and its requested arrival tick (to plan it again
    /// after a stall).
    target: Option<([f64; ARM_JOINTS], u64)>,
    waypoints: Option<WaypointPlan>,
}

impl ActiveGoal {
    /// A goal accepted at tick `now`, not yet moving, its lease counted from `now`.
    fn new(goal: &TrajectoryGoal, now: u64) -> ActiveGoal {
        ActiveGoal {
            key: GoalKey::of(goal),
            lease_ticks: u64::from(goal.lease_ticks),
            renewed: now,
            started: false,
            target: None,
            waypoints: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Motion {
    /// Standing at `p`.
    Hold,
    /// Following `traj` from tick `start`.
    Moving { start: u64, end: u64 },
}

struct Arm {
    side: Side,
    limits: ArmLimits,
    otg: Ruckig<ARM_JOINTS, ThrowErrorHandler>,
    input: InputParameter<ARM_JOINTS>,
    traj: Trajectory<ARM_JOINTS>,
    /// For feasibility checks, so a rejected goal leaves the running trajectory untouched.
    scratch: Trajectory<ARM_JOINTS>,
    p: [f64; ARM_JOINTS],
    v: [f64; ARM_JOINTS],
    a: [f64; ARM_JOINTS],
    motion: Motion,
    /// The tick of the motion `p`, `v`, `a` were last sampled at.
    sampled_at: u64,
    goal: Option<ActiveGoal>,
    commanded: bool,
    /// The robot's holding bit for this arm in the newest sample (its commands timed out).
    holding: bool,
    /// Ruckig solves made (all time; the interpolator takes differences per tick).
    solves: u32,
    /// The state in the last command sent (position, velocity, acceleration): where a short
    /// stall goes on from.
    sent: ([f64; ARM_JOINTS], [f64; ARM_JOINTS], [f64; ARM_JOINTS]),
    /// The tick of the last start from the measured state.
    measured_at: Option<u64>,
}

impl Arm {
    fn new(side: Side, limits: ArmLimits) -> Arm {
        let input = crate::plan::ruckig_input(&limits);
        Arm {
            side,
            limits,
            otg: Ruckig::new(None, TICK_S),
            input,
            traj: Trajectory::new(None),
            scratch: Trajectory::new(None),
            p: [0.0; ARM_JOINTS],
            v: [0.0; ARM_JOINTS],
            a: [0.0; ARM_JOINTS],
            motion: Motion::Hold,
            sampled_at: 0,
            goal: None,
            commanded: true,
            holding: false,
            solves: 0,
            sent: ([0.0; ARM_JOINTS], [0.0; ARM_JOINTS], [0.0; ARM_JOINTS]),
            measured_at: None,
        }
    }

    /// Plans from the current state to `target` (with `target_velocity`), lasting at least
    /// `min_duration` \[s\], into the running trajectory (or, with `check_only`, into scratch).
    /// Returns the duration \[s\].
    fn plan(
        &mut self,
        target: &[f64; ARM_JOINTS],
        target_velocity: &[f64; ARM_JOINTS],
        target_acceleration: &[f64; ARM_JOINTS],
        min_duration: Option<f64>,
        check_only: bool,
    ) -> Result<f64, ()> {
        self.input.control_interface = ControlInterface::Position;
        for j in 0..ARM_JOINTS {
            self.input.current_position[j] = self.p[j];
            self.input.current_velocity[j] = self.v[j];
            self.input.current_acceleration[j] = self.a[j];
            self.input.target_position[j] = target[j];
            self.input.target_velocity[j] = target_velocity[j];
            self.input.target_acceleration[j] = target_acceleration[j];
        }
        self.input.minimum_duration = min_duration;
        let traj = if check_only {
            &mut self.scratch
        } else {
            &mut self.traj
        };
        self.solves = self.solves.wrapping_add(1);
        match self.otg.calculate(&self.input, traj) {
            Ok(RuckigResult::Working) | Ok(RuckigResult::Finished) => Ok(traj.get_duration()),
            _ => Err(()),
        }
    }

    /// Plans a stop: velocity and acceleration to zero within the limits.
    fn plan_stop(&mut self, now: u64) {
        if self.v.iter().chain(&self.a).all(|x| *x == 0.0) {
            self.motion = Motion::Hold;
            return;
        }
        self.input.control_interface = ControlInterface::Velocity;
        for j in 0..ARM_JOINTS {
            self.input.current_position[j] = self.p[j];
            self.input.current_velocity[j] = self.v[j];
            self.input.current_acceleration[j] = self.a[j];
            self.input.target_velocity[j] = 0.0;
            self.input.target_acceleration[j] = 0.0;
        }
        self.input.minimum_duration = None;
        self.solves = self.solves.wrapping_add(1);
        let ok = matches!(
            self.otg.calculate(&self.input, &mut self.traj),
            Ok(RuckigResult::Working | RuckigResult::Finished)
        );
        self.input.control_interface = ControlInterface::Position;
        if ok {
            self.start(now);
        } else {
            // No stop profile (should not happen within limits): hold where we are.
            self.v = [0.0; ARM_JOINTS];
            self.a = [0.0; ARM_JOINTS];
            self.motion = Motion::Hold;
        }
    }

    fn start(&mut self, now: u64) {
        let ticks = (self.traj.get_duration() / TICK_S).round() as u64;
        self.motion = Motion::Moving {
            start: now,
            end: now.saturating_add(ticks),
        };
    }

    /// Starts over from the state of the last command sent, at `now` (after a short stall:
    /// the robot tracked that command meanwhile, so the commands go on from it, continuous).
    fn restart_from_sent(&mut self, now: u64) {
        (self.p, self.v, self.a) = self.sent;
        self.sampled_at = now;
        self.motion = Motion::Hold;
    }

    /// Starts over from the robot's measured state: its position and velocity (within the
    /// limits), no acceleration, sampled at `now`. A moving arm then decelerates from how it
    /// actually moves rather than being commanded to stand still at once.
    fn restart_from_measured(&mut self, s: &JointSample, now: u64) {
        let o = self.side.joint_offset();
        let still = s.velocity[o..o + ARM_JOINTS]
            .iter()
            .all(|v| v.abs() < STILL_RAD_S);
        for j in 0..ARM_JOINTS {
            let l = &self.limits;
            self.p[j] = s.position[o + j].clamp(l.lower[j], l.upper[j]);
            let v = s.velocity[o + j];
            self.v[j] = if v.is_finite() && !still {
                v.clamp(-l.velocity[j], l.velocity[j])
            } else {
                0.0
            };
            self.a[j] = 0.0;
        }
        self.sampled_at = now;
        self.measured_at = Some(now);
        self.motion = Motion::Hold;
    }

    /// State at tick `tick` of the current trajectory.
    fn sample_at(&mut self, start: u64, tick: u64) {
        // Never before the trajectory's start (the interpolator's clock never goes back, but
        // a trajectory must not panic on a tick it was not given).
        let t = tick.saturating_sub(start) as f64 * TICK_S;
        let mut p = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        let mut v = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        let mut a = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        let mut section = None;
        self.traj.at_time(
            t,
            &mut Some(&mut p),
            &mut Some(&mut v),
            &mut Some(&mut a),
            &mut None,
            &mut section,
        );
        self.sampled_at = tick;
        for j in 0..ARM_JOINTS {
            self.p[j] = p[j].clamp(self.limits.lower[j], self.limits.upper[j]);
            self.v[j] = v[j].clamp(-self.limits.velocity[j], self.limits.velocity[j]);
            self.a[j] = a[j].clamp(-self.limits.acceleration[j], self.limits.acceleration[j]);
        }
    }
}

/// The interpolator: state between ticks.
pub struct Interpolator {
    config: InterpConfig,
    arms: [Arm; 2],
    initialized: bool,
    faulted: bool,
    /// The blocking fault bits of the newest sample ([`fault::BLOCKS_COMMANDS`]).
    robot_faults: u32,
    now: u64,
    /// The tick of the last command sent.
    commanded_tick: Option<u64>,
    ticks_without_sample: u64,
    last_sample: Stamp,
    /// The robot tick of the newest sample taken.
    last_robot_tick: Option<u64>,
    /// Samples not used because they were malformed, and why the newest was.
    bad_samples: (u64, Option<&'static str>),
    /// Samples in a row whose tick was well behind the clock (states from before a stall).
    stale_run: u64,
    pending: FixedVec<TrajectoryGoal, PENDING_GOALS>,
    /// Gripper openings [%] a gripper goal set, and the tick until which they are sent.
    gripper: [Option<(f64, u64)>; 2],
    statuses: Deque<GoalStatus, STATUS_QUEUE>,
    dropped_statuses: u64,
    /// Goals deferred by the solve budget, oldest first.
    intake: Deque<TrajectoryGoal, GOAL_INTAKE>,
    /// Solves of the last tick, and the most in any tick so far.
    last_tick_solves: u32,
    max_tick_solves: u32,
}

impl Interpolator {
    /// A new interpolator; it commands nothing until the first robot sample arrives.
    pub fn new(config: InterpConfig) -> Box<Interpolator> {
        Box::new(Interpolator {
            arms: [
                Arm::new(Side::Left, config.limits[0]),
                Arm::new(Side::Right, config.limits[1]),
            ],
            config,
            initialized: false,
            faulted: false,
            robot_faults: 0,
            now: 0,
            commanded_tick: None,
            ticks_without_sample: 0,
            last_sample: Stamp::default(),
            last_robot_tick: None,
            bad_samples: (0, None),
            stale_run: 0,
            pending: FixedVec::new(),
            gripper: [None, None],
            statuses: Deque::new(),
            dropped_statuses: 0,
            intake: Deque::new(),
            last_tick_solves: 0,
            max_tick_solves: 0,
        })
    }

    /// The next status to publish, oldest first.
    pub fn pop_status(&mut self) -> Option<GoalStatus> {
        self.statuses.pop_front()
    }

    /// Statuses lost because nobody drained the queue.
    pub fn dropped_statuses(&self) -> u64 {
        self.dropped_statuses
    }

    /// Whether commanding stopped because robot samples stopped or the robot reported it
    /// cannot be commanded ([`Interpolator::robot_faults`] tells which).
    pub fn faulted(&self) -> bool {
        self.faulted
    }

    /// The blocking fault bits ([`fault::BLOCKS_COMMANDS`]) of the newest sample: 0 while the
    /// robot is healthy (and when the fault is that samples stopped).
    pub fn robot_faults(&self) -> u32 {
        self.robot_faults
    }

    /// How many more goals the interpolator can take next tick without rejecting any: a
    /// process reads at most this many from its subscriber, leaving the rest queued there.
    pub fn goal_room(&self) -> usize {
        GOAL_INTAKE - self.intake.len()
    }

    /// Ruckig solves in the last tick, and the most in any tick so far (never above
    /// [`MAX_SOLVES_PER_TICK`]).
    pub fn solves(&self) -> (u32, u32) {
        (self.last_tick_solves, self.max_tick_solves)
    }

    fn total_solves(&self) -> u32 {
        self.arms[0].solves.wrapping_add(self.arms[1].solves)
    }

    /// The worst-case solves of taking `goal` now.
    fn cost(goal: &TrajectoryGoal) -> u32 {
        match GoalKind::from_u8(goal.kind) {
            Some(GoalKind::Waypoints) => MAX_SOLVES_PER_GOAL,
            Some(GoalKind::Target) => 5,
            Some(GoalKind::Cancel) => 2,
            Some(GoalKind::KeepAlive | GoalKind::Gripper) | None => 0,
        }
    }

    fn push_status(&mut self, status: GoalStatus) {
        if self.statuses.is_full() {
            self.statuses.pop_front();
            self.dropped_statuses += 1;
        }
        let _ = self.statuses.push_back(status);
    }

    fn say(
        &mut self,
        key: GoalKey,
        state: GoalState,
        reason: GoalReason,
        text: &str,
        arrival: u64,
        late_ms: f64,
    ) {
        let mut s = GoalStatus::new(
            key.id,
            state,
            reason,
            Stamp {
                tick: self.now,
                monotonic_ns: 0,
            },
            text,
        );
        s.sender = key.sender;
        s.arrival_tick = arrival;
        s.late_ms = late_ms;
        self.push_status(s);
    }

    /// One tick. `sample` is the robot sample that arrived this tick (if any), `goals` the goals
    /// received since the last tick. Returns the command for the robot, or `None` while there is
    /// nothing safe to command (before the first sample, or after samples stopped).
    ///
    /// The phases, in order: intake of the sample (or the count of ticks without one, and the
    /// fault after too many), the goals (deferred ones first, then the new ones, then pending
    /// ones whose apply tick has come, within [`GOAL_SOLVE_BUDGET`]), the leases, one tick
    /// along the trajectories, the command.
    pub fn step(
        &mut self,
        sample: Option<&JointSample>,
        goals: &[TrajectoryGoal],
    ) -> Option<JointCommand> {
        let solves_before = self.total_solves();
        let sample = sample.filter(|s| self.usable(s));
        let commanding = match sample {
            Some(s) if s.faults & fault::BLOCKS_COMMANDS & !fault::COMMAND_REFUSED != 0 => {
                self.robot_not_ready(s);
                false
            }
            Some(s) => {
                self.robot_faults = 0;
                self.take_sample(s);
                true
            }
            None => self.count_missing_sample(),
        };
        let command = if commanding && self.initialized {
            self.sync_to_now();
            self.take_goals(goals, solves_before);
            self.check_leases();
            if self.commanded_tick == Some(self.now) {
                // The clock stayed (a late sample after a tick counted without one): this
                // tick's command is out already, and a second, different one for the same
                // tick is what a robot's guard refuses. The next tick goes on from `now`.
                None
            } else if self.ticks_without_sample > self.config.max_tick_gap {
                // Samples late for longer than the robot's gap: the robot (or the sampler)
                // stalled. Commanding on along the trajectory, without knowing where the arm
                // is, would only take it further from what the robot does: command nothing
                // (the robot tracks the last command, then holds) and plan again from the
                // measured state when samples are back.
                None
            } else {
                self.advance();
                self.commanded_tick = Some(self.now);
                for arm in &mut self.arms {
                    arm.sent = (arm.p, arm.v, arm.a);
                }
                Some(self.command())
            }
        } else {
            self.refuse_goals(goals);
            None
        };
        self.last_tick_solves = self.total_solves().wrapping_sub(solves_before);
        self.max_tick_solves = self.max_tick_solves.max(self.last_tick_solves);
        command
    }

    /// Goals that arrive while nothing is commanded (no robot sample yet, samples stopped, the
    /// robot not ready) are rejected, each with a status saying why: a sender never waits for
    /// an answer that does not come.
    fn refuse_goals(&mut self, goals: &[TrajectoryGoal]) {
        let (reason, why) = if self.robot_faults != 0 {
            (
                GoalReason::RobotNotReady,
                "the robot cannot be commanded now (disabled, e-stop, error or an old state)",
            )
        } else if self.faulted {
            (
                GoalReason::RobotNotReady,
                "robot samples stopped: the interpolator commands nothing",
            )
        } else {
            (
                GoalReason::NoSampleYet,
                "no robot sample yet: the interpolator commands nothing",
            )
        };
        for goal in goals {
            self.reject(GoalKey::of(goal), reason, why);
        }
    }

    /// The robot tick of the newest sample taken.
    pub fn last_robot_tick(&self) -> Option<u64> {
        self.last_robot_tick
    }

    /// Samples not used so far (wrong version, NaN or infinite values, unknown fault bits,
    /// a robot tick going backwards), and why the newest of them was not.
    pub fn bad_samples(&self) -> (u64, Option<&'static str>) {
        self.bad_samples
    }

    /// Whether `s` can be used; a sample that cannot counts as a tick without one. A robot
    /// tick going back after the samples had stopped (the fault) is a new robot — a restarted
    /// simulator counts from 1 again —: the interpolator starts over on its clock and drops
    /// the goals still waiting for a tick of the old one, each with a status.
    fn usable(&mut self, s: &JointSample) -> bool {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let why = if s.version != MESSAGE_VERSION {
            Some("unknown message version")
        } else if !finite(&s.position) || !finite(&s.velocity) {
            Some("a joint position or velocity is NaN or infinite")
        } else if s.faults & !fault::KNOWN != 0 {
            Some("unknown fault bits")
        } else if s.robot.tick > tactus_ipc::MAX_TICK {
            Some("a robot tick beyond 2^53")
        } else {
            None
        };
        if let Some(why) = why {
            self.bad_samples = (self.bad_samples.0 + 1, Some(why));
            return false;
        }
        let Some(last) = self.last_robot_tick else {
            self.last_robot_tick = Some(s.robot.tick);
            return true;
        };
        if s.robot.tick >= last {
            self.last_robot_tick = Some(s.robot.tick);
            // A state from well before the clock: a robot stopped between measuring and
            // publishing sends it when it continues, a stall late (its next state catches
            // up). Taken as where the arm is, it would restart the motion from where the arm
            // was then. A robot whose clock really runs behind is followed after
            // `sample_timeout_ticks` such samples in a row.
            let behind = self.initialized
                && s.robot.tick.saturating_add(self.config.max_tick_gap) < self.now;
            if behind && self.stale_run < self.config.sample_timeout_ticks {
                self.stale_run += 1;
                self.bad_samples = (
                    self.bad_samples.0 + 1,
                    Some("a state from before a stall (its tick well behind the clock)"),
                );
                return false;
            }
            if behind {
                // Followed: the clock starts again at the robot's.
                self.new_robot(s.robot.tick);
            }
            self.stale_run = 0;
            return true;
        }
        if !self.faulted {
            self.bad_samples = (
                self.bad_samples.0 + 1,
                Some("the robot's tick went backwards"),
            );
            return false;
        }
        self.new_robot(s.robot.tick);
        true
    }

    /// A robot whose ticks start again at `tick`: the clock follows it from the next sample
    /// on; goals waiting for a tick of the old clock, and those deferred, are dropped.
    fn new_robot(&mut self, tick: u64) {
        self.initialized = false;
        self.last_robot_tick = Some(tick);
        self.commanded_tick = None;
        while let Some(goal) = self.pending.pop().or_else(|| self.intake.pop_front()) {
            self.reject(
                GoalKey::of(&goal),
                GoalReason::RobotNotReady,
                "the robot restarted (its ticks began again): a goal timed on the old clock is dropped",
            );
        }
    }

    /// Whether arm `a`, one of `arms`, is the first of them its goal drives: a goal that
    /// drives both is reported once.
    fn first_arm_of_its_goal(&self, a: usize, arms: [bool; 2]) -> bool {
        let id = |arm: &Arm| arm.goal.map(|g| g.key);
        a == 0 || !arms[0] || id(&self.arms[0]) != id(&self.arms[1])
    }

    /// Puts each moving arm's state at `now`, the tick a goal taken now plans from. One
    /// `advance` a tick leaves it there, but after a tick without a sample followed by a skip
    /// (the clock jumps) or by a late sample (the clock stays) the state is a tick off, and a
    /// plan from it would shift the motion by that tick: a jolt of the arm's velocity, which a
    /// real robot's guard refuses (found replaying over ROS on a loaded machine).
    fn sync_to_now(&mut self) {
        let now = self.now;
        for arm in &mut self.arms {
            if let Motion::Moving { start, end } = arm.motion
                && arm.sampled_at != now
                && now >= start
            {
                arm.sample_at(start, now.min(end));
            }
        }
    }

    /// A sample arrived: the clock follows it.
    fn clock_from(&mut self, s: &JointSample) {
        // The clock never goes back: after ticks without samples (counted on from the last
        // one), a late sample may carry an older tick than the count reached; the motion
        // started since must not be asked for a tick before its start.
        self.now = if self.initialized {
            self.now.max(s.robot.tick)
        } else {
            s.robot.tick
        };
        self.last_sample = s.sampled;
        self.ticks_without_sample = 0;
    }

    /// Intake: the robot's state, the mode of each arm.
    fn take_sample(&mut self, s: &JointSample) {
        let running = self.initialized && !self.faulted;
        self.clock_from(s);
        // How long since the last command went out: the clock jumped (this process stalled)
        // or commands stopped while samples were late (the sampler or the robot stalled).
        // Beyond the guard's gap the next command starts a new run at the measured arm;
        // within it the run goes on along the trajectory (the arm tracked its commands, and
        // planning from the measurement would step the command by the tracking error).
        let quiet = match self.commanded_tick {
            Some(c) if running => self.now.saturating_sub(c),
            _ => 0,
        };
        if !running {
            // The first sample, or the first after a fault: start from where the arm is and
            // how it moves (a coasting arm is stopped within the limits, not at once).
            let now = self.now;
            for arm in &mut self.arms {
                arm.restart_from_measured(s, now);
                arm.plan_stop(now);
            }
            self.initialized = true;
            self.faulted = false;
        }
        let mut held = [false; 2];
        let mut stalled = [false; 2];
        for (a, arm) in self.arms.iter_mut().enumerate() {
            let holding = s.faults & fault::holding(arm.side) != 0;
            let moving = running && matches!(arm.motion, Motion::Moving { .. });
            // A hold the robot reports just after the arm started again from its measured
            // state concerns the commands before: planning again from a measurement a tick
            // newer would only jolt the velocity by the sensor's noise.
            let just_measured = arm
                .measured_at
                .is_some_and(|t| self.now.saturating_sub(t) <= self.config.max_tick_gap);
            held[a] = moving && holding && !arm.holding && !just_measured;
            stalled[a] = moving && !held[a] && quiet > self.config.max_tick_gap;
            arm.holding = holding;
        }
        if running && s.faults & fault::COMMAND_REFUSED != 0 {
            // The robot refused a command (its guard: a jump after its own loop stalled, say)
            // and held the arm: every commanded arm starts again from where it is, its goal
            // planned again from there.
            let commanded = [self.arms[0].commanded, self.arms[1].commanded];
            self.resume(
                s,
                commanded,
                "the robot refused a command and held",
                0,
                true,
            );
        } else {
            if held.contains(&true) {
                self.resume(
                    s,
                    held,
                    "the robot held the arm (its commands timed out)",
                    0,
                    true,
                );
            }
            if stalled.contains(&true) {
                // No command reached the robot for longer than its guard's gap: it tracked
                // the last one meanwhile, so the trajectory (which ran on) is no longer where
                // the arm is. After a short stall the arm is still at that command, moving
                // much as it did: the motion goes on from it, that much later. After a long
                // one it has slowed or stopped: planned again from where it is measured.
                let mut why = Text::new();
                let _ = write!(why, "no command for {quiet} ms (a stall)");
                let measured = quiet > RESUME_FROM_MEASURED_TICKS;
                self.resume(s, stalled, &why, quiet, measured);
            }
        }
        for a in 0..2 {
            let side = self.arms[a].side;
            let free = s.arm_mode(side) == ArmMode::ZeroGravity;
            if free {
                // Someone moves this arm by hand: follow it, command nothing.
                let id = self.arms[a].goal.map(|g| g.key);
                if let Some(id) = id {
                    self.abort_goal(
                        id,
                        GoalReason::Cancelled,
                        "arm switched to zero-gravity mode",
                    );
                }
                let arm = &mut self.arms[a];
                arm.p = s.arm_position(side);
                arm.v = [0.0; ARM_JOINTS];
                arm.a = [0.0; ARM_JOINTS];
                arm.motion = Motion::Hold;
            }
            self.arms[a].commanded = !free;
        }
    }

    /// The robot held the arms in `held` (their commands timed out on the way, or it refused
    /// one, or commands stopped for a stall), `why` says which: the trajectory ran on without
    /// the arm. Each starts again from its measured state (or, with `measured` false, from the
    /// last command sent), and its goal is planned again from there: a target to its
    /// requested arrival (late if it must be), waypoints from the segment in progress, their
    /// times `shift` ticks later (a stall's length); an arm without a goal stops from how it
    /// moves.
    fn resume(&mut self, s: &JointSample, held: [bool; 2], why: &str, shift: u64, measured: bool) {
        let now = self.now;
        for a in 0..2 {
            if !held[a] {
                continue;
            }
            if measured {
                self.arms[a].restart_from_measured(s, now);
            } else {
                self.arms[a].restart_from_sent(now);
            }
            let goal = self.arms[a].goal;
            let mut late_ticks = 0;
            match goal {
                Some(ActiveGoal {
                    target: Some((target, requested_arrival)),
                    ..
                }) => {
                    // One motion to one pose at one tick (a dance's move on its beat): planned
                    // again to that tick, within every limit, as a new goal would be; late
                    // only by what the limits cannot make up. (Shifted by each stall, as a
                    // path's points are, the many short stalls of a loaded host added up to
                    // tens of ms off the beat.)
                    let arm = &mut self.arms[a];
                    let zero = [0.0; ARM_JOINTS];
                    let requested = requested_arrival.saturating_sub(now) as f64 * TICK_S;
                    let planned = arm
                        .plan(&target, &zero, &zero, None, true)
                        .and_then(|optimal| {
                            arm.plan(&target, &zero, &zero, Some(requested.max(optimal)), false)
                        });
                    if planned.is_ok() {
                        arm.start(now);
                        if let Motion::Moving { end, .. } = arm.motion {
                            late_ticks = end.saturating_sub(requested_arrival);
                        }
                    } else {
                        let id = goal.map_or(GoalKey::NONE, |g| g.key);
                        self.abort_goal(
                            id,
                            GoalReason::Planner,
                            "no trajectory within the limits from where the arm stood after a stall",
                        );
                        continue;
                    }
                }
                Some(ActiveGoal {
                    waypoints: Some(mut plan),
                    ..
                }) => {
                    // The segment in progress, again, from here, the points still to come
                    // that much later: a stall costs its own length, not a stop at the next
                    // point to make up for it.
                    plan.next = plan.next.saturating_sub(1);
                    for t in &mut plan.ticks[..plan.count] {
                        *t = t.saturating_add(shift);
                    }
                    // A point too near to reach smoothly from how the arm now moves (it
                    // slowed meanwhile) is passed by: the plan aims at the next one.
                    while plan.next + 1 < plan.count
                        && plan.ticks[plan.next] < now.saturating_add(RESUME_LEAD_TICKS)
                    {
                        plan.next += 1;
                    }
                    // Late against the time the point was asked for.
                    let late = plan.ticks[plan.next].saturating_sub(shift);
                    self.start_waypoint_segment(a, &mut plan, now);
                    if let Some(g) = self.arms[a].goal.as_mut() {
                        g.waypoints = Some(plan);
                    }
                    if let Motion::Moving { end, .. } = self.arms[a].motion {
                        late_ticks = end.saturating_sub(late);
                    }
                }
                _ => self.arms[a].plan_stop(now),
            }
            let Some(id) = self.arms[a].goal.map(|g| g.key) else {
                continue;
            };
            if !self.first_arm_of_its_goal(a, held) {
                continue;
            }
            let mut text = Text::new();
            let target = goal.is_some_and(|g| g.target.is_some());
            match (measured, target) {
                (true, _) => {
                    let _ = write!(text, "{why}: planned again from where it is");
                }
                (false, true) => {
                    let _ = write!(
                        text,
                        "{why}: planned again from the last command to its arrival"
                    );
                }
                (false, false) => {
                    let _ = write!(
                        text,
                        "{why}: goes on from the last command, {shift} ms later"
                    );
                }
            }
            let (state, late_ms) = if late_ticks > 0 {
                let _ = write!(text, ", {late_ticks} ms late");
                (GoalState::Late, late_ticks as f64)
            } else {
                (GoalState::Active, 0.0)
            };
            let arrival = match self.arms[a].motion {
                Motion::Moving { end, .. } => end,
                Motion::Hold => now,
            };
            self.say(id, state, GoalReason::Resumed, &text, arrival, late_ms);
        }
    }

    /// Faults: a sample that says the robot cannot be commanded (disabled, e-stop, error, or
    /// its state too old). Nothing is commanded; running goals are aborted; the next healthy
    /// sample starts over from the measured position.
    fn robot_not_ready(&mut self, s: &JointSample) {
        self.clock_from(s);
        self.robot_faults = s.faults & fault::BLOCKS_COMMANDS;
        if !self.initialized || self.faulted {
            return;
        }
        self.faulted = true;
        let text = if self.robot_faults & fault::ROBOT_ESTOP != 0 {
            "e-stop asserted: commanding stopped"
        } else if self.robot_faults & fault::ROBOT_DISABLED != 0 {
            "robot disabled: commanding stopped"
        } else if self.robot_faults & fault::ROBOT_ERROR != 0 {
            "robot reports an error: commanding stopped"
        } else if self.robot_faults & fault::OTHER_COMMANDER != 0 {
            "another node commands the same arm: commanding stopped"
        } else if self.robot_faults & fault::COMMAND_REFUSED != 0 {
            "the robot refused a command as unsafe: holding where it is"
        } else {
            "robot state too old: commanding stopped"
        };
        for a in 0..2 {
            if let Some(id) = self.arms[a].goal.map(|g| g.key) {
                self.abort_goal(id, GoalReason::RobotNotReady, text);
            }
        }
    }

    /// Faults: a tick without a sample. Returns whether commanding goes on (false before the
    /// first sample and once samples have been missing for too long).
    fn count_missing_sample(&mut self) -> bool {
        if !self.initialized {
            return false;
        }
        self.now += 1;
        self.ticks_without_sample += 1;
        if self.faulted {
            // Only a healthy sample ends a fault: a tick without one after a sample that
            // said "not ready" (which restarted the count) commands nothing. (It once
            // commanded the trajectory of before a robot's stall, 0.24 rad from the arm.)
            return false;
        }
        if self.ticks_without_sample <= self.config.sample_timeout_ticks {
            return true;
        }
        if !self.faulted {
            self.faulted = true;
            for a in 0..2 {
                if let Some(id) = self.arms[a].goal.map(|g| g.key) {
                    self.abort_goal(
                        id,
                        GoalReason::SamplesStale,
                        "robot samples stopped: commanding stopped",
                    );
                }
            }
        }
        false
    }

    /// Whether a goal of worst-case `cost` still fits this tick's budget.
    fn fits(&self, cost: u32, solves_before: u32) -> bool {
        let used = self.total_solves().wrapping_sub(solves_before);
        cost == 0 || used + cost <= GOAL_SOLVE_BUDGET
    }

    /// Queue: deferred goals, then this tick's, then pending goals whose apply tick has come,
    /// each taken only while the solve budget allows; the others wait (in the intake or the
    /// pending list), in order.
    fn take_goals(&mut self, goals: &[TrajectoryGoal], solves_before: u32) {
        while let Some(goal) = self.intake.front().copied() {
            if !self.fits(Self::cost(&goal), solves_before) {
                break;
            }
            self.intake.pop_front();
            self.route_goal(&goal);
        }
        for goal in goals {
            if self.intake.is_empty() && self.fits(Self::cost(goal), solves_before) {
                self.route_goal(goal);
            } else if self.intake.push_back(*goal).is_err() {
                let now = self.now;
                self.say(
                    GoalKey::of(goal),
                    GoalState::Rejected,
                    GoalReason::Malformed,
                    "too many goals at once: the interpolator's intake is full",
                    now,
                    0.0,
                );
            }
        }
        let mut i = 0;
        while i < self.pending.len() {
            if self.pending[i].apply_tick <= self.now
                && self.fits(Self::cost(&self.pending[i]), solves_before)
            {
                let goal = self.pending.remove(i);
                self.handle_goal(&goal);
            } else {
                i += 1;
            }
        }
    }

    /// A goal taken now: into the pending list if its apply tick is still to come, else
    /// handled.
    /// Why `tick` (the goal's `what`) is too far ahead, if it is more than
    /// [`tactus_ipc::MAX_GOAL_HORIZON_TICKS`] after now.
    fn beyond_horizon(&self, what: &str, tick: u64) -> Option<Text> {
        let ahead = tick.saturating_sub(self.now);
        (ahead > tactus_ipc::MAX_GOAL_HORIZON_TICKS).then(|| {
            let mut text = Text::new();
            let _ = write!(
                text,
                "{what} {tick} is {:.0} h ahead (now {}): at most a day",
                ahead as f64 * TICK_S / 3600.0,
                self.now
            );
            text
        })
    }

    fn route_goal(&mut self, goal: &TrajectoryGoal) {
        if let Some(text) = self.beyond_horizon("apply tick", goal.apply_tick) {
            return self.reject(GoalKey::of(goal), GoalReason::OutOfRange, &text);
        }
        if goal.apply_tick > self.now && GoalKind::from_u8(goal.kind) != Some(GoalKind::KeepAlive) {
            let of_sender = self
                .pending
                .iter()
                .filter(|g| g.sender == goal.sender)
                .count();
            if of_sender >= PENDING_PER_SENDER || self.pending.push(*goal).is_err() {
                self.reject(
                    GoalKey::of(goal),
                    GoalReason::Malformed,
                    "too many goals of this sender waiting for their apply tick (at most 4)",
                );
            }
        } else {
            self.handle_goal(goal);
        }
    }

    fn command(&self) -> JointCommand {
        let mut cmd = JointCommand {
            version: MESSAGE_VERSION,
            stamp: Stamp {
                tick: self.now,
                monotonic_ns: 0,
            },
            sample: self.last_sample,
            ..JointCommand::default()
        };
        for arm in &self.arms {
            if !arm.commanded {
                continue;
            }
            cmd.arms |= arm_bits::of(arm.side);
            let o = arm.side.joint_offset();
            cmd.position[o..o + ARM_JOINTS].copy_from_slice(&arm.p);
            cmd.velocity[o..o + ARM_JOINTS].copy_from_slice(&arm.v);
            cmd.acceleration[o..o + ARM_JOINTS].copy_from_slice(&arm.a);
        }
        for side in Side::BOTH {
            if let Some((g, until)) = self.gripper[side.index()]
                && self.now < until
            {
                cmd.grippers |= arm_bits::of(side);
                cmd.gripper[side.index()] = g;
            }
        }
        cmd
    }

    /// Moves every arm one tick along its trajectory: the state for tick `now + 1`.
    fn advance(&mut self) {
        let next = self.now + 1;
        for a in 0..2 {
            let Motion::Moving { start, end } = self.arms[a].motion else {
                continue;
            };
            if let Some(g) = self.arms[a].goal.as_mut()
                && !g.started
            {
                g.started = true;
                let id = g.key;
                self.say(id, GoalState::Active, GoalReason::None, "moving", end, 0.0);
            }
            self.arms[a].sample_at(start, next.min(end));
            if next < end {
                continue;
            }
            let goal = self.arms[a].goal;
            if let Some(mut plan) = goal.and_then(|g| g.waypoints)
                && plan.next < plan.count
            {
                // The waypoint was passed at `end`, this tick or one the loop skipped: carry on
                // from exactly that state and tick (from `next` the motion would shift by the
                // ticks skipped, a jolt of its velocity), then take the new segment to `next`.
                self.start_waypoint_segment(a, &mut plan, end);
                if let Some(g) = self.arms[a].goal.as_mut() {
                    g.waypoints = Some(plan);
                }
                if next > end
                    && let Motion::Moving { start, end } = self.arms[a].motion
                {
                    self.arms[a].sample_at(start, next.min(end));
                }
                continue;
            }
            let arm = &mut self.arms[a];
            arm.motion = Motion::Hold;
            arm.v = [0.0; ARM_JOINTS];
            arm.a = [0.0; ARM_JOINTS];
            let Some(goal) = goal else { continue };
            arm.goal = None;
            let other_busy = self.arms[1 - a].goal.is_some_and(|g| g.key == goal.key);
            if !other_busy {
                self.say(
                    goal.key,
                    GoalState::Reached,
                    GoalReason::None,
                    "arrived",
                    end,
                    0.0,
                );
            }
        }
    }

    fn check_leases(&mut self) {
        for a in 0..2 {
            let Some(g) = self.arms[a].goal else { continue };
            if g.lease_ticks > 0 && self.now.saturating_sub(g.renewed) > g.lease_ticks {
                self.abort_goal(
                    g.key,
                    GoalReason::LeaseExpired,
                    "sender stopped renewing its lease: stopping and holding",
                );
            }
        }
    }

    /// Stops every arm driven by goal `id` (decelerating within limits) and reports it.
    fn abort_goal(&mut self, id: GoalKey, reason: GoalReason, text: &str) {
        let mut found = false;
        for a in 0..2 {
            if self.arms[a].goal.is_some_and(|g| g.key == id) {
                found = true;
                self.arms[a].goal = None;
                let now = self.now;
                self.arms[a].plan_stop(now);
            }
        }
        if found {
            let now = self.now;
            self.say(id, GoalState::Aborted, reason, text, now, 0.0);
        }
    }

    /// Cancels the sender's goal `id`, moving or still waiting for its apply tick; a sender
    /// can cancel only its own goals.
    fn cancel(&mut self, id: GoalKey) {
        let mut found = self
            .arms
            .iter()
            .any(|a| a.goal.is_some_and(|g| g.key == id));
        self.abort_goal(id, GoalReason::Cancelled, "cancelled by its sender");
        let mut i = 0;
        while i < self.pending.len() {
            if GoalKey::of(&self.pending[i]) == id {
                self.pending.remove(i);
                if !found {
                    found = true;
                    let now = self.now;
                    self.say(
                        id,
                        GoalState::Aborted,
                        GoalReason::Cancelled,
                        "cancelled by its sender before it began",
                        now,
                        0.0,
                    );
                }
            } else {
                i += 1;
            }
        }
        if !found {
            self.reject(
                id,
                GoalReason::NotFound,
                "cancel: this sender has no such goal moving or waiting",
            );
        }
    }

    fn reject(&mut self, id: GoalKey, reason: GoalReason, text: &str) {
        let now = self.now;
        self.say(id, GoalState::Rejected, reason, text, now, 0.0);
    }

    fn handle_goal(&mut self, goal: &TrajectoryGoal) {
        let id = GoalKey::of(goal);
        let kind = GoalKind::from_u8(goal.kind);
        if goal.version != MESSAGE_VERSION || kind.is_none() || (goal.arms & !arm_bits::BOTH) != 0 {
            return self.reject(
                id,
                GoalReason::Malformed,
                "unknown message version, goal kind or arm bits",
            );
        }
        match kind {
            Some(GoalKind::KeepAlive) => {
                for arm in &mut self.arms {
                    if let Some(g) = arm.goal.as_mut()
                        && g.key == id
                    {
                        g.renewed = self.now;
                    }
                }
            }
            Some(GoalKind::Cancel) => self.cancel(id),
            Some(GoalKind::Target) => self.accept_target(goal),
            Some(GoalKind::Waypoints) => self.accept_waypoints(goal),
            Some(GoalKind::Gripper) => self.accept_gripper(goal),
            None => unreachable!("checked above"),
        }
    }

    /// Gripper openings from now on, sent for [`GRIPPER_COMMAND_TICKS`] (the robot keeps a
    /// gripper where it was last sent; sending it for ever would override the gripper
    /// buttons of a person teaching the arm afterwards).
    fn accept_gripper(&mut self, goal: &TrajectoryGoal) {
        let id = GoalKey::of(goal);
        if goal.arms == 0 {
            return self.reject(id, GoalReason::Malformed, "gripper goal names no arm");
        }
        for side in Side::BOTH {
            if goal.arms & arm_bits::of(side) == 0 {
                continue;
            }
            let g = goal.target[side.index()][0];
            if !(g.is_finite() && (0.0..=100.0).contains(&g)) {
                let mut text = Text::new();
                let _ = write!(text, "{} gripper opening {g} is not 0 … 100 %", side.name());
                return self.reject(id, GoalReason::OutOfRange, &text);
            }
        }
        for side in Side::BOTH {
            if goal.arms & arm_bits::of(side) != 0 {
                self.gripper[side.index()] = Some((
                    goal.target[side.index()][0],
                    self.now + GRIPPER_COMMAND_TICKS,
                ));
            }
        }
        let now = self.now;
        self.say(
            id,
            GoalState::Reached,
            GoalReason::None,
            "gripper set",
            now,
            0.0,
        );
    }

    /// Checks one arm's target; on failure, writes the reason into `text`.
    fn check_position(
        &self,
        side: Side,
        q: &[f64; ARM_JOINTS],
        text: &mut Text,
    ) -> Result<(), GoalReason> {
        let l = &self.arms[side.index()].limits;
        for j in 0..ARM_JOINTS {
            if !q[j].is_finite() {
                let _ = write!(
                    text,
                    "{}_{} target is {}, not a finite number",
                    side.name(),
                    JOINT_SUFFIXES[j],
                    q[j]
                );
                return Err(GoalReason::NotFinite);
            }
            if q[j] < l.lower[j] || q[j] > l.upper[j] {
                let _ = write!(
                    text,
                    "{}_{} target {:.4} rad is outside its range [{:.4}, {:.4}]",
                    side.name(),
                    JOINT_SUFFIXES[j],
                    q[j],
                    l.lower[j],
                    l.upper[j]
                );
                return Err(GoalReason::OutOfRange);
            }
        }
        Ok(())
    }

    fn accept_target(&mut self, goal: &TrajectoryGoal) {
        let id = GoalKey::of(goal);
        if goal.arms == 0 {
            return self.reject(id, GoalReason::Malformed, "goal drives no arm");
        }
        let mut text = Text::new();
        for side in Side::BOTH {
            if goal.arms & arm_bits::of(side) == 0 {
                continue;
            }
            if let Err(reason) = self.check_position(side, &goal.target[side.index()], &mut text) {
                return self.reject(id, reason, &text);
            }
            let arrival = goal.arrival_tick[side.index()];
            if arrival <= self.now {
                let _ = write!(
                    text,
                    "{side} arrival tick {arrival} is in the past (now {})",
                    self.now
                );
                return self.reject(id, GoalReason::InThePast, &text);
            }
            if let Some(text) = self.beyond_horizon("arrival tick", arrival) {
                return self.reject(id, GoalReason::OutOfRange, &text);
            }
        }
        // Time-optimal durations first, to know whether the requested arrival is feasible.
        let mut duration = [0.0f64; 2];
        for side in Side::BOTH {
            let a = side.index();
            if goal.arms & arm_bits::of(side) == 0 {
                continue;
            }
            let requested = (goal.arrival_tick[a] - self.now) as f64 * TICK_S;
            let Ok(optimal) = self.arms[a].plan(
                &goal.target[a],
                &[0.0; ARM_JOINTS],
                &[0.0; ARM_JOINTS],
                None,
                true,
            ) else {
                let _ = write!(text, "no trajectory for the {side} arm within its limits");
                return self.reject(id, GoalReason::Planner, &text);
            };
            duration[a] = requested.max(optimal);
        }
        // Arms asked to arrive together stay together, even when one of them must be late.
        if goal.arms == arm_bits::BOTH && goal.arrival_tick[0] == goal.arrival_tick[1] {
            let t = duration[0].max(duration[1]);
            duration = [t, t];
        }
        self.replace_goals_of(goal.arms, id);
        let mut late_ms: f64 = 0.0;
        let mut arrival = 0;
        for side in Side::BOTH {
            let a = side.index();
            if goal.arms & arm_bits::of(side) == 0 {
                continue;
            }
            let target = goal.target[a];
            if self.arms[a]
                .plan(
                    &target,
                    &[0.0; ARM_JOINTS],
                    &[0.0; ARM_JOINTS],
                    Some(duration[a]),
                    false,
                )
                .is_err()
            {
                let _ = write!(text, "no trajectory for the {side} arm within its limits");
                self.arms[a].plan_stop(self.now);
                return self.reject(id, GoalReason::Planner, &text);
            }
            let now = self.now;
            self.arms[a].start(now);
            if let Motion::Moving { end, .. } = self.arms[a].motion {
                arrival = arrival.max(end);
                late_ms = late_ms.max(end.saturating_sub(goal.arrival_tick[a]) as f64);
            }
            let mut active = ActiveGoal::new(goal, self.now);
            active.target = Some((target, goal.arrival_tick[a]));
            self.arms[a].goal = Some(active);
        }
        if late_ms > 0.0 {
            let _ = write!(
                text,
                "arrives {late_ms:.0} ms late: the requested time is too short for the limits"
            );
            self.say(
                id,
                GoalState::Late,
                GoalReason::None,
                &text,
                arrival,
                late_ms,
            );
        } else {
            self.say(
                id,
                GoalState::Accepted,
                GoalReason::None,
                "accepted",
                arrival,
                0.0,
            );
        }
    }

    fn accept_waypoints(&mut self, goal: &TrajectoryGoal) {
        let id = GoalKey::of(goal);
        let count = goal.waypoint_count as usize;
        if goal.arms == 0 || count == 0 || count > MAX_WAYPOINTS {
            return self.reject(
                id,
                GoalReason::Malformed,
                "waypoint goal needs arms and 1..=64 waypoints",
            );
        }
        let mut text = Text::new();
        let mut previous = self.now;
        if let Some(text) =
            self.beyond_horizon("last waypoint tick", goal.waypoints[count - 1].tick)
        {
            return self.reject(id, GoalReason::OutOfRange, &text);
        }
        for (k, w) in goal.waypoints[..count].iter().enumerate() {
            if w.tick <= previous {
                let reason = if k == 0 {
                    GoalReason::InThePast
                } else {
                    GoalReason::NonMonotonic
                };
                let _ = if k == 0 {
                    write!(
                        text,
                        "first waypoint tick {} is in the past (now {})",
                        w.tick, self.now
                    )
                } else {
                    write!(
                        text,
                        "waypoint {k} tick {} does not come after tick {previous}",
                        w.tick
                    )
                };
                return self.reject(id, reason, &text);
            }
            previous = w.tick;
            for side in Side::BOTH {
                if goal.arms & arm_bits::of(side) == 0 {
                    continue;
                }
                let o = side.joint_offset();
                let q: [f64; ARM_JOINTS] = core::array::from_fn(|j| w.position[o + j]);
                if let Err(reason) = self.check_position(side, &q, &mut text) {
                    let _ = write!(text, " (waypoint {k})");
                    return self.reject(id, reason, &text);
                }
            }
        }
        self.replace_goals_of(goal.arms, id);
        for side in Side::BOTH {
            if goal.arms & arm_bits::of(side) == 0 {
                continue;
            }
            let a = side.index();
            let o = side.joint_offset();
            let mut plan = WaypointPlan {
                next: 0,
                count,
                ticks: [0; MAX_WAYPOINTS],
                position: [[0.0; ARM_JOINTS]; MAX_WAYPOINTS],
            };
            for (k, w) in goal.waypoints[..count].iter().enumerate() {
                plan.ticks[k] = w.tick;
                plan.position[k] = core::array::from_fn(|j| w.position[o + j]);
            }
            self.arms[a].goal = Some(ActiveGoal::new(goal, self.now));
            let now = self.now;
            self.start_waypoint_segment(a, &mut plan, now);
            if let Some(g) = self.arms[a].goal.as_mut() {
                g.waypoints = Some(plan);
            }
        }
        let last = goal.waypoints[count - 1].tick;
        self.say(
            id,
            GoalState::Accepted,
            GoalReason::None,
            "accepted: waypoints",
            last,
            0.0,
        );
    }

    /// Plans the segment to waypoint `plan.next`, starting at tick `from`, passing through it
    /// at its tick (or as soon as the limits allow) with a velocity that carries on towards the
    /// waypoint after it.
    fn start_waypoint_segment(&mut self, a: usize, plan: &mut WaypointPlan, from: u64) {
        let k = plan.next;
        plan.next += 1;
        let arm = &mut self.arms[a];
        let target = plan.position[k];
        let mut through = [0.0; ARM_JOINTS];
        let mut bend = [0.0; ARM_JOINTS];
        if k + 1 < plan.count {
            let (p0, t0) = if k == 0 {
                (arm.p, from)
            } else {
                (plan.position[k - 1], plan.ticks[k - 1])
            };
            let t1 = plan.ticks[k];
            let (p2, t2) = (plan.position[k + 1], plan.ticks[k + 1]);
            let span = (t2 - t0.min(t2 - 1)) as f64 * TICK_S;
            let (before, after) = (
                (t1 - t0.min(t1 - 1)) as f64 * TICK_S,
                (t2 - t1) as f64 * TICK_S,
            );
            for j in 0..ARM_JOINTS {
                let v = (p2[j] - p0[j]) / span;
                // Keep headroom: a waypoint passed at full speed leaves no room to turn.
                through[j] = v.clamp(-0.8 * arm.limits.velocity[j], 0.8 * arm.limits.velocity[j]);
                // The path's curvature at the waypoint (second difference), so a densely
                // sampled smooth path is followed without braking to zero acceleration at
                // every point.
                let a = 2.0 * ((p2[j] - target[j]) / after - (target[j] - p0[j]) / before) / span;
                bend[j] = a.clamp(
                    -0.5 * arm.limits.acceleration[j],
                    0.5 * arm.limits.acceleration[j],
                );
            }
        }
        let requested = plan.ticks[k].saturating_sub(from).max(1) as f64 * TICK_S;
        // A pass-through velocity can make the point unreachable in time (a reversal needs room
        // to brake); then try half of it, then stopping at the point. If none is in time (the
        // arm is behind), take the quickest, so a late arm catches up instead of falling
        // further behind by stopping at every point.
        let options = [(1.0, 1.0), (1.0, 0.0), (0.5, 0.0), (0.0, 0.0)];
        let scaled = |(sv, sa): (f64, f64)| -> ([f64; ARM_JOINTS], [f64; ARM_JOINTS]) {
            (
                core::array::from_fn(|j| through[j] * sv),
                core::array::from_fn(|j| bend[j] * sa),
            )
        };
        // The common case, one plan: the first option is in time.
        let (v, a) = scaled(options[0]);
        let mut planned = arm.plan(&target, &v, &a, Some(requested), false);
        if !planned.is_ok_and(|d| d <= requested + 0.5 * TICK_S) {
            let mut best: Option<((f64, f64), f64)> = planned.ok().map(|d| (options[0], d));
            for &option in &options[1..] {
                let (v, a) = scaled(option);
                if let Ok(d) = arm.plan(&target, &v, &a, Some(requested), true) {
                    if d <= requested + 0.5 * TICK_S {
                        best = Some((option, d));
                        break;
                    }
                    if best.is_none_or(|(_, b)| d < b) {
                        best = Some((option, d));
                    }
                }
            }
            planned = match best {
                Some((option, _)) => {
                    let (v, a) = scaled(option);
                    arm.plan(&target, &v, &a, Some(requested), false)
                }
                None => Err(()),
            };
        }
        if planned.is_ok() {
            arm.start(from);
        } else {
            let id = arm.goal.map_or(GoalKey::NONE, |g| g.key);
            self.abort_goal(
                id,
                GoalReason::Planner,
                "no trajectory through a waypoint within the limits",
            );
        }
    }

    /// Aborts (as replaced) goals on the arms in `arms`, except goal `new_id`; arms they drove
    /// that the new goal does not drive stop within their limits.
    fn replace_goals_of(&mut self, arms: u8, new_id: GoalKey) {
        for side in Side::BOTH {
            if arms & arm_bits::of(side) == 0 {
                continue;
            }
            let Some(old) = self.arms[side.index()].goal else {
                continue;
            };
            if old.key == new_id {
                continue;
            }
            for other in Side::BOTH {
                let arm = &mut self.arms[other.index()];
                if arm.goal.is_some_and(|g| g.key == old.key) {
                    arm.goal = None;
                    if arms & arm_bits::of(other) == 0 {
                        let now = self.now;
                        self.arms[other.index()].plan_stop(now);
                    }
                }
            }
            let now = self.now;
            self.say(
                old.key,
                GoalState::Aborted,
                GoalReason::Replaced,
                "replaced by a newer goal",
                now,
                0.0,
            );
        }
    }
}

#[cfg(test)]
mod tests;
