//! FK per arm and IK over random reachable targets.
//!
//! `cargo bench -p tactus-sim --bench kinematics`. Besides criterion's timings it prints the IK
//! success rate, median and worst time over 1000 random targets (FK of uniform in-limit
//! configurations, solved from the neutral pose).

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use tactus_ipc::Side;
use tactus_sim::ik::{IkOptions, IkTarget, solve};
use tactus_sim::{BaxterModel, NEUTRAL, Tool};

fn random_configs(n: usize, seed: u64) -> Vec<[f64; 7]> {
    let model = BaxterModel::builtin();
    let arm = model.arm(Side::Left);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            std::array::from_fn(|j| rng.random_range(arm.joints[j].lower..arm.joints[j].upper))
        })
        .collect()
}

fn ik_success_report() {
    let model = BaxterModel::builtin();
    let arm = model.arm(Side::Left);
    let opts = IkOptions::default();
    let mut times = Vec::new();
    let (mut ok, mut worst_pos, mut worst_rot) = (0, 0.0f64, 0.0f64);
    for q in random_configs(1000, 2026) {
        let target = IkTarget::from_frame(&arm.fk(&q, Tool::Hand));
        let start = Instant::now();
        let result = solve(arm, &target, &NEUTRAL, &opts);
        times.push(start.elapsed().as_secs_f64() * 1e6);
        if let Ok(sol) = result {
            let reached = arm.fk(&sol.q, Tool::Hand);
            let pos = (reached.pos - target.position).norm();
            let rot = reached.quaternion().angle_to(&target.orientation);
            if pos < 1e-4 && rot < 1e-4 {
                ok += 1;
                worst_pos = worst_pos.max(pos);
                worst_rot = worst_rot.max(rot);
            }
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "IK 1000 random targets from neutral: success {:.1} % (pos < 0.1 mm, rot < 0.1 mrad; worst {:.2e} m, {:.2e} rad), median {:.1} µs, p95 {:.1} µs, max {:.1} µs",
        ok as f64 / 10.0,
        worst_pos,
        worst_rot,
        times[500],
        times[950],
        times[999]
    );
}

fn benches(c: &mut Criterion) {
    let model = BaxterModel::builtin();
    let arm = model.arm(Side::Left);
    let configs = random_configs(1024, 1);
    let mut i = 0;
    c.bench_function("fk_hand_one_arm", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(arm.fk(black_box(&configs[i]), Tool::Hand))
        })
    });
    c.bench_function("fk_hand_and_gripper_one_arm", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(arm.fk_both(black_box(&configs[i])))
        })
    });
    c.bench_function("jacobian_one_arm", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(arm.jacobian(black_box(&configs[i]), Tool::Hand))
        })
    });
    let targets: Vec<IkTarget> = random_configs(64, 3)
        .iter()
        .map(|q| IkTarget::from_frame(&arm.fk(q, Tool::Hand)))
        .collect();
    let opts = IkOptions::default();
    c.bench_function("ik_random_target_from_neutral", |b| {
        b.iter(|| {
            i = (i + 1) & 63;
            black_box(solve(arm, black_box(&targets[i]), &NEUTRAL, &opts).ok())
        })
    });
    ik_success_report();
}

criterion_group!(kinematics, benches);
criterion_main!(kinematics);
