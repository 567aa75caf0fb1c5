//! The robots `--robot` can name: each kind's backend is opened here, in one match arm.
//! A new backend lives in a module of its own and adds its arm below.

use anyhow::Result;
use tactus_ipc::robot::RobotBackend;
use tactus_rt::stack::{RobotKind, StackConfig};
use tactus_sim::SimBaxter;

use crate::args::{load_model, load_robot_config};

/// Opens the robot a stack description names.
pub fn open_backend(config: &StackConfig) -> Result<Box<dyn RobotBackend>> {
    Ok(match config.robot.kind {
        RobotKind::Sim => Box::new(SimBaxter::new(
            load_model(&config.model)?,
            load_robot_config(&config.model)?,
            config.robot.seed,
        )),
    })
}
