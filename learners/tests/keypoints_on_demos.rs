//! Key-points on the simulated teacher's demonstrations: each grasp and release point gets a
//! key-point nearby, and each demonstration gets 10–30 key-points (the documented defaults).

use tactus_ipc::Side;
use tactus_learners::keypoints::{KeypointThresholds, keypoints};
use tactus_sim::teacher::{Task, TeacherConfig, demonstrate};
use tactus_sim::{BaxterModel, RobotConfig, Tool};

#[test]
fn grasp_and_release_points_become_keypoints() {
    let model = BaxterModel::builtin();
    let arm = model.arm(Side::Left);
    for seed in 1..=3 {
        let demo = demonstrate(
            &model,
            &RobotConfig::default(),
            Task::PickAndPlace,
            seed,
            &TeacherConfig::default(),
        )
        .unwrap();
        let times: Vec<f64> = demo.samples.iter().map(|s| s.tick.seconds()).collect();
        let points: Vec<Vec<f64>> = demo
            .samples
            .iter()
            .map(|s| {
                let p = arm.fk(&s.arm_position(Side::Left), Tool::Gripper).pos;
                vec![p.x, p.y, p.z]
            })
            .collect();
        let keys = keypoints(&times, &points, &KeypointThresholds::POSITION).unwrap();
        println!(
            "seed {seed}: {:.1} s, {} key-points",
            times.last().unwrap(),
            keys.len()
        );
        assert!((10..=30).contains(&keys.len()), "{} key-points", keys.len());
        for press in &demo.presses {
            let near = keys
                .iter()
                .map(|&k| {
                    (points[k][2] - points[press.sample][2]).abs()
                        + (points[k][0] - points[press.sample][0]).abs()
                        + (points[k][1] - points[press.sample][1]).abs()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                near < 0.02,
                "seed {seed}: no key-point within 2 cm of the {:?} point ({near} m)",
                press.event
            );
        }
    }
}
