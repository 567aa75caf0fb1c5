//! The goal client: sends a trajectory goal to a running stack and follows its statuses,
//! renewing its lease while it waits and cancelling it when interrupted.

use std::time::Duration;

use tactus_ipc::bus::{GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    Bus, GoalKind, GoalReason, GoalState, GoalStatus, JointSample, Pub, Sub, TrajectoryGoal,
    arm_bits,
};

use crate::driver::wait_for;
use crate::os;
use crate::stack::StackError;

/// How long [`GoalClient::follow`] waits before sending again a goal refused because the
/// interpolator had no robot sample yet (a stack just started takes its first within milliseconds).
const RESEND_AFTER_NO_SAMPLE_NS: u64 = 10_000_000;

/// How a followed goal ended well.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalOutcome {
    /// The arm arrived, at this tick.
    Reached {
        /// Arrival tick.
        tick: u64,
    },
}

/// A connection to a running stack's goal and status services.
pub struct GoalClient {
    // Held so the node (and its ports) live as long as the client.
    _bus: Bus,
    statuses: Sub<StatusTopic>,
    goals: Pub<GoalTopic>,
}

impl GoalClient {
    /// Joins the stack `prefix` and waits (at most `timeout`) until it publishes samples and
    /// an interpolator listens for goals; returns the newest sample with the client.
    pub fn connect(
        prefix: &str,
        timeout: Duration,
    ) -> Result<(GoalClient, JointSample), StackError> {
        let bus = Bus::new(prefix, &format!("tactus-goal-{}", std::process::id()))?;
        let samples = bus.subscriber::<SampleTopic>()?;
        let statuses = bus.subscriber::<StatusTopic>()?;
        let goals = bus.publisher::<GoalTopic>()?;
        let latest = wait_for(timeout, || samples.latest()).map_err(|e| {
            StackError::NotRunning(format!(
                "no samples from stack {prefix:?} ({e}): is `tactus up` running?"
            ))
        })?;
        wait_for(timeout, || {
            bus.subscriber_count::<GoalTopic>()
                .map(|n| (n > 0).then_some(()))
        })
        .map_err(|e| {
            StackError::NotRunning(format!(
                "no interpolator listens for goals on stack {prefix:?} ({e}): is `tactus up` running?"
            ))
        })?;
        Ok((
            GoalClient {
                _bus: bus,
                statuses,
                goals,
            },
            latest,
        ))
    }

    /// Sends one goal message.
    pub fn send(&self, goal: &TrajectoryGoal) -> Result<(), StackError> {
        Ok(self.goals.send(goal)?)
    }

    /// Sends `goal` and follows it: every status of it goes to `on_status` until it is
    /// reached (`Ok`), rejected or aborted (`Err`), or no final status comes within `timeout`
    /// after `arrival_s` (seconds from now). While waiting the goal's lease is renewed; on
    /// SIGINT/SIGTERM the goal is cancelled, stopping the arm at once. A refusal for want of a
    /// first robot sample (a stack just started) is not final: the goal is sent again.
    pub fn follow(
        &self,
        goal: &TrajectoryGoal,
        arrival_s: f64,
        timeout: Duration,
        mut on_status: impl FnMut(&GoalStatus),
    ) -> Result<GoalOutcome, StackError> {
        let id = goal.goal_id;
        let mut answered = false;
        let mut resend_at: Option<u64> = None;
        self.send(goal)?;
        let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, id);
        keep.arms = goal.arms;
        let started = os::monotonic_ns();
        let mut last_keep = started;
        let deadline_ns = timeout.as_nanos() as u64 + (arrival_s.max(0.0) * 1e9) as u64;
        loop {
            while let Some(s) = self.statuses.next()? {
                if s.is_restart() && answered {
                    return Err(StackError::GoalRefused {
                        id,
                        verb: "lost",
                        reason: "the interpolator restarted (see `tactus up`'s output); the arm \
                                 stopped where it was"
                            .into(),
                    });
                }
                if s.goal_id != id || s.sender != self.goals.id() {
                    continue;
                }
                if s.goal_state() == GoalState::Rejected
                    && GoalReason::from_u16(s.reason) == GoalReason::NoSampleYet
                {
                    // A stack just started: its interpolator has not taken a robot sample
                    // yet, though this client saw one. Sent again shortly; the arrival tick
                    // stays, so a goal whose time passes meanwhile is refused as late.
                    resend_at = Some(os::monotonic_ns() + RESEND_AFTER_NO_SAMPLE_NS);
                    continue;
                }
                answered = true;
                on_status(&s);
                match s.goal_state() {
                    GoalState::Reached => {
                        return Ok(GoalOutcome::Reached {
                            tick: s.arrival_tick,
                        });
                    }
                    GoalState::Rejected => {
                        return Err(StackError::GoalRefused {
                            id,
                            verb: "rejected",
                            reason: s.text().to_string(),
                        });
                    }
                    GoalState::Aborted => {
                        return Err(StackError::GoalRefused {
                            id,
                            verb: "aborted",
                            reason: s.text().to_string(),
                        });
                    }
                    _ => {}
                }
            }
            let t = os::monotonic_ns();
            if resend_at.is_some_and(|at| t >= at) {
                resend_at = None;
                self.send(goal)?;
            }
            if os::termination_requested() {
                // Dying on purpose: stop the arm now instead of waiting out the lease.
                let mut cancel = TrajectoryGoal::empty(GoalKind::Cancel, id);
                cancel.arms = if goal.arms == 0 {
                    arm_bits::BOTH
                } else {
                    goal.arms
                };
                self.send(&cancel)?;
                return Err(StackError::Cancelled { id });
            }
            if goal.lease_ticks > 0 && t - last_keep > u64::from(goal.lease_ticks) * 1_000_000 / 3 {
                self.send(&keep)?;
                last_keep = t;
            }
            if t - started > deadline_ns {
                let why = if resend_at.is_some() {
                    " (the interpolator had taken no usable robot sample: see `tactus up`'s output)"
                } else {
                    ""
                };
                return Err(StackError::NotRunning(format!(
                    "no final status for goal {id} within {timeout:?} after its arrival time{why}"
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use tactus_ipc::Side;
    use tactus_sim::{BaxterModel, NEUTRAL, RobotConfig};

    use super::*;
    use crate::stack::GoalBatch;
    use crate::{InterpConfig, Interpolator};

    use crate::test_samples::at_rest as sample;

    /// The goals waiting in `sub`, polled for up to 10 s until one is there; meanwhile
    /// `samples` hands its newest sample to a client that joins.
    fn next_goals(sub: &Sub<GoalTopic>, samples: &Pub<SampleTopic>, batch: &mut GoalBatch) {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            samples.update_connections().unwrap();
            batch.fill(sub, GoalBatch::CAPACITY).unwrap();
            if !batch.as_slice().is_empty() {
                return;
            }
            assert!(Instant::now() < deadline, "no goal came");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// The race of a stack just started: the client sees the sampler's first sample, but the
    /// interpolator, stepped here by hand, has taken none when the goal comes. Its refusal
    /// is not the client's answer: the goal comes again and is reached.
    #[test]
    fn a_goal_refused_for_want_of_a_first_sample_is_sent_again_and_reached() {
        let prefix = format!("tactus-ut-{}-resend", std::process::id());
        let bus = Bus::new(&prefix, "interp-by-hand").unwrap();
        let samples = bus.publisher::<SampleTopic>().unwrap();
        let statuses = bus.publisher::<StatusTopic>().unwrap();
        let goals = bus.subscriber::<GoalTopic>().unwrap();
        samples.send(&sample(1)).unwrap();
        let client = std::thread::spawn({
            let prefix = prefix.clone();
            move || {
                let (client, latest) = GoalClient::connect(&prefix, Duration::from_secs(10))?;
                let mut q = NEUTRAL;
                q[0] += 0.1;
                let goal = TrajectoryGoal::target(7, Side::Left, q, latest.robot.tick + 1000);
                let mut seen = Vec::new();
                let outcome =
                    client.follow(&goal, 1.0, Duration::from_secs(10), |s| seen.push(*s))?;
                Ok::<_, StackError>((outcome, seen))
            }
        });
        let limits = BaxterModel::builtin().arm_limits(&RobotConfig::default());
        let mut interp = Interpolator::new(InterpConfig::new(limits));
        let mut batch = GoalBatch::new();
        next_goals(&goals, &samples, &mut batch);
        assert!(interp.step(None, batch.as_slice()).is_none());
        let refusal = interp.pop_status().expect("the refusal");
        assert_eq!(
            GoalReason::from_u16(refusal.reason),
            GoalReason::NoSampleYet
        );
        statuses.send(&refusal).unwrap();
        next_goals(&goals, &samples, &mut batch);
        assert_eq!(batch.as_slice()[0].goal_id, 7, "the same goal again");
        let mut reached = false;
        for tick in 1..=1100 {
            interp.step(Some(&sample(tick)), batch.as_slice());
            batch.fill(&goals, GoalBatch::CAPACITY).unwrap();
            while let Some(s) = interp.pop_status() {
                reached |= s.goal_state() == GoalState::Reached;
                statuses.send(&s).unwrap();
            }
        }
        assert!(
            reached,
            "the interpolator reaches the goal within its 1000 ticks"
        );
        let (outcome, seen) = client.join().unwrap().expect("the goal is reached");
        assert_eq!(outcome, GoalOutcome::Reached { tick: 1001 });
        assert!(
            seen.iter()
                .all(|s| GoalReason::from_u16(s.reason) != GoalReason::NoSampleYet),
            "the refusal the client answered itself is not passed on"
        );
        assert_eq!(seen.last().unwrap().goal_state(), GoalState::Reached);
    }
}
