//! [`StackConfig`]: one typed description of a stack, read from TOML or built from the command
//! line, from which the supervisor starts every process.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::RtOptions;
use crate::stack::{Role, StackError};

/// How a stack's processes keep time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum StackClock {
    /// The tick is the clock: each process waits for tick N of its input before producing
    /// tick N, so outputs are bit-identical run to run.
    #[default]
    Lockstep,
    /// The wall clock: 1 kHz absolute deadlines on a shared grid, phase-offset per role.
    Realtime,
}

/// Real-time settings (ignored in lockstep).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeSettings {
    /// SCHED_FIFO priority (warns and continues where not permitted).
    pub fifo: Option<i32>,
    /// Pin each loop to this CPU.
    pub cpu: Option<usize>,
    /// Busy-wait this long before each deadline \[µs\].
    pub spin_us: u64,
}

/// The robot the built-in simulator stands for when no other is named.
pub const DEFAULT_ROBOT: &str = "sim";

/// The robot process's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotSettings {
    /// Which robot: a name the binary's `--robot` knows (`sim`, the built-in simulated
    /// Baxter, is the default). The library runs any `RobotBackend`; which names exist is
    /// the binary's choice, made in one place.
    pub kind: String,
    /// Seed of a simulated robot's sensor noise.
    pub seed: u64,
    /// Stop after this many robot ticks (none: run until stopped).
    pub ticks: Option<u64>,
    /// Lockstep: step only as far as clock grants allow (a test or conductor drives time).
    pub paused: bool,
    /// A hardware robot's newest state may be this old \[ms\] before nothing is commanded (the
    /// sample then carries [`tactus_ipc::fault::STATE_OLD`]). Baxter reports at 100 Hz, a
    /// state every 10 ms: 30 ms lets two late or lost states pass, and at Baxter's fastest
    /// joint speed (4 rad/s, the wrist) the arm moves at most 0.12 rad unseen.
    pub max_state_age_ms: f64,
    /// The robot process passes its backend no arm command farther than this from the measured
    /// position \[rad\] (nor one beyond the limits, nor a jump after a stall): it holds that arm
    /// and the next state says the command was refused ([`tactus_ipc::fault::COMMAND_REFUSED`]).
    /// 0.25 rad is well above what the interpolator's commands lead the arm by (millimetres
    /// while tracking) and well below what would hurt.
    pub max_step_rad: f64,
    /// Settings of the robot kind's own backend (for `ros`: the master, the command mode,
    /// …), read by whatever opens that backend; the library passes them on unread.
    pub backend: toml::Table,
}

impl Default for RobotSettings {
    fn default() -> Self {
        RobotSettings {
            kind: DEFAULT_ROBOT.to_string(),
            seed: 1,
            ticks: None,
            paused: false,
            max_state_age_ms: 30.0,
            max_step_rad: 0.25,
            backend: toml::Table::new(),
        }
    }
}

/// Where the robot model comes from (resolved by the binary, which knows the model crate).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSource {
    /// A URDF instead of the built-in Baxter model.
    pub urdf: Option<PathBuf>,
    /// A TOML overriding acceleration/jerk limits, controller gains, sensor and gripper models.
    pub config: Option<PathBuf>,
}

/// One stack: its name, clock, robot, model and the settings of each process.
///
/// ```
/// use tactus_rt::stack::{Role, StackClock, StackConfig};
///
/// let config = StackConfig::from_toml(
///     "prefix = \"lab\"\nclock = \"realtime\"\n[realtime]\nfifo = 80\n[robot]\nseed = 7\n",
/// )
/// .unwrap();
/// assert_eq!(config.clock, StackClock::Realtime);
/// assert_eq!(config.rt_options(Role::Interp).phase_ns, 400_000);
/// // Whatever is not given keeps its default; a typo is an error that names it.
/// assert_eq!(config.sample_timeout_ticks, 20);
/// assert!(StackConfig::from_toml("prefx = \"lab\"").unwrap_err().to_string().contains("prefx"));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StackConfig {
    /// Name prefix of the stack's iceoryx2 services (several stacks can run side by side).
    pub prefix: String,
    /// Lockstep or real time.
    pub clock: StackClock,
    /// Real-time settings of every process.
    pub realtime: RealtimeSettings,
    /// Lockstep: a process gives up when its input stops for this long \[s\] (a peer died).
    pub watchdog_s: f64,
    /// Ticks without robot samples after which the interpolator stops commanding (fault).
    pub sample_timeout_ticks: u64,
    /// The robot process.
    pub robot: RobotSettings,
    /// The robot model.
    pub model: ModelSource,
    /// Each process writes its timing statistics as `<role>.json` into this folder on exit.
    pub stats_dir: Option<PathBuf>,
}

impl Default for StackConfig {
    fn default() -> Self {
        StackConfig {
            prefix: tactus_ipc::bus::DEFAULT_PREFIX.to_string(),
            clock: StackClock::Lockstep,
            realtime: RealtimeSettings::default(),
            watchdog_s: 10.0,
            sample_timeout_ticks: 20,
            robot: RobotSettings::default(),
            model: ModelSource::default(),
            stats_dir: None,
        }
    }
}

/// Each role's place on the shared 1 ms grid \[µs\]: the robot publishes, then the sampler
/// stamps, then the interpolator commands, within one period.
const fn phase_us(role: Role) -> u64 {
    match role {
        Role::Robot => 0,
        Role::Sampler => 200,
        Role::Interp => 400,
    }
}

impl StackConfig {
    /// Reads a stack description; unknown fields are errors that name them.
    pub fn from_toml(text: &str) -> Result<StackConfig, StackError> {
        let config: StackConfig =
            toml::from_str(text).map_err(|e| StackError::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Reads a stack description from a file.
    pub fn from_file(path: &Path) -> Result<StackConfig, StackError> {
        let text = std::fs::read_to_string(path).map_err(StackError::io(path))?;
        StackConfig::from_toml(&text)
            .map_err(|e| StackError::Config(format!("{}: {e}", path.display())))
    }

    /// The description as TOML (what [`StackConfig::from_toml`] reads back).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a stack description always serialises")
    }

    /// Checks values a process would otherwise trip over.
    pub fn validate(&self) -> Result<(), StackError> {
        if self.prefix.is_empty() {
            return Err(StackError::Config("the stack prefix is empty".into()));
        }
        if !(self.watchdog_s.is_finite() && self.watchdog_s > 0.0 && self.watchdog_s <= 86_400.0) {
            return Err(StackError::Config(format!(
                "watchdog {} s must be a number of seconds in (0, 86400]",
                self.watchdog_s
            )));
        }
        let age = self.robot.max_state_age_ms;
        if !(age.is_finite() && age > 0.0 && age <= 10_000.0) {
            return Err(StackError::Config(format!(
                "robot.max_state_age_ms {age} must be a number of milliseconds in (0, 10000]"
            )));
        }
        let step = self.robot.max_step_rad;
        if !(step.is_finite() && step > 0.0 && step <= 1.0) {
            return Err(StackError::Config(format!(
                "robot.max_step_rad {step} must be a number of radians in (0, 1]"
            )));
        }
        if self.sample_timeout_ticks == 0 {
            return Err(StackError::Config(
                "sample_timeout_ticks must be at least 1".into(),
            ));
        }
        Ok(())
    }

    /// Whether the stack runs on the wall clock.
    pub fn realtime(&self) -> bool {
        self.clock == StackClock::Realtime
    }

    /// The lockstep watchdog (at least 0.1 s).
    pub fn watchdog(&self) -> Duration {
        Duration::from_secs_f64(self.watchdog_s.clamp(0.1, 86_400.0))
    }

    /// The real-time loop options of one role.
    pub fn rt_options(&self, role: Role) -> RtOptions {
        RtOptions {
            period_ns: 1_000_000,
            phase_ns: phase_us(role) * 1000,
            spin_ns: self.realtime.spin_us * 1000,
            fifo: self.realtime.fifo,
            cpu: self.realtime.cpu,
            lock_memory: true,
        }
    }

    /// [`RobotSettings::max_state_age_ms`] in nanoseconds.
    pub fn max_state_age_ns(&self) -> u64 {
        (self.robot.max_state_age_ms * 1e6) as u64
    }

    /// Where one role writes its statistics, if anywhere.
    pub fn stats_file(&self, role: Role) -> Option<PathBuf> {
        self.stats_dir
            .as_ref()
            .map(|d| d.join(format!("{}.json", role.stats_name())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_description_survives_toml_and_unknown_fields_are_named() {
        let mut config = StackConfig {
            prefix: "lab".into(),
            clock: StackClock::Realtime,
            ..StackConfig::default()
        };
        config.realtime.fifo = Some(80);
        config.robot.paused = true;
        config
            .robot
            .backend
            .insert("master".into(), "http://robot:11311".into());
        config.model.urdf = Some("/tmp/baxter.urdf".into());
        config.stats_dir = Some("/tmp/stats".into());
        let back = StackConfig::from_toml(&config.to_toml()).unwrap();
        assert_eq!(back, config);
        assert_eq!(
            back.stats_file(Role::Robot),
            Some(PathBuf::from("/tmp/stats/sim.json"))
        );
        let err = StackConfig::from_toml("prefix = \"x\"\nspeed = 3\n").unwrap_err();
        assert!(err.to_string().contains("speed"), "{err}");
        let err = StackConfig::from_toml("watchdog_s = -1.0\n").unwrap_err();
        assert!(err.to_string().contains("watchdog"), "{err}");
        let err = StackConfig::from_toml("[robot]\nmax_state_age_ms = 0.0\n").unwrap_err();
        assert!(err.to_string().contains("max_state_age_ms"), "{err}");
    }

    #[test]
    fn each_role_has_its_place_on_the_grid() {
        let config = StackConfig::default();
        assert_eq!(config.rt_options(Role::Robot).phase_ns, 0);
        assert_eq!(config.rt_options(Role::Sampler).phase_ns, 200_000);
        assert_eq!(config.rt_options(Role::Interp).phase_ns, 400_000);
    }
}
