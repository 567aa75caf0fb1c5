//! Speed of the lockstep simulator: one 1 ms step of both arms.
//!
//! `cargo bench -p tactus-sim --bench simulation`. Prints the real-time factor (simulated
//! seconds per wall second on one core) of a 10 s two-arm run besides criterion's timing.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use tactus_sim::{ArmCommand, BaxterModel, NEUTRAL, RobotCommand, RobotConfig, SimBaxter};

fn command(t: f64) -> RobotCommand {
    let arm = |sign: f64| {
        let q: [f64; 7] =
            std::array::from_fn(|j| NEUTRAL[j] + sign * 0.3 * (t * (1.0 + 0.2 * j as f64)).sin());
        Some(ArmCommand::hold(q))
    };
    RobotCommand {
        tick: Default::default(),
        arms: [arm(1.0), arm(-1.0)],
        grippers: [None, None],
    }
}

fn benches(c: &mut Criterion) {
    let mut sim = SimBaxter::new(BaxterModel::builtin(), RobotConfig::default(), 1);
    let mut tick = 0u64;
    c.bench_function("sim_step_both_arms", |b| {
        b.iter(|| {
            tick += 1;
            sim.command(&command(tick as f64 * 1e-3)).unwrap();
            sim.step();
            black_box(sim.sensed());
        })
    });
    let mut sim = SimBaxter::new(BaxterModel::builtin(), RobotConfig::default(), 1);
    let start = Instant::now();
    for tick in 0..10_000u64 {
        sim.command(&command(tick as f64 * 1e-3)).unwrap();
        sim.step();
    }
    let wall = start.elapsed().as_secs_f64();
    println!(
        "10 s of two-arm simulation in {wall:.3} s wall: {:.0}x real time",
        10.0 / wall
    );
}

criterion_group!(simulation, benches);
criterion_main!(simulation);
