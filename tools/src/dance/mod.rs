//! Dancing (thesis ch. 3): `tactus learn-dance` learns which moves fit the music's tempo,
//! `tactus dance` lands them on the beats of live or recorded music.

pub mod conductor;
pub mod learn;
pub mod run;

use anyhow::{Context, Result};
use tactus_learners::dance::{MoveTable, PoseLibrary};
use tactus_rt::{ArmState, MovePlanner};
use tactus_sim::{BaxterModel, RobotConfig};

use crate::stack::interp_config;

/// Time-optimal durations of every move between the poses of `library`, per arm, planned with
/// the interpolator's own algorithm and limits.
pub fn move_table(
    library: &PoseLibrary,
    model: &BaxterModel,
    robot: &RobotConfig,
) -> Result<MoveTable> {
    let limits = interp_config(model, robot).limits;
    let mut planners = limits.map(MovePlanner::new);
    let table = MoveTable::build(library.len(), |from, to| {
        let mut out = [0.0; 2];
        for (arm, planner) in planners.iter_mut().enumerate() {
            let start = ArmState::at_rest(library.poses[from].arm(arm));
            out[arm] = planner.optimal_duration(&start, &library.poses[to].arm(arm))?;
        }
        Ok::<_, tactus_rt::PlanError>(out)
    })?;
    Ok(table)
}

/// Reads a pose library from `path`, or the built-in one.
pub fn load_poses(path: Option<&std::path::Path>, model: &BaxterModel) -> Result<PoseLibrary> {
    match path {
        None => Ok(PoseLibrary::builtin()),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading poses {}", path.display()))?;
            PoseLibrary::from_toml(&text, model).with_context(|| format!("in {}", path.display()))
        }
    }
}

/// Writes `text` to `path` through a temporary file, so a crash never leaves half a file.
pub fn write_atomically(path: &std::path::Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_ipc::{ARM_JOINTS, Side, TrajectoryGoal};
    use tactus_rt::Interpolator;
    use tactus_sim::SimBaxter;

    /// Runs one move through the interpolator and the simulated robot in lockstep and returns
    /// the ticks until every joint of both arms is within 0.05 rad of the target and stays.
    fn executed_ticks(library: &PoseLibrary, from: usize, to: usize) -> u64 {
        let model = BaxterModel::builtin();
        let robot = RobotConfig::default();
        let mut interp = Interpolator::new(interp_config(&model, &robot));
        let start = [library.poses[from].arm(0), library.poses[from].arm(1)];
        let target = [library.poses[to].arm(0), library.poses[to].arm(1)];
        let mut sim = SimBaxter::with_pose(model, robot, 3, start);
        let mut goal = TrajectoryGoal::target(1, Side::Left, target[0], 1);
        goal.arms = tactus_ipc::arm_bits::BOTH;
        goal.target = target;
        goal.arrival_tick = [1, 1];
        let mut inside_since = None;
        for tick in 0..8000u64 {
            let sample = crate::stack::state_message(sim.sensed(), 0);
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
            if let Some(cmd) = interp.step(Some(&sample), goals) {
                sim.command(&crate::stack::robot_command(&cmd)).unwrap();
            }
            sim.step();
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
        let table = move_table(&library, &model, &RobotConfig::default()).unwrap();
        let mut planners = interp_config(&model, &RobotConfig::default())
            .limits
            .map(MovePlanner::new);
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
}
