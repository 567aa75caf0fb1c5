//! Baxter's interpolator limits for tests: URDF positions and velocities, tactus's default
//! accelerations and jerks (shared by the unit and integration tests of this crate).

use tactus_rt::InterpConfig;
use tactus_sim::{BaxterModel, RobotConfig};

/// The limits the `tactus interp` process uses for the built-in model.
pub fn baxter_config() -> InterpConfig {
    InterpConfig::new(BaxterModel::builtin().arm_limits(&RobotConfig::default()))
}
