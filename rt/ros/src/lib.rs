//! Baxter over ROS 1, in pure Rust (`roslibrust`'s native TCPROS client and the master's
//! XML-RPC): no ROS installation needed.
//!
//! - [`msg`]: Rust types of Baxter's `baxter_core_msgs` and the standard messages they use,
//!   generated at build time from the `.msg` files in `msg/` (BSD, copied with their
//!   licences), so the definitions in the repository are the only source and the build needs
//!   neither ROS nor a network.
//! - [`RosBaxter`]: the [`tactus_ipc::robot::RobotBackend`] that drives a real Baxter, its
//!   network on threads of its own.
//! - [`CommandGuard`]: the pure last check on every command before it leaves.
//! - [`topics`]: Baxter's topic names.

pub mod backend;
pub mod convert;
pub mod master;
pub mod nodelay;
pub mod settings;

/// Baxter's ROS 1 messages (generated; see the crate's doc).
#[allow(missing_docs, clippy::all, unused_imports)]
pub mod msg {
    include!(concat!(env!("OUT_DIR"), "/ros_messages.rs"));
}

pub use backend::{Inbound, IoCounters, RosBaxter};
pub use settings::{CommandMode, RosSettings};
/// The command guard, shared with the robot process of every backend (`tactus_rt::guard`).
pub use tactus_rt::guard::{self, CommandGuard};

use tactus_ipc::Side;

/// Baxter's topic names (`../shared/baxter/ros1/README.md`).
pub mod topics {
    use tactus_ipc::Side;

    /// Every joint's state, about 100 Hz.
    pub const JOINT_STATES: &str = "/robot/joint_states";
    /// Enabled, stopped (e-stop), error.
    pub const ROBOT_STATE: &str = "/robot/state";
    /// Enable (true) or disable the motors.
    pub const SET_ENABLE: &str = "/robot/set_super_enable";
    /// Reset after an e-stop.
    pub const SET_RESET: &str = "/robot/set_super_reset";
    /// Stop.
    pub const SET_STOP: &str = "/robot/set_super_stop";

    /// An arm's joint commands.
    pub fn joint_command(side: Side) -> String {
        format!("/robot/limb/{side}/joint_command")
    }
    /// An arm's command timeout \[s\] (latched).
    pub fn command_timeout(side: Side) -> String {
        format!("/robot/limb/{side}/joint_command_timeout")
    }
    /// How fast position mode moves toward a target, 0 … 1 (latched).
    pub fn speed_ratio(side: Side) -> String {
        format!("/robot/limb/{side}/set_speed_ratio")
    }
    /// An arm's hand pose, twist and wrench.
    pub fn endpoint_state(side: Side) -> String {
        format!("/robot/limb/{side}/endpoint_state")
    }
    /// A gripper's state.
    pub fn gripper_state(side: Side) -> String {
        format!("/robot/end_effector/{side}_gripper/state")
    }
    /// A gripper's properties.
    pub fn gripper_properties(side: Side) -> String {
        format!("/robot/end_effector/{side}_gripper/properties")
    }
    /// A gripper's commands.
    pub fn gripper_command(side: Side) -> String {
        format!("/robot/end_effector/{side}_gripper/command")
    }
    /// The cuff: squeezed means zero-gravity.
    pub fn cuff(side: Side) -> String {
        format!("/robot/digital_io/{side}_lower_cuff/state")
    }
    /// The cuff's lower (round) button.
    pub fn lower_button(side: Side) -> String {
        format!("/robot/digital_io/{side}_lower_button/state")
    }
    /// The cuff's upper (long) button.
    pub fn upper_button(side: Side) -> String {
        format!("/robot/digital_io/{side}_upper_button/state")
    }
}

/// What went wrong talking to Baxter, with what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    /// Neither a master setting nor `ROS_MASTER_URI`.
    #[error(
        "no ROS master given: set ROS_MASTER_URI (e.g. export ROS_MASTER_URI=http://baxter.local:11311) or pass --ros-master"
    )]
    NoMaster,
    /// The master does not answer.
    #[error(
        "the ROS master at {uri} cannot be reached ({detail}); is the robot on and on this network? try `ping` on its host name, and check ROS_MASTER_URI"
    )]
    MasterUnreachable {
        /// The master's URI.
        uri: String,
        /// What the client saw.
        detail: String,
    },
    /// The master answers but no robot publishes its states.
    #[error(
        "the master at {master} answers, but no robot sent /robot/joint_states and /robot/state within {waited_s} s; is this Baxter's master, and can the robot reach this machine (set ROS_IP to this machine's address)?"
    )]
    NoRobot {
        /// The master's URI.
        master: String,
        /// How long it waited \[s\].
        waited_s: f64,
    },
    /// Motors disabled, `--enable` not given.
    #[error(
        "the robot is disabled; pass --enable to enable it (tactus never enables a robot unasked)"
    )]
    Disabled,
    /// The e-stop is asserted.
    #[error(
        "the robot's e-stop is asserted (by {by}){}; then pass --enable, which resets and enables it",
        if *button_held { ": release the red button (twist it)" } else { "" }
    )]
    EStopped {
        /// Who asserted it.
        by: &'static str,
        /// Whether the button is still pressed.
        button_held: bool,
    },
    /// The robot reports an error.
    #[error(
        "the robot reports an error; check its display, then pass --enable to reset and enable it"
    )]
    RobotError,
    /// Enabling did not take.
    #[error("the robot did not enable in time (still: {still})")]
    EnableFailed {
        /// What it still reports.
        still: String,
    },
    /// Someone else commands the arms.
    #[error("another node already publishes {topic} ({}); two commanders make an arm jump: stop it first", nodes.join(", "))]
    OtherCommander {
        /// The topic.
        topic: String,
        /// The other publishers.
        nodes: Vec<String>,
    },
    /// A gripper did not calibrate.
    #[error(
        "the {side} gripper did not report calibrated within 10 s of `calibrate`; is it attached (rostopic echo /robot/end_effector/{side}_gripper/state), or start without --calibrate-grippers"
    )]
    GripperCalibration {
        /// Which gripper.
        side: Side,
    },
    /// A message that cannot be used.
    #[error("bad message from the robot: {0}")]
    BadMessage(String),
    /// Bad backend settings.
    #[error("ROS backend settings: {0}")]
    Settings(String),
    /// A ROS client error.
    #[error("ROS: {0}")]
    Io(String),
}
