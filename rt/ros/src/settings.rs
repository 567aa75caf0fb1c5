//! The ROS backend's settings: where the master is, how arms are commanded, what may be done
//! to the robot, and the safety bounds. They travel in the stack description's
//! `[robot.backend]` table, so the robot process a supervisor starts gets the same ones.

use serde::{Deserialize, Serialize};

use crate::RosError;

/// How each arm's `joint_command` is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CommandMode {
    /// Baxter's position mode (1): the robot smooths and filters each target itself. The safe
    /// default; its filter adds lag, so arrivals are later than commanded.
    #[default]
    Position,
    /// Raw position mode (4): targets go to the joint controllers unfiltered. The
    /// interpolator's trajectories are already inside every limit, so this tracks them
    /// closely; choose it for timing (dancing on the beat), never with a hand-written client.
    RawPosition,
}

impl CommandMode {
    /// The `JointCommand.mode` value.
    pub fn wire_value(self) -> i32 {
        match self {
            CommandMode::Position => crate::msg::baxter_core_msgs::JointCommand::POSITION_MODE,
            CommandMode::RawPosition => {
                crate::msg::baxter_core_msgs::JointCommand::RAW_POSITION_MODE
            }
        }
    }
}

/// Settings of the Baxter-over-ROS-1 backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosSettings {
    /// The ROS master (`http://host:11311`); none: `ROS_MASTER_URI`.
    pub master: Option<String>,
    /// This node's name.
    pub node_name: String,
    /// How arm commands are sent.
    pub mode: CommandMode,
    /// Enable the motors at start (and reset a released e-stop); never done unless asked.
    pub enable: bool,
    /// Calibrate uncalibrated grippers at start.
    pub calibrate_grippers: bool,
    /// The cuff buttons drive the grippers, as Rethink's `gripper_cuff_control` does and the
    /// thesis's teacher used them: the upper (dash) button closes, the lower (circle) button
    /// opens. A person teaching by the cuff then records the grippers with the arm.
    pub gripper_buttons: bool,
    /// `joint_command_timeout` sent to each arm \[s\]: after this long without commands the
    /// robot holds the arm itself (Baxter's default is 0.2 s).
    pub command_timeout_s: f64,
    /// No joint of a command may be further than this from its measured angle \[rad\]: the
    /// last guard against a jump. The interpolator's command leads the measurement by the
    /// robot's tracking lag plus the state's age; at Baxter's fastest joint (4 rad/s) and a
    /// 30 ms-old state that is 0.12 rad, so 0.25 rad leaves room for position mode's lag.
    pub max_step_rad: f64,
    /// How long to wait for the master, the robot's first states and enabling \[s\].
    pub connect_timeout_s: f64,
}

impl Default for RosSettings {
    fn default() -> Self {
        RosSettings {
            master: None,
            node_name: "tactus_robot".into(),
            mode: CommandMode::Position,
            enable: false,
            calibrate_grippers: false,
            gripper_buttons: true,
            command_timeout_s: 0.2,
            max_step_rad: 0.25,
            connect_timeout_s: 5.0,
        }
    }
}

impl RosSettings {
    /// Reads the settings from a stack description's `[robot.backend]` table; unknown keys
    /// and bad values are errors that name them.
    pub fn from_table(table: &toml::Table) -> Result<RosSettings, RosError> {
        let settings: RosSettings = table
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| RosError::Settings(e.to_string()))?;
        settings.validate()?;
        Ok(settings)
    }

    /// The settings as a `[robot.backend]` table.
    pub fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).expect("the settings always serialise")
    }

    /// Checks every number.
    pub fn validate(&self) -> Result<(), RosError> {
        let positive = |name: &str, v: f64, max: f64| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err(RosError::Settings(format!(
                    "{name} = {v} must be in (0, {max}]"
                )))
            }
        };
        positive("command_timeout_s", self.command_timeout_s, 10.0)?;
        positive("max_step_rad", self.max_step_rad, 1.0)?;
        positive("connect_timeout_s", self.connect_timeout_s, 600.0)?;
        if self.node_name.is_empty()
            || !self
                .node_name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(RosError::Settings(format!(
                "node_name {:?} must be letters, digits and '_'",
                self.node_name
            )));
        }
        Ok(())
    }

    /// The master to use: the setting, else `ROS_MASTER_URI`.
    pub fn master_uri(&self) -> Result<String, RosError> {
        match &self.master {
            Some(m) => Ok(m.clone()),
            None => std::env::var("ROS_MASTER_URI").map_err(|_| RosError::NoMaster),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_survive_their_table_and_bad_ones_are_named() {
        let settings = RosSettings {
            master: Some("http://baxter.local:11311".into()),
            mode: CommandMode::RawPosition,
            enable: true,
            ..RosSettings::default()
        };
        assert_eq!(
            RosSettings::from_table(&settings.to_table()).unwrap(),
            settings
        );
        let mut table = settings.to_table();
        table.insert("max_step_rad".into(), 3.0.into());
        let err = RosSettings::from_table(&table).unwrap_err().to_string();
        assert!(err.contains("max_step_rad"), "{err}");
        let mut table = toml::Table::new();
        table.insert("mastr".into(), "x".into());
        let err = RosSettings::from_table(&table).unwrap_err().to_string();
        assert!(err.contains("mastr"), "{err}");
        assert_eq!(CommandMode::RawPosition.wire_value(), 4);
    }
}
