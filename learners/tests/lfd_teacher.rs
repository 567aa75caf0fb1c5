//! The whole learning-from-demonstration pipeline on the simulated teacher's demonstrations:
//! the generalised hand path must follow the teacher's intended path (RMSE ≤ 5 mm), grasp and
//! release where the teacher did (≤ 5 mm), with the gripper events in the task's order, and
//! its inverse kinematics must put the hand back on that path.

use tactus_ipc::Side;
use tactus_learners::lfd::kin::{hand_features, hand_layout, joint_trajectory};
use tactus_learners::lfd::{Demo, LfdConfig, gripper_changes, learn};
use tactus_learners::metrics::{distance_to_path, path_rmse};
use tactus_sim::teacher::{GripperEvent, Task, TaskPath, TeacherConfig, demonstrate};
use tactus_sim::{BaxterModel, RobotConfig, Tool};

/// Five demonstrations of `task` from the simulated teacher, as hand features of `sides`, and
/// the first one's start posture.
fn demos(task: Task, sides: &[Side], seeds: std::ops::Range<u64>) -> (Vec<Demo>, [f64; 14]) {
    let model = BaxterModel::builtin();
    let layout = hand_layout(sides);
    let mut out = Vec::new();
    let mut start = [0.0; 14];
    for (i, seed) in seeds.enumerate() {
        let d = demonstrate(
            &model,
            &RobotConfig::default(),
            task,
            seed,
            &TeacherConfig::default(),
        )
        .unwrap();
        if i == 0 {
            start = d.samples[0].position;
        }
        let times = d.samples.iter().map(|s| s.tick.seconds()).collect();
        let features = d
            .samples
            .iter()
            .map(|s| hand_features(&model, sides, Tool::Gripper, &s.position, &s.gripper))
            .collect();
        out.push(Demo::new(&layout, i, times, features).unwrap());
    }
    (out, start)
}

/// Learns `task` from the demonstrations of `seeds` and checks every used arm's path, its
/// grasp and release points and the IK of the result; returns the worst path RMSE \[m\].
fn reproduces(task: Task, sides: &[Side], seeds: std::ops::Range<u64>) -> f64 {
    let (demos, start) = demos(task, sides, seeds.clone());
    let layout = hand_layout(sides);
    let learned = learn(&layout, &demos, &LfdConfig::default(), &mut |_| {}).unwrap();
    let path = TaskPath::of(task);
    let changes = gripper_changes(&layout, &learned.trajectory);
    let mut worst: f64 = 0.0;
    for (a, side) in sides.iter().enumerate() {
        let p = layout.position_range(a);
        let intended: Vec<Vec<f64>> = path.waypoints[side.index()]
            .iter()
            .map(|w| w.position.iter().copied().collect())
            .collect();
        let positions: Vec<Vec<f64>> = learned
            .trajectory
            .iter()
            .map(|r| r[p.clone()].to_vec())
            .collect();
        let rmse = path_rmse(&positions, &intended);
        let max = positions
            .iter()
            .map(|q| distance_to_path(q, &intended))
            .fold(0.0, f64::max);
        println!(
            "{} seeds {seeds:?} {side}: k = {}, {} states kept, reference {}, {:.2} s: path RMSE {:.2} mm, max {:.2} mm",
            task.name(),
            learned.centroids.len(),
            learned.kept_states.len(),
            learned.reference,
            learned.duration(),
            rmse * 1e3,
            max * 1e3
        );
        let events: Vec<_> = path.waypoints[side.index()]
            .iter()
            .filter(|w| w.event != GripperEvent::None)
            .collect();
        let mine: Vec<_> = changes.iter().filter(|c| c.arm == a).collect();
        assert_eq!(mine.len(), events.len(), "{side} gripper changes {mine:?}");
        for (c, w) in mine.iter().zip(&events) {
            assert_eq!(
                c.closes,
                w.event == GripperEvent::Grasp,
                "{side}: events out of order"
            );
            let q = &positions[c.sample];
            let err = (0..3)
                .map(|k| (q[k] - w.position[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            println!(
                "  {:?} at {:.2} s: {:.2} mm from the intended point",
                w.event,
                learned.times[c.sample],
                err * 1e3
            );
            assert!(
                err <= 0.005,
                "{side} {:?} {:.2} mm away",
                w.event,
                err * 1e3
            );
        }
        assert!(rmse <= 0.005, "{side} path RMSE {:.2} mm", rmse * 1e3);
        worst = worst.max(rmse);
    }
    let model = BaxterModel::builtin();
    // Solved every 5 ms and interpolated, the hand still stays on the learned path.
    let joints = joint_trajectory(
        &model,
        sides,
        Tool::Gripper,
        &learned.times,
        &learned.trajectory,
        &|_| start,
        5,
    )
    .unwrap();
    assert_eq!(joints.len(), learned.trajectory.len());
    for (q, row) in joints.iter().zip(&learned.trajectory).step_by(3) {
        let f = hand_features(&model, sides, Tool::Gripper, q, &[100.0, 100.0]);
        for a in 0..sides.len() {
            let o = a * layout.block();
            let err = (0..3)
                .map(|k| (f[o + k] - row[o + k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(err < 5e-5, "interpolated IK leaves the hand {err} m off");
        }
    }
    worst
}

#[test]
fn pick_and_place_is_reproduced_within_5_mm_of_the_intended_path() {
    for seeds in [1..6, 21..26] {
        reproduces(Task::PickAndPlace, &[Side::Left], seeds);
    }
}

#[test]
fn both_arms_stacking_cups_are_reproduced_within_5_mm() {
    for seeds in [1..6, 61..66] {
        reproduces(Task::StackCups, &[Side::Left, Side::Right], seeds);
    }
}
