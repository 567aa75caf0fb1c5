//! Argument groups many subcommands share: where the robot model comes from.

use std::path::PathBuf;

use anyhow::{Context, Result};
use tactus_rt::stack::ModelSource;
use tactus_sim::{BaxterModel, RobotConfig};

/// Where the robot model and its non-URDF constants come from.
#[derive(clap::Args, Debug, Clone)]
pub struct ModelArgs {
    /// URDF to read instead of the built-in Baxter model.
    #[arg(long, value_name = "FILE", global = true)]
    pub urdf: Option<PathBuf>,
    /// TOML overriding acceleration/jerk limits, controller gains, sensor and gripper models
    /// (see `tactus model --print-config` for every field and its default).
    #[arg(long, value_name = "FILE", global = true)]
    pub config: Option<PathBuf>,
}

impl ModelArgs {
    /// The model source as a stack description holds it.
    pub fn source(&self) -> ModelSource {
        ModelSource {
            urdf: self.urdf.clone(),
            config: self.config.clone(),
        }
    }

    /// Loads the model named on the command line, or the built-in one.
    pub fn model(&self) -> Result<BaxterModel> {
        load_model(&self.source())
    }

    /// Loads the configuration named on the command line, or the defaults.
    pub fn config(&self) -> Result<RobotConfig> {
        load_robot_config(&self.source())
    }
}

/// Loads the robot model a stack description names, or the built-in one.
pub fn load_model(source: &ModelSource) -> Result<BaxterModel> {
    match &source.urdf {
        Some(path) => BaxterModel::from_urdf_file(path)
            .with_context(|| format!("loading robot model {}", path.display())),
        None => Ok(BaxterModel::builtin()),
    }
}

/// Loads the robot configuration a stack description names, or the defaults.
pub fn load_robot_config(source: &ModelSource) -> Result<RobotConfig> {
    match &source.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            RobotConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))
        }
        None => Ok(RobotConfig::default()),
    }
}
