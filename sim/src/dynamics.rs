//! Joint-space rigid-body dynamics of one arm on a fixed base: recursive Newton–Euler inverse
//! dynamics, the joint-space mass matrix and gravity torques, from the URDF's inertias.
//!
//! Everything works on fixed-size stack values: no allocation, so the simulator's 1 ms step can
//! call it freely.

use nalgebra::{Matrix3, SMatrix, Vector3};
use tactus_ipc::ARM_JOINTS;

use crate::model::ArmModel;

/// Standard gravity in `base` [m/s²] (base z points up).
pub const GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.80665);

/// The 7×7 joint-space mass (inertia) matrix.
pub type MassMatrix = SMatrix<f64, ARM_JOINTS, ARM_JOINTS>;

/// Seven joint values.
pub type Joints = [f64; ARM_JOINTS];

/// Each body's transform relative to its parent at one configuration: `rot` maps body
/// coordinates into the parent's, `pos` is the body origin in the parent.
#[derive(Debug, Clone, Copy)]
pub struct LinkTransforms {
    rot: [Matrix3<f64>; ARM_JOINTS],
    pos: [Vector3<f64>; ARM_JOINTS],
}

impl LinkTransforms {
    /// Transforms at angles `q`.
    #[inline]
    pub fn new(arm: &ArmModel, q: &Joints) -> Self {
        let mut rot = [Matrix3::identity(); ARM_JOINTS];
        let mut pos = [Vector3::zeros(); ARM_JOINTS];
        for j in 0..ARM_JOINTS {
            let (s, c) = q[j].sin_cos();
            let f = arm.joints[j].origin.rotated_z(s, c);
            rot[j] = f.rot;
            pos[j] = f.pos;
        }
        LinkTransforms { rot, pos }
    }
}

impl ArmModel {
    /// Joint torques that produce accelerations `qdd` at state (`q`, `qd`) under `gravity`
    /// (in `base`), ignoring joint damping and friction.
    pub fn inverse_dynamics(
        &self,
        q: &Joints,
        qd: &Joints,
        qdd: &Joints,
        gravity: &Vector3<f64>,
    ) -> Joints {
        rnea(self, &LinkTransforms::new(self, q), qd, qdd, gravity)
    }

    /// Torques that hold the arm still against `gravity` at angles `q`.
    pub fn gravity_torques(&self, q: &Joints, gravity: &Vector3<f64>) -> Joints {
        rnea(
            self,
            &LinkTransforms::new(self, q),
            &[0.0; ARM_JOINTS],
            &[0.0; ARM_JOINTS],
            gravity,
        )
    }

    /// The joint-space mass matrix at angles `q`.
    pub fn mass_matrix(&self, q: &Joints) -> MassMatrix {
        mass_matrix(self, &LinkTransforms::new(self, q))
    }
}

/// Recursive Newton–Euler over precomputed link transforms.
#[inline]
pub fn rnea(
    arm: &ArmModel,
    x: &LinkTransforms,
    qd: &Joints,
    qdd: &Joints,
    gravity: &Vector3<f64>,
) -> Joints {
    let z = Vector3::z();
    let mut force = [Vector3::zeros(); ARM_JOINTS];
    let mut moment = [Vector3::zeros(); ARM_JOINTS];
    // Parent quantities, in the parent's frame; the base accelerates upward to model gravity.
    let mut w = Vector3::zeros();
    let mut wd = Vector3::zeros();
    let mut a = -gravity;
    for j in 0..ARM_JOINTS {
        let rt = x.rot[j].transpose();
        let a_j = rt * (a + wd.cross(&x.pos[j]) + w.cross(&w.cross(&x.pos[j])));
        let w_p = rt * w;
        let w_j = w_p + z * qd[j];
        let wd_j = rt * wd + z * qdd[j] + w_p.cross(&(z * qd[j]));
        let body = &arm.bodies[j];
        let a_c = a_j + wd_j.cross(&body.com) + w_j.cross(&w_j.cross(&body.com));
        force[j] = a_c * body.mass;
        moment[j] = body.inertia * wd_j + w_j.cross(&(body.inertia * w_j));
        w = w_j;
        wd = wd_j;
        a = a_j;
    }
    let mut tau = [0.0; ARM_JOINTS];
    let mut f_next = Vector3::zeros();
    let mut n_next = Vector3::zeros();
    for j in (0..ARM_JOINTS).rev() {
        let (f_child, n_child, p_child) = if j + 1 < ARM_JOINTS {
            (x.rot[j + 1] * f_next, x.rot[j + 1] * n_next, x.pos[j + 1])
        } else {
            (Vector3::zeros(), Vector3::zeros(), Vector3::zeros())
        };
        let body = &arm.bodies[j];
        let f = force[j] + f_child;
        let n = moment[j] + n_child + body.com.cross(&force[j]) + p_child.cross(&f_child);
        tau[j] = n.z;
        f_next = f;
        n_next = n;
    }
    tau
}

/// Mass matrix, one column per unit joint acceleration with velocity and gravity off.
#[inline]
pub fn mass_matrix(arm: &ArmModel, x: &LinkTransforms) -> MassMatrix {
    let mut m = MassMatrix::zeros();
    let zero = [0.0; ARM_JOINTS];
    for j in 0..ARM_JOINTS {
        let mut e = [0.0; ARM_JOINTS];
        e[j] = 1.0;
        let col = rnea(arm, x, &zero, &e, &Vector3::zeros());
        for (i, c) in col.iter().enumerate() {
            m[(i, j)] = *c;
        }
    }
    // Symmetric in exact arithmetic; average away rounding so Cholesky sees a symmetric matrix.
    (m + m.transpose()) * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::BaxterModel;
    use proptest::prelude::*;
    use tactus_ipc::Side;

    fn config(arm: &ArmModel, u: [f64; 7]) -> Joints {
        std::array::from_fn(|j| {
            arm.joints[j].lower + u[j] * (arm.joints[j].upper - arm.joints[j].lower)
        })
    }

    /// Centres of mass of every body in `base`, and their orientations.
    fn body_poses(arm: &ArmModel, q: &Joints) -> [(Vector3<f64>, Matrix3<f64>); 7] {
        let frames = arm.joint_frames(q);
        std::array::from_fn(|j| (frames[j].transform_point(&arm.bodies[j].com), frames[j].rot))
    }

    fn potential(arm: &ArmModel, q: &Joints) -> f64 {
        body_poses(arm, q)
            .iter()
            .zip(&arm.bodies)
            .map(|((c, _), b)| -b.mass * GRAVITY.dot(c))
            .sum()
    }

    fn kinetic(arm: &ArmModel, q: &Joints, qd: &Joints) -> f64 {
        // Finite-difference body velocities: independent of the RNEA recursion.
        let h = 1e-7;
        let qp: Joints = std::array::from_fn(|j| q[j] + h * qd[j]);
        let qm: Joints = std::array::from_fn(|j| q[j] - h * qd[j]);
        let (p, m) = (body_poses(arm, &qp), body_poses(arm, &qm));
        let mut e = 0.0;
        for j in 0..7 {
            let v = (p[j].0 - m[j].0) / (2.0 * h);
            let w_base = crate::frame::rotation_vector(&(p[j].1 * m[j].1.transpose())) / (2.0 * h);
            let r = body_poses(arm, q)[j].1;
            let w_body = r.transpose() * w_base;
            let b = &arm.bodies[j];
            e += 0.5 * b.mass * v.norm_squared() + 0.5 * w_body.dot(&(b.inertia * w_body));
        }
        e
    }

    proptest! {
        #[test]
        fn gravity_torque_is_gradient_of_potential(u in prop::array::uniform7(0.02f64..0.98)) {
            let model = BaxterModel::builtin();
            let arm = model.arm(Side::Left);
            let q = config(arm, u);
            let g = arm.gravity_torques(&q, &GRAVITY);
            let h = 1e-6;
            for j in 0..7 {
                let mut qp = q;
                let mut qm = q;
                qp[j] += h;
                qm[j] -= h;
                let dv = (potential(arm, &qp) - potential(arm, &qm)) / (2.0 * h);
                prop_assert!((g[j] - dv).abs() < 1e-5, "joint {j}: {} vs {dv}", g[j]);
            }
        }

        #[test]
        fn mass_matrix_gives_kinetic_energy(u in prop::array::uniform7(0.02f64..0.98), v in prop::array::uniform7(-1.0f64..1.0)) {
            let model = BaxterModel::builtin();
            let arm = model.arm(Side::Right);
            let q = config(arm, u);
            let m = arm.mass_matrix(&q);
            let qd = nalgebra::SVector::<f64, 7>::from(v);
            let e_m = 0.5 * qd.dot(&(m * qd));
            let e_fd = kinetic(arm, &q, &v);
            prop_assert!((e_m - e_fd).abs() < 1e-6 * (1.0 + e_fd), "{e_m} vs {e_fd}");
            prop_assert!(m.cholesky().is_some());
        }

        #[test]
        fn coriolis_torque_conserves_energy(u in prop::array::uniform7(0.02f64..0.98), v in prop::array::uniform7(-1.0f64..1.0)) {
            // With no gravity and zero torque, dE/dt = qdᵀ(M qdd) + ½ qdᵀ Ṁ qd = 0, i.e.
            // qdᵀ·c(q, qd) = ½ qdᵀ Ṁ qd. Check it against a finite-difference Ṁ.
            let model = BaxterModel::builtin();
            let arm = model.arm(Side::Left);
            let q = config(arm, u);
            let c = arm.inverse_dynamics(&q, &v, &[0.0; 7], &Vector3::zeros());
            let h = 1e-6;
            let qp: Joints = std::array::from_fn(|j| q[j] + h * v[j]);
            let qm: Joints = std::array::from_fn(|j| q[j] - h * v[j]);
            let mdot = (arm.mass_matrix(&qp) - arm.mass_matrix(&qm)) / (2.0 * h);
            let qd = nalgebra::SVector::<f64, 7>::from(v);
            let lhs: f64 = c.iter().zip(&v).map(|(a, b)| a * b).sum();
            let rhs = 0.5 * qd.dot(&(mdot * qd));
            prop_assert!((lhs - rhs).abs() < 1e-6, "{lhs} vs {rhs}");
        }
    }
}
