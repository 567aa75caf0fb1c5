//! The thesis's Denavit–Hartenberg form of Baxter's arm, as a second, independent FK.
//!
//! Standard DH, `A_i = Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)`. The thesis prints θ_i = q_i; that is
//! not Baxter's kinematics (about 0.6 m off, `shared/baxter/dh_vs_urdf.json`): joint 2 needs
//! θ₂ = q₂ + π/2. DH frame 0 is the arm's s0 joint frame at q = 0 (taken from the URDF model),
//! DH frame 7 is `<side>_hand`.

use std::f64::consts::FRAC_PI_2;

use nalgebra::Matrix3;
use tactus_ipc::ARM_JOINTS;

use crate::frame::Frame;
use crate::model::ArmModel;

/// One row of a standard DH table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    /// Offset along the previous z \[m\].
    pub d: f64,
    /// Length along the new x \[m\].
    pub a: f64,
    /// Twist about the new x \[rad\].
    pub alpha: f64,
    /// Added to the joint angle: θ = q + offset \[rad\].
    pub theta_offset: f64,
}

/// The thesis's DH table (Kumra 2015, §4) with the θ₂ + π/2 correction; lengths rounded to
/// 0.1 mm as printed.
pub const THESIS_TABLE: [DhRow; ARM_JOINTS] = [
    row(0.2703, 0.069, -FRAC_PI_2, 0.0),
    row(0.0, 0.0, FRAC_PI_2, FRAC_PI_2),
    row(0.3644, 0.069, -FRAC_PI_2, 0.0),
    row(0.0, 0.0, FRAC_PI_2, 0.0),
    row(0.3743, 0.01, -FRAC_PI_2, 0.0),
    row(0.0, 0.0, FRAC_PI_2, 0.0),
    row(0.2295, 0.0, 0.0, 0.0),
];

const fn row(d: f64, a: f64, alpha: f64, theta_offset: f64) -> DhRow {
    DhRow {
        d,
        a,
        alpha,
        theta_offset,
    }
}

/// An arm described by a DH table and the pose of DH frame 0 in `base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhArm {
    /// DH frame 0 in `base`.
    pub base: Frame,
    /// The seven rows.
    pub rows: [DhRow; ARM_JOINTS],
}

impl DhArm {
    /// The thesis table, mounted where the URDF puts this arm's s0 joint.
    pub fn thesis(arm: &ArmModel) -> DhArm {
        DhArm::with_table(arm, THESIS_TABLE)
    }

    /// A table of one's own, mounted where the URDF puts this arm's s0 joint.
    pub fn with_table(arm: &ArmModel, rows: [DhRow; ARM_JOINTS]) -> DhArm {
        DhArm {
            base: arm.joints[0].origin,
            rows,
        }
    }

    /// Pose of DH frame 7 (the hand) in `base`.
    pub fn fk(&self, q: &[f64; ARM_JOINTS]) -> Frame {
        self.rows
            .iter()
            .zip(q)
            .fold(self.base, |t, (r, &qi)| t.compose(&dh_transform(r, qi)))
    }
}

/// `Rz(θ)·Tz(d)·Tx(a)·Rx(α)` for one row at joint angle `q`.
pub fn dh_transform(r: &DhRow, q: f64) -> Frame {
    let (st, ct) = (q + r.theta_offset).sin_cos();
    let (sa, ca) = r.alpha.sin_cos();
    Frame {
        rot: Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca),
        pos: nalgebra::Vector3::new(r.a * ct, r.a * st, r.d),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Tool;
    use crate::model::BaxterModel;
    use rand::{RngExt, SeedableRng};
    use tactus_ipc::Side;

    /// Worst position \[m\] and orientation \[rad\] error of `dh` against the URDF hand over
    /// random in-limit configurations.
    fn worst_error(arm: &ArmModel, dh: &DhArm) -> (f64, f64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31415);
        let mut worst = (0.0f64, 0.0f64);
        for _ in 0..300 {
            let q: [f64; 7] =
                std::array::from_fn(|j| rng.random_range(arm.joints[j].lower..arm.joints[j].upper));
            let a = arm.fk(&q, Tool::Hand);
            let b = dh.fk(&q);
            worst.0 = worst.0.max((a.pos - b.pos).norm());
            worst.1 = worst.1.max(a.quaternion().angle_to(&b.quaternion()));
        }
        worst
    }

    #[test]
    fn thesis_table_matches_urdf_to_its_rounding() {
        let model = BaxterModel::builtin();
        for side in Side::BOTH {
            let arm = model.arm(side);
            let (pos, rot) = worst_error(arm, &DhArm::thesis(arm));
            // The printed lengths are rounded to 0.1 mm: the README measured ≤ 0.101 mm.
            assert!(pos < 0.15e-3, "{side}: {pos} m");
            assert!(rot < 1e-8, "{side}: {rot} rad");
        }
    }

    #[test]
    fn unrounded_table_matches_urdf_exactly() {
        // The URDF's own lengths (shared/baxter/dh_vs_urdf.json).
        let mut table = THESIS_TABLE;
        table[0].d = 0.27035;
        table[2].d = 0.36442;
        table[4].d = 0.37429;
        table[6].d = 0.229525;
        let model = BaxterModel::builtin();
        for side in Side::BOTH {
            let arm = model.arm(side);
            let (pos, rot) = worst_error(arm, &DhArm::with_table(arm, table));
            assert!(pos < 1e-10, "{side}: {pos} m");
            assert!(rot < 1e-8, "{side}: {rot} rad");
        }
    }

    #[test]
    fn table_without_offset_is_far_off() {
        // The table as printed in the thesis (θ₂ = q₂) is wrong by decimetres: guard the fix.
        let mut table = THESIS_TABLE;
        table[1].theta_offset = 0.0;
        let model = BaxterModel::builtin();
        let arm = model.arm(Side::Left);
        let (pos, _) = worst_error(arm, &DhArm::with_table(arm, table));
        assert!(pos > 0.3, "{pos}");
    }
}
