//! Baxter for tactus: the robot model read from its URDF, kinematics (FK, DH, Jacobian, IK),
//! joint-space dynamics, the lockstep simulated Baxter and a simulated kinesthetic teacher.
//!
//! Pure computation: nothing here does I/O except reading a model or configuration file when
//! asked to, so every piece is tested and benchmarked on its own.

pub mod config;
pub mod dh;
pub mod dynamics;
pub mod frame;
pub mod ik;
pub mod kinematics;
pub mod model;
pub mod poses;
pub mod sim;
pub mod teacher;

pub use config::RobotConfig;
pub use frame::Frame;
pub use kinematics::{Jacobian, Tool};
pub use model::{ArmModel, BaxterModel};
pub use sim::{NEUTRAL, SimBaxter, Wrench};
pub use tactus_ipc::robot::{
    ArmCommand, BackendError, RobotBackend, RobotClock, RobotCommand, RobotState,
};
