//! The interpolator's worst tick: sixteen two-arm waypoint goals arrive at once (the most the
//! process layer takes in one tick), each needing the waypoint fallback. Prints the Ruckig
//! solves of that tick and of the ticks after it (the deferred goals), against the bound.
//!
//! `cargo bench -p tactus-rt --bench interp_worst_tick`

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use tactus_ipc::TrajectoryGoal;
use tactus_rt::{Interpolator, MAX_SOLVES_PER_TICK};

#[path = "../tests/common/baxter.rs"]
mod baxter;
#[path = "../tests/common/samples.rs"]
mod samples;
#[path = "../tests/common/worst_tick.rs"]
mod worst_tick;

use samples::at_rest as sample;

fn goals() -> Vec<TrajectoryGoal> {
    worst_tick::worst_tick_goals()
}

fn fresh() -> Box<Interpolator> {
    let mut interp = Interpolator::new(baxter::baxter_config());
    interp.step(Some(&sample(0)), &[]);
    interp
}

fn worst_tick(c: &mut Criterion) {
    let goals = goals();
    let mut interp = fresh();
    interp.step(Some(&sample(1)), &goals);
    let first = interp.solves().0;
    let mut per_tick = vec![first];
    for t in 2..40 {
        interp.step(Some(&sample(t)), &[]);
        per_tick.push(interp.solves().0);
    }
    println!(
        "worst tick: {first} Ruckig solves in the flood's tick (bound {MAX_SOLVES_PER_TICK}); \
         solves of the next ticks: {:?}",
        &per_tick[1..12]
    );
    c.bench_function("interp: tick with 16 waypoint goals (worst case)", |b| {
        b.iter_batched(
            fresh,
            |mut interp| {
                interp.step(Some(&sample(1)), &goals);
                interp
            },
            BatchSize::SmallInput,
        )
    });
    c.bench_function("interp: tick while moving, no goals", |b| {
        b.iter_batched(
            || {
                let mut i = fresh();
                i.step(Some(&sample(1)), &goals[..1]);
                i
            },
            |mut interp| {
                interp.step(Some(&sample(2)), &[]);
                interp
            },
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, worst_tick);
criterion_main!(benches);
