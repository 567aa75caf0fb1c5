//! Inverse kinematics for one 7-DoF arm: a pose (position + orientation) in `base` → seven
//! joint angles inside the limits.
//!
//! Levenberg–Marquardt on the 6-D pose error with Marquardt's diagonal scaling, each step
//! projected back into the joint limits; an optional null-space pull towards a rest pose; seeded
//! random restarts when a descent stalls in a local minimum or against a limit.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use tactus_ipc::ARM_JOINTS;

use crate::frame::{Frame, rotation_vector};
use crate::kinematics::Tool;
use crate::model::ArmModel;

type Vec6 = SVector<f64, 6>;
type Vec7 = SVector<f64, ARM_JOINTS>;
type Mat7 = SMatrix<f64, ARM_JOINTS, ARM_JOINTS>;

/// A target pose of a tool frame in `base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkTarget {
    /// Position \[m\].
    pub position: Vector3<f64>,
    /// Orientation.
    pub orientation: UnitQuaternion<f64>,
}

impl IkTarget {
    /// The pose of a frame as a target.
    pub fn from_frame(f: &Frame) -> IkTarget {
        IkTarget {
            position: f.pos,
            orientation: f.quaternion(),
        }
    }
}

/// Settings of the solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// The tool frame to place.
    pub tool: Tool,
    /// Position tolerance \[m\].
    pub position_tolerance: f64,
    /// Orientation tolerance \[rad\].
    pub orientation_tolerance: f64,
    /// Iterations per descent before it counts as stalled.
    pub max_iterations: usize,
    /// Descents from random configurations tried after the one from the seed.
    pub restarts: usize,
    /// Pull towards this pose in the null space of the task (redundancy resolution).
    pub rest: Option<[f64; ARM_JOINTS]>,
    /// Gain of the rest-pose pull per iteration (0..1).
    pub rest_gain: f64,
    /// Seed of the restart generator: same seed, same answer.
    pub restart_seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            tool: Tool::Hand,
            position_tolerance: 1e-5,
            orientation_tolerance: 1e-5,
            max_iterations: 60,
            restarts: 40,
            rest: None,
            rest_gain: 0.1,
            restart_seed: 0x007a_c705,
        }
    }
}

/// A solution and how it was reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint angles, inside the limits.
    pub q: [f64; ARM_JOINTS],
    /// Remaining position error \[m\].
    pub position_error: f64,
    /// Remaining orientation error \[rad\].
    pub orientation_error: f64,
    /// Iterations over all descents.
    pub iterations: usize,
    /// Random restarts used.
    pub restarts: usize,
}

/// Why no solution was returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    /// A target or seed component is NaN or infinite.
    #[error("IK input is not finite: {0}")]
    NotFinite(&'static str),
    /// The target lies beyond the arm's reach from its shoulder.
    #[error(
        "target is out of reach: {distance:.3} m from the shoulder, the arm reaches at most {reach:.3} m"
    )]
    OutOfReach {
        /// Distance from the s0 joint to the target \[m\].
        distance: f64,
        /// Upper bound of the arm's reach \[m\].
        reach: f64,
    },
    /// No descent met the tolerances.
    #[error(
        "no joint configuration inside the limits reaches the target: best found is {position_error_mm:.3} mm and {orientation_error_mrad:.3} mrad away after {attempts} attempts"
    )]
    Unreachable {
        /// Best position error \[mm\].
        position_error_mm: f64,
        /// Best orientation error \[mrad\].
        orientation_error_mrad: f64,
        /// Descents tried.
        attempts: usize,
        /// The best configuration found.
        best: [f64; ARM_JOINTS],
    },
}

struct Eval {
    err: Vec6,
    cost: f64,
    pos_err: f64,
    rot_err: f64,
}

fn evaluate(
    arm: &ArmModel,
    q: &[f64; ARM_JOINTS],
    tool: Tool,
    target: &Frame,
) -> (Eval, [Frame; ARM_JOINTS]) {
    let frames = arm.joint_frames(q);
    let tip = frames[ARM_JOINTS - 1].compose(arm.tool_offset(tool));
    let dp = target.pos - tip.pos;
    let dr = rotation_vector(&(target.rot * tip.rot.transpose()));
    let err = Vec6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
    let (pos_err, rot_err) = (dp.norm(), dr.norm());
    (
        Eval {
            err,
            cost: err.norm_squared(),
            pos_err,
            rot_err,
        },
        frames,
    )
}

/// An upper bound of how far the tool can be from the s0 joint axis origin \[m\].
pub fn reach_bound(arm: &ArmModel, tool: Tool) -> f64 {
    arm.joints[1..]
        .iter()
        .map(|j| j.origin.pos.norm())
        .sum::<f64>()
        + arm.tool_offset(tool).pos.norm()
}

/// Solves IK for `target` starting from `seed`.
pub fn solve(
    arm: &ArmModel,
    target: &IkTarget,
    seed: &[f64; ARM_JOINTS],
    opts: &IkOptions,
) -> Result<IkSolution, IkError> {
    if !target.position.iter().all(|v| v.is_finite()) {
        return Err(IkError::NotFinite("target position"));
    }
    if !target.orientation.coords.iter().all(|v| v.is_finite()) {
        return Err(IkError::NotFinite("target orientation"));
    }
    if !seed.iter().all(|v| v.is_finite()) {
        return Err(IkError::NotFinite("seed"));
    }
    let goal = Frame::from_pose(target.position, &target.orientation);
    let shoulder = arm.joints[0].origin.pos;
    let distance = (goal.pos - shoulder).norm();
    let reach = reach_bound(arm, opts.tool);
    if distance > reach {
        return Err(IkError::OutOfReach { distance, reach });
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.restart_seed);
    let mut iterations = 0;
    let mut best: Option<([f64; ARM_JOINTS], f64, f64, f64)> = None;
    for attempt in 0..=opts.restarts {
        let start = if attempt == 0 {
            arm.clamp(seed)
        } else {
            std::array::from_fn(|j| rng.random_range(arm.joints[j].lower..=arm.joints[j].upper))
        };
        let (q, eval, used) = descend(arm, &goal, start, opts);
        iterations += used;
        if eval.pos_err <= opts.position_tolerance && eval.rot_err <= opts.orientation_tolerance {
            return Ok(IkSolution {
                q,
                position_error: eval.pos_err,
                orientation_error: eval.rot_err,
                iterations,
                restarts: attempt,
            });
        }
        if best.is_none_or(|b| eval.cost < b.1) {
            best = Some((q, eval.cost, eval.pos_err, eval.rot_err));
        }
    }
    let (q, _, p, r) = best.expect("at least one descent ran");
    Err(IkError::Unreachable {
        position_error_mm: p * 1e3,
        orientation_error_mrad: r * 1e3,
        attempts: opts.restarts + 1,
        best: q,
    })
}

/// One projected Levenberg–Marquardt descent; with a rest pose, null-space steps towards it once
/// the pose is within tolerance.
fn descend(
    arm: &ArmModel,
    goal: &Frame,
    start: [f64; ARM_JOINTS],
    opts: &IkOptions,
) -> ([f64; ARM_JOINTS], Eval, usize) {
    let mut q = start;
    let (mut eval, mut frames) = evaluate(arm, &q, opts.tool, goal);
    let mut lambda = 1e-3;
    let mut used = 0;
    let within = |e: &Eval, scale: f64| {
        e.pos_err <= opts.position_tolerance * scale
            && e.rot_err <= opts.orientation_tolerance * scale
    };
    let project = |q: &[f64; ARM_JOINTS], dq: &Vec7| -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| (q[j] + dq[j]).clamp(arm.joints[j].lower, arm.joints[j].upper))
    };
    while used < opts.max_iterations {
        used += 1;
        let tip = frames[ARM_JOINTS - 1].compose(arm.tool_offset(opts.tool));
        let jac = crate::kinematics::jacobian_from_frames(&frames, &tip.pos);
        let jtj: Mat7 = jac.transpose() * jac;
        // Tighten well below tolerance when a rest pull follows, so its drift has room.
        let tight = if opts.rest.is_some() { 0.1 } else { 1.0 };
        if !within(&eval, tight) {
            let g: Vec7 = jac.transpose() * eval.err;
            let mut accepted = false;
            for _ in 0..8 {
                let mut a = jtj;
                for d in 0..ARM_JOINTS {
                    a[(d, d)] += lambda * jtj[(d, d)] + 1e-9;
                }
                if let Some(chol) = a.cholesky() {
                    let trial = project(&q, &chol.solve(&g));
                    let (e, f) = evaluate(arm, &trial, opts.tool, goal);
                    if e.cost < eval.cost {
                        (q, eval, frames) = (trial, e, f);
                        lambda = (lambda * 0.1).max(1e-9);
                        accepted = true;
                        break;
                    }
                }
                lambda *= 10.0;
            }
            if !accepted {
                break; // stalled: a local minimum or a joint limit blocks the descent
            }
            continue;
        }
        let Some(rest) = opts.rest else { break };
        // Null-space projector I − (JᵀJ + εI)⁻¹JᵀJ applied to the pull towards the rest pose.
        let Some(chol) = (jtj + Mat7::identity() * 1e-6).cholesky() else {
            break;
        };
        let pull = Vec7::from_fn(|j, _| rest[j] - q[j]) * opts.rest_gain;
        let null_step = pull - chol.solve(&(jtj * pull));
        if null_step.norm() < 1e-6 {
            break;
        }
        let mut moved = false;
        let mut scale = 1.0;
        for _ in 0..8 {
            let trial = project(&q, &(null_step * scale));
            let (e, f) = evaluate(arm, &trial, opts.tool, goal);
            if within(&e, 1.0) {
                (q, eval, frames) = (trial, e, f);
                moved = true;
                break;
            }
            scale *= 0.5;
        }
        if !moved {
            break;
        }
    }
    (q, eval, used)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::BaxterModel;
    use tactus_ipc::Side;

    const REST: [f64; 7] = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];

    #[test]
    fn solves_random_reachable_targets() {
        let model = BaxterModel::builtin();
        let arm = model.arm(Side::Left);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let opts = IkOptions::default();
        let mut failures = 0;
        for _ in 0..200 {
            let q: [f64; 7] =
                std::array::from_fn(|j| rng.random_range(arm.joints[j].lower..arm.joints[j].upper));
            let target = IkTarget::from_frame(&arm.fk(&q, Tool::Hand));
            match solve(arm, &target, &REST, &opts) {
                Ok(sol) => {
                    assert!(arm.first_violation(&sol.q).is_none());
                    let reached = arm.fk(&sol.q, Tool::Hand);
                    assert!((reached.pos - target.position).norm() < 1e-4);
                    assert!(reached.quaternion().angle_to(&target.orientation) < 1e-4);
                }
                Err(_) => failures += 1,
            }
        }
        assert!(failures <= 2, "{failures} of 200 failed");
    }

    #[test]
    fn out_of_reach_is_reported() {
        let model = BaxterModel::builtin();
        let arm = model.arm(Side::Right);
        let target = IkTarget {
            position: Vector3::new(3.0, 0.0, 0.0),
            orientation: UnitQuaternion::identity(),
        };
        let err = solve(arm, &target, &REST, &IkOptions::default()).unwrap_err();
        assert!(matches!(err, IkError::OutOfReach { .. }), "{err}");
        assert!(err.to_string().contains("out of reach"));
    }

    #[test]
    fn unreachable_orientation_inside_reach_is_reported() {
        // Behind the robot's own torso, pointing back at it: inside the reach sphere, but no
        // in-limit configuration gets there.
        let model = BaxterModel::builtin();
        let arm = model.arm(Side::Left);
        let target = IkTarget {
            position: Vector3::new(-0.6, -0.3, 0.2),
            orientation: UnitQuaternion::identity(),
        };
        let opts = IkOptions {
            restarts: 5,
            ..IkOptions::default()
        };
        let err = solve(arm, &target, &REST, &opts).unwrap_err();
        assert!(matches!(err, IkError::Unreachable { .. }), "{err}");
    }

    #[test]
    fn nan_target_is_rejected() {
        let model = BaxterModel::builtin();
        let target = IkTarget {
            position: Vector3::new(f64::NAN, 0.0, 0.0),
            orientation: UnitQuaternion::identity(),
        };
        let err = solve(model.arm(Side::Left), &target, &REST, &IkOptions::default()).unwrap_err();
        assert_eq!(err, IkError::NotFinite("target position"));
    }

    #[test]
    fn rest_preference_moves_the_elbow_not_the_hand() {
        let model = BaxterModel::builtin();
        let arm = model.arm(Side::Left);
        let q0 = [0.3, -0.4, -0.5, 1.2, 0.4, 0.9, -0.2];
        let target = IkTarget::from_frame(&arm.fk(&q0, Tool::Hand));
        let plain = solve(arm, &target, &q0, &IkOptions::default()).unwrap();
        let pulled = solve(
            arm,
            &target,
            &q0,
            &IkOptions {
                rest: Some(REST),
                max_iterations: 200,
                ..IkOptions::default()
            },
        )
        .unwrap();
        let dist = |q: &[f64; 7]| {
            q.iter()
                .zip(&REST)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
        };
        assert!(
            dist(&pulled.q) < dist(&plain.q),
            "{} vs {}",
            dist(&pulled.q),
            dist(&plain.q)
        );
    }
}
