//! The kinematic ends of the pipeline: recorded joint angles → hand feature vectors (forward
//! kinematics of the gripper tip, quaternion, gripper opening), and a generalised hand
//! trajectory → joint angles the interpolator can execute (inverse kinematics, each sample
//! seeded from the one before and pulled towards the demonstrations' start posture).

use tactus_ipc::{ARM_JOINTS, NUM_JOINTS, Side};
use tactus_sim::frame::canonical;
use tactus_sim::ik::{IkError, IkOptions, IkTarget, solve};
use tactus_sim::{BaxterModel, Tool};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::Layout;

/// The layout of hand features for these arms.
pub fn hand_layout(sides: &[Side]) -> Layout {
    Layout {
        arms: sides.len(),
        ..Layout::HAND
    }
}

/// Feature vectors of one recorded sample: per arm in `sides`, the FK pose of `tool`
/// (position \[m\], quaternion w, x, y, z) and the gripper opening (percent → 0 … 1).
pub fn hand_features(
    model: &BaxterModel,
    sides: &[Side],
    tool: Tool,
    joints: &[f64; NUM_JOINTS],
    gripper_percent: &[f64; 2],
) -> Vec<f64> {
    let mut out = Vec::with_capacity(8 * sides.len());
    for &side in sides {
        let o = side.joint_offset();
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|j| joints[o + j]);
        let f = model.arm(side).fk(&q, tool);
        let r = canonical(f.quaternion());
        out.extend([f.pos.x, f.pos.y, f.pos.z, r.w, r.i, r.j, r.k]);
        out.push((gripper_percent[side.index()] / 100.0).clamp(0.0, 1.0));
    }
    out
}

/// Largest hand position error \[mm\] kept where a pose is not exactly reachable.
const MAX_POSITION_ERROR_MM: f64 = 2.0;
/// Largest hand orientation error \[mrad\] kept likewise.
const MAX_ORIENTATION_ERROR_MRAD: f64 = 20.0;

/// Why a trajectory has no joint-space solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinError {
    /// A trajectory sample has no IK solution.
    #[error(
        "the {side} hand's pose at {time:.3} s (sample {sample}) has no joint solution: {source}"
    )]
    Unreachable {
        /// Arm.
        side: Side,
        /// Sample index.
        sample: usize,
        /// Its time \[s\].
        time: f64,
        /// The solver's reason.
        source: IkError,
    },
    /// The trajectory's vectors do not match the arms.
    #[error("trajectory vectors have {got} values; {arms} arm(s) need {need}")]
    Shape {
        /// Values per vector.
        got: usize,
        /// Arms.
        arms: usize,
        /// Values needed.
        need: usize,
    },
}

/// Joint angles of both arms for every sample of `trajectory` (hand features of `sides`, at
/// `times`). `posture(i)` is the posture the demonstrations had at sample `i`: the first one
/// seeds the solver, arms not in `sides` keep it, and the null-space pull towards it keeps
/// the elbow and wrist where the teacher had them (a 7-DoF arm has a whole family of solutions
/// for one hand pose; away from the demonstrated one it may run into a joint limit). Each
/// solution seeds the next, so the arm follows one continuous branch. Solved every `every`
/// samples (and at the last), linearly interpolated in joint space in between: at 1 kHz a
/// few milliseconds of a smooth path are straight to far below a micrometre.
pub fn joint_trajectory(
    model: &BaxterModel,
    sides: &[Side],
    tool: Tool,
    times: &[f64],
    trajectory: &[Vec<f64>],
    posture: &dyn Fn(usize) -> [f64; NUM_JOINTS],
    every: usize,
) -> Result<Vec<[f64; NUM_JOINTS]>, KinError> {
    let every = every.max(1);
    let layout = hand_layout(sides);
    if let Some(row) = trajectory.iter().find(|r| r.len() != layout.dim()) {
        return Err(KinError::Shape {
            got: row.len(),
            arms: sides.len(),
            need: layout.dim(),
        });
    }
    let mut current = posture(0);
    let mut out: Vec<[f64; NUM_JOINTS]> = Vec::with_capacity(trajectory.len());
    let last = trajectory.len().saturating_sub(1);
    for (sample, row) in trajectory.iter().enumerate() {
        if sample % every != 0 && sample != last {
            continue;
        }
        let rest_posture = posture(sample);
        for (a, &side) in sides.iter().enumerate() {
            let p = layout.position_range(a);
            let r = layout
                .orientation_range(a)
                .expect("hand layouts have orientation");
            let target = IkTarget {
                position: Vector3::new(row[p.start], row[p.start + 1], row[p.start + 2]),
                orientation: UnitQuaternion::from_quaternion(Quaternion::new(
                    row[r.start],
                    row[r.start + 1],
                    row[r.start + 2],
                    row[r.start + 3],
                )),
            };
            let o = side.joint_offset();
            let seed: [f64; ARM_JOINTS] = std::array::from_fn(|j| current[o + j]);
            let rest: [f64; ARM_JOINTS] = std::array::from_fn(|j| rest_posture[o + j]);
            let opts = IkOptions {
                tool,
                rest: Some(rest),
                rest_gain: 0.02,
                max_iterations: 200,
                // No random restarts: one would jump to another branch of the arm's solutions
                // in mid-path. Where the pose is not exactly reachable from the current branch
                // (against a joint limit) the closest pose within a few millimetres is kept.
                restarts: 0,
                position_tolerance: 1e-5,
                orientation_tolerance: 1e-4,
                ..IkOptions::default()
            };
            let q = match solve(model.arm(side), &target, &seed, &opts) {
                Ok(sol) => sol.q,
                Err(IkError::Unreachable {
                    position_error_mm,
                    orientation_error_mrad,
                    best,
                    ..
                }) if position_error_mm < MAX_POSITION_ERROR_MM
                    && orientation_error_mrad < MAX_ORIENTATION_ERROR_MRAD =>
                {
                    best
                }
                Err(source) => {
                    return Err(KinError::Unreachable {
                        side,
                        sample,
                        time: times.get(sample).copied().unwrap_or(f64::NAN),
                        source,
                    });
                }
            };
            current[o..o + ARM_JOINTS].copy_from_slice(&q);
        }
        // Fill the samples since the previous solution.
        if let Some(prev) = out.last().copied() {
            let gap = sample - (out.len() - 1);
            for step in 1..gap {
                let f = step as f64 / gap as f64;
                out.push(std::array::from_fn(|j| {
                    prev[j] + f * (current[j] - prev[j])
                }));
            }
        }
        out.push(current);
    }
    Ok(out)
}
