//! Baxter's interpolator limits for tests: URDF positions and velocities, tactus's default
//! accelerations and jerks (shared by the unit and integration tests of this crate).

use tactus_ipc::Side;
use tactus_rt::{ArmLimits, InterpConfig};
use tactus_sim::{BaxterModel, RobotConfig};

/// The limits the `tactus interp` process uses for the built-in model.
pub fn baxter_config() -> InterpConfig {
    let model = BaxterModel::builtin();
    let robot = RobotConfig::default();
    let limits = |side: Side| {
        let arm = model.arm(side);
        ArmLimits {
            lower: arm.lower(),
            upper: arm.upper(),
            velocity: std::array::from_fn(|j| arm.joints[j].velocity),
            acceleration: robot.limits.acceleration,
            jerk: robot.limits.jerk,
        }
    };
    InterpConfig {
        limits: [limits(Side::Left), limits(Side::Right)],
        sample_timeout_ticks: 20,
    }
}
