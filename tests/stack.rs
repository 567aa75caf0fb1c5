//! Multi-process tests of the real-time stack in lockstep: real `tactus` processes (sim,
//! sampler, interpolator) talking over iceoryx2, driven tick by tick from the test through
//! clock grants, so every run is deterministic.

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::time::{Duration, Instant};

use tactus_ipc::bus::{GoalTopic, RobotCommandTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    Bus, ClockGrant, GoalReason, GoalState, GoalStatus, JointCommand, JointSample, MESSAGE_VERSION,
    Side, TrajectoryGoal, fault,
};
use tactus_sim::poses::named_pose;

mod common;
use common::lockstep::{Driver, Proc, Run, libc_kill, paused_stack, spawn, stop, unique_prefix};

/// Runs a paused lockstep stack (`tactus up`) for `ticks` with goals sent at given ticks.
fn lockstep_run(name: &str, ticks: u64, goals: &[(u64, TrajectoryGoal)]) -> Run {
    let (mut driver, up) = paused_stack(name, ticks, &[]);
    let mut pending = goals.to_vec();
    driver.advance(ticks - 1, &mut pending);
    driver.drain();
    stop(up);
    let _ = &driver.bus;
    driver.run
}

#[test]
fn a_paused_lockstep_stack_waits_past_its_watchdog_for_the_next_grant() {
    let _turn = common::shared_turn();
    let (mut driver, up) = paused_stack("paused", 400, &["--watchdog", "1"]);
    driver.advance(100, &mut Vec::new());
    // The conductor pauses for over two watchdog periods: nobody died, so nobody exits.
    std::thread::sleep(Duration::from_millis(2500));
    driver.advance(300, &mut Vec::new());
    driver.drain();
    assert!(
        driver.run.commands.last().unwrap().stamp.tick >= 300,
        "the stack goes on after the pause"
    );
    stop(up);
}

fn hash_commands(cmds: &[JointCommand]) -> u64 {
    let mut h = DefaultHasher::new();
    for c in cmds {
        c.stamp.tick.hash(&mut h);
        for v in c.position.iter().chain(&c.velocity).chain(&c.acceleration) {
            v.to_bits().hash(&mut h);
        }
    }
    h.finish()
}

/// Polls `done` every 2 ms until it holds; fails the test after `limit`.
fn wait_until(what: &str, limit: Duration, mut done: Box<dyn FnMut() -> bool + '_>) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn arms_up() -> [f64; 7] {
    named_pose("arms-up", Side::Left).unwrap()
}

#[test]
fn goal_brings_the_simulated_arm_there_on_time_and_runs_are_identical() {
    let _turn = common::shared_turn();
    let goal = TrajectoryGoal::target(1, Side::Left, arms_up(), 1500);
    let first = lockstep_run("goal-a", 2200, &[(5, goal)]);
    let reached = first
        .statuses
        .iter()
        .find(|s| s.goal_id == 1 && s.goal_state() == GoalState::Reached)
        .expect("goal reached");
    assert_eq!(reached.arrival_tick, 1500);
    // The robot itself (sampled joint angles) is at the pose shortly after the arrival tick.
    let at = |tick: u64| {
        first
            .samples
            .iter()
            .find(|s| s.robot.tick == tick)
            .expect("sample")
    };
    let arrived = at(1500);
    let settled = at(1700);
    for j in 0..7 {
        assert!(
            (arrived.position[j] - arms_up()[j]).abs() < 0.05,
            "joint {j} at arrival: {}",
            arrived.position[j]
        );
        assert!(
            (settled.position[j] - arms_up()[j]).abs() < 0.01,
            "joint {j} settled: {}",
            settled.position[j]
        );
    }
    // Every sample arrived, in order, none lost.
    for (i, s) in first.samples.iter().enumerate() {
        assert_eq!(s.robot.tick, i as u64);
    }
    let second = lockstep_run("goal-b", 2200, &[(5, goal)]);
    assert_eq!(first.commands.len(), second.commands.len());
    assert_eq!(
        hash_commands(&first.commands),
        hash_commands(&second.commands),
        "lockstep runs are bit-identical"
    );
    assert_eq!(first.samples, second.samples);
}

#[test]
fn bad_goals_are_rejected_through_the_stack() {
    let _turn = common::shared_turn();
    let mut nan = arms_up();
    nan[1] = f64::NAN;
    let goals = [
        (5, TrajectoryGoal::target(7, Side::Right, nan, 900)),
        (5, TrajectoryGoal::target(8, Side::Right, arms_up(), 3)),
    ];
    let run = lockstep_run("reject", 200, &goals);
    let rejected = |id: u64| {
        run.statuses
            .iter()
            .find(|s| s.goal_id == id)
            .expect("a status")
    };
    assert_eq!(rejected(7).goal_state(), GoalState::Rejected);
    assert_eq!(
        GoalReason::from_u16(rejected(7).reason),
        GoalReason::NotFinite
    );
    assert!(
        rejected(7).text().contains("right_s1"),
        "{}",
        rejected(7).text()
    );
    assert_eq!(
        GoalReason::from_u16(rejected(8).reason),
        GoalReason::InThePast
    );
    assert!(
        run.commands
            .windows(2)
            .all(|w| w[0].position == w[1].position),
        "nothing moved"
    );
}

#[test]
fn a_sender_that_stops_renewing_its_lease_stops_the_arm() {
    let _turn = common::shared_turn();
    let mut goal = TrajectoryGoal::target(9, Side::Left, arms_up(), 2500);
    goal.lease_ticks = 200;
    let run = lockstep_run("lease", 2000, &[(5, goal)]);
    let aborted = run
        .statuses
        .iter()
        .find(|s| s.goal_id == 9 && s.goal_state() == GoalState::Aborted)
        .expect("aborted");
    assert_eq!(
        GoalReason::from_u16(aborted.reason),
        GoalReason::LeaseExpired
    );
    let last = run.commands.last().unwrap();
    assert!(
        last.velocity.iter().all(|v| *v == 0.0),
        "the arm decelerated and holds"
    );
    assert!(
        (last.position[1] - arms_up()[1]).abs() > 0.1,
        "stopped on the way"
    );
}

#[test]
fn a_dead_interpolator_leaves_the_robot_holding_without_a_jump() {
    let _turn = common::shared_turn();
    let prefix = unique_prefix("interp-dies");
    let mut driver = Driver::new(&prefix);
    let common = [
        "--lockstep",
        "--prefix",
        prefix.as_str(),
        "--watchdog",
        "20",
    ];
    let interp = spawn(&[&["interp"][..], &common[..]].concat());
    let sampler = spawn(&[&["sampler"][..], &common[..]].concat());
    let sim = spawn(&[&["sim", "--paused", "--ticks", "3000"][..], &common[..]].concat());
    driver.wait_command(0);
    let mut goals = vec![(5, TrajectoryGoal::target(11, Side::Left, arms_up(), 1500))];
    driver.advance(700, &mut goals);
    let mut interp = interp;
    interp.kill_now();
    let killed_at = driver.run.commands.last().unwrap().stamp.tick;
    // The robot goes on without commands; grant the rest and collect its samples.
    driver
        .grants
        .send(&ClockGrant {
            version: MESSAGE_VERSION,
            reserved: [0; 3],
            run_until_tick: 3000,
        })
        .unwrap();
    let start = Instant::now();
    while driver
        .run
        .samples
        .last()
        .is_none_or(|s| s.robot.tick < 2999)
    {
        driver.drain();
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the robot stopped stepping after the interpolator died"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let after: Vec<&JointSample> = driver
        .run
        .samples
        .iter()
        .filter(|s| s.robot.tick > killed_at)
        .collect();
    assert!(
        after
            .windows(2)
            .all(|w| w[1].robot.tick == w[0].robot.tick + 1),
        "every robot tick sampled"
    );
    assert_eq!(after[0].robot.tick, killed_at + 1);
    let holding = after
        .iter()
        .find(|s| s.faults & fault::LEFT_HOLDING != 0)
        .expect("the arm holds");
    let waited = holding.robot.tick - killed_at;
    assert!(
        (195..=215).contains(&waited),
        "holds after the 0.2 s command timeout, not {waited} ticks"
    );
    let before_speed = driver
        .run
        .samples
        .iter()
        .filter(|s| s.robot.tick <= killed_at)
        .map(|s| s.velocity[1].abs())
        .fold(0.0, f64::max);
    let after_speed = after
        .iter()
        .map(|s| s.velocity[1].abs())
        .fold(0.0, f64::max);
    assert!(
        after_speed <= before_speed + 0.05,
        "no jump: {after_speed} vs {before_speed} rad/s"
    );
    let end = after.last().unwrap();
    assert!(
        end.velocity[..7].iter().all(|v| v.abs() < 0.02),
        "at rest: {:?}",
        &end.velocity[..7]
    );
    stop(sim);
    stop(sampler);
}

/// A real-time stack of separate processes (interpolator, sampler, simulated robot) on its
/// own prefix, with the test's ends of its topics; started when its commands and samples flow.
struct RealtimeStack {
    goals: tactus_ipc::Pub<GoalTopic>,
    statuses: tactus_ipc::Sub<StatusTopic>,
    samples: tactus_ipc::Sub<SampleTopic>,
    commands: tactus_ipc::Sub<RobotCommandTopic>,
    interp: Proc,
    sampler: Proc,
    _sim: Proc,
    /// The robot tick of the newest sample when it was running.
    tick: u64,
}

impl RealtimeStack {
    fn start(name: &str) -> RealtimeStack {
        let prefix = unique_prefix(name);
        let bus = Bus::new(&prefix, "test-rt").unwrap();
        let common = ["--realtime", "--prefix", prefix.as_str()];
        let mut stack = RealtimeStack {
            goals: bus.publisher::<GoalTopic>().unwrap(),
            statuses: bus.subscriber::<StatusTopic>().unwrap(),
            samples: bus.subscriber::<SampleTopic>().unwrap(),
            commands: bus.subscriber::<RobotCommandTopic>().unwrap(),
            interp: spawn(&[&["interp"][..], &common[..]].concat()),
            sampler: spawn(&[&["sampler"][..], &common[..]].concat()),
            _sim: spawn(&[&["sim"][..], &common[..]].concat()),
            tick: 0,
        };
        // The interpolator commands only once it listens for goals too.
        wait_until(
            "the interpolator's commands",
            Duration::from_secs(20),
            Box::new(|| stack.commands.latest().unwrap().is_some()),
        );
        let mut tick = 0;
        wait_until(
            "samples",
            Duration::from_secs(20),
            Box::new(|| {
                if let Some(s) = stack.samples.latest().unwrap() {
                    tick = s.robot.tick;
                }
                tick > 0
            }),
        );
        stack.tick = tick;
        stack
    }
}

#[test]
fn in_real_time_stopped_samples_stop_the_interpolator_with_a_fault() {
    let _turn = common::real_time_turn();
    let mut stack = RealtimeStack::start("rt-stale");
    let (goals, statuses, commands) = (&stack.goals, &stack.statuses, &stack.commands);
    let tick = stack.tick;
    // Real time: send a goal due in 5 s.
    goals
        .send(&TrajectoryGoal::target(
            21,
            Side::Left,
            arms_up(),
            tick + 5000,
        ))
        .unwrap();
    let mut accepted = false;
    wait_until(
        "the goal to be accepted",
        Duration::from_secs(20),
        Box::new(|| {
            while let Some(s) = statuses.next().unwrap() {
                accepted |= s.goal_id == 21 && s.goal_state() == GoalState::Accepted;
            }
            accepted
        }),
    );
    stack.sampler.kill_now();
    let mut aborted = None;
    wait_until(
        "the stale-samples fault",
        Duration::from_secs(20),
        Box::new(|| {
            while let Some(s) = statuses.next().unwrap() {
                if s.goal_id == 21 && s.goal_state() == GoalState::Aborted {
                    aborted = Some(s);
                }
            }
            aborted.is_some()
        }),
    );
    assert_eq!(
        GoalReason::from_u16(aborted.unwrap().reason),
        GoalReason::SamplesStale
    );
    // And commanding stopped: after draining, no new command arrives for a while.
    while commands.next().unwrap().is_some() {}
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        commands.next().unwrap().is_none(),
        "the interpolator still commands without samples"
    );
}

#[test]
fn in_real_time_a_stalled_interpolator_resumes_without_a_jump_the_robot_would_refuse() {
    let _turn = common::real_time_turn();
    let stack = RealtimeStack::start("rt-stall");
    let (goals, statuses, samples) = (&stack.goals, &stack.statuses, &stack.samples);
    let tick = stack.tick;
    while samples.next().unwrap().is_some() {}
    goals
        .send(&TrajectoryGoal::target(
            22,
            Side::Left,
            arms_up(),
            tick + 3000,
        ))
        .unwrap();
    let mut seen: Vec<GoalStatus> = Vec::new();
    let mut refused = 0;
    let drain = |seen: &mut Vec<GoalStatus>, refused: &mut u32| {
        while let Some(s) = statuses.next().unwrap() {
            if s.goal_id == 22 {
                seen.push(s);
            }
        }
        while let Some(s) = samples.next().unwrap() {
            *refused += u32::from(s.faults & fault::COMMAND_REFUSED != 0);
        }
    };
    wait_until(
        "the goal to move",
        Duration::from_secs(20),
        Box::new(|| {
            drain(&mut seen, &mut refused);
            seen.iter().any(|s| s.goal_state() == GoalState::Active)
        }),
    );
    // Mid-move, the interpolator stops for 300 ms (the robot holds its last command), then
    // goes on.
    std::thread::sleep(Duration::from_millis(800));
    let pid = stack.interp.0.as_ref().unwrap().id() as i32;
    // SAFETY: kill(2) on our own child.
    unsafe { libc_kill(pid, 19) }; // SIGSTOP
    std::thread::sleep(Duration::from_millis(300));
    unsafe { libc_kill(pid, 18) }; // SIGCONT
    wait_until(
        "the goal to end",
        Duration::from_secs(30),
        Box::new(|| {
            drain(&mut seen, &mut refused);
            seen.iter().any(|s| s.goal_state().is_final())
        }),
    );
    let said: Vec<String> = seen
        .iter()
        .map(|s| format!("{:?}: {}", s.goal_state(), s.text()))
        .collect();
    assert_eq!(
        seen.last().unwrap().goal_state(),
        GoalState::Reached,
        "the move goes on after the stall: {said:?}"
    );
    // Said either as the stall (the clock jumped) or, when the stall outlasted the robot's
    // 0.2 s command timeout and its sample says so first, as the robot having held the arm.
    assert!(
        seen.iter()
            .any(|s| GoalReason::from_u16(s.reason) == GoalReason::Resumed),
        "the stall is said: {said:?}"
    );
    assert_eq!(
        refused, 0,
        "the robot process's guard refused no command (a jump would be refused)"
    );
}
