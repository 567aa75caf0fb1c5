//! The goal client: sends a trajectory goal to a running stack and follows its statuses,
//! renewing its lease while it waits and cancelling it when interrupted.

use std::time::Duration;

use tactus_ipc::bus::{GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    Bus, GoalKind, GoalState, GoalStatus, JointSample, Pub, Sub, TrajectoryGoal, arm_bits,
};

use crate::driver::wait_for;
use crate::os;
use crate::stack::StackError;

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
    /// SIGINT/SIGTERM the goal is cancelled, stopping the arm at once.
    pub fn follow(
        &self,
        goal: &TrajectoryGoal,
        arrival_s: f64,
        timeout: Duration,
        mut on_status: impl FnMut(&GoalStatus),
    ) -> Result<GoalOutcome, StackError> {
        let id = goal.goal_id;
        let mut answered = false;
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
                return Err(StackError::NotRunning(format!(
                    "no final status for goal {id} within {timeout:?} after its arrival time"
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}
