//! The robots `--robot` can name: each kind's backend is opened here, in one match arm.
//! A new backend lives in a module of its own and adds its name to [`ROBOTS`] and its arm to
//! [`open_backend`]; nothing else changes.

use anyhow::{Result, bail};
use tactus_ipc::robot::RobotBackend;
use tactus_rt::stack::StackConfig;
use tactus_sim::SimBaxter;

use crate::args::{load_model, load_robot_config};

/// Every robot `--robot` knows, with what it is.
pub const ROBOTS: [(&str, &str); 1] = [("sim", "the built-in simulated Baxter")];

/// `--robot`'s parser: a name from [`ROBOTS`].
pub fn parse_robot(name: &str) -> Result<String, String> {
    if ROBOTS.iter().any(|(n, _)| *n == name) {
        Ok(name.to_string())
    } else {
        let known: Vec<String> = ROBOTS
            .iter()
            .map(|(n, what)| format!("{n} ({what})"))
            .collect();
        Err(format!(
            "unknown robot {name:?}; known robots: {}",
            known.join(", ")
        ))
    }
}

/// Opens the robot a stack description names.
pub fn open_backend(config: &StackConfig) -> Result<Box<dyn RobotBackend>> {
    Ok(match config.robot.kind.as_str() {
        "sim" => Box::new(SimBaxter::new(
            load_model(&config.model)?,
            load_robot_config(&config.model)?,
            config.robot.seed,
        )),
        other => bail!("{}", parse_robot(other).err().unwrap_or_default()),
    })
}
