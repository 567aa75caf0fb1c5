//! What Baxter's URDF does not publish: acceleration and jerk limits, the simulated position
//! controller, the joint sensors and the gripper. Defaults are chosen and explained here;
//! a TOML file may override any field (`tactus model --print-config` writes the defaults).

use serde::{Deserialize, Serialize};
use tactus_ipc::ARM_JOINTS;

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The TOML text does not parse or has unknown fields.
    #[error("invalid robot configuration: {0}")]
    Toml(#[from] toml::de::Error),
    /// A value is outside its sensible range.
    #[error("invalid robot configuration: {0}")]
    Value(String),
}

/// All configurable robot constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// Motion limits beyond the URDF's position/velocity/effort.
    pub limits: MotionLimits,
    /// The simulated joint position controller.
    pub controller: ControllerConfig,
    /// Joint sensors.
    pub sensor: SensorConfig,
    /// Electric grippers.
    pub gripper: GripperConfig,
    /// Baxter's passive shoulder spring.
    pub spring: SpringConfig,
    /// Command timeout \[s\]: with no command for this long an arm holds where it is. Baxter's
    /// `baxter_interface` documents 0.2 s for joint commands.
    pub command_timeout_s: f64,
}

/// Acceleration and jerk limits per joint (s0 … w2, same for both arms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionLimits {
    /// [rad/s²]. Baxter publishes none. Shoulder and elbow (s0–e1): 4 rad/s², so the URDF's
    /// 1.5 rad/s is reached in 0.375 s; with the moving arm's inertia about s1 of up to
    /// ~2.5 kg m² at full reach that asks ~10 N m, leaving most of the 50 N m effort limit for
    /// gravity. Wrist (w0–w2): 8 rad/s², 4 rad/s reached in 0.5 s, well inside 15 N m on the
    /// < 0.1 kg m² the wrist moves. Both are 4–8× MoveIt's conservative 1 rad/s² for Baxter
    /// (baxter_moveit_config), which makes moves too slow to dance to.
    pub acceleration: [f64; ARM_JOINTS],
    /// [rad/s³]. Reach full acceleration in 0.2 s (shoulder) / 0.2 s (wrist): smooth enough that
    /// the series-elastic joints are not excited, short against a beat (0.5 s at 120 BPM).
    pub jerk: [f64; ARM_JOINTS],
}

/// Gains of the simulated joint position controller:
/// `τ = clamp(kp·(q_cmd − q) + kd·(q̇_cmd − q̇) + g(q), ±effort)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Stiffness [N m/rad]. Chosen so that each joint, at the inertia it moves near the neutral
    /// pose (s0/s1 ≈ 3.5, e0/e1 ≈ 0.7, w0/w1 ≈ 0.1, w2 ≈ 0.04 kg m², from the URDF), has a
    /// natural frequency of ~3–5 Hz: stiff enough to follow dance moves within a few
    /// centiradians, soft like Baxter's series-elastic actuators.
    pub kp: [f64; ARM_JOINTS],
    /// Damping [N m s/rad]: about critical (2·√(kp·I)) at those inertias. Trajectories send a
    /// velocity feed-forward, so damping costs no tracking lag.
    pub kd: [f64; ARM_JOINTS],
}

/// Joint sensor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Encoder resolution in bits per turn: Baxter's joint sensors are 14-bit
    /// (2π/2¹⁴ ≈ 0.38 mrad per count).
    pub position_bits: u32,
    /// Standard deviation of Gaussian noise added before quantisation \[rad\]: half a count.
    pub position_noise_rad: f64,
    /// Standard deviation of velocity noise [rad/s].
    pub velocity_noise: f64,
    /// Standard deviation of effort noise [N m].
    pub effort_noise: f64,
}

/// Baxter's s1 joint is helped by a passive gravity-assist spring: the URDF's 50 N m s1 effort
/// cannot even hold the neutral pose alone (gravity there is 50.2 N m; 56 N m arm outstretched),
/// and baxter_common PR #45 raised the simulator's s1 effort to 100 N m only because its
/// simulator had no spring. The spring's curve is not published; it is modelled as carrying a
/// fixed share of the s1 gravity torque, in every mode (it is hardware).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpringConfig {
    /// Share of the s1 gravity torque the spring carries (0 … 1). Half leaves the motor
    /// ~28 N m of its 50 N m for holding and ~22 N m for moving.
    pub s1_gravity_share: f64,
}

impl Default for SpringConfig {
    fn default() -> Self {
        SpringConfig {
            s1_gravity_share: 0.5,
        }
    }
}

/// Gripper model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GripperConfig {
    /// Time for a full stroke, closed to open \[s\]. The URDF's finger velocity limit (5 m/s over
    /// a 21 mm stroke) is a placeholder; Baxter's electric gripper takes about half a second.
    pub full_stroke_s: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            limits: MotionLimits::default(),
            controller: ControllerConfig::default(),
            sensor: SensorConfig::default(),
            gripper: GripperConfig::default(),
            spring: SpringConfig::default(),
            command_timeout_s: 0.2,
        }
    }
}

impl Default for MotionLimits {
    fn default() -> Self {
        MotionLimits {
            acceleration: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0],
            jerk: [20.0, 20.0, 20.0, 20.0, 40.0, 40.0, 40.0],
        }
    }
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            kp: [1200.0, 1200.0, 600.0, 600.0, 120.0, 120.0, 40.0],
            kd: [130.0, 130.0, 40.0, 40.0, 7.0, 7.0, 2.5],
        }
    }
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            position_bits: 14,
            position_noise_rad: 0.5 * std::f64::consts::TAU / 16384.0,
            velocity_noise: 0.002,
            effort_noise: 0.05,
        }
    }
}

impl Default for GripperConfig {
    fn default() -> Self {
        GripperConfig { full_stroke_s: 0.5 }
    }
}

impl RobotConfig {
    /// Reads a configuration from TOML text; missing fields take their defaults.
    pub fn from_toml(text: &str) -> Result<RobotConfig, ConfigError> {
        let config: RobotConfig = toml::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("plain numbers always serialise")
    }

    /// Checks every value is finite and in range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |name: &str, v: &[f64]| {
            v.iter()
                .position(|x| !(x.is_finite() && *x > 0.0))
                .map_or(Ok(()), |j| {
                    Err(ConfigError::Value(format!(
                        "{name}[{j}] = {} must be finite and > 0",
                        v[j]
                    )))
                })
        };
        let non_negative = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Value(format!(
                    "{name} = {v} must be finite and ≥ 0"
                )))
            }
        };
        positive("limits.acceleration", &self.limits.acceleration)?;
        positive("limits.jerk", &self.limits.jerk)?;
        positive("controller.kp", &self.controller.kp)?;
        positive("controller.kd", &self.controller.kd)?;
        positive("gripper.full_stroke_s", &[self.gripper.full_stroke_s])?;
        positive("command_timeout_s", &[self.command_timeout_s])?;
        non_negative("sensor.position_noise_rad", self.sensor.position_noise_rad)?;
        non_negative("sensor.velocity_noise", self.sensor.velocity_noise)?;
        non_negative("sensor.effort_noise", self.sensor.effort_noise)?;
        if !(0.0..=1.0).contains(&self.spring.s1_gravity_share) {
            return Err(ConfigError::Value(format!(
                "spring.s1_gravity_share = {} must be within 0..=1",
                self.spring.s1_gravity_share
            )));
        }
        if !(1..=32).contains(&self.sensor.position_bits) {
            return Err(ConfigError::Value(format!(
                "sensor.position_bits = {} must be 1..=32",
                self.sensor.position_bits
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = RobotConfig::default();
        assert_eq!(RobotConfig::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn partial_toml_overrides_only_what_it_names() {
        let c = RobotConfig::from_toml("[limits]\nacceleration = [1, 1, 1, 1, 2, 2, 2]\n").unwrap();
        assert_eq!(c.limits.acceleration[4], 2.0);
        assert_eq!(c.limits.jerk, MotionLimits::default().jerk);
    }

    #[test]
    fn bad_values_are_named() {
        let err = RobotConfig::from_toml("[limits]\njerk = [1, 1, -1, 1, 1, 1, 1]\n").unwrap_err();
        assert!(err.to_string().contains("limits.jerk[2]"), "{err}");
        let err = RobotConfig::from_toml("speed = 3\n").unwrap_err();
        assert!(err.to_string().contains("speed"), "{err}");
    }
}
