use super::*;
use proptest::prelude::*;
use tactus_ipc::{GoalWaypoint, MAX_COMMAND_GAP_TICKS, NUM_JOINTS};
use tactus_sim::NEUTRAL;

// The integration tests' helper, compiled here against this crate's own paths.
#[path = "../../tests/common/baxter.rs"]
mod baxter;
use crate::test_samples as samples;
use baxter::baxter_config;
use samples::{neutral14, sample};
#[path = "../../tests/common/worst_tick.rs"]
mod worst_tick;
use worst_tick::worst_tick_goals;

/// Runs the interpolator from tick 0 with goals delivered at given ticks; returns the commands
/// (index = tick) and all statuses.
fn run(ticks: u64, goals: &[(u64, TrajectoryGoal)]) -> (Vec<JointCommand>, Vec<GoalStatus>) {
    let mut interp = Interpolator::new(baxter_config());
    let mut commands = Vec::new();
    let mut statuses = Vec::new();
    for t in 0..ticks {
        let now: Vec<TrajectoryGoal> = goals
            .iter()
            .filter(|(at, _)| *at == t)
            .map(|(_, g)| *g)
            .collect();
        let cmd = interp
            .step(Some(&sample(t, neutral14())), &now)
            .expect("commands while samples flow");
        commands.push(cmd);
        while let Some(s) = interp.pop_status() {
            statuses.push(s);
        }
    }
    (commands, statuses)
}

fn states_of(statuses: &[GoalStatus], id: u64) -> Vec<GoalState> {
    statuses
        .iter()
        .filter(|s| s.goal_id == id)
        .map(|s| s.goal_state())
        .collect()
}

/// Every command within position, velocity, acceleration and jerk limits, and continuous.
fn assert_within_limits(commands: &[JointCommand]) {
    let cfg = baxter_config();
    for w in commands.windows(2) {
        let (c0, c1) = (&w[0], &w[1]);
        for i in 0..NUM_JOINTS {
            let l = &cfg.limits[i / 7];
            let j = i % 7;
            assert!(c1.position[i] >= l.lower[j] - 1e-12 && c1.position[i] <= l.upper[j] + 1e-12);
            assert!(
                c1.velocity[i].abs() <= l.velocity[j] * (1.0 + 1e-9),
                "velocity {i}: {}",
                c1.velocity[i]
            );
            assert!(
                c1.acceleration[i].abs() <= l.acceleration[j] * (1.0 + 1e-6),
                "acceleration {i}: {}",
                c1.acceleration[i]
            );
            let dv = (c1.velocity[i] - c0.velocity[i]) / TICK_S;
            assert!(
                dv.abs() <= l.acceleration[j] * 1.02 + 1e-6,
                "tick {}: joint {i} velocity jumps ({dv} rad/s²)",
                c1.stamp.tick
            );
            let da = (c1.acceleration[i] - c0.acceleration[i]) / TICK_S;
            assert!(
                da.abs() <= l.jerk[j] * 1.02 + 1e-6,
                "tick {}: joint {i} acceleration jumps ({da} rad/s³)",
                c1.stamp.tick
            );
            let dp = (c1.position[i] - c0.position[i]) / TICK_S;
            assert!(
                dp.abs() <= l.velocity[j] * 1.02 + 1e-9,
                "tick {}: joint {i} position jumps",
                c1.stamp.tick
            );
        }
    }
}

fn target(side: Side) -> [f64; 7] {
    let mut q = NEUTRAL;
    q[0] = if side == Side::Left { 0.6 } else { -0.6 };
    q[1] = -0.9;
    q[3] = 1.4;
    q[5] = 0.5;
    q
}

#[test]
fn arrives_on_the_requested_tick() {
    let goal = TrajectoryGoal::target(1, Side::Left, target(Side::Left), 2000);
    let (cmds, statuses) = run(2500, &[(10, goal)]);
    assert_eq!(
        states_of(&statuses, 1),
        [GoalState::Accepted, GoalState::Active, GoalState::Reached]
    );
    let reached = statuses
        .iter()
        .find(|s| s.goal_state() == GoalState::Reached)
        .unwrap();
    assert_eq!(reached.arrival_tick, 2000);
    // The command for tick 2000 is produced at tick 1999.
    let at = &cmds[1999];
    for j in 0..7 {
        assert!(
            (at.position[j] - target(Side::Left)[j]).abs() < 1e-9,
            "joint {j}"
        );
        assert!(at.velocity[j].abs() < 1e-9);
    }
    // Not there a tick early: the motion uses the whole time.
    let before = &cmds[1900];
    assert!((0..7).any(|j| (before.position[j] - target(Side::Left)[j]).abs() > 1e-4));
    // Right arm untouched.
    for j in 7..14 {
        assert_eq!(cmds[1999].position[j], NEUTRAL[j - 7]);
    }
    assert_within_limits(&cmds);
}

#[test]
fn too_soon_arrives_late_as_early_as_possible_and_says_so() {
    let goal = TrajectoryGoal::target(2, Side::Right, target(Side::Right), 300);
    let (cmds, statuses) = run(3000, &[(0, goal)]);
    let first = statuses.iter().find(|s| s.goal_id == 2).unwrap();
    assert_eq!(first.goal_state(), GoalState::Late);
    assert!(first.late_ms > 100.0, "{}", first.late_ms);
    assert!(first.text().contains("late"));
    let reached = statuses
        .iter()
        .find(|s| s.goal_state() == GoalState::Reached)
        .unwrap();
    assert_eq!(reached.arrival_tick, first.arrival_tick);
    assert_eq!(reached.arrival_tick, 300 + first.late_ms as u64);
    assert_within_limits(&cmds);
}

#[test]
fn both_arms_of_one_goal_arrive_together() {
    let mut goal = TrajectoryGoal::target(3, Side::Left, target(Side::Left), 400);
    // The right arm's move is far longer than the left's.
    let mut far = target(Side::Right);
    far[2] = 2.5;
    goal.add_target(Side::Right, far, 400);
    let (cmds, statuses) = run(4000, &[(0, goal)]);
    let reached = statuses
        .iter()
        .find(|s| s.goal_id == 3 && s.goal_state() == GoalState::Reached)
        .unwrap();
    let end = reached.arrival_tick as usize;
    for i in 0..14 {
        let expected = if i < 7 {
            target(Side::Left)[i]
        } else {
            far[i - 7]
        };
        assert!((cmds[end - 1].position[i] - expected).abs() < 1e-9);
    }
    // Neither arm was there before the shared arrival tick.
    assert!((0..7).any(|j| (cmds[end - 50].position[j] - target(Side::Left)[j]).abs() > 1e-6));
    assert_eq!(
        statuses
            .iter()
            .filter(|s| s.goal_state() == GoalState::Reached)
            .count(),
        1
    );
}

#[test]
fn a_new_goal_replaces_the_active_one_continuously() {
    let first = TrajectoryGoal::target(4, Side::Left, target(Side::Left), 2500);
    let mut back = NEUTRAL;
    back[0] = -0.5;
    let second = TrajectoryGoal::target(5, Side::Left, back, 3500);
    let (cmds, statuses) = run(4000, &[(0, first), (1200, second)]);
    assert_eq!(
        states_of(&statuses, 4),
        [GoalState::Accepted, GoalState::Active, GoalState::Aborted]
    );
    let aborted = statuses
        .iter()
        .find(|s| s.goal_id == 4 && s.goal_state() == GoalState::Aborted)
        .unwrap();
    assert_eq!(GoalReason::from_u16(aborted.reason), GoalReason::Replaced);
    assert!(cmds[1200].velocity[0].abs() > 0.01, "replaced while moving");
    assert_eq!(*states_of(&statuses, 5).last().unwrap(), GoalState::Reached);
    assert!((cmds[3499].position[0] + 0.5).abs() < 1e-9);
    assert_within_limits(&cmds);
}

#[test]
fn waypoints_are_passed_at_their_ticks() {
    let mut goal = TrajectoryGoal::empty(GoalKind::Waypoints, 6);
    goal.arms = arm_bits::BOTH;
    let points = [(800u64, 0.25), (1600, 0.55), (2400, 0.7)];
    for (k, (tick, s0)) in points.iter().enumerate() {
        let mut q = neutral14();
        q[0] = *s0;
        q[7] = -*s0;
        q[3] = 0.75 + 0.2 * k as f64;
        q[10] = q[3];
        goal.waypoints[k] = GoalWaypoint {
            tick: *tick,
            position: q,
        };
    }
    goal.waypoint_count = 3;
    let (cmds, statuses) = run(3000, &[(0, goal)]);
    assert_eq!(*states_of(&statuses, 6).last().unwrap(), GoalState::Reached);
    for (k, (tick, s0)) in points.iter().enumerate() {
        let c = &cmds[*tick as usize - 1];
        assert!(
            (c.position[0] - s0).abs() < 1e-6,
            "waypoint {k}: {} vs {s0}",
            c.position[0]
        );
        assert!((c.position[7] + s0).abs() < 1e-6);
        if k + 1 < points.len() {
            assert!(
                c.velocity.iter().any(|v| v.abs() > 1e-3),
                "passes through waypoint {k} without stopping"
            );
        }
    }
    assert_within_limits(&cmds);
}

#[test]
fn a_densely_sampled_smooth_path_is_followed_on_time() {
    // 40 waypoints 200 ms apart on two slow sines (well inside the limits): every waypoint
    // but the final stop is passed at its tick, not merely in order, thanks to the
    // pass-through velocity and curvature at each point.
    let mut goal = TrajectoryGoal::empty(GoalKind::Waypoints, 21);
    goal.arms = arm_bits::LEFT;
    let wanted = |tick: u64| {
        // Sines faded in by a minimum-jerk ramp over the first 2 s: the path starts at rest.
        let t = (tick as f64 * 1e-3 - 0.3).max(0.0);
        let r = (t / 2.0).min(1.0);
        let ramp = r * r * r * (10.0 - 15.0 * r + 6.0 * r * r);
        let mut q = neutral14();
        q[0] += 0.3 * ramp * (std::f64::consts::TAU * t / 4.0).sin();
        q[3] += 0.2 * ramp * (1.0 - (std::f64::consts::TAU * t / 3.0).cos());
        q
    };
    for k in 0..40u64 {
        let tick = 500 + 200 * k;
        goal.waypoints[k as usize] = GoalWaypoint {
            tick,
            position: wanted(tick),
        };
    }
    goal.waypoint_count = 40;
    let (cmds, statuses) = run(9000, &[(300, goal)]);
    let mut worst: f64 = 0.0;
    // The last point is a stop reached from speed: it comes when braking allows.
    for k in 0..39u64 {
        let tick = 500 + 200 * k;
        let c = &cmds[tick as usize - 1];
        let w = wanted(tick);
        worst = worst
            .max((c.position[0] - w[0]).abs())
            .max((c.position[3] - w[3]).abs());
    }
    assert_eq!(
        *states_of(&statuses, 21).last().unwrap(),
        GoalState::Reached
    );
    assert!(worst < 1e-3, "{worst} rad off at a waypoint tick");
    assert_within_limits(&cmds);
}

#[test]
fn gripper_goals_set_the_grippers_from_their_apply_tick_for_a_while() {
    let mut close = TrajectoryGoal::empty(GoalKind::Gripper, 31);
    close.arms = arm_bits::LEFT;
    close.target[0][0] = 0.0;
    close.apply_tick = 400;
    let mut bad = TrajectoryGoal::empty(GoalKind::Gripper, 32);
    bad.arms = arm_bits::RIGHT;
    bad.target[1][0] = 140.0;
    let (cmds, statuses) = run(1000, &[(100, close), (100, bad)]);
    assert_eq!(cmds[399].grippers, 0, "not before its apply tick");
    for c in &cmds[400..450] {
        assert_eq!(c.grippers, arm_bits::LEFT);
        assert_eq!(c.gripper[0], 0.0);
    }
    // Then no longer: a person's gripper buttons are not overridden.
    assert!(cmds[450..].iter().all(|c| c.grippers == 0));
    assert_eq!(
        *states_of(&statuses, 31).last().unwrap(),
        GoalState::Reached
    );
    let (r, text) = rejected_reason(&statuses, 32);
    assert_eq!(r, GoalReason::OutOfRange);
    assert!(text.contains("right gripper opening 140"), "{text}");
}

fn rejected_reason(statuses: &[GoalStatus], id: u64) -> (GoalReason, String) {
    let s = statuses.iter().find(|s| s.goal_id == id).unwrap();
    assert_eq!(s.goal_state(), GoalState::Rejected, "{}", s.text());
    (GoalReason::from_u16(s.reason), s.text().to_string())
}

#[test]
fn bad_goals_are_rejected_and_the_motion_goes_on() {
    let good = TrajectoryGoal::target(10, Side::Left, target(Side::Left), 2000);
    let mut nan = target(Side::Left);
    nan[2] = f64::NAN;
    let mut far = target(Side::Left);
    far[3] = 3.0;
    let mut waypoints = TrajectoryGoal::empty(GoalKind::Waypoints, 14);
    waypoints.arms = arm_bits::LEFT;
    waypoints.waypoint_count = 2;
    waypoints.waypoints[0] = GoalWaypoint {
        tick: 900,
        position: neutral14(),
    };
    waypoints.waypoints[1] = GoalWaypoint {
        tick: 900,
        position: neutral14(),
    };
    let bad = [
        (11, TrajectoryGoal::target(11, Side::Left, nan, 1500)),
        (12, TrajectoryGoal::target(12, Side::Left, far, 1500)),
        (
            13,
            TrajectoryGoal::target(13, Side::Left, target(Side::Left), 200),
        ),
        (14, waypoints),
    ];
    let mut goals = vec![(0, good)];
    goals.extend(bad.iter().map(|(_, g)| (500u64, *g)));
    let (with_bad, statuses) = run(2500, &goals);
    let (clean, _) = run(2500, &[(0, good)]);
    assert_eq!(with_bad, clean, "rejected goals leave the motion untouched");
    let (r, text) = rejected_reason(&statuses, 11);
    assert_eq!(r, GoalReason::NotFinite);
    assert!(text.contains("left_e0"), "{text}");
    let (r, text) = rejected_reason(&statuses, 12);
    assert_eq!(r, GoalReason::OutOfRange);
    assert!(text.contains("left_e1") && text.contains("2.618"), "{text}");
    let (r, text) = rejected_reason(&statuses, 13);
    assert_eq!(r, GoalReason::InThePast);
    assert!(text.contains("past"), "{text}");
    let (r, _) = rejected_reason(&statuses, 14);
    assert_eq!(r, GoalReason::NonMonotonic);
}

#[test]
fn lost_lease_decelerates_within_limits_and_holds() {
    let mut goal = TrajectoryGoal::target(20, Side::Left, target(Side::Left), 2500);
    goal.lease_ticks = 100;
    let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, 20);
    keep.arms = arm_bits::LEFT;
    // Renewed at 90 and 180, then the sender goes silent: the lease runs out after tick 280.
    let (cmds, statuses) = run(2500, &[(0, goal), (90, keep), (180, keep)]);
    let aborted = statuses
        .iter()
        .find(|s| s.goal_state() == GoalState::Aborted)
        .unwrap();
    assert_eq!(
        GoalReason::from_u16(aborted.reason),
        GoalReason::LeaseExpired
    );
    assert_eq!(aborted.stamp.tick, 281);
    let last = cmds.last().unwrap();
    assert!(last.velocity.iter().all(|v| *v == 0.0), "holding");
    assert!(
        (last.position[0] - target(Side::Left)[0]).abs() > 0.1,
        "stopped short of the target"
    );
    assert_eq!(cmds[2400].position, last.position);
    assert_within_limits(&cmds);
}

#[test]
fn stopped_samples_stop_the_commands_and_report_a_fault() {
    let mut interp = Interpolator::new(baxter_config());
    let goal = TrajectoryGoal::target(30, Side::Left, target(Side::Left), 2000);
    assert!(
        interp.step(None, &[]).is_none(),
        "nothing before the first sample"
    );
    interp.step(Some(&sample(0, neutral14())), &[goal]).unwrap();
    for t in 1..100 {
        interp.step(Some(&sample(t, neutral14())), &[]).unwrap();
    }
    for k in 0..20 {
        // Along the trajectory for as long as the robot's guard takes a gap; beyond, the
        // robot (or the sampler) stalled: nothing is commanded, but no fault yet.
        let cmd = interp.step(None, &[]);
        assert_eq!(
            cmd.is_some(),
            k < MAX_COMMAND_GAP_TICKS,
            "tick {k} without a sample: rides through a short gap only"
        );
        assert!(!interp.faulted());
    }
    assert!(interp.step(None, &[]).is_none());
    assert!(interp.faulted());
    let mut statuses = Vec::new();
    while let Some(s) = interp.pop_status() {
        statuses.push(s);
    }
    let last = statuses.last().unwrap();
    assert_eq!(last.goal_state(), GoalState::Aborted);
    assert_eq!(GoalReason::from_u16(last.reason), GoalReason::SamplesStale);
    // A goal while they are stopped is refused as a fault, not as the start's passing
    // "no sample yet" that a client sends again.
    let late = TrajectoryGoal::target(31, Side::Left, target(Side::Left), 2000);
    assert!(interp.step(None, &[late]).is_none());
    let s = interp.pop_status().expect("the refusal");
    assert_eq!(
        (s.goal_id, s.goal_state(), GoalReason::from_u16(s.reason)),
        (31, GoalState::Rejected, GoalReason::RobotNotReady)
    );
    // Samples come back: it starts over, holding where the robot is.
    let cmd = interp.step(Some(&sample(200, neutral14())), &[]).unwrap();
    assert!(!interp.faulted());
    assert_eq!(cmd.position, neutral14());
}

#[test]
fn a_flood_of_goals_in_one_tick_stays_within_the_solve_bound_and_every_goal_is_answered() {
    let mut interp = Interpolator::new(baxter_config());
    interp.step(Some(&sample(0, neutral14())), &[]);
    let goals = worst_tick_goals();
    let mut statuses = Vec::new();
    for t in 1..400u64 {
        let now: &[TrajectoryGoal] = if t == 1 { &goals } else { &[] };
        interp
            .step(Some(&sample(t, neutral14())), now)
            .expect("commanding");
        let (solves, _) = interp.solves();
        assert!(
            solves <= MAX_SOLVES_PER_TICK,
            "tick {t}: {solves} solves (bound {MAX_SOLVES_PER_TICK})"
        );
        if t == 1 {
            // The budget took only the goals whose worst case fits; the rest wait, in order.
            assert!(solves <= GOAL_SOLVE_BUDGET + 2 * (5 + 2) + 2);
            assert!(interp.goal_room() < GOAL_INTAKE, "some goals were deferred");
        }
        while let Some(s) = interp.pop_status() {
            statuses.push(s);
        }
    }
    let (_, most) = interp.solves();
    assert!(
        most > MAX_SOLVES_PER_GOAL,
        "the flood did cost: {most} solves in a tick"
    );
    assert_eq!(
        interp.goal_room(),
        GOAL_INTAKE,
        "every deferred goal was taken"
    );
    for k in 0..16u64 {
        let states = states_of(&statuses, 100 + k);
        assert!(!states.is_empty(), "goal {} got no status", 100 + k);
    }
    // Only the last goal is left driving the arms; all others were replaced (or rejected as
    // in the past once deferred past their first waypoint), never dropped without a word.
    let last = states_of(&statuses, 115);
    assert!(last.contains(&GoalState::Accepted) || last.contains(&GoalState::Rejected));
}

#[test]
fn a_full_intake_rejects_with_a_status_instead_of_dropping() {
    let mut interp = Interpolator::new(baxter_config());
    interp.step(Some(&sample(0, neutral14())), &[]);
    let mut goals = worst_tick_goals();
    goals.extend(worst_tick_goals().into_iter().map(|mut g| {
        g.goal_id += 100;
        g
    }));
    interp.step(Some(&sample(1, neutral14())), &goals);
    let mut rejected = 0;
    while let Some(s) = interp.pop_status() {
        if s.goal_state() == GoalState::Rejected && s.text().contains("intake is full") {
            rejected += 1;
        }
    }
    assert!(
        rejected > 0,
        "32 heavy goals in one tick overflow the intake of {GOAL_INTAKE}"
    );
    assert_eq!(interp.goal_room(), 0);
}

#[test]
fn a_late_sample_with_an_older_tick_after_missing_ones_neither_panics_nor_jumps() {
    // Samples stop for 5 ticks (the interpolator counts on), a waypoint segment starts on the
    // counted clock, then the robot's late sample arrives with a tick from before that count.
    let mut interp = Interpolator::new(baxter_config());
    let mut up = neutral14();
    up[1] -= 0.5;
    let mut g = TrajectoryGoal::empty(GoalKind::Waypoints, 9);
    g.arms = arm_bits::LEFT;
    g.waypoint_count = 2;
    g.waypoints[0] = GoalWaypoint {
        tick: 104,
        position: up,
    };
    g.waypoints[1] = GoalWaypoint {
        tick: 600,
        position: neutral14(),
    };
    let mut last = None;
    for t in 0..100u64 {
        let goals: &[TrajectoryGoal] = if t == 1 {
            std::slice::from_ref(&g)
        } else {
            &[]
        };
        last = interp.step(Some(&sample(t, neutral14())), goals);
    }
    for _ in 0..5 {
        last = interp.step(None, &[]);
    }
    let before = last.expect("commanding through a short gap");
    // The late sample: tick 101, older than the counted 104 at which the next segment began.
    // Tick 104's command is out already: none again for it (a second, different one for the
    // same tick is what a robot's guard refuses).
    assert!(interp.step(Some(&sample(101, neutral14())), &[]).is_none());
    let after = interp
        .step(Some(&sample(105, neutral14())), &[])
        .expect("commanding");
    assert!(after.stamp.tick >= before.stamp.tick, "the clock went back");
    for j in 0..NUM_JOINTS {
        assert!(
            (after.position[j] - before.position[j]).abs() < 0.01,
            "joint {j} jumped: {} -> {}",
            before.position[j],
            after.position[j]
        );
    }
}

#[test]
fn goals_wait_for_their_apply_tick() {
    let mut goal = TrajectoryGoal::target(40, Side::Right, target(Side::Right), 1800);
    goal.apply_tick = 600;
    let (cmds, statuses) = run(2000, &[(0, goal)]);
    assert_eq!(
        cmds[599].position, cmds[0].position,
        "nothing moves before the apply tick"
    );
    assert_eq!(statuses[0].stamp.tick, 600);
    assert_eq!(
        *states_of(&statuses, 40).last().unwrap(),
        GoalState::Reached
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn random_goals_stay_within_limits(u in prop::array::uniform7(0.0f64..1.0), arrive in 50u64..3000, replace_at in 10u64..1500) {
        let cfg = baxter_config();
        let l = &cfg.limits[0];
        let q: [f64; 7] = std::array::from_fn(|j| l.lower[j] + u[j] * (l.upper[j] - l.lower[j]));
        let g1 = TrajectoryGoal::target(1, Side::Left, q, arrive);
        let g2 = TrajectoryGoal::target(2, Side::Left, NEUTRAL, replace_at + 800);
        let (cmds, _) = run(4000, &[(0, g1), (replace_at, g2)]);
        assert_within_limits(&cmds);
    }
}

#[test]
fn a_robot_that_cannot_be_commanded_stops_the_commands_until_it_is_healthy() {
    use tactus_ipc::fault;
    let mut interp = Interpolator::new(baxter_config());
    let goal = TrajectoryGoal::target(31, Side::Left, target(Side::Left), 2000);
    interp.step(Some(&sample(0, neutral14())), &[goal]).unwrap();
    for t in 1..100 {
        interp.step(Some(&sample(t, neutral14())), &[]).unwrap();
    }
    for bits in [fault::ROBOT_ESTOP, fault::ROBOT_DISABLED, fault::STATE_OLD] {
        let mut stopped = sample(100, neutral14());
        stopped.faults = bits | fault::LEFT_HOLDING;
        assert!(interp.step(Some(&stopped), &[]).is_none(), "{bits:#x}");
        assert!(interp.faulted());
        assert_eq!(interp.robot_faults(), bits);
    }
    let statuses: Vec<GoalStatus> = std::iter::from_fn(|| interp.pop_status()).collect();
    let aborted: Vec<&GoalStatus> = statuses
        .iter()
        .filter(|s| s.goal_state() == GoalState::Aborted)
        .collect();
    assert_eq!(aborted.len(), 1, "the goal is aborted once");
    assert_eq!(
        GoalReason::from_u16(aborted[0].reason),
        GoalReason::RobotNotReady
    );
    assert!(
        aborted[0].text().contains("e-stop"),
        "{}",
        aborted[0].text()
    );
    // Healthy again, somewhere else (the arm sagged while disabled): it holds where the robot
    // is, not where the motion had got to.
    let mut moved = neutral14();
    moved[3] += 0.05;
    let cmd = interp.step(Some(&sample(140, moved)), &[]).unwrap();
    assert!(!interp.faulted());
    assert_eq!(interp.robot_faults(), 0);
    assert_eq!(cmd.position, moved);
    assert!(cmd.velocity.iter().all(|v| *v == 0.0));
}

/// An ideal robot: each tick it is where the last command put it, moving as it said.
struct Follower {
    position: [f64; NUM_JOINTS],
    velocity: [f64; NUM_JOINTS],
    faults: u32,
}

impl Follower {
    fn new() -> Follower {
        Follower {
            position: neutral14(),
            velocity: [0.0; NUM_JOINTS],
            faults: 0,
        }
    }

    fn sample(&self, tick: u64) -> JointSample {
        JointSample {
            velocity: self.velocity,
            faults: self.faults,
            ..sample(tick, self.position)
        }
    }

    /// Steps the interpolator at `tick`; the robot follows the command (if any).
    fn step(
        &mut self,
        interp: &mut Interpolator,
        tick: u64,
        goals: &[TrajectoryGoal],
        statuses: &mut Vec<GoalStatus>,
    ) -> Option<JointCommand> {
        let cmd = interp.step(Some(&self.sample(tick)), goals);
        if let Some(c) = &cmd {
            self.position = c.position;
            self.velocity = c.velocity;
        }
        statuses.extend(std::iter::from_fn(|| interp.pop_status()));
        cmd
    }

    /// The robot holds: it stands where it is.
    fn hold(&mut self) {
        self.velocity = [0.0; NUM_JOINTS];
    }
}

/// Largest joint change between `cmd` and where the robot stood \[rad\].
fn step_from(cmd: &JointCommand, robot: &[f64; NUM_JOINTS]) -> f64 {
    (0..NUM_JOINTS)
        .map(|i| (cmd.position[i] - robot[i]).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_stall_while_moving_plans_again_from_where_the_robot_held_instead_of_jumping() {
    let cfg = baxter_config();
    let one_tick: f64 = cfg.limits[0].velocity.iter().fold(0.0f64, |m, v| m.max(*v)) * TICK_S;
    for (gap, expect_resume) in [(300u64, true), (6, true), (MAX_COMMAND_GAP_TICKS, false)] {
        let mut interp = Interpolator::new(cfg);
        let mut robot = Follower::new();
        let mut statuses = Vec::new();
        let goal = TrajectoryGoal::target(50, Side::Left, target(Side::Left), 2000);
        robot.step(&mut interp, 0, &[goal], &mut statuses);
        for t in 1..700 {
            robot.step(&mut interp, t, &[], &mut statuses);
        }
        assert!(robot.velocity[0].abs() > 0.1, "moving when the stall comes");
        // This process stalls for `gap` ticks; the robot holds the last command.
        robot.hold();
        let held = robot.position;
        let mut cmds = Vec::new();
        let resume_at = 700 + gap - 1;
        let cmd = robot
            .step(&mut interp, resume_at, &[], &mut statuses)
            .expect("commands again at once");
        let step = step_from(&cmd, &held);
        let resumed = statuses
            .iter()
            .any(|s| GoalReason::from_u16(s.reason) == GoalReason::Resumed);
        assert_eq!(resumed, expect_resume, "gap {gap}: {statuses:?}");
        if expect_resume {
            assert!(
                step <= one_tick * 1.01,
                "gap {gap}: the first command after the stall is {step} rad from where the robot held (one tick at full speed is {one_tick})"
            );
        }
        cmds.push(cmd);
        for t in resume_at + 1..resume_at + 2500 {
            cmds.push(robot.step(&mut interp, t, &[], &mut statuses).unwrap());
        }
        assert_within_limits(&cmds);
        assert_eq!(
            *states_of(&statuses, 50).last().unwrap(),
            GoalState::Reached,
            "gap {gap}: the goal goes on to its target"
        );
        let last = cmds.last().unwrap();
        for j in 0..7 {
            assert!((last.position[j] - target(Side::Left)[j]).abs() < 1e-6);
        }
    }
}

/// A move to one pose at one tick (a dance's, on its beat) on a loaded machine: the loop
/// stalls for 15 ms every 150 ms and the robot stands meanwhile. Each stall plans the move
/// again to its own tick, within every limit: it lands on time while there is room (it once
/// took a stall's length on, and landed late).
#[test]
fn short_stalls_leave_a_target_goal_on_its_arrival_tick() {
    let mut interp = Interpolator::new(baxter_config());
    let mut robot = Follower::new();
    let mut statuses = Vec::new();
    let arrival = 2500;
    let goal = TrajectoryGoal::target(52, Side::Left, target(Side::Left), arrival);
    robot.step(&mut interp, 0, &[goal], &mut statuses);
    let (mut t, mut stalls) = (1u64, 0);
    let mut runs = vec![Vec::new()];
    while t < arrival + 500 {
        if t % 150 == 0 && t < 1800 {
            robot.hold();
            t += 15;
            stalls += 1;
            runs.push(Vec::new());
        }
        if let Some(c) = robot.step(&mut interp, t, &[], &mut statuses) {
            runs.last_mut().unwrap().push(c);
        }
        t += 1;
    }
    assert!(stalls >= 10);
    let reached = statuses
        .iter()
        .find(|s| s.goal_id == 52 && s.goal_state() == GoalState::Reached)
        .expect("reached");
    assert!(
        reached.arrival_tick <= arrival + 2,
        "reached at tick {} for {arrival}: {:?}",
        reached.arrival_tick,
        statuses
            .iter()
            .map(|s| s.text().to_string())
            .collect::<Vec<_>>()
    );
    assert!(
        statuses.iter().all(|s| s.goal_state() != GoalState::Late),
        "never late"
    );
    for run in &runs {
        assert_within_limits(run);
    }
    for j in 0..7 {
        assert!((robot.position[j] - target(Side::Left)[j]).abs() < 1e-6);
    }
}

#[test]
fn a_robot_that_held_a_moving_arm_is_followed_from_where_it_stands() {
    let mut interp = Interpolator::new(baxter_config());
    let mut robot = Follower::new();
    let mut statuses = Vec::new();
    let mut goal = TrajectoryGoal::empty(GoalKind::Waypoints, 51);
    goal.arms = arm_bits::of(Side::Right);
    for (k, tick) in [900u64, 1800].into_iter().enumerate() {
        let mut q = neutral14();
        q[7] = -0.3 - 0.3 * k as f64;
        goal.waypoints[k] = GoalWaypoint { tick, position: q };
    }
    goal.waypoint_count = 2;
    robot.step(&mut interp, 0, &[goal], &mut statuses);
    for t in 1..500 {
        robot.step(&mut interp, t, &[], &mut statuses);
    }
    // The robot's commands timed out (they were lost on the way): it held for 300 ticks while
    // this interpolator, getting samples, went on along the trajectory.
    let held = robot.position;
    robot.hold();
    for t in 500..800 {
        let _ = interp.step(Some(&robot.sample(t)), &[]);
    }
    robot.faults = fault::RIGHT_HOLDING;
    let cmd = robot.step(&mut interp, 800, &[], &mut statuses).unwrap();
    assert!(
        step_from(&cmd, &held) < 0.01,
        "the command after the holding bit is {} rad from where the robot held",
        step_from(&cmd, &held)
    );
    let resumed: Vec<&GoalStatus> = statuses
        .iter()
        .filter(|s| GoalReason::from_u16(s.reason) == GoalReason::Resumed)
        .collect();
    assert_eq!(resumed.len(), 1, "said once");
    assert!(resumed[0].text().contains("held"), "{}", resumed[0].text());
    let mut cmds = vec![cmd];
    for t in 801..2600 {
        // The bit clears a few samples later (the robot's answer to the new commands).
        robot.faults = if t < 810 { fault::RIGHT_HOLDING } else { 0 };
        cmds.push(robot.step(&mut interp, t, &[], &mut statuses).unwrap());
    }
    assert_within_limits(&cmds);
    assert_eq!(
        statuses
            .iter()
            .filter(|s| GoalReason::from_u16(s.reason) == GoalReason::Resumed)
            .count(),
        1,
        "a holding bit that stays for a while is one resume, not one per tick"
    );
    assert_eq!(
        *states_of(&statuses, 51).last().unwrap(),
        GoalState::Reached
    );
    assert!((cmds.last().unwrap().position[7] + 0.6).abs() < 1e-6);
}

#[test]
fn after_a_fault_a_moving_arm_is_stopped_from_how_it_moves_not_at_once() {
    let cfg = baxter_config();
    let mut interp = Interpolator::new(cfg);
    interp.step(Some(&sample(0, neutral14())), &[]).unwrap();
    let mut faulty = sample(1, neutral14());
    faulty.faults = fault::ROBOT_DISABLED;
    assert!(interp.step(Some(&faulty), &[]).is_none());
    // Enabled again while the arm still swings (it coasted while disabled).
    let mut robot = Follower::new();
    robot.velocity[2] = 0.8;
    robot.velocity[9] = -0.5;
    let mut statuses = Vec::new();
    let first = robot.step(&mut interp, 2, &[], &mut statuses).unwrap();
    assert!(
        (first.velocity[2] - 0.8).abs() < 0.8 * cfg.limits[0].acceleration[2] * TICK_S + 1e-9,
        "carries on from the measured velocity: {}",
        first.velocity[2]
    );
    assert!(
        first.position[2] > neutral14()[2],
        "moving the way it moves"
    );
    let mut cmds = vec![first];
    for t in 3..1500 {
        cmds.push(robot.step(&mut interp, t, &[], &mut statuses).unwrap());
    }
    assert_within_limits(&cmds);
    let last = cmds.last().unwrap();
    assert!(
        last.velocity.iter().all(|v| *v == 0.0),
        "stopped and holding"
    );
}

#[test]
fn a_malformed_sample_is_not_used_and_counts_as_a_tick_without_one() {
    let mut interp = Interpolator::new(baxter_config());
    let goal = TrajectoryGoal::target(60, Side::Left, target(Side::Left), 1500);
    let mut robot = Follower::new();
    let mut statuses = Vec::new();
    robot.step(&mut interp, 0, &[goal], &mut statuses);
    for t in 1..300 {
        robot.step(&mut interp, t, &[], &mut statuses);
    }
    type Spoil = fn(&mut JointSample);
    let bad: [(&str, Spoil); 4] = [
        ("NaN", |s| s.position[3] = f64::NAN),
        ("infinite", |s| s.velocity[9] = f64::INFINITY),
        ("version", |s| s.version = MESSAGE_VERSION + 1),
        ("fault bits", |s| s.faults = 1 << 30),
    ];
    for (k, (what, spoil)) in bad.iter().enumerate() {
        let t = 300 + k as u64;
        let mut s = robot.sample(t);
        spoil(&mut s);
        // Not used: the interpolator carries on as for a tick without a sample, so the
        // command is the trajectory's next one, not a jump to what the sample says.
        let cmd = interp.step(Some(&s), &[]).expect("still commanding");
        assert!(cmd.position.iter().all(|p| p.is_finite()), "{what}");
        assert!(step_from(&cmd, &robot.position) < 0.01, "{what}");
        robot.position = cmd.position;
        assert_eq!(interp.bad_samples().0, k as u64 + 1, "{what}");
    }
    // A tick going backwards while samples flow: not used either.
    let mut old = robot.sample(100);
    old.position = neutral14();
    interp.step(Some(&old), &[]).expect("still commanding");
    assert_eq!(
        interp.bad_samples(),
        (5, Some("the robot's tick went backwards"))
    );
    // Too many in a row is the stopped-samples fault.
    let mut nan = robot.sample(305);
    nan.position[0] = f64::NAN;
    for _ in 0..30 {
        let _ = interp.step(Some(&nan), &[]);
    }
    assert!(interp.faulted());
    // Faulted, a NaN sample must not become the position the arm starts again from.
    assert!(
        interp.step(Some(&nan), &[]).is_none(),
        "no command from NaN"
    );
    let mut healthy = robot.sample(340);
    healthy.velocity = [0.0; NUM_JOINTS];
    let cmd = interp.step(Some(&healthy), &[]).expect("healthy again");
    assert_eq!(cmd.position, healthy.position);
}

#[test]
fn a_restarted_robot_is_followed_from_its_new_clock_and_old_goals_are_dropped() {
    let mut interp = Interpolator::new(baxter_config());
    interp.step(Some(&sample(5000, neutral14())), &[]).unwrap();
    // A goal waiting for its apply tick on the old robot's clock.
    let mut later = TrajectoryGoal::target(61, Side::Right, target(Side::Right), 9000);
    later.apply_tick = 6000;
    interp
        .step(Some(&sample(5001, neutral14())), &[later])
        .unwrap();
    for _ in 0..25 {
        let _ = interp.step(None, &[]);
    }
    assert!(interp.faulted(), "the old robot fell silent");
    // The simulator restarted: its ticks begin again at 1.
    let cmd = interp
        .step(Some(&sample(1, neutral14())), &[])
        .expect("commands the new robot");
    assert_eq!(cmd.stamp.tick, 1);
    assert_eq!(cmd.position, neutral14());
    let statuses: Vec<GoalStatus> = std::iter::from_fn(|| interp.pop_status()).collect();
    let dropped = statuses
        .iter()
        .find(|s| s.goal_id == 61)
        .expect("the waiting goal gets a status");
    assert_eq!(dropped.goal_state(), GoalState::Rejected);
    assert!(dropped.text().contains("restarted"), "{}", dropped.text());
    // And goals on the new clock work.
    let goal = TrajectoryGoal::target(62, Side::Left, target(Side::Left), 1500);
    interp.step(Some(&sample(2, neutral14())), &[goal]).unwrap();
    let mut reached = false;
    for t in 3..2000 {
        interp.step(Some(&sample(t, neutral14())), &[]).unwrap();
        reached |= std::iter::from_fn(|| interp.pop_status())
            .any(|s| s.goal_id == 62 && s.goal_state() == GoalState::Reached);
    }
    assert!(reached);
}

#[test]
fn goals_timed_beyond_a_day_and_samples_beyond_2_53_ticks_are_refused_not_overflowed() {
    let mut interp = Interpolator::new(baxter_config());
    interp.step(Some(&sample(10, neutral14())), &[]).unwrap();
    let far = TrajectoryGoal::target(70, Side::Left, target(Side::Left), u64::MAX);
    let mut later = TrajectoryGoal::target(71, Side::Left, target(Side::Left), 2000);
    later.apply_tick = u64::MAX - 5;
    let mut waypoints = TrajectoryGoal::empty(GoalKind::Waypoints, 72);
    waypoints.arms = arm_bits::of(Side::Right);
    waypoints.waypoints[0] = GoalWaypoint {
        tick: 500,
        position: neutral14(),
    };
    waypoints.waypoints[1] = GoalWaypoint {
        tick: 20 + tactus_ipc::MAX_GOAL_HORIZON_TICKS,
        position: neutral14(),
    };
    waypoints.waypoint_count = 2;
    interp
        .step(Some(&sample(11, neutral14())), &[far, later, waypoints])
        .unwrap();
    let statuses: Vec<GoalStatus> = std::iter::from_fn(|| interp.pop_status()).collect();
    for id in [70, 71, 72] {
        let s = statuses.iter().find(|s| s.goal_id == id).expect("a status");
        assert_eq!(s.goal_state(), GoalState::Rejected, "{id}");
        assert_eq!(GoalReason::from_u16(s.reason), GoalReason::OutOfRange);
        assert!(s.text().contains("at most a day"), "{}", s.text());
    }
    // A sample from the far future is not used; the clock stays sane.
    let cmd = interp
        .step(Some(&sample(u64::MAX, neutral14())), &[])
        .expect("still commanding");
    assert_eq!(cmd.stamp.tick, 12);
    assert_eq!(interp.bad_samples().1, Some("a robot tick beyond 2^53"));
    // Within the horizon the planner decides (a minute ahead is a slow, fine move).
    let ok = TrajectoryGoal::target(73, Side::Left, target(Side::Left), 13 + 60_000);
    interp.step(Some(&sample(13, neutral14())), &[ok]).unwrap();
    let s = interp.pop_status().unwrap();
    assert_eq!(s.goal_id, 73);
    assert_eq!(s.goal_state(), GoalState::Accepted, "{}", s.text());
}

/// `goal` as sender `sender` sent it.
fn from(sender: u128, mut goal: TrajectoryGoal) -> TrajectoryGoal {
    goal.sender = sender;
    goal
}

fn statuses_of(statuses: &[GoalStatus], sender: u128, id: u64) -> Vec<(GoalState, GoalReason)> {
    statuses
        .iter()
        .filter(|s| s.sender == sender && s.goal_id == id)
        .map(|s| (s.goal_state(), GoalReason::from_u16(s.reason)))
        .collect()
}

#[test]
fn goal_ids_are_per_sender_and_one_sender_cannot_cancel_anothers_goal() {
    let (a, b) = (0xa, 0xb);
    let left = from(
        a,
        TrajectoryGoal::target(1, Side::Left, target(Side::Left), 1500),
    );
    let right = from(
        b,
        TrajectoryGoal::target(1, Side::Right, target(Side::Right), 1500),
    );
    let mut cancel = from(b, TrajectoryGoal::empty(GoalKind::Cancel, 1));
    cancel.arms = arm_bits::LEFT;
    let mut stray = from(b, TrajectoryGoal::empty(GoalKind::Cancel, 2));
    stray.arms = arm_bits::BOTH;
    let (cmds, statuses) = run(
        1600,
        &[(10, left), (10, right), (500, cancel), (600, stray)],
    );
    // Same id, two senders: two goals, each reached; B's cancel of "goal 1" on the left arm
    // stops B's own goal 1 (it drives the right arm), never A's.
    use GoalReason::{Cancelled, None as Fine};
    assert_eq!(
        statuses_of(&statuses, a, 1),
        [
            (GoalState::Accepted, Fine),
            (GoalState::Active, Fine),
            (GoalState::Reached, Fine)
        ]
    );
    assert_eq!(
        statuses_of(&statuses, b, 1),
        [
            (GoalState::Accepted, Fine),
            (GoalState::Active, Fine),
            (GoalState::Aborted, Cancelled)
        ]
    );
    assert_eq!(
        statuses_of(&statuses, b, 2),
        [(GoalState::Rejected, GoalReason::NotFound)],
        "a cancel of no goal is answered"
    );
    for j in 0..7 {
        assert!((cmds[1550].position[j] - target(Side::Left)[j]).abs() < 1e-9);
    }
    assert_within_limits(&cmds);
}

#[test]
fn a_flood_of_far_future_goals_fills_only_its_senders_share_of_the_queue() {
    let (flooder, other) = (0xf, 0x1);
    let far = |sender, id| {
        let mut g = TrajectoryGoal::target(id, Side::Left, target(Side::Left), 3000);
        g.apply_tick = 2000;
        from(sender, g)
    };
    let mut goals: Vec<(u64, TrajectoryGoal)> = (1..=10).map(|id| (5, far(flooder, id))).collect();
    goals.push((6, far(other, 1)));
    let mut soon = far(other, 2);
    soon.apply_tick = 100;
    soon.arrival_tick[0] = 1500;
    goals.push((7, soon));
    let (_, statuses) = run(2100, &goals);
    let rejected: Vec<u64> = statuses
        .iter()
        .filter(|s| s.sender == flooder && s.goal_state() == GoalState::Rejected)
        .map(|s| s.goal_id)
        .collect();
    assert_eq!(
        rejected,
        [5, 6, 7, 8, 9, 10],
        "beyond its share, each one answered"
    );
    assert!(
        statuses
            .iter()
            .any(|s| s.sender == flooder && s.text().contains("too many goals of this sender"))
    );
    // The other sender's goals still wait for their tick and are taken.
    assert_eq!(
        statuses_of(&statuses, other, 2)[..2],
        [
            (GoalState::Accepted, GoalReason::None),
            (GoalState::Active, GoalReason::None)
        ]
    );
    assert!(
        statuses_of(&statuses, other, 1).contains(&(GoalState::Accepted, GoalReason::None)),
        "{:?}",
        statuses_of(&statuses, other, 1)
    );
}

#[test]
fn a_cancel_stops_a_goal_still_waiting_for_its_apply_tick() {
    let mut later = TrajectoryGoal::target(4, Side::Left, target(Side::Left), 2500);
    later.apply_tick = 1000;
    let mut cancel = TrajectoryGoal::empty(GoalKind::Cancel, 4);
    cancel.arms = arm_bits::LEFT;
    let (cmds, statuses) = run(1200, &[(5, later), (50, cancel)]);
    assert_eq!(
        statuses_of(&statuses, 0, 4),
        [(GoalState::Aborted, GoalReason::Cancelled)]
    );
    assert_eq!(cmds[1199].position, neutral14(), "it never moved");
}

#[test]
fn goals_arriving_while_nothing_is_commanded_are_answered() {
    let mut interp = Interpolator::new(baxter_config());
    let goal = TrajectoryGoal::target(1, Side::Left, target(Side::Left), 2000);
    assert!(interp.step(None, &[goal]).is_none());
    let s = interp
        .pop_status()
        .expect("a status before the first sample");
    assert_eq!(
        (s.goal_state(), GoalReason::from_u16(s.reason)),
        (GoalState::Rejected, GoalReason::NoSampleYet)
    );
    assert!(s.text().contains("no robot sample yet"), "{}", s.text());
    // Disabled robot: the goal is refused, saying so.
    let mut disabled = sample(0, neutral14());
    disabled.faults = fault::ROBOT_DISABLED;
    assert!(interp.step(Some(&disabled), &[from(3, goal)]).is_none());
    let s = interp
        .pop_status()
        .expect("a status while the robot is disabled");
    assert_eq!(s.sender, 3);
    assert_eq!(s.goal_state(), GoalState::Rejected);
    assert!(s.text().contains("cannot be commanded"), "{}", s.text());
}

/// Any bit pattern of a message type: what another process may put in shared memory.
fn from_bytes<T: Copy>(bytes: &[u8]) -> T {
    assert!(bytes.len() >= std::mem::size_of::<T>());
    // SAFETY: the message types are plain `repr(C)` data of integers and floats, for which
    // every bit pattern is a value; `read_unaligned` copies exactly `size_of::<T>()` bytes.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Random samples and goals — random bytes, and valid messages with fields mutated to
    /// random values — never panic the interpolator, and whatever it commands is finite and
    /// within the position limits.
    #[test]
    fn random_messages_never_panic_nor_make_an_unsafe_command(
        seed_bytes in prop::collection::vec(any::<u8>(), 2 * std::mem::size_of::<TrajectoryGoal>()),
        ticks in prop::collection::vec(0u64..5000, 1..40),
        values in prop::collection::vec(prop_oneof![
            Just(f64::NAN), Just(f64::INFINITY), Just(-1e300), Just(0.3), any::<f64>()
        ], 40),
        bits in prop::collection::vec(any::<u32>(), 40),
    ) {
        let limits = baxter_config().limits;
        let mut interp = Interpolator::new(baxter_config());
        let raw_goal: TrajectoryGoal = from_bytes(&seed_bytes);
        let raw_sample: JointSample = from_bytes(&seed_bytes);
        for (k, &tick) in ticks.iter().enumerate() {
            let mut s = sample(tick, neutral14());
            let v = values[k % values.len()];
            match k % 5 {
                0 => s = raw_sample,
                1 => s.position[k % NUM_JOINTS] = v,
                2 => s.faults = bits[k % bits.len()],
                3 => s.velocity[k % NUM_JOINTS] = v,
                _ => {}
            }
            let mut goal = TrajectoryGoal::target(k as u64, Side::Left, target(Side::Left), tick + 500);
            match k % 4 {
                0 => goal = raw_goal,
                1 => goal.target[0][k % 7] = v,
                2 => goal.arrival_tick[0] = bits[k % bits.len()] as u64 * 1_000_003,
                _ => {
                    goal.kind = (bits[k % bits.len()] % 6) as u8;
                    goal.waypoint_count = bits[(k + 1) % bits.len()];
                }
            }
            if let Some(cmd) = interp.step(Some(&s), &[goal, raw_goal]) {
                for side in Side::BOTH {
                    if cmd.arms & arm_bits::of(side) == 0 {
                        continue;
                    }
                    let l = &limits[side.index()];
                    for j in 0..7 {
                        let p = cmd.position[side.joint_offset() + j];
                        prop_assert!(p.is_finite() && p >= l.lower[j] - 1e-9 && p <= l.upper[j] + 1e-9,
                            "tick {tick}: joint {j} commanded {p}");
                    }
                }
            }
            while interp.pop_status().is_some() {}
        }
    }
}

#[test]
fn a_state_from_before_a_stall_is_not_taken_as_where_the_arm_is() {
    let mut interp = Interpolator::new(baxter_config());
    let mut robot = Follower::new();
    let mut statuses = Vec::new();
    let goal = TrajectoryGoal::target(60, Side::Left, target(Side::Left), 2000);
    robot.step(&mut interp, 0, &[goal], &mut statuses);
    for t in 1..600 {
        robot.step(&mut interp, t, &[], &mut statuses);
    }
    let before = robot.sample(600);
    assert!(
        before.velocity[0].abs() > 0.1,
        "moving when the robot stops"
    );
    // The robot stops for 300 ms; the interpolator counts the ticks and faults.
    for _ in 0..300 {
        let _ = interp.step(None, &[]);
    }
    assert!(interp.faulted());
    // It continues: first the state it had measured before it stopped, then its own.
    assert!(
        interp.step(Some(&before), &[]).is_none(),
        "a state 300 ms old is not where the arm is"
    );
    assert!(interp.bad_samples().1.unwrap().contains("before a stall"));
    let mut now = neutral14();
    now[0] = robot.position[0] + 0.01;
    let cmd = interp.step(Some(&sample(900, now)), &[]).unwrap();
    assert_eq!(cmd.position, now, "it starts from the arm's state now");
    // A robot whose clock really runs behind is followed after a while.
    let mut late = Interpolator::new(baxter_config());
    late.step(Some(&sample(0, neutral14())), &[]).unwrap();
    for _ in 0..100 {
        let _ = late.step(None, &[]);
    }
    let followed = (1..=40).find(|k| late.step(Some(&sample(*k, neutral14())), &[]).is_some());
    assert_eq!(
        followed,
        Some(21),
        "followed after 20 states behind the clock"
    );
}

/// A replay's waypoints (every 200 ms along a smooth path) on a loaded machine: the loop
/// stalls for 6–30 ms every 150 ms, and the robot slows meanwhile. Each stall plans the
/// motion again from where the arm is, the points still to come that much later, a point too
/// near to reach smoothly passed by: the goal arrives late by about the stalls' total (each
/// once cost ~70 ms more: a burst or a stop to make the next point, 7 s late in all).
#[test]
fn short_stalls_cost_a_waypoint_path_their_own_length_only() {
    let cfg = baxter_config();
    let mut interp = Interpolator::new(cfg);
    let mut robot = Follower::new();
    let mut statuses = Vec::new();
    let path = |t: u64| -> [f64; NUM_JOINTS] {
        // From rest, within every limit: 0.3 rad swings of a 6 s period.
        let phase = t as f64 / 6000.0 * std::f64::consts::TAU;
        std::array::from_fn(|i| {
            NEUTRAL[i % 7] + 0.3 * (1.0 - phase.cos()) * if i % 2 == 0 { 1.0 } else { -0.5 }
        })
    };
    let mut goal = TrajectoryGoal::empty(GoalKind::Waypoints, 70);
    goal.arms = arm_bits::BOTH;
    for k in 0..MAX_WAYPOINTS {
        let tick = 200 * (k as u64 + 1);
        goal.waypoints[k] = GoalWaypoint {
            tick,
            position: path(tick),
        };
    }
    goal.waypoint_count = MAX_WAYPOINTS as u32;
    robot.position = path(0);
    robot.step(&mut interp, 0, &[goal], &mut statuses);
    let (mut t, mut stalled, mut stalls) = (1u64, 0u64, 0);
    // The commands of each run between stalls (a stall starts a new run at the arm).
    let mut runs = vec![Vec::new()];
    let end = 200 * MAX_WAYPOINTS as u64;
    while t < end + 3000 {
        if t % 150 == 0 && t < end - 400 {
            // The loop stalls: the robot brakes towards its last command (a first-order
            // decay, the simulator's damping time of about 12 ms).
            let gap = 6 + (t / 150 * 7) % 25;
            let tau = 0.012;
            let keep = (-(gap as f64) * TICK_S / tau).exp();
            for i in 0..NUM_JOINTS {
                robot.position[i] += robot.velocity[i] * tau * (1.0 - keep);
                robot.velocity[i] *= keep;
            }
            t += gap;
            stalled += gap;
            stalls += 1;
            runs.push(Vec::new());
        }
        if let Some(c) = robot.step(&mut interp, t, &[], &mut statuses) {
            runs.last_mut().unwrap().push(c);
        }
        t += 1;
    }
    assert!(stalls > 50, "{stalls} stalls");
    let reached = statuses
        .iter()
        .find(|s| s.goal_id == 70 && s.goal_state() == GoalState::Reached)
        .unwrap_or_else(|| {
            let last: Vec<String> = statuses
                .iter()
                .rev()
                .take(4)
                .map(|s| s.text().to_string())
                .collect();
            panic!("never reached: {last:?}")
        });
    let late = reached.arrival_tick.saturating_sub(end);
    // Each stall costs its length and a few ms to speed up again.
    assert!(
        late <= stalled + 5 * stalls,
        "{late} ms late after {stalls} stalls of {stalled} ms in all"
    );
    for run in &runs {
        assert_within_limits(run);
    }
}

/// A sample saying "not ready" (here: state too old) restarts the count of ticks without
/// samples; a tick without one after it must still command nothing: only a healthy sample
/// ends a fault. (It once commanded the trajectory of before a robot's stall, 0.24 rad from
/// the arm; the same after an e-stop state.)
#[test]
fn after_a_not_ready_sample_a_missing_sample_commands_nothing() {
    for bits in [fault::STATE_OLD, fault::ROBOT_ESTOP] {
        let mut interp = Interpolator::new(baxter_config());
        let goal = TrajectoryGoal::target(80, Side::Left, target(Side::Left), 2000);
        interp.step(Some(&sample(0, neutral14())), &[goal]).unwrap();
        for t in 1..300 {
            interp.step(Some(&sample(t, neutral14())), &[]).unwrap();
        }
        for _ in 0..30 {
            let _ = interp.step(None, &[]);
        }
        assert!(interp.faulted());
        let mut not_ready = sample(330, neutral14());
        not_ready.faults = bits;
        assert!(interp.step(Some(&not_ready), &[]).is_none());
        for k in 0..3 {
            assert!(
                interp.step(None, &[]).is_none(),
                "{bits:#x}: tick {k} without a sample after it commanded"
            );
        }
        assert!(interp.step(Some(&sample(334, neutral14())), &[]).is_some());
    }
}
