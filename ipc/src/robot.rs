//! The robot seam: the robot as the rest of tactus sees it — read the state, send a command,
//! set a mode, let time pass. The simulator (`tactus_sim::SimBaxter`) implements
//! [`RobotBackend`]; a hardware backend (Baxter over ROS 1) implements the same trait, so the
//! robot process (`tactus_rt::stack::robot`) and the in-process lockstep stack
//! (`tactus_rt::stack::LockstepStack`) never assume they talk to a simulator. The types live
//! here, in the shared vocabulary, so that `rt` and `sim` both see them and neither depends on
//! the other.

use crate::messages::{JointCommand, JointSample, MESSAGE_VERSION, Stamp, arm_bits, fault};
use crate::{ARM_JOINTS, ArmMode, NUM_JOINTS, Side, Tick};

/// What the robot's sensors report at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// The tick the state was measured at.
    pub tick: Tick,
    /// Joint angles \[rad\], left s0..w2 then right s0..w2.
    pub position: [f64; NUM_JOINTS],
    /// Joint velocities [rad/s].
    pub velocity: [f64; NUM_JOINTS],
    /// Joint torques applied by the motors [N m].
    pub effort: [f64; NUM_JOINTS],
    /// Gripper opening, 0 (closed) … 100 (open) [%], left then right.
    pub gripper: [f64; 2],
    /// Control mode of each arm.
    pub mode: [ArmMode; 2],
    /// Whether each arm is holding still because its commands timed out.
    pub holding: [bool; 2],
    /// When the state was measured on the monotonic clock \[ns\]; 0 for "at `tick`" (the
    /// simulator, whose state is always this tick's). A hardware backend gives the arrival
    /// time of the robot's message, so the stack can tell how old it is.
    pub measured_ns: u64,
    /// Health bits the robot itself reports ([`fault::ROBOT_DISABLED`], [`fault::ROBOT_ESTOP`],
    /// [`fault::ROBOT_ERROR`]); 0 for a healthy robot.
    pub faults: u32,
}

impl RobotState {
    /// The state as the robot process publishes it (`robot/state`), stamped with the robot's
    /// tick and `now_ns` on the monotonic clock (0 in lockstep): `robot.monotonic_ns` is
    /// when it was measured ([`RobotState::measured_ns`], or `now_ns`), `sampled.monotonic_ns`
    /// when it is published, so their difference is its age. The sampler fills in the
    /// sequence number and its own stamp.
    pub fn to_message(&self, now_ns: u64) -> JointSample {
        let sampled = Stamp {
            tick: self.tick.0,
            monotonic_ns: now_ns,
        };
        let measured = Stamp {
            tick: self.tick.0,
            monotonic_ns: if self.measured_ns > 0 {
                self.measured_ns
            } else {
                now_ns
            },
        };
        let mut faults = self.faults & fault::BLOCKS_COMMANDS;
        if self.holding[0] {
            faults |= fault::LEFT_HOLDING;
        }
        if self.holding[1] {
            faults |= fault::RIGHT_HOLDING;
        }
        JointSample {
            version: MESSAGE_VERSION,
            mode: [self.mode[0] as u8, self.mode[1] as u8],
            faults,
            sequence: 0,
            robot: measured,
            sampled,
            position: self.position,
            velocity: self.velocity,
            effort: self.effort,
            gripper: self.gripper,
        }
    }

    /// Marks the state [`fault::STATE_OLD`] when it was measured more than `max_age_ns`
    /// before `now_ns` (a state without a measurement time, the simulator's, is never old).
    pub fn mark_if_older_than(&mut self, now_ns: u64, max_age_ns: u64) {
        if self.measured_ns > 0 && now_ns.saturating_sub(self.measured_ns) > max_age_ns {
            self.faults |= fault::STATE_OLD;
        }
    }

    /// The seven joint angles of one arm.
    pub fn arm_position(&self, side: Side) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| self.position[side.joint_offset() + j])
    }

    /// The seven joint velocities of one arm.
    pub fn arm_velocity(&self, side: Side) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| self.velocity[side.joint_offset() + j])
    }
}

/// A position command for one arm, with an optional velocity feed-forward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmCommand {
    /// Target joint angles \[rad\].
    pub position: [f64; ARM_JOINTS],
    /// Joint velocities expected at that position [rad/s] (zeros for a plain position command).
    pub velocity: [f64; ARM_JOINTS],
}

impl ArmCommand {
    /// A command to hold still at `position`.
    pub fn hold(position: [f64; ARM_JOINTS]) -> ArmCommand {
        ArmCommand {
            position,
            velocity: [0.0; ARM_JOINTS],
        }
    }
}

/// One command message: either arm and either gripper may be left out.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotCommand {
    /// The tick the command was computed for (the interpolator's): consecutive commands are
    /// this many ticks apart, whatever the wall clock did between their arrivals.
    pub tick: Tick,
    /// Joint command per arm (left, right).
    pub arms: [Option<ArmCommand>; 2],
    /// Gripper target opening per arm, 0 … 100 [%].
    pub grippers: [Option<f64>; 2],
}

impl RobotCommand {
    /// The backend command carried by an interpolator's command message: the arms and
    /// grippers its bits name, the others left out.
    pub fn from_message(cmd: &JointCommand) -> RobotCommand {
        let mut out = RobotCommand {
            tick: Tick(cmd.stamp.tick),
            ..RobotCommand::default()
        };
        for side in Side::BOTH {
            let o = side.joint_offset();
            if cmd.arms & arm_bits::of(side) != 0 {
                out.arms[side.index()] = Some(ArmCommand {
                    position: std::array::from_fn(|j| cmd.position[o + j]),
                    velocity: std::array::from_fn(|j| cmd.velocity[o + j]),
                });
            }
            if cmd.grippers & arm_bits::of(side) != 0 {
                out.grippers[side.index()] = Some(cmd.gripper[side.index()]);
            }
        }
        out
    }
}

/// Why the robot refused or could not take a request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// A command value is NaN or infinite.
    #[error("{side} arm command: {what} of joint {joint} is {value}, not a finite number")]
    NotFinite {
        /// Which arm.
        side: Side,
        /// Joint name.
        joint: String,
        /// Position or velocity.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A gripper target outside 0 … 100 %.
    #[error("{side} gripper target {value} is outside 0..=100 %")]
    GripperOutOfRange {
        /// Which gripper.
        side: Side,
        /// The offending value.
        value: f64,
    },
    /// The robot cannot be reached.
    #[error("robot backend disconnected: {0}")]
    Disconnected(String),
    /// The robot cannot take commands now (no fresh state yet, disabled, e-stop, error).
    #[error("robot not ready: {0}")]
    NotReady(String),
    /// The command message cannot be read (another protocol version).
    #[error("command refused: {0}")]
    Malformed(String),
    /// The command would move an arm unsafely (a jump from the measured position, a limit).
    #[error("{side} arm command refused: {detail}")]
    Unsafe {
        /// Which arm.
        side: Side,
        /// What was wrong, with the numbers.
        detail: String,
    },
}

/// Where a robot's time comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotClock {
    /// The robot advances only when told to ([`RobotBackend::advance_to`] steps it): a
    /// simulator. It can run in lockstep (bit-identical) and in real time.
    Stepped,
    /// The robot's time runs by itself (hardware): `advance_to` only takes in what it has
    /// reported since. Real time only.
    Own,
}

/// A robot tactus can drive: the simulator, or a hardware backend.
///
/// The robot process calls, per 1 kHz tick: `send_command` (the interpolator's newest
/// command), `advance_to` (the tick the clock says it is), `read_state` (published to the
/// sampler). Every method is called from the 1 kHz thread, so none may block: a backend that
/// talks to a network does its I/O on a thread of its own and exchanges states and commands
/// with these methods through lock-free queues.
pub trait RobotBackend {
    /// What this robot is, for messages ("simulated Baxter", "Baxter at http://…").
    fn describe(&self) -> String;
    /// Where its time comes from.
    fn clock(&self) -> RobotClock;
    /// The tick of the newest state.
    fn tick(&self) -> Tick;
    /// Brings the robot to `tick`: a [`RobotClock::Stepped`] robot steps until it is there
    /// (never backwards); a robot with its own clock takes in what it reported meanwhile.
    fn advance_to(&mut self, tick: Tick) -> Result<(), BackendError>;
    /// The latest measured state.
    fn read_state(&mut self) -> Result<RobotState, BackendError>;
    /// Sends a command; it stays in force until the next one or the command timeout.
    fn send_command(&mut self, command: &RobotCommand) -> Result<(), BackendError>;
    /// Switches one arm's control mode.
    fn set_mode(&mut self, side: Side, mode: ArmMode) -> Result<(), BackendError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_message_names_only_the_arms_and_grippers_it_drives() {
        let mut msg = JointCommand {
            arms: arm_bits::of(Side::Right),
            grippers: arm_bits::of(Side::Left),
            ..JointCommand::default()
        };
        msg.position[7] = 0.5;
        msg.velocity[13] = -0.25;
        msg.gripper = [40.0, 70.0];
        let cmd = RobotCommand::from_message(&msg);
        assert!(cmd.arms[0].is_none());
        let right = cmd.arms[1].expect("right arm commanded");
        assert_eq!(right.position[0], 0.5);
        assert_eq!(right.velocity[6], -0.25);
        assert_eq!(cmd.grippers, [Some(40.0), None]);
    }

    #[test]
    fn a_state_message_carries_the_holding_flags_and_modes() {
        let state = RobotState {
            tick: Tick(42),
            position: [0.1; NUM_JOINTS],
            velocity: [0.0; NUM_JOINTS],
            effort: [0.0; NUM_JOINTS],
            gripper: [100.0, 0.0],
            mode: [ArmMode::Position, ArmMode::ZeroGravity],
            holding: [false, true],
            measured_ns: 0,
            faults: 0,
        };
        let m = state.to_message(7);
        assert_eq!(m.robot.tick, 42);
        assert_eq!(m.sampled.monotonic_ns, 7);
        assert_eq!(m.faults, fault::RIGHT_HOLDING);
        assert_eq!(
            m.mode,
            [ArmMode::Position as u8, ArmMode::ZeroGravity as u8]
        );
        assert_eq!(m.version, MESSAGE_VERSION);
        assert_eq!(
            m.robot.monotonic_ns, 7,
            "measured now when no time is given"
        );
    }

    #[test]
    fn a_state_message_carries_its_age_and_the_robots_health() {
        let state = RobotState {
            tick: Tick(9),
            position: [0.0; NUM_JOINTS],
            velocity: [0.0; NUM_JOINTS],
            effort: [0.0; NUM_JOINTS],
            gripper: [0.0; 2],
            mode: [ArmMode::Position; 2],
            holding: [false; 2],
            measured_ns: 1_000,
            faults: fault::ROBOT_ESTOP | fault::LEFT_HOLDING,
        };
        let m = state.to_message(31_000);
        assert_eq!(m.sampled.monotonic_ns - m.robot.monotonic_ns, 30_000);
        assert_eq!(
            m.faults,
            fault::ROBOT_ESTOP,
            "only health bits are taken over"
        );
        assert_eq!(fault::describe(m.faults), "e-stop asserted");
        assert_eq!(fault::describe(0), "healthy");
        let mut fresh = state;
        fresh.mark_if_older_than(31_000, 30_000);
        assert_eq!(
            fresh.faults & fault::STATE_OLD,
            0,
            "exactly the bound is fresh"
        );
        let mut old = state;
        old.mark_if_older_than(31_001, 30_000);
        assert_ne!(old.faults & fault::STATE_OLD, 0);
        let mut sim = state;
        sim.measured_ns = 0;
        sim.mark_if_older_than(u64::MAX, 1);
        assert_eq!(
            sim.faults & fault::STATE_OLD,
            0,
            "the simulator's state is never old"
        );
    }
}
