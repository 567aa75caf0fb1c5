//! The dance learner's move table against the moves the stack executes: each planned
//! duration is what the interpolator and the simulated robot take, within a few ms.

use tactus_ipc::{ARM_JOINTS, Side, TrajectoryGoal};
use tactus_learners::dance::{PoseLibrary, planned_move_table};
use tactus_rt::stack::LockstepStack;
use tactus_rt::{ArmState, InterpConfig, MovePlanner};
use tactus_sim::{BaxterModel, RobotConfig, SimBaxter};

/// Runs one move through the interpolator and the simulated robot in lockstep and returns
/// the ticks until every joint of both arms is within 0.05 rad of the target and stays.
fn executed_ticks(library: &PoseLibrary, from: usize, to: usize) -> u64 {
    let model = BaxterModel::builtin();
    let robot = RobotConfig::default();
    let limits = model.arm_limits(&robot);
    let start = [library.poses[from].arm(0), library.poses[from].arm(1)];
    let target = [library.poses[to].arm(0), library.poses[to].arm(1)];
    let sim = SimBaxter::with_pose(model, robot, 3, start);
    let mut stack = LockstepStack::new(sim, InterpConfig::new(limits)).unwrap();
    let mut goal = TrajectoryGoal::target(1, Side::Left, target[0], 1);
    goal.arms = tactus_ipc::arm_bits::BOTH;
    goal.target = target;
    goal.arrival_tick = [1, 1];
    let mut inside_since = None;
    for tick in 0..8000u64 {
        let sample = *stack.sample();
        let goals = if tick == 0 {
            std::slice::from_ref(&goal)
        } else {
            &[]
        };
        let inside = (0..2).all(|a| {
            (0..ARM_JOINTS)
                .all(|j| (sample.position[a * ARM_JOINTS + j] - target[a][j]).abs() <= 0.05)
        });
        match (inside, inside_since) {
            (true, None) => inside_since = Some(tick),
            (false, Some(_)) => inside_since = None,
            _ => {}
        }
        stack.step(goals).unwrap();
        if inside_since.is_some_and(|t| tick > t + 300) {
            break;
        }
    }
    inside_since.expect("the arm arrives")
}

#[test]
fn planned_durations_match_the_simulated_robot() {
    let library = PoseLibrary::builtin();
    let model = BaxterModel::builtin();
    let limits = model.arm_limits(&RobotConfig::default());
    let table = planned_move_table(&library, limits).unwrap();
    let mut planners = limits.map(MovePlanner::new);
    // A spread of moves: short, middling and the longest.
    for (from, to) in [(0, 1), (2, 3), (4, 5), (6, 7), (10, 11), (0, 20), (19, 20)] {
        let d = table.duration(from, to);
        let ticks = executed_ticks(&library, from, to) as f64;
        // Where the plan enters the 0.05 rad ball, for both arms.
        let entry = (0..2)
            .map(|a| {
                planners[a]
                    .entry_time(
                        &ArmState::at_rest(library.poses[from].arm(a)),
                        &library.poses[to].arm(a),
                        d,
                        0.05,
                    )
                    .unwrap()
                    .1
            })
            .fold(0.0, f64::max);
        // The robot follows the commands within a few ms (its controller and dynamics; it runs
        // ahead where it decelerates, behind where it lags).
        let lag_ms = ticks - entry * 1000.0;
        assert!(
            (-30.0..=30.0).contains(&lag_ms),
            "{from}→{to}: planned {d:.3} s, entry {entry:.3} s, executed {ticks} ticks"
        );
    }
}
