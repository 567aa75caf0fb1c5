//! The sampler's step function: each tick it takes the robot's newest state, stamps it with the
//! tick and the monotonic clock, and hands it on as the stack's sample. It counts robot ticks
//! that never reached it, so a recording can prove it lost none.

use tactus_ipc::{JointSample, Stamp};

/// Ticks without a new robot state after which a state with an older tick is taken as a new
/// robot (a restarted simulator counts from 1 again) rather than an old state: longer than the
/// interpolator's sample timeout, so the interpolator has stopped commanding the old one.
pub const RESTART_QUIET_TICKS: u64 = 50;

/// Sampler state between ticks.
#[derive(Debug, Clone, Default)]
pub struct Sampler {
    last_robot_tick: Option<u64>,
    /// Ticks since the last new robot state.
    quiet_ticks: u64,
    /// Robots that started again (ticks going back after [`RESTART_QUIET_TICKS`] of quiet).
    pub restarts: u64,
    /// Robot ticks skipped between two states the sampler saw.
    pub skipped: u64,
    /// Ticks on which no new robot state had arrived.
    pub idle_ticks: u64,
    /// Samples produced.
    pub produced: u64,
}

impl Sampler {
    /// A sampler that has seen nothing yet.
    pub fn new() -> Sampler {
        Sampler::default()
    }

    /// The tick of the newest robot state sampled.
    pub fn last_robot_tick(&self) -> Option<u64> {
        self.last_robot_tick
    }

    /// One tick: `robot` is the newest robot state received this tick (if any), `now_ns` the
    /// monotonic time of this tick (0 in lockstep). Returns the sample to publish.
    #[inline]
    pub fn step(&mut self, robot: Option<&JointSample>, now_ns: u64) -> Option<JointSample> {
        // A tick beyond 2^53 is a corrupt state, not a robot's (a million years of ticks):
        // taken, it would make every real state look old.
        let Some(state) = robot.filter(|s| s.robot.tick <= tactus_ipc::MAX_TICK) else {
            self.idle_ticks = self.idle_ticks.saturating_add(1);
            self.quiet_ticks = self.quiet_ticks.saturating_add(1);
            return None;
        };
        let tick = state.robot.tick;
        if let Some(last) = self.last_robot_tick {
            if tick < last && self.quiet_ticks >= RESTART_QUIET_TICKS {
                // The old robot fell silent and this one counts from the start: a new robot.
                self.restarts += 1;
            } else if tick <= last {
                // An old or repeated state: nothing new to sample.
                self.idle_ticks = self.idle_ticks.saturating_add(1);
                self.quiet_ticks = self.quiet_ticks.saturating_add(1);
                return None;
            } else {
                self.skipped = self.skipped.saturating_add(tick - last - 1);
            }
        }
        self.quiet_ticks = 0;
        self.last_robot_tick = Some(tick);
        let mut sample = *state;
        sample.sequence = self.produced;
        self.produced += 1;
        sample.sampled = Stamp {
            tick,
            monotonic_ns: now_ns,
        };
        Some(sample)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(tick: u64) -> JointSample {
        JointSample {
            robot: Stamp {
                tick,
                monotonic_ns: 5,
            },
            ..JointSample::default()
        }
    }

    #[test]
    fn stamps_and_counts_gaps() {
        let mut s = Sampler::new();
        let out = s.step(Some(&state(1)), 100).unwrap();
        assert_eq!(
            out.sampled,
            Stamp {
                tick: 1,
                monotonic_ns: 100
            }
        );
        assert_eq!(out.robot.monotonic_ns, 5);
        assert!(s.step(Some(&state(1)), 200).is_none(), "repeated state");
        assert!(s.step(None, 300).is_none());
        s.step(Some(&state(4)), 400).unwrap();
        assert_eq!(s.skipped, 2);
        assert_eq!(s.idle_ticks, 2);
        assert_eq!(s.produced, 2);
    }

    #[test]
    fn a_restarted_robot_is_sampled_after_the_old_one_fell_silent() {
        let mut s = Sampler::new();
        for t in 1..=500 {
            s.step(Some(&state(t)), 0).unwrap();
        }
        assert!(s.step(Some(&state(3)), 0).is_none(), "an old state at once");
        for _ in 0..RESTART_QUIET_TICKS {
            assert!(s.step(Some(&state(500)), 0).is_none());
        }
        let out = s
            .step(Some(&state(1)), 0)
            .expect("the new robot's first state");
        assert_eq!(out.robot.tick, 1);
        assert_eq!(s.restarts, 1);
        s.step(Some(&state(2)), 0).unwrap();
        assert!(s.step(Some(&state(2)), 0).is_none());
        assert_eq!(s.skipped, 0);
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Any sequence of robot states — ticks anywhere in u64, repeated, backwards, huge
        /// jumps, silences — is sampled without a panic, and what comes out is in order
        /// (ticks only go back for a robot that started again after a silence).
        #[test]
        fn any_state_sequence_is_sampled_in_order(
            steps in proptest::collection::vec(
                prop_oneof![
                    Just(None),
                    any::<u64>().prop_map(Some),
                    (0u64..5000).prop_map(Some),
                ],
                1..300,
            ),
        ) {
            let mut sampler = Sampler::new();
            let mut last: Option<u64> = None;
            for (k, tick) in steps.iter().enumerate() {
                let state = tick.map(|t| JointSample {
                    robot: Stamp { tick: t, monotonic_ns: k as u64 },
                    ..JointSample::default()
                });
                let restarts = sampler.restarts;
                if let Some(s) = sampler.step(state.as_ref(), k as u64) {
                    if let Some(l) = last {
                        prop_assert!(s.robot.tick > l || sampler.restarts > restarts);
                    }
                    last = Some(s.robot.tick);
                }
            }
        }
    }
}
