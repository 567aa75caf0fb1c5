//! The stack in one process, in lockstep: robot, sampler and interpolator stepping together,
//! one tick per [`LockstepStack::step`]. Goals go in, samples, commands and statuses come
//! out, exactly as the three processes would exchange them, without the bus. Replays, the
//! dance tests, the demo and the examples run on it; it is deterministic (same robot, same
//! goals → bit-identical samples).

use tactus_ipc::robot::{RobotBackend, RobotClock, RobotCommand};
use tactus_ipc::{GoalStatus, JointCommand, JointSample, Tick, TrajectoryGoal};

use crate::stack::StackError;
use crate::{InterpConfig, Interpolator, Sampler};

/// Robot, sampler and interpolator of one stack, stepping together.
///
/// ```
/// use tactus_ipc::robot::{ArmCommand, BackendError, RobotBackend, RobotClock, RobotCommand, RobotState};
/// use tactus_ipc::{ArmLimits, ArmMode, Side, Tick, TrajectoryGoal, GoalState};
/// use tactus_rt::InterpConfig;
/// use tactus_rt::stack::LockstepStack;
///
/// /// A robot that is wherever it was last commanded (an ideal position controller).
/// struct Ideal(RobotState);
/// impl RobotBackend for Ideal {
///     fn describe(&self) -> String { "an ideal robot".into() }
///     fn clock(&self) -> RobotClock { RobotClock::Stepped }
///     fn tick(&self) -> Tick { self.0.tick }
///     fn advance_to(&mut self, tick: Tick) -> Result<(), BackendError> { self.0.tick = tick; Ok(()) }
///     fn read_state(&mut self) -> Result<RobotState, BackendError> { Ok(self.0) }
///     fn send_command(&mut self, c: &RobotCommand) -> Result<(), BackendError> {
///         for side in Side::BOTH {
///             if let Some(arm) = c.arms[side.index()] {
///                 self.0.position[side.joint_offset()..][..7].copy_from_slice(&arm.position);
///             }
///         }
///         Ok(())
///     }
///     fn set_mode(&mut self, _: Side, _: ArmMode) -> Result<(), BackendError> { Ok(()) }
/// }
///
/// let state = RobotState { tick: Tick(0), position: [0.0; 14], velocity: [0.0; 14],
///     effort: [0.0; 14], gripper: [100.0; 2], mode: [ArmMode::Position; 2], holding: [false; 2],
///     measured_ns: 0, faults: 0 };
/// let limits = ArmLimits { lower: [-3.0; 7], upper: [3.0; 7], velocity: [1.0; 7],
///     acceleration: [4.0; 7], jerk: [20.0; 7] };
/// let mut stack = LockstepStack::new(Ideal(state), InterpConfig::new([limits; 2])).unwrap();
/// // The left arm to 0.5 rad in every joint, arriving at tick 2000.
/// let goal = TrajectoryGoal::target(1, Side::Left, [0.5; 7], 2000);
/// let mut reached = None;
/// for tick in 0..2500 {
///     let goals = if tick == 0 { std::slice::from_ref(&goal) } else { &[] };
///     stack.step(goals).unwrap();
///     while let Some(s) = stack.pop_status() {
///         if s.goal_state() == GoalState::Reached { reached = Some(s.arrival_tick); }
///     }
/// }
/// assert_eq!(reached, Some(2000));
/// assert!((stack.sample().position[0] - 0.5).abs() < 1e-9);
/// ```
pub struct LockstepStack<B: RobotBackend> {
    robot: B,
    sampler: Sampler,
    interp: Box<Interpolator>,
    sample: JointSample,
}

impl<B: RobotBackend> LockstepStack<B> {
    /// A stack around `robot` (which must step on request: a simulator) with an interpolator
    /// set up by `config`.
    pub fn new(mut robot: B, config: InterpConfig) -> Result<LockstepStack<B>, StackError> {
        if robot.clock() != RobotClock::Stepped {
            return Err(StackError::NoLockstep {
                robot: robot.describe(),
            });
        }
        let mut sampler = Sampler::new();
        let state = robot.read_state()?.to_message(0);
        let sample = sampler.step(Some(&state), 0).unwrap_or(state);
        Ok(LockstepStack {
            robot,
            sampler,
            interp: Interpolator::new(config),
            sample,
        })
    }

    /// The sample of the current tick: what the interpolator sees at the next step, and
    /// what a recorder or a conductor reads now.
    pub fn sample(&self) -> &JointSample {
        &self.sample
    }

    /// The current tick.
    pub fn tick(&self) -> u64 {
        self.sample.robot.tick
    }

    /// One tick: the interpolator takes `goals` and the current sample, its command goes to
    /// the robot, the robot steps to the next tick and the sampler stamps its state. Returns
    /// the command sent (none while the interpolator has nothing to command).
    pub fn step(&mut self, goals: &[TrajectoryGoal]) -> Result<Option<JointCommand>, StackError> {
        let command = self.interp.step(Some(&self.sample), goals);
        if let Some(c) = &command {
            self.robot.send_command(&RobotCommand::from_message(c))?;
        }
        let next = Tick(self.robot.tick().0 + 1);
        self.robot.advance_to(next)?;
        let state = self.robot.read_state()?.to_message(0);
        if let Some(s) = self.sampler.step(Some(&state), 0) {
            self.sample = s;
        }
        Ok(command)
    }

    /// The next goal status the interpolator has to report, oldest first.
    pub fn pop_status(&mut self) -> Option<GoalStatus> {
        self.interp.pop_status()
    }

    /// The robot, to change what acts on it (external forces, modes).
    pub fn robot_mut(&mut self) -> &mut B {
        &mut self.robot
    }
}
