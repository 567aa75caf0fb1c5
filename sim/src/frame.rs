//! Rigid transforms as a rotation matrix plus a translation: the fastest form for chaining
//! joint transforms, converted to quaternions only at the end.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// A rigid transform `x ↦ rot·x + pos`, mapping child-frame coordinates into the parent frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Orientation of the child frame in the parent frame (columns are the child's axes).
    pub rot: Matrix3<f64>,
    /// Origin of the child frame in the parent frame \[m\].
    pub pos: Vector3<f64>,
}

impl Default for Frame {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Frame {
    /// The identity transform.
    pub const IDENTITY: Frame = Frame {
        rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        pos: Vector3::new(0.0, 0.0, 0.0),
    };

    /// A URDF `<origin xyz rpy>`: rotation Rz(yaw)·Ry(pitch)·Rx(roll), then the translation.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Frame {
        let rot = *Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix();
        Frame {
            rot,
            pos: Vector3::new(xyz[0], xyz[1], xyz[2]),
        }
    }

    /// A pure translation.
    pub fn translation(x: f64, y: f64, z: f64) -> Frame {
        Frame {
            rot: Matrix3::identity(),
            pos: Vector3::new(x, y, z),
        }
    }

    /// A transform from a position and a unit quaternion.
    pub fn from_pose(pos: Vector3<f64>, q: &UnitQuaternion<f64>) -> Frame {
        Frame {
            rot: *q.to_rotation_matrix().matrix(),
            pos,
        }
    }

    /// `self · other`: first `other`, then `self`.
    #[inline]
    pub fn compose(&self, other: &Frame) -> Frame {
        Frame {
            rot: self.rot * other.rot,
            pos: self.pos + self.rot * other.pos,
        }
    }

    /// `self · Rz(angle)`: a rotation about the child's own z axis, specialised because every
    /// arm joint turns about its local z.
    #[inline]
    pub fn rotated_z(&self, sin: f64, cos: f64) -> Frame {
        let c0 = self.rot.column(0).into_owned();
        let c1 = self.rot.column(1).into_owned();
        let mut rot = self.rot;
        rot.set_column(0, &(c0 * cos + c1 * sin));
        rot.set_column(1, &(c1 * cos - c0 * sin));
        Frame { rot, pos: self.pos }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Frame {
        let rt = self.rot.transpose();
        Frame {
            rot: rt,
            pos: -(rt * self.pos),
        }
    }

    /// Maps a point given in the child frame into the parent frame.
    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.pos + self.rot * p
    }

    /// The orientation as a unit quaternion with `w ≥ 0`.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        canonical(UnitQuaternion::from_rotation_matrix(
            &Rotation3::from_matrix_unchecked(self.rot),
        ))
    }
}

/// Flips `q` to the hemisphere `w ≥ 0` (q and −q are the same rotation).
pub fn canonical(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

/// The rotation vector (axis × angle, angle in [0, π]) of a rotation matrix, accurate down to
/// the smallest angles (unlike an `acos` of the trace).
pub fn rotation_vector(m: &Matrix3<f64>) -> Vector3<f64> {
    let q = canonical(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(*m),
    ));
    let v = q.imag();
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    v * (2.0 * s.atan2(q.w) / s)
}

/// Builds a unit quaternion from `w x y z` components, normalising; `None` if the norm is zero
/// or a component is not finite.
pub fn quaternion_wxyz(w: f64, x: f64, y: f64, z: f64) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || n < 1e-12 {
        return None;
    }
    Some(UnitQuaternion::from_quaternion(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_inverse_is_identity() {
        let f = Frame::from_xyz_rpy([0.1, -0.2, 0.3], [0.4, -0.5, 0.6]);
        let id = f.compose(&f.inverse());
        assert!((id.rot - Matrix3::identity()).norm() < 1e-15);
        assert!(id.pos.norm() < 1e-15);
    }

    #[test]
    fn rotated_z_matches_matrix_product() {
        let f = Frame::from_xyz_rpy([0.1, -0.2, 0.3], [0.4, -0.5, 0.6]);
        let a: f64 = 0.7;
        let rz = Frame {
            rot: *Rotation3::from_euler_angles(0.0, 0.0, a).matrix(),
            pos: Vector3::zeros(),
        };
        let expected = f.compose(&rz);
        let got = f.rotated_z(a.sin(), a.cos());
        assert!((expected.rot - got.rot).norm() < 1e-15);
    }

    #[test]
    fn rotation_vector_is_accurate_for_tiny_and_large_angles() {
        for angle in [1e-9, 1e-5, 0.3, 3.0] {
            let axis = Vector3::new(0.2, -0.3, 0.9).normalize();
            let r = Rotation3::from_scaled_axis(axis * angle);
            let v = rotation_vector(r.matrix());
            assert!(
                (v - axis * angle).norm() < 1e-15 + 1e-12 * angle,
                "{angle}: {v:?}"
            );
        }
    }

    #[test]
    fn canonical_has_non_negative_w() {
        let q = UnitQuaternion::new_unchecked(Quaternion::new(-0.5, 0.5, 0.5, 0.5));
        assert!(canonical(q).w > 0.0);
        assert!(quaternion_wxyz(0.0, 0.0, 0.0, 0.0).is_none());
        assert!(quaternion_wxyz(f64::NAN, 0.0, 0.0, 1.0).is_none());
    }
}
