use super::*;
use crate::metrics::path_rmse;
use proptest::prelude::*;

/// A planar "L" path traced with a given speed profile: down 40 units, pause, right 30.
fn l_shape(duration: f64, warp: f64, wobble: f64, n: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let times: Vec<f64> = (0..n)
        .map(|i| duration * i as f64 / (n - 1) as f64)
        .collect();
    let points = times
        .iter()
        .map(|&t| {
            let u = (t / duration).powf(warp);
            let s = |a: f64, b: f64| {
                let x = ((u - a) / (b - a)).clamp(0.0, 1.0);
                x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
            };
            let down = s(0.0, 0.45);
            let right = s(0.55, 1.0);
            let w = wobble * (7.0 * u).sin();
            vec![30.0 * right + w, 40.0 - 40.0 * down + w]
        })
        .collect();
    (times, points)
}

fn planar_config() -> LfdConfig {
    let mut cfg = LfdConfig {
        timeline: Timeline::Mean,
        ..LfdConfig::default()
    };
    cfg.position.distance = 3.0;
    cfg.position.min_move = 0.5;
    cfg.position.rest_speed = 0.5;
    cfg.position.min_gap_s = 0.05;
    cfg
}

fn l_demos(warps: &[f64], wobble: f64) -> Vec<Demo> {
    warps
        .iter()
        .enumerate()
        .map(|(i, &w)| {
            let (t, p) = l_shape(4.0 + 0.3 * i as f64, w, wobble, 800);
            Demo::new(&Layout::PLANAR, i, t, p).unwrap()
        })
        .collect()
}

#[test]
fn an_l_path_shown_at_different_speeds_is_reproduced() {
    let demos = l_demos(&[1.0, 0.85, 1.15, 0.95, 1.05], 0.3);
    let mut stages = Vec::new();
    let task = learn(&Layout::PLANAR, &demos, &planar_config(), &mut |s| {
        stages.push(s)
    })
    .unwrap();
    let corner = vec![vec![0.0, 40.0], vec![0.0, 0.0], vec![30.0, 0.0]];
    let err = path_rmse(&task.trajectory, &corner);
    assert!(err < 0.6, "path RMSE {err}");
    // Start and end where the demonstrations start and end.
    let (first, last) = (&task.trajectory[0], task.trajectory.last().unwrap());
    assert!(
        (first[0]).abs() < 0.5 && (first[1] - 40.0).abs() < 0.5,
        "{first:?}"
    );
    assert!(
        (last[0] - 30.0).abs() < 0.5 && last[1].abs() < 0.5,
        "{last:?}"
    );
    // Progress: every key-point and alignment stage, then the fit.
    assert_eq!(
        stages
            .iter()
            .filter(|s| matches!(s, Stage::Keypoints(_)))
            .count(),
        5
    );
    assert_eq!(stages.last(), Some(&Stage::Fitted));
    // The mean time line: the mean of the demonstrations' durations, within a sample.
    let mean = demos.iter().map(Demo::duration).sum::<f64>() / 5.0;
    assert!((task.duration() - mean).abs() < 0.05, "{}", task.duration());
    assert!(task.kept_states.len() <= task.centroids.len());
    assert!(task.reference < 5);
}

#[test]
fn the_reference_time_line_lasts_as_long_as_the_reference() {
    let demos = l_demos(&[1.0, 0.9, 1.1], 0.0);
    let cfg = LfdConfig {
        timeline: Timeline::Reference,
        ..planar_config()
    };
    let task = learn(&Layout::PLANAR, &demos, &cfg, &mut |_| {}).unwrap();
    let want = demos[task.reference].duration();
    assert!((task.duration() - want).abs() < 1e-3);
}

#[test]
fn learning_is_deterministic() {
    let demos = l_demos(&[1.0, 0.85, 1.15], 0.3);
    let a = learn(&Layout::PLANAR, &demos, &planar_config(), &mut |_| {}).unwrap();
    let b = learn(&Layout::PLANAR, &demos, &planar_config(), &mut |_| {}).unwrap();
    assert_eq!(a, b);
}

#[test]
fn bad_demonstrations_are_named() {
    let (t, mut p) = l_shape(4.0, 1.0, 0.0, 100);
    p[17][1] = f64::NAN;
    let err = Demo::new(&Layout::PLANAR, 3, t.clone(), p).unwrap_err();
    assert_eq!(
        err.to_string(),
        "demonstration 3: sample 17 has a NaN or infinite value"
    );
    let (_, p) = l_shape(4.0, 1.0, 0.0, 100);
    let err = Demo::new(&Layout::HAND, 0, t.clone(), p.clone()).unwrap_err();
    assert!(
        err.to_string().contains("has 2 values, the layout needs 8"),
        "{err}"
    );
    let mut back = t.clone();
    back[50] = back[49];
    let err = Demo::new(&Layout::PLANAR, 1, back, p).unwrap_err();
    assert!(
        err.to_string()
            .contains("time does not increase at sample 50")
    );
    let quats = vec![vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]; 3];
    let err = Demo::new(&Layout::HAND, 0, vec![0.0, 1.0, 2.0], quats).unwrap_err();
    assert!(err.to_string().contains("zero quaternion"), "{err}");
    let err = learn(&Layout::PLANAR, &[], &planar_config(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("no demonstrations"));
    let cfg = LfdConfig {
        output_rate_hz: 0.0,
        ..planar_config()
    };
    let err = learn(&Layout::PLANAR, &l_demos(&[1.0], 0.0), &cfg, &mut |_| {}).unwrap_err();
    assert!(
        err.to_string().contains("output rate = 0 must be > 0"),
        "{err}"
    );
}

#[test]
fn quaternions_are_made_unit_and_continuous() {
    let mut rows = Vec::new();
    for i in 0..10 {
        let s = if i % 2 == 0 { 2.0 } else { -2.0 };
        rows.push(vec![0.0, 0.0, 0.0, s, 0.0, 0.0, 0.0, 1.0]);
    }
    let times = (0..10).map(|i| i as f64 * 0.1 + 5.0).collect();
    let d = Demo::new(&Layout::HAND, 0, times, rows).unwrap();
    assert_eq!(d.times[0], 0.0);
    for f in &d.features {
        assert_eq!(&f[3..7], &[1.0, 0.0, 0.0, 0.0]);
    }
}

#[test]
fn merged_keypoints_keep_forced_ones_and_the_ends() {
    let times: Vec<f64> = (0..100).map(|i| i as f64 * 0.01).collect();
    let keys = merge_keypoints(&times, vec![10, 12, 30, 31, 98], &[13], 0.05);
    // 10 yields to the forced 13 beside it, 98 to the last sample.
    assert_eq!(keys, vec![0, 13, 30, 99]);
}

#[test]
fn gripper_events_become_steps_at_the_demonstrated_grasp() {
    // A hand that goes down, closes its gripper at rest, and comes back up.
    let demos: Vec<Demo> = (0..4)
        .map(|k| {
            let n = 3000 + 200 * k;
            let dur = n as f64 / 1000.0;
            let times: Vec<f64> = (0..n).map(|i| i as f64 / 1000.0).collect();
            let rows = times
                .iter()
                .map(|&t| {
                    let u = t / dur;
                    let z = if u < 0.4 {
                        0.2 * (1.0 - (u / 0.4))
                    } else if u < 0.6 {
                        0.0
                    } else {
                        0.2 * (u - 0.6) / 0.4
                    };
                    let g = if u < 0.45 {
                        1.0
                    } else {
                        (1.0 - (u - 0.45) * dur * 2.0).max(0.0)
                    };
                    vec![0.5, 0.1, z, 1.0, 0.0, 0.0, 0.0, g]
                })
                .collect();
            Demo::new(&Layout::HAND, k as usize, times, rows).unwrap()
        })
        .collect();
    let task = learn(&Layout::HAND, &demos, &LfdConfig::default(), &mut |_| {}).unwrap();
    assert_eq!(task.gripper_events.len(), 1);
    assert!(task.gripper_events[0].closes);
    let changes = gripper_changes(&Layout::HAND, &task.trajectory);
    assert_eq!(changes.len(), 1);
    let at = &task.trajectory[changes[0].sample];
    assert!(at[2].abs() < 0.003, "grasps {} m above the bottom", at[2]);
    assert!(task.trajectory.iter().all(|r| r[7] == 0.0 || r[7] == 1.0));
    assert!(task.gripper_outliers.is_empty());
    // A demonstration that never closes the gripper is named, and its events are not used.
    let mut odd = demos.clone();
    odd[2].features.iter_mut().for_each(|r| r[7] = 1.0);
    let task = learn(&Layout::HAND, &odd, &LfdConfig::default(), &mut |_| {}).unwrap();
    assert_eq!(task.gripper_outliers, vec![2]);
    assert_eq!(task.gripper_events.len(), 1);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    /// Whatever the speed profiles, the reproduction stays near the demonstrated L.
    #[test]
    fn any_speed_profiles_give_a_path_near_the_l(
        warps in proptest::collection::vec(0.8f64..1.25, 2..5),
        wobble in 0.0f64..0.4,
    ) {
        let demos = l_demos(&warps, wobble);
        let task = learn(&Layout::PLANAR, &demos, &planar_config(), &mut |_| {}).unwrap();
        let corner = vec![vec![0.0, 40.0], vec![0.0, 0.0], vec![30.0, 0.0]];
        let err = path_rmse(&task.trajectory, &corner);
        prop_assert!(err < 1.5, "path RMSE {}", err);
        prop_assert!(task.times.windows(2).all(|w| w[1] > w[0]));
    }
}
