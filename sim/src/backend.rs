//! The robot as the rest of tactus sees it: read the state, send a command, set a mode.
//! The simulator implements [`RobotBackend`]; a hardware backend (Baxter over ROS 1) will
//! implement the same trait, so nothing above it may assume it talks to a simulator.

use tactus_ipc::{ARM_JOINTS, ArmMode, NUM_JOINTS, Side, Tick};

/// What the robot's sensors report at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// The tick the state was measured at.
    pub tick: Tick,
    /// Joint angles [rad], left s0..w2 then right s0..w2.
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
}

impl RobotState {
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
    /// Target joint angles [rad].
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
    /// Joint command per arm (left, right).
    pub arms: [Option<ArmCommand>; 2],
    /// Gripper target opening per arm, 0 … 100 [%].
    pub grippers: [Option<f64>; 2],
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
}

/// A robot tactus can drive: the simulator or, later, a hardware backend.
pub trait RobotBackend {
    /// The latest measured state.
    fn read_state(&mut self) -> Result<RobotState, BackendError>;
    /// Sends a command; it stays in force until the next one or the command timeout.
    fn send_command(&mut self, command: &RobotCommand) -> Result<(), BackendError>;
    /// Switches one arm's control mode.
    fn set_mode(&mut self, side: Side, mode: ArmMode) -> Result<(), BackendError>;
}
