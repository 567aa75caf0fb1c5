//! The interpolator's worst tick, shared by its unit tests and the `interp_worst_tick` bench.

use super::samples::neutral14;
use tactus_ipc::{GoalKind, GoalWaypoint, TrajectoryGoal, arm_bits};

/// Sixteen two-arm waypoint goals in one tick, each of whose first waypoint comes too soon
/// for its pass-through velocity (a reversal 5 ms away), so every one would take the fallback
/// options: the worst tick the process layer can hand the interpolator.
pub fn worst_tick_goals() -> Vec<TrajectoryGoal> {
    (0..16u64)
        .map(|k| {
            let mut g = TrajectoryGoal::empty(GoalKind::Waypoints, 100 + k);
            g.arms = arm_bits::BOTH;
            g.waypoint_count = 3;
            for w in 0..3 {
                let sign = if w % 2 == 0 { 1.0 } else { -1.0 };
                let mut q = neutral14();
                for j in [0, 3, 7, 10] {
                    q[j] += sign * (0.3 + 0.01 * k as f64);
                }
                g.waypoints[w] = GoalWaypoint {
                    tick: 5 + 5 * w as u64,
                    position: q,
                };
            }
            g
        })
        .collect()
}
