//! The robots `--robot` can name: each kind's backend is opened here, in one match arm.
//! A new backend lives in a module of its own and adds its name to [`ROBOTS`] and its arm to
//! [`open_backend`]; nothing else changes.

use anyhow::{Context, Result, bail};
use tactus_ipc::robot::RobotBackend;
use tactus_ros::{CommandMode, RosBaxter, RosSettings};
use tactus_rt::stack::StackConfig;
use tactus_sim::SimBaxter;

use crate::args::{load_model, load_robot_config};

/// Every robot `--robot` knows, with what it is.
pub const ROBOTS: [(&str, &str); 2] = [
    ("sim", "the built-in simulated Baxter"),
    (
        "ros",
        "a Baxter over ROS 1, at the master in ROS_MASTER_URI or --ros-master",
    ),
];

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

/// Options of a Baxter over ROS 1 (`--robot ros`).
#[derive(clap::Args, Debug, Clone)]
#[command(next_help_heading = "Baxter over ROS 1 (--robot ros)")]
pub struct RosArgs {
    /// The robot's ROS master, e.g. http://baxter.local:11311 (default: ROS_MASTER_URI).
    /// This machine's own address comes from ROS_IP or ROS_HOSTNAME, as for every ROS 1 tool.
    #[arg(long, value_name = "URI")]
    pub ros_master: Option<String>,
    /// How arm commands are sent: `position` (Baxter's mode 1: the robot smooths and
    /// filters every target itself; safest, but its filter lags, so moves arrive late) or
    /// `raw-position` (mode 4: targets go straight to the joint controllers; tactus's
    /// trajectories are already inside every limit, so this tracks them on time — choose it
    /// for dancing on the beat).
    #[arg(long, value_name = "MODE", default_value = "position", value_parser = parse_mode)]
    pub ros_mode: CommandMode,
    /// Enable the robot's motors at start (resetting a released e-stop first). Without it
    /// tactus never enables a robot, and refuses to start when it is disabled.
    #[arg(long)]
    pub enable: bool,
    /// Calibrate uncalibrated grippers at start (they move; needed before any gripper goal).
    #[arg(long)]
    pub calibrate_grippers: bool,
    /// Leave the grippers alone when a cuff button is pressed. By default the upper (dash)
    /// button closes that arm's gripper and the lower (circle) button opens it, as Rethink's
    /// gripper_cuff_control does, so a demonstration taught by the cuff records its grasps.
    #[arg(long)]
    pub no_gripper_buttons: bool,
    /// Seconds without commands after which the robot itself holds each arm.
    #[arg(long, value_name = "S", default_value_t = 0.2, value_parser = crate::args::seconds)]
    pub ros_command_timeout: f64,
    /// No command may be further than this from the measured joint angle [rad].
    #[arg(long, value_name = "RAD", default_value_t = 0.25)]
    pub max_step: f64,
}

fn parse_mode(s: &str) -> Result<CommandMode, String> {
    match s {
        "position" => Ok(CommandMode::Position),
        "raw-position" | "raw" => Ok(CommandMode::RawPosition),
        other => Err(format!(
            "unknown command mode {other:?}: position or raw-position"
        )),
    }
}

impl RosArgs {
    /// The backend settings these options make.
    pub fn settings(&self) -> RosSettings {
        RosSettings {
            master: self.ros_master.clone(),
            mode: self.ros_mode,
            enable: self.enable,
            calibrate_grippers: self.calibrate_grippers,
            gripper_buttons: !self.no_gripper_buttons,
            command_timeout_s: self.ros_command_timeout,
            max_step_rad: self.max_step,
            ..RosSettings::default()
        }
    }
}

/// Which robot a job drives, and how: shared by every command that starts a stack
/// (`tactus robot`, `sim`, `up`, `dance`).
#[derive(clap::Args, Debug, Clone)]
pub struct RobotChoice {
    /// Which robot to drive: `sim` (the built-in simulated Baxter) or `ros` (a Baxter over
    /// ROS 1; real time only).
    #[arg(long, value_name = "KIND", default_value = "sim", value_parser = parse_robot)]
    pub robot: String,
    /// A hardware robot's newest state may be this old before nothing is commanded [ms]
    /// (Baxter reports at 100 Hz: 30 ms lets two late states pass).
    #[arg(long, value_name = "MS", default_value_t = 30.0)]
    pub max_state_age: f64,
    #[command(flatten)]
    pub ros: RosArgs,
}

impl RobotChoice {
    /// Writes the choice into a stack's robot settings.
    pub fn apply(&self, robot: &mut tactus_rt::stack::RobotSettings) {
        robot.kind = self.robot.clone();
        robot.max_state_age_ms = self.max_state_age;
        if self.has_own_clock() {
            robot.backend = self.ros.settings().to_table();
        }
    }

    /// Whether the robot runs on its own clock (hardware: real time only).
    pub fn has_own_clock(&self) -> bool {
        self.robot == "ros"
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
        "ros" => {
            let settings = RosSettings::from_table(&config.robot.backend)?;
            let limits = load_model(&config.model)?.arm_limits(&load_robot_config(&config.model)?);
            let robot = RosBaxter::connect(&settings, limits, config.max_state_age_ns())
                .context("connecting to Baxter over ROS 1")?;
            eprintln!("tactus robot: connected to {}", robot.describe());
            Box::new(robot)
        }
        other => bail!("{}", parse_robot(other).err().unwrap_or_default()),
    })
}
