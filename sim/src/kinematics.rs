//! Forward kinematics and the geometric Jacobian of one arm, from the URDF chain.

use nalgebra::{Matrix6x1, SMatrix, Vector3};
use tactus_ipc::ARM_JOINTS;

use crate::frame::Frame;
use crate::model::ArmModel;

/// The 6×7 geometric Jacobian: rows 0–2 linear velocity, rows 3–5 angular velocity of the tool,
/// both in `base`, per unit joint velocity.
pub type Jacobian = SMatrix<f64, 6, ARM_JOINTS>;

/// Which tool frame of an arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Tool {
    /// `<side>_hand`: the flange, independent of the gripper fitted.
    Hand,
    /// `<side>_gripper`: the electric gripper's tip.
    Gripper,
}

/// Poses of both tool frames of an arm in `base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolPoses {
    /// `<side>_hand` in `base`.
    pub hand: Frame,
    /// `<side>_gripper` in `base`.
    pub gripper: Frame,
}

impl ArmModel {
    /// The frame of every joint (its child body) in `base` at angles `q`.
    #[inline]
    pub fn joint_frames(&self, q: &[f64; ARM_JOINTS]) -> [Frame; ARM_JOINTS] {
        let mut frames = [Frame::IDENTITY; ARM_JOINTS];
        let mut current = Frame::IDENTITY;
        for (j, frame) in frames.iter_mut().enumerate() {
            let (s, c) = q[j].sin_cos();
            current = current.compose(&self.joints[j].origin).rotated_z(s, c);
            *frame = current;
        }
        frames
    }

    /// Offset of a tool frame in the last joint's frame.
    pub fn tool_offset(&self, tool: Tool) -> &Frame {
        match tool {
            Tool::Hand => &self.hand,
            Tool::Gripper => &self.gripper,
        }
    }

    /// Pose in `base` of one tool frame at angles `q`.
    #[inline]
    pub fn fk(&self, q: &[f64; ARM_JOINTS], tool: Tool) -> Frame {
        self.joint_frames(q)[ARM_JOINTS - 1].compose(self.tool_offset(tool))
    }

    /// Poses in `base` of the hand and the gripper tip at angles `q`.
    pub fn fk_both(&self, q: &[f64; ARM_JOINTS]) -> ToolPoses {
        let wrist = self.joint_frames(q)[ARM_JOINTS - 1];
        ToolPoses {
            hand: wrist.compose(&self.hand),
            gripper: wrist.compose(&self.gripper),
        }
    }

    /// Tool pose and geometric Jacobian at angles `q`.
    pub fn jacobian(&self, q: &[f64; ARM_JOINTS], tool: Tool) -> (Frame, Jacobian) {
        let frames = self.joint_frames(q);
        let tip = frames[ARM_JOINTS - 1].compose(self.tool_offset(tool));
        (tip, jacobian_from_frames(&frames, &tip.pos))
    }
}

/// Jacobian of a point `tip` (in `base`) fixed to the last body, from the joint frames.
#[inline]
pub fn jacobian_from_frames(frames: &[Frame; ARM_JOINTS], tip: &Vector3<f64>) -> Jacobian {
    let mut jac = Jacobian::zeros();
    for (j, f) in frames.iter().enumerate() {
        let z: Vector3<f64> = f.rot.column(2).into_owned();
        let v = z.cross(&(tip - f.pos));
        jac.set_column(j, &Matrix6x1::new(v.x, v.y, v.z, z.x, z.y, z.z));
    }
    jac
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::BaxterModel;
    use proptest::prelude::*;
    use tactus_ipc::Side;

    fn config(model: &ArmModel, u: [f64; 7]) -> [f64; 7] {
        std::array::from_fn(|j| {
            let s = &model.joints[j];
            s.lower + u[j] * (s.upper - s.lower)
        })
    }

    proptest! {
        #[test]
        fn jacobian_matches_finite_differences(u in prop::array::uniform7(0.01f64..0.99), right in any::<bool>(), grip in any::<bool>()) {
            let model = BaxterModel::builtin();
            let arm = model.arm(if right { Side::Right } else { Side::Left });
            let tool = if grip { Tool::Gripper } else { Tool::Hand };
            let q = config(arm, u);
            let (_, jac) = arm.jacobian(&q, tool);
            let h = 1e-6;
            for j in 0..7 {
                let mut qp = q;
                let mut qm = q;
                qp[j] += h;
                qm[j] -= h;
                let fp = arm.fk(&qp, tool);
                let fm = arm.fk(&qm, tool);
                let dv = (fp.pos - fm.pos) / (2.0 * h);
                // Angular velocity from the relative rotation Rp·Rmᵀ.
                let dw = crate::frame::rotation_vector(&(fp.rot * fm.rot.transpose())) / (2.0 * h);
                for r in 0..3 {
                    prop_assert!((jac[(r, j)] - dv[r]).abs() < 1e-7, "linear {r},{j}: {} vs {}", jac[(r, j)], dv[r]);
                    prop_assert!((jac[(r + 3, j)] - dw[r]).abs() < 1e-7, "angular {r},{j}: {} vs {}", jac[(r + 3, j)], dw[r]);
                }
            }
        }
    }

    #[test]
    fn zero_pose_matches_mount_table() {
        // shared/baxter/mounts.csv: left_hand at q = 0.
        let model = BaxterModel::builtin();
        let hand = model.arm(Side::Left).fk(&[0.0; 7], Tool::Hand);
        assert!((hand.pos - Vector3::new(0.797461795, 0.992464634, 0.320976)).norm() < 1e-8);
    }
}
