//! A few named poses of both arms, for demos and the `tactus goal --pose` client. Each is given
//! for the left arm; the right arm mirrors it through the x–z plane of `base`.

use tactus_ipc::{ARM_JOINTS, Side};

use crate::sim::NEUTRAL;

/// Named left-arm poses (s0 s1 e0 e1 w0 w1 w2) \[rad\], all inside Baxter's limits.
pub const NAMED_POSES: [(&str, [f64; ARM_JOINTS]); 5] = [
    ("neutral", NEUTRAL),
    ("arms-up", [0.2, -1.3, 0.0, 0.3, 0.0, 0.9, 0.0]),
    ("arms-out", [0.9, -0.2, 0.0, 0.2, 0.0, 0.0, 0.0]),
    ("hands-forward", [-0.3, -0.6, 0.0, 1.4, 0.0, 0.8, 0.0]),
    ("wave", [0.4, -0.9, -0.8, 1.8, 1.2, 0.6, 1.0]),
];

/// The right-arm mirror of a left-arm pose.
pub fn mirror(q: &[f64; ARM_JOINTS]) -> [f64; ARM_JOINTS] {
    [-q[0], q[1], -q[2], q[3], -q[4], q[5], -q[6]]
}

/// The pose called `name` for one arm, if there is one.
pub fn named_pose(name: &str, side: Side) -> Option<[f64; ARM_JOINTS]> {
    let (_, q) = NAMED_POSES.iter().find(|(n, _)| *n == name)?;
    Some(if side == Side::Left { *q } else { mirror(q) })
}

/// The names of all poses, for help and error messages.
pub fn pose_names() -> Vec<&'static str> {
    NAMED_POSES.iter().map(|(n, _)| *n).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BaxterModel;

    #[test]
    fn every_pose_is_inside_the_limits_on_both_arms() {
        let model = BaxterModel::builtin();
        for (name, _) in NAMED_POSES {
            for side in Side::BOTH {
                let q = named_pose(name, side).unwrap();
                assert!(
                    model.arm(side).first_violation(&q).is_none(),
                    "{name} {side}"
                );
            }
        }
        assert!(named_pose("moonwalk", Side::Left).is_none());
    }
}
