//! The simulated teacher's demonstrations: timing, fidelity to the intended path, gripper
//! presses at the grasp and release points, determinism.

use tactus_ipc::Side;
use tactus_sim::teacher::{GripperEvent, Task, TaskPath, TeacherConfig, demonstrate};
use tactus_sim::{BaxterModel, RobotConfig, Tool};

#[test]
fn demonstrations_follow_the_intended_path_with_human_variability() {
    let model = BaxterModel::builtin();
    let robot = RobotConfig::default();
    let cfg = TeacherConfig::default();
    for task in Task::ALL {
        let path = TaskPath::of(task);
        let mut durations = Vec::new();
        for seed in 1..=3 {
            let demo = demonstrate(&model, &robot, task, seed, &cfg).unwrap();
            let seconds = demo.samples.len() as f64 * 1e-3;
            assert!(
                (5.0..=15.0).contains(&seconds),
                "{task:?} seed {seed}: {seconds} s"
            );
            durations.push(seconds);
            for (i, s) in demo.samples.iter().enumerate() {
                assert_eq!(s.tick.0, i as u64 + 1, "one sample per tick, none dropped");
            }
            for side in Side::BOTH {
                if !path.uses(side) {
                    continue;
                }
                let arm = model.arm(side);
                let mut sq = 0.0;
                for (s, intended) in demo.samples.iter().zip(&demo.intended) {
                    let tip = arm.fk(&s.arm_position(side), Tool::Gripper);
                    sq += (tip.pos - intended[side.index()].unwrap().pos).norm_squared();
                }
                let rms = (sq / demo.samples.len() as f64).sqrt();
                // A few mm of wobble plus the lag of a hand pulling a real arm.
                assert!(
                    rms > 0.0005 && rms < 0.010,
                    "{task:?} {side} seed {seed}: tip RMS {rms} m off the path"
                );
                let events: Vec<_> = path.waypoints[side.index()]
                    .iter()
                    .filter(|w| w.event != GripperEvent::None)
                    .collect();
                let presses: Vec<_> = demo.presses.iter().filter(|p| p.side == side).collect();
                assert_eq!(events.len(), presses.len(), "one press per grasp/release");
                for (w, p) in events.iter().zip(&presses) {
                    assert_eq!(w.event, p.event);
                    let tip = arm.fk(&demo.samples[p.sample].arm_position(side), Tool::Gripper);
                    let off = (tip.pos - w.position).norm();
                    assert!(
                        off < 0.005,
                        "{task:?} {side}: {:?} pressed {off} m from its point",
                        p.event
                    );
                }
                // The gripper closes after a grasp press.
                if let Some(p) = presses.iter().find(|p| p.event == GripperEvent::Grasp) {
                    let later = &demo.samples[(p.sample + 600).min(demo.samples.len() - 1)];
                    assert!(later.gripper[side.index()] < 5.0);
                }
            }
        }
        assert!(
            durations[0] != durations[1] && durations[1] != durations[2],
            "seeded variety: {durations:?}"
        );
    }
}

#[test]
fn same_seed_same_demonstration() {
    let model = BaxterModel::builtin();
    let a = demonstrate(
        &model,
        &RobotConfig::default(),
        Task::PickAndPlace,
        9,
        &TeacherConfig::default(),
    )
    .unwrap();
    let b = demonstrate(
        &model,
        &RobotConfig::default(),
        Task::PickAndPlace,
        9,
        &TeacherConfig::default(),
    )
    .unwrap();
    assert_eq!(a, b);
}

#[test]
fn bad_configuration_is_refused() {
    let cfg = TeacherConfig {
        duration_s: (10.0, 5.0),
        ..TeacherConfig::default()
    };
    let err = demonstrate(
        &BaxterModel::builtin(),
        &RobotConfig::default(),
        Task::StackCups,
        1,
        &cfg,
    )
    .unwrap_err();
    assert!(err.to_string().contains("duration"), "{err}");
}
