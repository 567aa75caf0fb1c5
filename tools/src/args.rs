//! Argument groups many subcommands share: where the robot model comes from, and the parser
//! of durations in seconds.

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

    /// The URDF's text: the file named on the command line, or the built-in model's.
    pub fn urdf_text(&self) -> Result<String> {
        // Only a file can fail to read.
        let file = self.urdf.as_deref();
        tactus_sim::model::urdf_text(file).with_context(|| {
            format!(
                "reading the URDF {}",
                file.map_or(String::new(), |p| p.display().to_string())
            )
        })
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

/// The longest duration any option takes [s]: a day. Longer is a typo (or `inf`), and
/// `std::time::Duration` cannot hold every `f64` anyway.
pub const MAX_SECONDS: f64 = 86_400.0;

/// Parses a duration option [s]: a finite number above zero, at most [`MAX_SECONDS`]; `nan`,
/// `inf`, zero and negatives are refused with the reason.
pub fn seconds(text: &str) -> Result<f64, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if value.is_finite() && value > 0.0 && value <= MAX_SECONDS {
        Ok(value)
    } else {
        Err(format!(
            "{text} must be a number of seconds above 0 and at most {MAX_SECONDS} (a day)"
        ))
    }
}

/// Parses a duration option that 0 turns off [s]: 0, or what [`seconds`] takes.
pub fn seconds_or_zero(text: &str) -> Result<f64, String> {
    if text.trim().parse::<f64>() == Ok(0.0) {
        Ok(0.0)
    } else {
        seconds(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_or_zero_takes_zero_and_what_seconds_takes() {
        assert_eq!(seconds_or_zero("0"), Ok(0.0));
        assert_eq!(seconds_or_zero("1.5"), Ok(1.5));
        for bad in ["-1", "nan", "1e30"] {
            assert!(seconds_or_zero(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn seconds_are_finite_positive_and_at_most_a_day() {
        assert_eq!(seconds("2.5"), Ok(2.5));
        assert_eq!(seconds("86400"), Ok(86_400.0));
        for bad in ["nan", "inf", "-1", "0", "1e30", "ten"] {
            let err = seconds(bad).unwrap_err();
            assert!(err.contains(bad), "{bad}: {err}");
        }
    }
}
