//! Move timing outside the 1 kHz loop: the same Ruckig planning the interpolator does, for the
//! learners and the dance conductor (how long a move takes at the limits, and when a move of a
//! given length comes close enough to its target).
//!
//! [`MovePlanner`] uses exactly the limits, synchronisation and tick discretisation of
//! [`crate::Interpolator`], so what it computes is what the interpolator will command.

use rsruckig::prelude::*;
use tactus_ipc::{ARM_JOINTS, TICK_S};

use tactus_ipc::ArmLimits;

/// Why a move could not be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A position is NaN/inf or outside the joint range.
    #[error("joint {joint} position {value} is not inside its range [{lower}, {upper}]")]
    OutOfRange {
        /// Joint index 0..7 (s0 … w2).
        joint: usize,
        /// The offending value \[rad\].
        value: f64,
        /// Lower limit \[rad\].
        lower: f64,
        /// Upper limit \[rad\].
        upper: f64,
    },
    /// Ruckig found no trajectory within the limits.
    #[error("no trajectory within the limits")]
    Infeasible,
}

/// A joint state: position, velocity and acceleration of the seven joints of one arm.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmState {
    /// Positions \[rad\].
    pub position: [f64; ARM_JOINTS],
    /// Velocities [rad/s].
    pub velocity: [f64; ARM_JOINTS],
    /// Accelerations [rad/s²].
    pub acceleration: [f64; ARM_JOINTS],
}

impl ArmState {
    /// Standing still at `position`.
    pub fn at_rest(position: [f64; ARM_JOINTS]) -> ArmState {
        ArmState {
            position,
            ..ArmState::default()
        }
    }
}

/// Ruckig's input set up as the interpolator plans: the arm's limits, whole ticks, all joints
/// arriving together.
pub(crate) fn ruckig_input(limits: &ArmLimits) -> InputParameter<ARM_JOINTS> {
    let mut input = InputParameter::new(None);
    for j in 0..ARM_JOINTS {
        input.max_velocity[j] = limits.velocity[j];
        input.max_acceleration[j] = limits.acceleration[j];
        input.max_jerk[j] = limits.jerk[j];
    }
    input.min_position = Some(DataArrayOrVec::Stack(limits.lower));
    input.max_position = Some(DataArrayOrVec::Stack(limits.upper));
    input.duration_discretization = DurationDiscretization::Discrete;
    input.synchronization = Synchronization::Time;
    input
}

/// Plans one arm's moves with the interpolator's algorithm and limits.
pub struct MovePlanner {
    limits: ArmLimits,
    otg: Ruckig<ARM_JOINTS, ThrowErrorHandler>,
    input: InputParameter<ARM_JOINTS>,
    traj: Trajectory<ARM_JOINTS>,
}

impl MovePlanner {
    /// A planner for an arm with these limits.
    pub fn new(limits: ArmLimits) -> MovePlanner {
        let input = ruckig_input(&limits);
        MovePlanner {
            limits,
            otg: Ruckig::new(None, TICK_S),
            input,
            traj: Trajectory::new(None),
        }
    }

    /// The limits this planner plans within.
    pub fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    fn check(&self, q: &[f64; ARM_JOINTS]) -> Result<(), PlanError> {
        for (j, &value) in q.iter().enumerate() {
            let (lower, upper) = (self.limits.lower[j], self.limits.upper[j]);
            if !(value.is_finite() && value >= lower && value <= upper) {
                return Err(PlanError::OutOfRange {
                    joint: j,
                    value,
                    lower,
                    upper,
                });
            }
        }
        Ok(())
    }

    fn plan(
        &mut self,
        from: &ArmState,
        to: &[f64; ARM_JOINTS],
        min_duration: Option<f64>,
    ) -> Result<f64, PlanError> {
        self.check(&from.position)?;
        self.check(to)?;
        for j in 0..ARM_JOINTS {
            self.input.current_position[j] = from.position[j];
            self.input.current_velocity[j] = from.velocity[j];
            self.input.current_acceleration[j] = from.acceleration[j];
            self.input.target_position[j] = to[j];
            self.input.target_velocity[j] = 0.0;
            self.input.target_acceleration[j] = 0.0;
        }
        self.input.minimum_duration = min_duration;
        match self.otg.calculate(&self.input, &mut self.traj) {
            Ok(RuckigResult::Working | RuckigResult::Finished) => Ok(self.traj.get_duration()),
            _ => Err(PlanError::Infeasible),
        }
    }

    /// The shortest time \[s\] (a whole number of ticks) from `from` to standing at `to`.
    pub fn optimal_duration(
        &mut self,
        from: &ArmState,
        to: &[f64; ARM_JOINTS],
    ) -> Result<f64, PlanError> {
        self.plan(from, to, None)
    }

    /// Plans the move from `from` to `to` lasting `duration` \[s\] (or the optimal duration if
    /// that is longer) and returns `(duration, entry)`: the planned duration and the first time
    /// \[s\] from which every joint stays within `tolerance` \[rad\] of `to`.
    pub fn entry_time(
        &mut self,
        from: &ArmState,
        to: &[f64; ARM_JOINTS],
        duration: f64,
        tolerance: f64,
    ) -> Result<(f64, f64), PlanError> {
        let total = self.plan(from, to, Some(duration.max(0.0)))?;
        let ticks = (total / TICK_S).round() as u64;
        // Walk back from the end: the entry is the tick after the last one outside the ball.
        let mut entry = 0;
        let mut p = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        for k in (0..=ticks).rev() {
            let mut section = None;
            self.traj.at_time(
                k as f64 * TICK_S,
                &mut Some(&mut p),
                &mut None,
                &mut None,
                &mut None,
                &mut section,
            );
            if (0..ARM_JOINTS).any(|j| (p[j] - to[j]).abs() > tolerance) {
                entry = k + 1;
                break;
            }
        }
        Ok((total, entry.min(ticks) as f64 * TICK_S))
    }
}

impl MovePlanner {
    /// The state \[s\] after `t` seconds of the move planned last (by [`Self::entry_time`] or
    /// [`Self::optimal_duration`]); after its end, standing at its target.
    pub fn state_at(&self, t: f64) -> ArmState {
        let mut p = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        let mut v = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        let mut a = DataArrayOrVec::Stack([0.0; ARM_JOINTS]);
        let mut section = None;
        self.traj.at_time(
            t.clamp(0.0, self.traj.get_duration()),
            &mut Some(&mut p),
            &mut Some(&mut v),
            &mut Some(&mut a),
            &mut None,
            &mut section,
        );
        ArmState {
            position: std::array::from_fn(|j| p[j]),
            velocity: std::array::from_fn(|j| v[j]),
            acceleration: std::array::from_fn(|j| a[j]),
        }
    }
}

/// How much slower than recorded a joint path sampled every `dt` \[s\] must run so that its
/// velocity, acceleration and jerk (finite differences) stay within `share` (0..1] of the
/// limits: 1 when it already fits, 2 when it must take twice as long. Time scaling by s
/// divides velocity by s, acceleration by s², jerk by s³. Sample the path coarsely (tens of
/// milliseconds): finite differences amplify noise by 1/dt³.
pub fn slowdown_to_fit(path: &[[f64; ARM_JOINTS]], dt: f64, limits: &ArmLimits, share: f64) -> f64 {
    let mut s: f64 = 1.0;
    if !(dt > 0.0 && share > 0.0) {
        return s;
    }
    let d = |k: usize, i: usize, j: usize| -> f64 {
        // k-th forward difference at sample i, joint j.
        match k {
            1 => (path[i + 1][j] - path[i][j]) / dt,
            2 => (path[i + 2][j] - 2.0 * path[i + 1][j] + path[i][j]) / (dt * dt),
            _ => {
                (path[i + 3][j] - 3.0 * path[i + 2][j] + 3.0 * path[i + 1][j] - path[i][j])
                    / (dt * dt * dt)
            }
        }
    };
    for (k, root) in [(1usize, 1.0f64), (2, 2.0), (3, 3.0)] {
        if path.len() <= k {
            continue;
        }
        for i in 0..path.len() - k {
            for j in 0..ARM_JOINTS {
                let limit =
                    share * [limits.velocity[j], limits.acceleration[j], limits.jerk[j]][k - 1];
                let ratio = d(k, i, j).abs() / limit;
                if ratio > 1.0 {
                    s = s.max(ratio.powf(1.0 / root));
                }
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> ArmLimits {
        ArmLimits {
            lower: [-1.7, -2.1, -3.0, -0.05, -3.0, -1.5, -3.0],
            upper: [1.7, 1.0, 3.0, 2.6, 3.0, 2.0, 3.0],
            velocity: [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0],
            acceleration: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0],
            jerk: [20.0, 20.0, 20.0, 20.0, 40.0, 40.0, 40.0],
        }
    }

    #[test]
    fn a_long_shoulder_move_is_velocity_limited_as_the_textbook_says() {
        let mut p = MovePlanner::new(limits());
        let from = ArmState::at_rest([0.0; ARM_JOINTS]);
        let mut to = [0.0; ARM_JOINTS];
        to[0] = 1.5;
        // Jerk-limited profile reaching full speed: d/v + v/a + a/j.
        let expected = 1.5 / 1.5 + 1.5 / 4.0 + 4.0 / 20.0;
        let t = p.optimal_duration(&from, &to).unwrap();
        assert!((t - expected).abs() < 2e-3, "{t} vs {expected}");
        assert_eq!(p.optimal_duration(&from, &from.position).unwrap(), 0.0);
    }

    #[test]
    fn entry_comes_before_the_end_and_a_longer_move_enters_later() {
        let mut p = MovePlanner::new(limits());
        let from = ArmState::at_rest([0.0; ARM_JOINTS]);
        let mut to = [0.0; ARM_JOINTS];
        to[1] = -1.0;
        let (d1, e1) = p.entry_time(&from, &to, 0.0, 0.05).unwrap();
        let (d2, e2) = p.entry_time(&from, &to, 3.0, 0.05).unwrap();
        assert!(e1 < d1 && e1 > 0.5 * d1, "{e1} {d1}");
        assert!((d2 - 3.0).abs() < 1e-9 && e2 > e1 && e2 < d2, "{e2} {d2}");
        let mid = p.state_at(1.5);
        assert!(mid.position[1] < -0.2 && mid.position[1] > -0.8 && mid.velocity[1] < 0.0);
        let end = p.state_at(10.0);
        assert!((end.position[1] + 1.0).abs() < 1e-9 && end.velocity[1].abs() < 1e-9);
    }

    #[test]
    fn bad_positions_are_named() {
        let mut p = MovePlanner::new(limits());
        let from = ArmState::at_rest([0.0; ARM_JOINTS]);
        let mut to = [0.0; ARM_JOINTS];
        to[3] = f64::NAN;
        assert!(matches!(
            p.optimal_duration(&from, &to),
            Err(PlanError::OutOfRange { joint: 3, .. })
        ));
        to[3] = 0.0;
        to[0] = 2.0;
        let err = p.optimal_duration(&from, &to).unwrap_err().to_string();
        assert!(err.contains("joint 0 position 2"), "{err}");
    }

    #[test]
    fn a_sine_too_fast_for_the_jerk_limit_is_slowed_by_the_cube_root() {
        let l = limits();
        // q = A sin(ω t): |v| ≤ Aω, |a| ≤ Aω², |j| ≤ Aω³.
        let (amp, w, dt) = (0.2, 5.0, 0.002);
        let path: Vec<[f64; ARM_JOINTS]> = (0..5000)
            .map(|i| {
                let mut q = [0.0; ARM_JOINTS];
                q[0] = amp * (w * i as f64 * dt).sin();
                q
            })
            .collect();
        let s = slowdown_to_fit(&path, dt, &l, 1.0);
        let want = [
            amp * w / l.velocity[0],
            (amp * w * w / l.acceleration[0]).sqrt(),
            (amp * w.powi(3) / l.jerk[0]).cbrt(),
        ]
        .into_iter()
        .fold(1.0, f64::max);
        assert!((s - want).abs() < 0.01 * want, "{s} vs {want}");
        assert!(s > 1.0);
        // The same samples, s times further apart, fit.
        assert!((slowdown_to_fit(&path, dt * s, &l, 1.0) - 1.0).abs() < 0.02);
        assert_eq!(slowdown_to_fit(&path[..1], dt, &l, 1.0), 1.0);
    }
}
