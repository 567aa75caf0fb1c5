//! The last check before a command leaves for real hardware. The interpolator already keeps
//! every command inside the limits; this guard does not trust it. It holds the newest
//! measurement and the robot's health, and passes a command for an arm only when
//!
//! - a fresh state has arrived and the robot is enabled, not e-stopped, not in error;
//! - the first command (of a run, and after any refusal or fault) is the measured position
//!   (within [`FIRST_COMMAND_RAD`]): no jump on connect or on recovery; after a gap of more
//!   than [`MAX_COMMAND_GAP_TICKS`] in the commands' ticks (a stall, while the robot held)
//!   the measured position or the last command, where the robot held: no jump after a stall;
//! - every joint is inside its position limits and within `max_step_rad` of its measured
//!   angle, and moves within the velocity and acceleration limits from the commands before
//!   (differences over the commands' ticks, so wall-clock jitter does not count).
//!
//! The ROS backend checks its commands with a [`CommandGuard`]; the robot process checks what
//! it passes to any backend, the simulator's included, with a [`RobotGuard`].
//!
//! Pure: no I/O, no allocation on the pass path (a refusal formats its message).

use tactus_ipc::robot::{BackendError, RobotCommand, RobotState};
use tactus_ipc::{
    ARM_JOINTS, ArmLimits, JOINT_SUFFIXES, JointCommand, MAX_COMMAND_GAP_TICKS, MESSAGE_VERSION,
    NUM_JOINTS, Side, TICK_S, Tick, fault,
};

/// How far the first command may be from the measured position \[rad\]: sensor noise and
/// the motion during one state's age, nothing more.
pub const FIRST_COMMAND_RAD: f64 = 0.02;
/// Slack on the velocity and acceleration limits for rounding in the interpolator.
const LIMIT_SLACK: f64 = 1.02;

#[derive(Debug, Clone, Copy, Default)]
struct Sent {
    tick: Tick,
    position: [f64; ARM_JOINTS],
    /// The velocity into `position` (none for the first command after a reset): the mean
    /// over the `span` ticks before it, so it is the velocity at their midpoint.
    velocity: Option<[f64; ARM_JOINTS]>,
    span: u64,
}

/// The command guard of both arms.
#[derive(Debug, Clone)]
pub struct CommandGuard {
    limits: [ArmLimits; 2],
    max_step_rad: f64,
    max_age_ns: u64,
    measured: Option<([f64; NUM_JOINTS], u64)>,
    health: Option<u32>,
    sent: [Option<Sent>; 2],
}

impl CommandGuard {
    /// A guard that has seen no state: it passes nothing yet.
    pub fn new(limits: [ArmLimits; 2], max_step_rad: f64, max_age_ns: u64) -> CommandGuard {
        CommandGuard {
            limits,
            max_step_rad,
            max_age_ns,
            measured: None,
            health: None,
            sent: [None, None],
        }
    }

    /// A joint state arrived at `arrived_ns` (monotonic).
    pub fn measured(&mut self, position: &[f64; NUM_JOINTS], arrived_ns: u64) {
        self.measured = Some((*position, arrived_ns));
    }

    /// The robot's health changed ([`fault::ROBOT_DISABLED`] and friends; 0 healthy). Any
    /// fault ends the current run of commands: the next one must start at the measurement.
    pub fn health(&mut self, faults: u32) {
        if faults != 0 {
            self.sent = [None, None];
        }
        self.health = Some(faults);
    }

    /// Forgets the commands sent (the robot held meanwhile): the next must start at the
    /// measurement.
    pub fn reset(&mut self, side: Side) {
        self.sent[side.index()] = None;
    }

    /// Whether nothing may be commanded now, and why.
    pub fn not_ready(&self, now_ns: u64) -> Option<String> {
        let Some((_, at)) = self.measured else {
            return Some("no joint state from the robot yet".into());
        };
        match self.health {
            None => return Some("no /robot/state from the robot yet".into()),
            Some(f) if f != 0 => return Some(fault::describe(f)),
            Some(_) => {}
        }
        let age = now_ns.saturating_sub(at);
        (age > self.max_age_ns).then(|| {
            format!(
                "newest joint state is {:.1} ms old (bound {:.1} ms)",
                age as f64 / 1e6,
                self.max_age_ns as f64 / 1e6
            )
        })
    }

    /// Checks one arm's command computed for `tick`; on success it counts as sent.
    pub fn check(
        &mut self,
        side: Side,
        tick: Tick,
        target: &[f64; ARM_JOINTS],
        now_ns: u64,
    ) -> Result<(), BackendError> {
        let refuse = |guard: &mut CommandGuard, detail: String| {
            guard.sent[side.index()] = None;
            Err(BackendError::Unsafe { side, detail })
        };
        if let Some(why) = self.not_ready(now_ns) {
            self.sent[side.index()] = None;
            return Err(BackendError::NotReady(why));
        }
        let (measured, _) = self.measured.expect("checked by not_ready");
        let limits = self.limits[side.index()];
        let o = side.joint_offset();
        // After a gap the robot held the arm: the command is the first of a new run, near
        // the measurement, and its velocity owes nothing to the one before the gap.
        let last = self.sent[side.index()];
        let previous = last.filter(|p| tick.0.saturating_sub(p.tick.0) <= MAX_COMMAND_GAP_TICKS);
        // Where the robot held after a gap: the last command, which a measurement that is
        // a state old may not show yet (a fast wrist moves 0.04 rad in 10 ms).
        let held = last.filter(|_| previous.is_none()).map(|p| p.position);
        let step_bound = if previous.is_some() {
            self.max_step_rad
        } else {
            FIRST_COMMAND_RAD
        };
        for j in 0..ARM_JOINTS {
            let name = JOINT_SUFFIXES[j];
            let q = target[j];
            if !q.is_finite() {
                return refuse(self, format!("{name} target is {q}"));
            }
            if q < limits.lower[j] || q > limits.upper[j] {
                return refuse(
                    self,
                    format!(
                        "{name} target {q:.4} rad is outside [{:.4}, {:.4}]",
                        limits.lower[j], limits.upper[j]
                    ),
                );
            }
            let step = (q - measured[o + j]).abs();
            let near_held = held.is_some_and(|h| (q - h[j]).abs() <= FIRST_COMMAND_RAD);
            if step > step_bound && !near_held {
                let what = if previous.is_some() {
                    "step bound"
                } else {
                    "first command bound"
                };
                return refuse(
                    self,
                    format!(
                        "{name} target {q:.4} rad is {step:.4} rad from the measured {:.4} rad ({what} {step_bound} rad)",
                        measured[o + j]
                    ),
                );
            }
        }
        let mut velocity = None;
        if let Some(prev) = previous {
            let ticks = tick.0.saturating_sub(prev.tick.0);
            if ticks == 0 {
                // The same command again (the loop had nothing newer): nothing moves.
                return if *target == prev.position {
                    Ok(())
                } else {
                    refuse(
                        self,
                        format!("a second, different command for tick {}", tick.0),
                    )
                };
            }
            let dt = ticks as f64 * TICK_S;
            let v: [f64; ARM_JOINTS] = std::array::from_fn(|j| (target[j] - prev.position[j]) / dt);
            for j in 0..ARM_JOINTS {
                let vmax = limits.velocity[j] * LIMIT_SLACK;
                if v[j].abs() > vmax {
                    return refuse(
                        self,
                        format!(
                            "{} would move at {:.3} rad/s (limit {:.3})",
                            JOINT_SUFFIXES[j], v[j], limits.velocity[j]
                        ),
                    );
                }
                if let Some(pv) = prev.velocity {
                    // Both velocities are means over their spans, so they belong to the
                    // spans' midpoints: half of each apart. (A tick the loop skipped makes a
                    // span of 2; taking it as 1 would overstate the acceleration by half.)
                    let between = (ticks + prev.span) as f64 / 2.0 * TICK_S;
                    let a = (v[j] - pv[j]) / between;
                    if a.abs() > limits.acceleration[j] * LIMIT_SLACK + 1e-6 / between {
                        return refuse(
                            self,
                            format!(
                                "{} would accelerate at {:.1} rad/s² (limit {:.1})",
                                JOINT_SUFFIXES[j], a, limits.acceleration[j]
                            ),
                        );
                    }
                }
            }
            velocity = Some(v);
        }
        let span = previous.map_or(0, |p| tick.0.saturating_sub(p.tick.0));
        self.sent[side.index()] = Some(Sent {
            tick,
            position: *target,
            velocity,
            span,
        });
        Ok(())
    }
}

/// The robot process's own check of every command before its backend gets it, whatever the
/// backend: a robot that does not trust its commander. A [`CommandGuard`] fed with the
/// backend's state each tick; an arm whose command it refuses is not commanded (the robot
/// holds it), and the next state carries [`fault::COMMAND_REFUSED`], so the interpolator
/// stops and starts again from where the arm is. The state's age is the backend's business
/// (it reports [`fault::STATE_OLD`]), so this guard checks positions and their motion only.
#[derive(Debug, Clone)]
pub struct RobotGuard {
    guard: CommandGuard,
    refused_since_state: bool,
    refusals: u64,
    /// The sender of the commands so far ([`tactus_ipc::Pub::id`] of the interpolator).
    commander: Option<u128>,
}

impl RobotGuard {
    /// A guard within `limits` (left, right), a command at most `max_step_rad` from the
    /// measured position.
    pub fn new(limits: [ArmLimits; 2], max_step_rad: f64) -> RobotGuard {
        RobotGuard {
            guard: CommandGuard::new(limits, max_step_rad, u64::MAX),
            refused_since_state: false,
            refusals: 0,
            commander: None,
        }
    }

    /// The command message `cmd` from `sender`, checked as [`RobotGuard::filter`] does, and
    /// before that: a message of another protocol version is refused whole, and a command
    /// from a new sender (a restarted interpolator, say) starts a new run, so its first
    /// command must be at the measured position whatever the one before had commanded.
    pub fn filter_message(
        &mut self,
        cmd: &JointCommand,
        sender: u128,
    ) -> (RobotCommand, Option<BackendError>) {
        if cmd.version != MESSAGE_VERSION {
            self.refused_since_state = true;
            self.refusals += 1;
            let why = format!(
                "a command of message version {} (this robot speaks {MESSAGE_VERSION})",
                cmd.version
            );
            let mut nothing = RobotCommand::from_message(cmd);
            nothing.arms = [None, None];
            nothing.grippers = [None, None];
            return (nothing, Some(BackendError::Malformed(why)));
        }
        if self.commander != Some(sender) {
            if self.commander.is_some() {
                for side in Side::BOTH {
                    self.guard.reset(side);
                }
            }
            self.commander = Some(sender);
        }
        self.filter(&RobotCommand::from_message(cmd))
    }

    /// The backend's newest state, before it is published: the guard measures against it,
    /// and marks it [`fault::COMMAND_REFUSED`] if a command was refused since the last one.
    pub fn observe(&mut self, state: &mut RobotState) {
        self.guard.measured(&state.position, 0);
        self.guard.health(state.faults & fault::BLOCKS_COMMANDS);
        if std::mem::take(&mut self.refused_since_state) {
            state.faults |= fault::COMMAND_REFUSED;
        }
    }

    /// `command` without the arms the guard refuses (their grippers pass), and why the first
    /// was refused. An arm refused as unsafe counts ([`RobotGuard::refusals`]); one refused
    /// because the robot cannot be commanded now (disabled, e-stop) does not.
    pub fn filter(&mut self, command: &RobotCommand) -> (RobotCommand, Option<BackendError>) {
        let mut passed = *command;
        let mut first = None;
        for side in Side::BOTH {
            let Some(arm) = &command.arms[side.index()] else {
                continue;
            };
            if let Err(e) = self.guard.check(side, command.tick, &arm.position, 0) {
                if matches!(e, BackendError::Unsafe { .. }) {
                    self.refused_since_state = true;
                    self.refusals += 1;
                }
                passed.arms[side.index()] = None;
                first.get_or_insert(e);
            }
        }
        (passed, first)
    }

    /// Arm commands refused as unsafe so far.
    pub fn refusals(&self) -> u64 {
        self.refusals
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MAX_AGE: u64 = 30_000_000;

    fn limits() -> ArmLimits {
        ArmLimits {
            lower: [-1.5; 7],
            upper: [1.5; 7],
            velocity: [2.0; 7],
            acceleration: [10.0; 7],
            jerk: [100.0; 7],
        }
    }

    fn ready_guard(at: [f64; NUM_JOINTS]) -> CommandGuard {
        let mut g = CommandGuard::new([limits(); 2], 0.25, MAX_AGE);
        g.measured(&at, 1_000);
        g.health(0);
        g
    }

    #[test]
    fn nothing_passes_before_a_fresh_state_and_a_healthy_robot() {
        let mut g = CommandGuard::new([limits(); 2], 0.25, MAX_AGE);
        let zero = [0.0; 7];
        let err = g.check(Side::Left, Tick(1), &zero, 0).unwrap_err();
        assert!(err.to_string().contains("no joint state"), "{err}");
        g.measured(&[0.0; NUM_JOINTS], 1_000);
        let err = g.check(Side::Left, Tick(1), &zero, 2_000).unwrap_err();
        assert!(err.to_string().contains("/robot/state"), "{err}");
        g.health(fault::ROBOT_ESTOP);
        let err = g.check(Side::Left, Tick(1), &zero, 2_000).unwrap_err();
        assert!(err.to_string().contains("e-stop"), "{err}");
        g.health(0);
        g.check(Side::Left, Tick(1), &zero, 2_000).unwrap();
        let err = g
            .check(Side::Left, Tick(2), &zero, 1_000 + MAX_AGE + 1)
            .unwrap_err();
        assert!(err.to_string().contains("ms old"), "{err}");
    }

    #[test]
    fn the_first_command_is_the_measured_position() {
        let mut g = ready_guard([0.3; NUM_JOINTS]);
        let err = g.check(Side::Right, Tick(5), &[0.4; 7], 2_000).unwrap_err();
        assert!(err.to_string().contains("first command bound"), "{err}");
        g.check(Side::Right, Tick(5), &[0.305; 7], 2_000).unwrap();
        // Then the usual step bound applies, and the velocity limit: 1.9 rad/s is allowed.
        g.check(Side::Right, Tick(6), &[0.3069; 7], 3_000).unwrap();
        // A fault ends the run: the next command must start at the measurement again.
        g.health(fault::ROBOT_DISABLED);
        g.health(0);
        let err = g
            .check(Side::Right, Tick(7), &[0.33; 7], 4_000)
            .unwrap_err();
        assert!(err.to_string().contains("first command bound"), "{err}");
    }

    #[test]
    fn after_a_gap_in_the_ticks_the_next_command_starts_a_new_run_at_the_measurement() {
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        // Moving at 1.5 rad/s on s0.
        for t in 1..=4u64 {
            let q: [f64; 7] = std::array::from_fn(|j| if j == 0 { 0.0015 * t as f64 } else { 0.0 });
            g.check(Side::Left, Tick(t), &q, 2_000).unwrap();
        }
        // The commander stalled; the robot held at 0.006 (measured). The command after the
        // gap goes on from there at the same speed: over the gap's ticks that reads as a
        // sudden slow-down, but the robot already stood still: it is a new run.
        let mut held = [0.0; NUM_JOINTS];
        held[0] = 0.006;
        g.measured(&held, 3_000);
        let mut q = [0.0; 7];
        q[0] = 0.0075;
        let gap = 4 + MAX_COMMAND_GAP_TICKS + 1;
        g.check(Side::Left, Tick(gap), &q, 3_000).unwrap();
        // Near where it held, while the measurement (a state old) still lags 0.05 rad: passes.
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        let mut q = [0.0; 7];
        g.check(Side::Left, Tick(1), &q, 2_000).unwrap();
        q[0] = 0.002;
        g.check(Side::Left, Tick(2), &q, 2_000).unwrap();
        g.measured(&[-0.05; NUM_JOINTS], 3_000);
        q[0] = 0.003;
        let err = g.check(Side::Left, Tick(3), &q, 3_000).unwrap_err();
        assert!(
            err.to_string().contains("accelerate"),
            "no gap: checked as a run, {err}"
        );
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        g.check(Side::Left, Tick(1), &[0.0; 7], 2_000).unwrap();
        g.measured(&[-0.05; NUM_JOINTS], 3_000);
        g.check(Side::Left, Tick(20), &[0.001; 7], 3_000).unwrap();
        // A far command after a gap is refused by the first-command bound, not passed.
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        g.check(Side::Left, Tick(1), &[0.0; 7], 2_000).unwrap();
        let mut far = [0.0; 7];
        far[1] = 0.1;
        let err = g.check(Side::Left, Tick(300), &far, 2_000).unwrap_err();
        assert!(err.to_string().contains("first command bound"), "{err}");
        // Within the gap bound the run goes on, checked against the command before.
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        g.check(Side::Left, Tick(1), &[0.0; 7], 2_000).unwrap();
        g.check(Side::Left, Tick(2), &[0.0; 7], 2_000).unwrap();
        let mut on = [0.0; 7];
        on[0] = 0.0015 * MAX_COMMAND_GAP_TICKS as f64;
        let err = g
            .check(Side::Left, Tick(2 + MAX_COMMAND_GAP_TICKS), &on, 2_000)
            .unwrap_err();
        assert!(err.to_string().contains("accelerate"), "{err}");
    }

    #[test]
    fn a_jump_a_limit_or_a_too_fast_move_is_refused() {
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        g.check(Side::Left, Tick(1), &[0.0; 7], 2_000).unwrap();
        let mut fast = [0.0; 7];
        fast[2] = 0.0025; // 2.5 rad/s over one tick
        let err = g.check(Side::Left, Tick(2), &fast, 2_000).unwrap_err();
        assert!(err.to_string().contains("e0 would move at 2.500"), "{err}");
        // After a refusal the run starts over at the measurement.
        g.check(Side::Left, Tick(3), &[0.0; 7], 2_000).unwrap();
        let mut step = [0.0; 7];
        step[0] = 0.0015;
        g.check(Side::Left, Tick(4), &step, 2_000).unwrap();
        let mut on = step;
        on[0] = 0.003;
        g.check(Side::Left, Tick(5), &on, 2_000).unwrap();
        // From 1.5 rad/s to 0 in one tick: 1500 rad/s².
        let err = g.check(Side::Left, Tick(6), &on, 2_000).unwrap_err();
        assert!(err.to_string().contains("accelerate"), "{err}");
        let mut g = ready_guard([1.45; NUM_JOINTS]);
        let err = g.check(Side::Left, Tick(1), &[1.51; 7], 2_000).unwrap_err();
        assert!(err.to_string().contains("outside"), "{err}");
        // Far from the measurement mid-run: the step bound.
        let mut g = ready_guard([0.0; NUM_JOINTS]);
        g.check(Side::Left, Tick(1), &[0.0; 7], 2_000).unwrap();
        g.measured(&[-0.3; NUM_JOINTS], 2_500);
        let err = g.check(Side::Left, Tick(2), &[0.0; 7], 3_000).unwrap_err();
        assert!(err.to_string().contains("step bound"), "{err}");
    }

    proptest! {
        /// Whatever is asked, what passes is never a jump: within the limits, within the
        /// step bound of the measurement, and no faster than the velocity limit.
        #[test]
        fn what_passes_is_never_a_jump(
            targets in proptest::collection::vec(proptest::array::uniform7(-2.0f64..2.0), 1..40),
            ticks in proptest::collection::vec(1u64..3, 40),
        ) {
            let measured = [0.1; NUM_JOINTS];
            let mut g = ready_guard(measured);
            let mut tick = 0;
            let mut last: Option<(u64, [f64; 7])> = None;
            for (i, t) in targets.iter().enumerate() {
                tick += ticks[i];
                // Small moves near the measurement, so some pass.
                let target: [f64; 7] = std::array::from_fn(|j| 0.1 + t[j] * 0.001);
                if g.check(Side::Left, Tick(tick), &target, 2_000).is_ok() {
                    for j in 0..7 {
                        prop_assert!((target[j] - measured[j]).abs() <= 0.25);
                        if let Some((lt, lp)) = last {
                            let v = (target[j] - lp[j]).abs() / ((tick - lt) as f64 * TICK_S);
                            prop_assert!(v <= 2.0 * LIMIT_SLACK + 1e-9, "{v}");
                        } else {
                            prop_assert!((target[j] - measured[j]).abs() <= FIRST_COMMAND_RAD);
                        }
                    }
                    last = Some((tick, target));
                } else {
                    last = None;
                }
            }
        }
    }

    fn robot_state(position: [f64; NUM_JOINTS]) -> RobotState {
        RobotState {
            tick: Tick(0),
            position,
            velocity: [0.0; NUM_JOINTS],
            effort: [0.0; NUM_JOINTS],
            gripper: [0.0; 2],
            mode: [tactus_ipc::ArmMode::Position; 2],
            holding: [false; 2],
            measured_ns: 0,
            faults: 0,
        }
    }

    fn both(tick: u64, left: [f64; 7], right: [f64; 7]) -> RobotCommand {
        use tactus_ipc::robot::ArmCommand;
        RobotCommand {
            tick: Tick(tick),
            arms: [Some(ArmCommand::hold(left)), Some(ArmCommand::hold(right))],
            grippers: [Some(40.0), None],
        }
    }

    #[test]
    fn the_robot_process_holds_an_arm_whose_command_jumps_and_says_so_in_the_next_state() {
        let mut g = RobotGuard::new([limits(); 2], 0.25);
        let mut state = robot_state([0.0; NUM_JOINTS]);
        let (passed, why) = g.filter(&both(1, [0.0; 7], [0.0; 7]));
        assert!(
            passed.arms.iter().all(Option::is_none),
            "nothing before a state"
        );
        assert!(why.unwrap().to_string().contains("no joint state"));
        g.observe(&mut state);
        assert_eq!(state.faults, 0);
        for t in 1..=3 {
            let (passed, why) = g.filter(&both(t, [0.0; 7], [0.0; 7]));
            assert!(why.is_none() && passed.arms.iter().all(Option::is_some));
        }
        // A stalled interpolator of old resumes 300 ticks on, its left arm far ahead along
        // the trajectory: that arm is held, the right one (where it was) passes, the gripper
        // too, and the next state says a command was refused.
        let mut far = [0.0; 7];
        far[1] = 0.3;
        let (passed, why) = g.filter(&both(303, far, [0.0; 7]));
        assert!(passed.arms[0].is_none() && passed.arms[1].is_some());
        assert_eq!(passed.grippers[0], Some(40.0));
        assert!(matches!(
            why,
            Some(BackendError::Unsafe {
                side: Side::Left,
                ..
            })
        ));
        assert_eq!(g.refusals(), 1);
        g.observe(&mut state);
        assert_eq!(state.faults, fault::COMMAND_REFUSED);
        let mut next = robot_state([0.0; NUM_JOINTS]);
        g.observe(&mut next);
        assert_eq!(next.faults, 0, "said once");
        // The interpolator starts again from where the arm is: that passes.
        let (_, why) = g.filter(&both(310, [0.0; 7], [0.0; 7]));
        assert!(why.is_none());
        // A disabled robot: nothing passes, and it is not counted as unsafe.
        let mut disabled = robot_state([0.0; NUM_JOINTS]);
        disabled.faults = fault::ROBOT_DISABLED;
        g.observe(&mut disabled);
        let (passed, why) = g.filter(&both(311, [0.0; 7], [0.0; 7]));
        assert!(passed.arms.iter().all(Option::is_none));
        assert!(why.unwrap().to_string().contains("disabled"));
        assert_eq!(g.refusals(), 1);
    }

    /// A command message at tick `t` driving the left arm to `q`, the right one at 0.
    fn message(t: u64, left: [f64; 7]) -> JointCommand {
        let mut m = JointCommand {
            arms: tactus_ipc::arm_bits::BOTH,
            ..JointCommand::default()
        };
        m.stamp.tick = t;
        m.position[..7].copy_from_slice(&left);
        m
    }

    #[test]
    fn a_command_of_another_version_or_a_new_sender_far_from_the_arm_is_refused() {
        let mut g = RobotGuard::new([limits(); 2], 0.25);
        let mut state = robot_state([0.0; NUM_JOINTS]);
        g.observe(&mut state);
        // Sender 1 moves the left arm smoothly away (within its limits: the measurement lags
        // a moving arm, so its run goes on from its own commands).
        let mut q = [0.0; 7];
        for t in 1..=100 {
            q[0] = 0.5 * (t as f64 * TICK_S).powi(2) * 9.0;
            let (passed, why) = g.filter_message(&message(t, q), 1);
            assert!(
                why.is_none() && passed.arms[0].is_some(),
                "tick {t}: {why:?}"
            );
        }
        assert!(q[0] > FIRST_COMMAND_RAD, "{q:?}");
        // The same run from another sender (a second commander, or a restarted interpolator
        // picking up where the old one was) is a new run: it must start at the arm.
        let (passed, why) = g.filter_message(&message(101, q), 2);
        assert!(passed.arms[0].is_none(), "{why:?}");
        assert!(matches!(why, Some(BackendError::Unsafe { .. })), "{why:?}");
        let (passed, why) = g.filter_message(&message(102, [0.0; 7]), 2);
        assert!(why.is_none() && passed.arms[0].is_some(), "{why:?}");
        // Another protocol version: nothing of it passes, not even the grippers.
        let mut other = message(103, [0.0; 7]);
        other.version = MESSAGE_VERSION + 1;
        other.grippers = tactus_ipc::arm_bits::LEFT;
        let (passed, why) = g.filter_message(&other, 2);
        assert!(passed.arms.iter().all(Option::is_none));
        assert!(passed.grippers.iter().all(Option::is_none));
        assert!(why.unwrap().to_string().contains("version"));
        assert_eq!(g.refusals(), 2);
        g.observe(&mut state);
        assert_eq!(state.faults, fault::COMMAND_REFUSED);
    }
}

#[cfg(test)]
mod with_the_interpolator {
    use super::*;
    use tactus_ipc::{JointSample, TrajectoryGoal};
    use tactus_rt::{InterpConfig, Interpolator};
    use tactus_sim::poses::named_pose;
    use tactus_sim::{BaxterModel, NEUTRAL, RobotConfig};

    // The robot's sample of tick `t`: the arms at `q` (perfect tracking).
    use crate::test_samples::sample as sample_at;

    /// The guard's verdict on the left arm of `cmd`, sent at tick `t`: it must pass.
    fn check_left(guard: &mut CommandGuard, cmd: &tactus_ipc::JointCommand, t: u64) {
        let target: [f64; 7] = std::array::from_fn(|j| cmd.position[j]);
        guard
            .check(
                Side::Left,
                Tick(cmd.stamp.tick),
                &target,
                1_000_000 + t * 1_000_000,
            )
            .unwrap_or_else(|e| panic!("tick {t}: {e}"));
    }

    /// The built-in Baxter's interpolator, and a guard of its limits for a healthy robot.
    fn baxter_interp_and_guard() -> (Box<Interpolator>, CommandGuard) {
        let limits = BaxterModel::builtin().arm_limits(&RobotConfig::default());
        let mut guard = CommandGuard::new(limits, 0.25, 30_000_000);
        guard.health(0);
        (Interpolator::new(InterpConfig::new(limits)), guard)
    }

    /// Everything the interpolator sends for a fast move passes, although the loop skips
    /// commands now and then and the states arrive at 100 Hz: the guard must never stop a
    /// good motion (a refusal holds the arm mid-move).
    #[test]
    fn the_guard_passes_every_command_of_a_fast_move_with_skipped_ticks() {
        let (mut interp, mut guard) = baxter_interp_and_guard();
        let mut q: [f64; NUM_JOINTS] = std::array::from_fn(|i| NEUTRAL[i % 7]);
        let up = named_pose("arms-up", Side::Left).unwrap();
        let goals = [TrajectoryGoal::target(1, Side::Left, up, 700)];
        let mut passed = 0;
        for t in 0..2000u64 {
            let sample = sample_at(t, q);
            let cmd = interp
                .step(Some(&sample), if t == 0 { &goals } else { &[] })
                .unwrap();
            // Perfect tracking, measured at 100 Hz.
            if t % 10 == 0 {
                guard.measured(&q, 1_000_000 + t * 1_000_000);
            }
            // The loop misses a command now and then.
            if t % 7 != 3 {
                check_left(&mut guard, &cmd, t);
                passed += 1;
            }
            q = cmd.position;
        }
        assert!(passed > 1500);
        let reached: [f64; 7] = std::array::from_fn(|j| q[j]);
        assert!((0..7).all(|j| (reached[j] - up[j]).abs() < 1e-6));
    }

    /// A replay's schedule (`tactus replay --stack`): a slow smooth path as timed waypoint
    /// goals of 64 points every 200 ms, each renewed half-way by the next goal, and a gripper
    /// goal on the way; the interpolator's loop now and then skips a tick (its clock jumps)
    /// or gets a sample a tick late (its clock stays), also on the ticks goals arrive. Every
    /// command the interpolator sends passes the guard. (Replaying over ROS on a loaded
    /// machine once had a goal taken on such a tick refused: "s0 would accelerate at
    /// -15.5 rad/s²".)
    #[test]
    fn the_guard_passes_every_command_of_a_renewed_waypoint_replay_on_an_uneven_clock() {
        use tactus_ipc::{GoalKind, GoalWaypoint, MAX_WAYPOINTS, arm_bits};
        let (mut interp, mut guard) = baxter_interp_and_guard();
        let path = |t: u64| -> [f64; NUM_JOINTS] {
            let phase = t as f64 / 6000.0 * std::f64::consts::TAU;
            std::array::from_fn(|i| {
                let k = i as f64;
                NEUTRAL[i % 7] + 0.3 * ((phase + k).sin() - k.sin())
            })
        };
        let (step, t0) = (200u64, 10u64);
        let renew = step * (MAX_WAYPOINTS as u64 / 2);
        let mut q = path(0);
        let mut next_chunk = 0;
        let mut id = 0;
        let (mut jumps, mut stays, mut checked) = (0, 0, 0);
        for t in 0..30_000u64 {
            let mut goals = Vec::new();
            if t >= t0 && t - t0 >= next_chunk {
                id += 1;
                let mut g = TrajectoryGoal::empty(GoalKind::Waypoints, id);
                g.arms = arm_bits::of(Side::Left);
                let first = ((t - t0) / step + 1) * step;
                for k in 0..MAX_WAYPOINTS {
                    let at = first + k as u64 * step;
                    g.waypoints[k] = GoalWaypoint {
                        tick: t0 + at,
                        position: path(at),
                    };
                }
                g.waypoint_count = MAX_WAYPOINTS as u32;
                goals.push(g);
                next_chunk = (t - t0) + renew;
            }
            if t == 5_000 {
                id += 1;
                let mut g = TrajectoryGoal::empty(GoalKind::Gripper, id);
                g.arms = arm_bits::of(Side::Left);
                g.target[0][0] = 0.0;
                g.apply_tick = t + 200;
                goals.push(g);
            }
            if t == 16_000 {
                // A goal of another shape on a tick whose clock stays (below): a second,
                // different command for the same tick would be refused.
                id += 1;
                // It ends on the path at the next renewal (19 210), which the arm goes on from.
                let to: [f64; 7] = std::array::from_fn(|j| path(3 * renew)[j]);
                goals.push(TrajectoryGoal::target(id, Side::Left, to, t0 + 3 * renew));
            }
            // Renewal m comes at t0 + m·renew: odd ones on a tick whose clock jumps,
            // even ones on a tick whose clock stays.
            let renewal =
                |t: u64| (t > t0 && (t - t0).is_multiple_of(renew)).then(|| (t - t0) / renew);
            if renewal(t + 1).is_some_and(|m| m % 2 == 1) || t % 97 == 50 {
                jumps += 1;
                continue; // the loop never ran for this tick
            }
            let mut steps: Vec<Option<JointSample>> = vec![Some(sample_at(t, q))];
            let on_renewal = renewal(t).is_some_and(|m| m.is_multiple_of(2));
            if on_renewal || t % 131 == 70 || t == 16_000 {
                steps.insert(0, None); // counted without a sample, then the sample comes late
                stays += 1;
            }
            let last = steps.len() - 1;
            for (k, sample) in steps.iter().enumerate() {
                let given = if k == last { goals.as_slice() } else { &[] };
                let Some(cmd) = interp.step(sample.as_ref(), given) else {
                    continue;
                };
                if t % 10 == 0 {
                    guard.measured(&q, 1_000_000 + t * 1_000_000);
                }
                check_left(&mut guard, &cmd, t);
                checked += 1;
                q = cmd.position;
            }
        }
        assert!(
            jumps > 200 && stays > 200 && checked > 29_000,
            "{jumps} {stays} {checked}"
        );
        let d: f64 = (0..7)
            .map(|j| (q[j] - path(30_000 - t0)[j]).abs())
            .fold(0.0, f64::max);
        assert!(d < 0.05, "the arm follows the path: {d} rad off at the end");
    }

    /// Random command messages — any version, arms and grippers, positions near the arm or
    /// anywhere (NaN and infinities included), any velocities, from three senders — to the
    /// robot process's guard and then the simulator, as the robot role passes them: nothing
    /// panics, and the simulated arm stays finite, inside its limits, and moves no faster
    /// than its velocity limit.
    mod random_commands {
        use super::*;
        use proptest::prelude::*;
        use tactus_ipc::robot::RobotBackend;
        use tactus_sim::SimBaxter;

        fn value() -> impl Strategy<Value = f64> {
            prop_oneof![
                4 => -0.02f64..0.02,
                1 => any::<f64>(),
                1 => prop::sample::select(vec![f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300]),
            ]
        }

        fn message() -> impl Strategy<Value = (u128, JointCommand)> {
            (
                0u128..3,
                prop_oneof![4 => Just(MESSAGE_VERSION), 1 => any::<u16>()],
                any::<u8>(),
                any::<u8>(),
                0u64..4,
                prop::collection::vec(value(), 14),
                prop::collection::vec(value(), 14),
                prop::array::uniform2(prop_oneof![0.0f64..100.0, any::<f64>()]),
            )
                .prop_map(|(sender, version, arms, grippers, dt, dq, v, gripper)| {
                    let mut c = JointCommand {
                        version,
                        arms,
                        grippers,
                        gripper,
                        ..JointCommand::default()
                    };
                    c.stamp.tick = dt; // an offset from the robot's tick, set when sent
                    for i in 0..NUM_JOINTS {
                        c.position[i] = tactus_sim::NEUTRAL[i % 7] + dq[i];
                        c.velocity[i] = v[i];
                    }
                    (sender, c)
                })
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

            #[test]
            fn random_commands_never_make_the_simulated_arm_jump(
                messages in prop::collection::vec(message(), 1..80),
            ) {
                let model = tactus_sim::BaxterModel::builtin();
                let limits = model.arm_limits(&tactus_sim::RobotConfig::default());
                let mut sim = SimBaxter::new(model.clone(), tactus_sim::RobotConfig::default(), 1);
                let mut guard = RobotGuard::new(limits, 0.25);
                let mut state = sim.read_state().unwrap();
                guard.observe(&mut state);
                for (sender, mut cmd) in messages {
                    cmd.stamp.tick += sim.tick().0;
                    let (passed, _) = guard.filter_message(&cmd, sender);
                    let _ = sim.send_command(&passed);
                    let before = sim.read_state().unwrap();
                    sim.advance_to(Tick(sim.tick().0 + 1)).unwrap();
                    let mut after = sim.read_state().unwrap();
                    guard.observe(&mut after);
                    for side in Side::BOTH {
                        let l = &limits[side.index()];
                        let o = side.joint_offset();
                        for j in 0..ARM_JOINTS {
                            let (q, q0) = (after.position[o + j], before.position[o + j]);
                            prop_assert!(q.is_finite() && after.velocity[o + j].is_finite());
                            // The sensed angle carries noise and quantisation: a little slack.
                            prop_assert!(q >= l.lower[j] - 0.01 && q <= l.upper[j] + 0.01);
                            prop_assert!(
                                (q - q0).abs() <= l.velocity[j] * TICK_S + 0.01,
                                "{}_{} moved {} rad in a tick",
                                side.name(),
                                JOINT_SUFFIXES[j],
                                q - q0
                            );
                        }
                    }
                    prop_assert!(after.gripper.iter().all(|g| g.is_finite()));
                }
            }
        }
    }
}
