//! `tactus model`: the joint table as read from the URDF, plus the configured motion limits.

use anyhow::Result;
use tactus_ipc::{ARM_JOINTS, Side};

use crate::args::ModelArgs;

/// Print the joint table (or the default configuration).
#[derive(clap::Args, Debug)]
pub struct ModelCmd {
    #[command(flatten)]
    model: ModelArgs,
    /// Print the full robot configuration as TOML instead (defaults, or --config applied):
    /// a starting point for a file of one's own.
    #[arg(long)]
    print_config: bool,
}

impl ModelCmd {
    pub fn run(&self) -> Result<()> {
        let config = self.model.config()?;
        if self.print_config {
            print!("{}", config.to_toml());
            return Ok(());
        }
        let model = self.model.model()?;
        println!(
            "robot {:?}: {} arm joints (left s0..w2, then right)",
            model.robot_name,
            2 * ARM_JOINTS
        );
        println!(
            "{:<3} {:<9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8}",
            "#", "joint", "lower", "upper", "vel", "acc*", "jerk*", "effort", "damping", "mass"
        );
        println!(
            "{:<3} {:<9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8}",
            "",
            "",
            "[rad]",
            "[rad]",
            "[rad/s]",
            "[rad/s²]",
            "[rad/s³]",
            "[N m]",
            "[Nms/rad]",
            "[kg]"
        );
        for side in Side::BOTH {
            let arm = model.arm(side);
            for (j, spec) in arm.joints.iter().enumerate() {
                println!(
                    "{:<3} {:<9} {:>9.5} {:>9.5} {:>8.2} {:>8.2} {:>8.1} {:>7.1} {:>8.2} {:>8.4}",
                    side.joint_offset() + j,
                    spec.name,
                    spec.lower,
                    spec.upper,
                    spec.velocity,
                    config.limits.acceleration[j],
                    config.limits.jerk[j],
                    spec.effort,
                    spec.damping,
                    arm.bodies[j].mass
                );
            }
        }
        println!(
            "* not in the URDF: tactus defaults (tactus model --print-config), overridable with --config"
        );
        for side in Side::BOTH {
            let arm = model.arm(side);
            let m = arm.mount.pos;
            println!(
                "{side}: mount at ({:.6}, {:.6}, {:.6}) m in base; hand {:.5} m and gripper tip {:.5} m beyond w2; moving mass {:.3} kg; gripper stroke {:.4} m",
                m.x,
                m.y,
                m.z,
                arm.hand.pos.norm(),
                arm.gripper.pos.norm(),
                arm.moving_mass(),
                arm.gripper_spec.stroke
            );
        }
        Ok(())
    }
}
