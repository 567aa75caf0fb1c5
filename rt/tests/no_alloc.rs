//! Proof that the 1 kHz step functions allocate nothing: a counting global allocator around
//! every step of a run that exercises goals, replacement, waypoints, rejections, leases, stops
//! and a sample drop-out; around the simulated robot's step (with the in-process lockstep
//! stack: robot, sampler and interpolator together) through a move, zero-gravity and a
//! command timeout. The same for the beat tracker's per-hop work (resampling, onset
//! function, tempo model, beat score, commits), once it has started. (Locks and system calls: the step code calls neither — no `std::sync`,
//! no I/O, no clock — which the allocator cannot see but `grep` can.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use tactus_ipc::{
    GoalKind, GoalWaypoint, JointSample, NUM_JOINTS, Side, Stamp, TrajectoryGoal, arm_bits,
};
use tactus_rt::{Interpolator, Sampler};

mod common;
use common::baxter::baxter_config as config;
use common::drums::{beat_times, render};
use tactus_beat::{BeatTracker, PhaseOnsets, TrackerConfig, TrackerEvent};
use tactus_rt::stack::LockstepStack;
use tactus_sim::{BaxterModel, NEUTRAL, RobotConfig, SimBaxter};

struct Counting;

thread_local! {
    static ACTIVE: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts on the side.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ACTIVE.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ACTIVE.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations<R>(f: impl FnOnce() -> R) -> (R, u64) {
    COUNT.with(|c| c.set(0));
    ACTIVE.with(|a| a.set(true));
    let r = f();
    ACTIVE.with(|a| a.set(false));
    (r, COUNT.with(Cell::get))
}

fn sample(tick: u64) -> JointSample {
    JointSample {
        robot: Stamp {
            tick,
            monotonic_ns: 0,
        },
        position: std::array::from_fn(|i| NEUTRAL[i % 7]),
        ..JointSample::default()
    }
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = allocations(|| vec![1u8; 10]);
    assert_eq!(v.len(), 10);
    assert!(n >= 1);
}

#[test]
fn interpolator_and_sampler_steps_allocate_nothing() {
    let mut interp = Interpolator::new(config());
    let mut sampler = Sampler::new();
    let mut up = NEUTRAL;
    up[1] = -1.0;
    up[3] = 1.5;
    let mut bad = up;
    bad[2] = f64::NAN;
    let mut waypoints = TrajectoryGoal::empty(GoalKind::Waypoints, 4);
    waypoints.arms = arm_bits::BOTH;
    waypoints.waypoint_count = 3;
    for k in 0..3 {
        let mut q: [f64; NUM_JOINTS] = std::array::from_fn(|i| NEUTRAL[i % 7]);
        q[0] = 0.1 * (k + 1) as f64;
        q[7] = -0.1 * (k + 1) as f64;
        waypoints.waypoints[k] = GoalWaypoint {
            tick: 3000 + 500 * k as u64,
            position: q,
        };
    }
    let mut leased = TrajectoryGoal::target(5, Side::Right, up, 5200);
    leased.lease_ticks = 50;
    let schedule: Vec<(u64, TrajectoryGoal)> = vec![
        (10, TrajectoryGoal::target(1, Side::Left, up, 1500)),
        (700, TrajectoryGoal::target(2, Side::Left, NEUTRAL, 2200)),
        (800, TrajectoryGoal::target(3, Side::Right, bad, 1800)),
        (900, TrajectoryGoal::target(6, Side::Right, up, 100)),
        (2500, waypoints),
        (4500, leased),
    ];
    // Warm up once (first trajectory computations may size internal buffers), then measure a
    // second interpolator through the whole schedule.
    for t in 0..20 {
        let goals: Vec<TrajectoryGoal> = schedule
            .iter()
            .filter(|(at, _)| *at == t)
            .map(|(_, g)| *g)
            .collect();
        interp.step(Some(&sample(t)), &goals);
    }
    let mut interp = Interpolator::new(config());
    let mut total = 0;
    let mut commands = 0;
    for t in 0..6000u64 {
        let goals: Vec<TrajectoryGoal> = schedule
            .iter()
            .filter(|(at, _)| *at == t)
            .map(|(_, g)| *g)
            .collect();
        let robot = (!(5600..5650).contains(&t)).then(|| sample(t));
        let ((), n) = allocations(|| {
            let s = sampler.step(robot.as_ref(), t);
            if interp.step(s.as_ref(), &goals).is_some() {
                commands += 1;
            }
            while interp.pop_status().is_some() {}
        });
        total += n;
    }
    assert!(interp.faulted() || commands > 5900, "the schedule ran");
    assert_eq!(total, 0, "step functions allocated {total} times");
}

#[test]
fn the_simulated_robot_and_the_lockstep_stack_step_without_allocating() {
    let model = BaxterModel::builtin();
    let robot = RobotConfig::default();
    let sim = SimBaxter::new(model, robot, 5);
    let mut stack = LockstepStack::new(sim, config()).unwrap();
    let mut up = NEUTRAL;
    up[1] = -1.0;
    up[3] = 1.5;
    let mut goal = TrajectoryGoal::target(1, Side::Left, up, 1500);
    goal.add_target(Side::Right, up, 1800);
    // Warm-up ticks outside the count (first Ruckig solves may size their buffers).
    for t in 0..20u64 {
        let goals = if t == 0 {
            std::slice::from_ref(&goal)
        } else {
            &[]
        };
        stack.step(goals).unwrap();
    }
    let mut back = TrajectoryGoal::target(2, Side::Left, NEUTRAL, 3500);
    back.add_target(Side::Right, NEUTRAL, 3500);
    let mut total = 0;
    for t in 20..4000u64 {
        let goals = if t == 2000 {
            std::slice::from_ref(&back)
        } else {
            &[]
        };
        let (result, n) = allocations(|| {
            let r = stack.step(goals);
            while stack.pop_status().is_some() {}
            r
        });
        result.unwrap();
        total += n;
    }
    assert!(
        (stack.sample().position[1] - NEUTRAL[1]).abs() < 0.05,
        "the arms came back"
    );
    // The robot alone: zero-gravity and a command timeout (no commands for 0.5 s).
    let sim = stack.robot_mut();
    sim.set_arm_mode(Side::Left, tactus_ipc::ArmMode::ZeroGravity);
    let ((), n) = allocations(|| {
        for _ in 0..500 {
            sim.step();
        }
    });
    total += n;
    assert_eq!(
        total, 0,
        "robot and lockstep stack steps allocated {total} times"
    );
}

#[test]
fn the_beat_tracker_allocates_nothing_per_hop() {
    let net = TrackerConfig {
        phase_onsets: PhaseOnsets::Net,
        ..TrackerConfig::default()
    };
    let capped = TrackerConfig {
        onset_cap: 3.0,
        ..TrackerConfig::default()
    };
    let runs = [
        (44_100u32, 2usize, TrackerConfig::default()),
        (22_050, 1, TrackerConfig::default()),
        (48_000, 1, TrackerConfig::default()),
        (44_100, 2, net),
        (22_050, 1, capped),
    ];
    for (rate, channels, config) in runs {
        let phase = config.phase_onsets;
        // A ramp (the trend path), then a step (the re-phase path: the score is rebuilt).
        let truth = beat_times(
            |t| if t < 12.0 { 100.0 + 2.0 * t } else { 150.0 },
            0.3,
            20.0,
        );
        let mono = render(&truth, rate, 20.0, 1);
        let audio: Vec<f32> = mono
            .iter()
            .flat_map(|&x| std::iter::repeat_n(x, channels))
            .collect();
        let mut tracker = BeatTracker::new(rate, config).unwrap();
        let mut beats = 0usize;
        let mut last_period = None;
        let mut abrupt = false;
        let block = 512 * channels;
        let warmup = 2 * rate as usize * channels / block * block;
        for chunk in audio[..warmup].chunks(block) {
            tracker.push_interleaved(chunk, channels, &mut |_| {});
        }
        let ((), n) = allocations(|| {
            for chunk in audio[warmup..].chunks(block) {
                tracker.push_interleaved(chunk, channels, &mut |e| {
                    if let TrackerEvent::Beat(b) = e {
                        beats += 1;
                        abrupt |=
                            last_period.is_some_and(|p: f64| (b.period_s / p).ln().abs() > 0.06);
                        last_period = Some(b.period_s);
                    }
                });
            }
        });
        assert!(beats > 20, "{rate} Hz, {phase:?}: only {beats} beats");
        assert!(
            abrupt,
            "{rate} Hz, {phase:?}: the tempo step was not taken as one"
        );
        assert_eq!(
            n, 0,
            "{rate} Hz x {channels}, {phase:?}: {n} allocations over 18 s of audio"
        );
    }
}
