//! Joint limits of one arm, as every part that plans or checks motion needs them: the
//! interpolator and the move planner (`tactus_rt`), the robot model that reads them from the
//! URDF (`tactus_sim`), the dance learner and the conductor.

use crate::ARM_JOINTS;

/// Limits of one arm's seven joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmLimits {
    /// Lower position limits \[rad\].
    pub lower: [f64; ARM_JOINTS],
    /// Upper position limits \[rad\].
    pub upper: [f64; ARM_JOINTS],
    /// Velocity limits [rad/s].
    pub velocity: [f64; ARM_JOINTS],
    /// Acceleration limits [rad/s²].
    pub acceleration: [f64; ARM_JOINTS],
    /// Jerk limits [rad/s³].
    pub jerk: [f64; ARM_JOINTS],
}
