//! What the fault campaign (`tactus chaos`) measures, from the stack's own messages: every
//! sample (as `tactus capture` reads them) and every command to the robot, with the intervals
//! in which faults were in force. Pure: fed messages and times, it only counts, so the
//! campaign's processes and the in-process fault model of the tests are judged alike.

use std::collections::VecDeque;

use crate::guard::FIRST_COMMAND_RAD;
use serde::Serialize;
use tactus_ipc::{
    ARM_JOINTS, ArmLimits, JointCommand, JointSample, MAX_COMMAND_GAP_TICKS, Side, TICK_S,
    arm_bits, fault,
};

/// Slack on the limits for rounding (the interpolator's own tests use the same order).
const LIMIT_SLACK: f64 = 1.02;
/// How long after a fault ends the stack counts as recovering \[ns\]: samples lost then are
/// the fault's (a restarted process needs its start-up).
pub const RECOVERY_NS: u64 = 2_000_000_000;
/// A pause of the observer itself longer than this \[ns\] may have lost commands (the topic
/// buffers 64): the step across it is not judged.
const OBSERVER_LAG_NS: u64 = 40_000_000;
/// How many violations are kept with their details.
const KEPT: usize = 20;
/// How many violations get a trace (with [`Observer::keep_traces`]), at least 100 ms apart.
const TRACED: usize = 4;

/// The campaign's figures (names as scripts read them).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Figures {
    /// Faults injected.
    pub faults: u64,
    /// Commands beyond a position, velocity or acceleration limit.
    pub limit_violations: u64,
    /// The largest change of a commanded joint from one command to the next the robot got
    /// (for a new run of commands: from the measured position, or from the command the robot
    /// held after a gap, as the robot's guard takes it) \[rad\].
    pub max_step_rad: f64,
    /// Command changes beyond their bound: the joint's velocity limit over the ticks between
    /// the commands, or [`FIRST_COMMAND_RAD`] from the arm for the first of a run.
    pub steps_beyond_bound: u64,
    /// The longest time from the last command to the robot holding the arm \[ms\].
    pub max_hold_ms: f64,
    /// Robot ticks missing from the samples outside faults and their recovery.
    pub lost_samples_outside_faults: u64,
    /// Robot ticks missing from the samples during faults (expected: a stopped sampler).
    pub lost_samples_in_faults: u64,
    /// The longest time from a restarted process's start to commands flowing again \[ms\].
    pub max_recovery_ms: f64,
    /// Samples and commands seen.
    pub samples: u64,
    /// Commands seen.
    pub commands: u64,
    /// Times the robot's ticks began again (a restarted robot).
    pub robot_restarts: u64,
    /// Command steps not judged because the observer itself paused.
    pub unobserved_steps: u64,
    /// The first violations, with what and when.
    pub violations: Vec<String>,
    /// With [`Observer::keep_traces`]: for the first violations, the messages before each
    /// (samples and commands, the violating joint's position and velocity), one per line.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces: Vec<String>,
}

/// A message the observer saw, for a trace.
#[derive(Debug, Clone, Copy)]
enum Seen {
    Sample(JointSample),
    Command(u128, JointCommand, u64),
}

/// A fault's interval on the monotonic clock \[ns\], and, for a restart, when the new process
/// started.
#[derive(Debug, Clone, Copy)]
pub struct FaultSpan {
    /// When the fault began.
    pub from_ns: u64,
    /// When it ended (the process continued or was started again).
    pub until_ns: u64,
    /// For a restarted process: its start.
    pub restarted_ns: Option<u64>,
    /// Whether the robot process was the one faulted (its own timing stopped with it).
    pub robot: bool,
    /// Whether the sampler was faulted (a stopped sampler shows the robot's states late: it
    /// takes the newest when it continues).
    pub sampler: bool,
    /// What the fault was ("SIGKILL", "SIGSTOP", "SIGTERM") and to which process, for the
    /// violations that follow it.
    pub what: (&'static str, &'static str),
}

/// The observer's state between messages.
pub struct Observer {
    limits: [ArmLimits; 2],
    figures: Figures,
    faults: Vec<FaultSpan>,
    last_sample: Option<JointSample>,
    /// The previous command and its sender, while the history is unbroken.
    last_command: Option<(u128, JointCommand)>,
    /// When the newest command was seen, and whether an arm held then.
    last_command_ns: Option<u64>,
    held: [bool; 2],
    /// Restarts whose recovery (commands again) is still to be seen.
    recovering: Vec<u64>,
    /// The newest messages, for traces (capacity 0: none kept), and when the last trace was
    /// taken.
    recent: VecDeque<Seen>,
    recent_len: usize,
    last_trace_ns: Option<u64>,
}

impl Observer {
    /// An observer judging commands against `limits` (left, right).
    pub fn new(limits: [ArmLimits; 2]) -> Observer {
        Observer {
            limits,
            figures: Figures::default(),
            faults: Vec::new(),
            last_sample: None,
            last_command: None,
            last_command_ns: None,
            held: [false; 2],
            recovering: Vec::new(),
            recent: VecDeque::new(),
            recent_len: 0,
            last_trace_ns: None,
        }
    }

    /// Keeps the last `messages` samples and commands, and with each of the first violations
    /// a trace of them ([`Figures::traces`]): what the stack did just before.
    pub fn keep_traces(&mut self, messages: usize) {
        self.recent_len = messages;
    }

    fn remember(&mut self, seen: Seen) {
        if self.recent_len == 0 {
            return;
        }
        if self.recent.len() == self.recent_len {
            self.recent.pop_front();
        }
        self.recent.push_back(seen);
    }

    /// The trace of joint `joint` (0..14) for a violation seen at `seen_ns`.
    fn trace(&mut self, what: &str, joint: usize, seen_ns: u64) {
        if self.recent_len == 0
            || self.figures.traces.len() >= TRACED
            || self
                .last_trace_ns
                .is_some_and(|t| seen_ns < t + 100_000_000)
        {
            return;
        }
        self.last_trace_ns = Some(seen_ns);
        let mut text = format!("{what}; {}:", tactus_ipc::joint_names()[joint]);
        if let Some(f) = self.faults.last() {
            text += &format!(
                "\n  after {} {} for {} ms",
                f.what.0,
                f.what.1,
                (f.until_ns - f.from_ns) / 1_000_000
            );
        }
        for seen in &self.recent {
            text += &match seen {
                Seen::Sample(s) => format!(
                    "\n  sample  tick {:>8} faults {:#06x} position {:+.5} velocity {:+.4}",
                    s.robot.tick, s.faults, s.position[joint], s.velocity[joint]
                ),
                Seen::Command(sender, c, ns) => format!(
                    "\n  command tick {:>8} from {:>4} position {:+.5} velocity {:+.4} seen {:.1} ms before",
                    c.stamp.tick,
                    sender % 10_000,
                    c.position[joint],
                    c.velocity[joint],
                    seen_ns.saturating_sub(*ns) as f64 / 1e6
                ),
            };
        }
        self.figures.traces.push(text);
    }

    /// Notes a fault (counted) with its interval.
    pub fn fault(&mut self, span: FaultSpan) {
        self.figures.faults += 1;
        if let Some(t) = span.restarted_ns {
            self.recovering.push(t);
        }
        self.faults.push(span);
    }

    /// The observer paused (it could not read for a while): commands may have been lost, so
    /// the next step is not judged.
    pub fn lagged(&mut self) {
        if self.last_command.take().is_some() {
            self.figures.unobserved_steps += 1;
        }
    }

    /// The longest pause of reading that loses nothing \[ns\].
    pub const fn max_lag_ns() -> u64 {
        OBSERVER_LAG_NS
    }

    fn in_fault(&self, from_ns: u64, until_ns: u64) -> bool {
        self.faults
            .iter()
            .any(|f| from_ns <= f.until_ns + RECOVERY_NS && until_ns >= f.from_ns)
    }

    /// Whether the robot or the sampler was faulted between the two times: the robot's own
    /// timing stopped, or the holding bit reached the samples late (a stopped sampler takes
    /// the newest state when it continues).
    fn robot_or_sampler_faulted(&self, from_ns: u64, until_ns: u64) -> bool {
        self.faults.iter().any(|f| {
            (f.robot || f.sampler) && from_ns <= f.until_ns + RECOVERY_NS && until_ns >= f.from_ns
        })
    }

    /// Keeps the first violations, each with the fault before it (its kind, its process, and
    /// how long before the command it ended), to tell which fault leads to which violation.
    fn violation(&mut self, what: String, joint: usize, seen_ns: u64) {
        self.trace(&what, joint, seen_ns);
        if self.figures.violations.len() < KEPT {
            let after = match self.faults.last() {
                Some(f) => format!(
                    " [{} faults so far; the last: {} {}, ended {:.0} ms before]",
                    self.faults.len(),
                    f.what.0,
                    f.what.1,
                    seen_ns.saturating_sub(f.until_ns) as f64 / 1e6
                ),
                None => " [before any fault]".to_string(),
            };
            self.figures.violations.push(what + &after);
        }
    }

    /// Takes one sample (in the order the sampler published them).
    pub fn sample(&mut self, s: &JointSample) {
        self.remember(Seen::Sample(*s));
        self.figures.samples += 1;
        if s.faults & fault::BLOCKS_COMMANDS != 0 {
            // The robot's guard ends its run of commands on such a state (disabled, e-stop,
            // state too old, a refusal): the next command is the first of a new one.
            self.last_command = None;
        }
        if let Some(prev) = self.last_sample {
            if s.robot.tick < prev.robot.tick {
                self.figures.robot_restarts += 1;
                self.last_command = None;
            } else if s.robot.tick > prev.robot.tick + 1 {
                let lost = s.robot.tick - prev.robot.tick - 1;
                if self.in_fault(prev.robot.monotonic_ns, s.robot.monotonic_ns) {
                    self.figures.lost_samples_in_faults += lost;
                } else {
                    self.figures.lost_samples_outside_faults += lost;
                }
            }
        }
        for side in Side::BOTH {
            let holding = s.faults & fault::holding(side) != 0;
            // A robot that was itself stopped held late by its own clock, and a stopped sampler
            // shows the hold late: not judged.
            if holding
                && !self.held[side.index()]
                && let Some(last) = self.last_command_ns
                && !self.robot_or_sampler_faulted(last, s.robot.monotonic_ns)
            {
                let ms = s.robot.monotonic_ns.saturating_sub(last) as f64 / 1e6;
                self.figures.max_hold_ms = self.figures.max_hold_ms.max(ms);
            }
            self.held[side.index()] = holding;
        }
        self.last_sample = Some(*s);
    }

    /// Takes one command to the robot from `sender`, seen at `seen_ns`.
    pub fn command(&mut self, sender: u128, c: &JointCommand, seen_ns: u64) {
        self.remember(Seen::Command(sender, *c, seen_ns));
        self.figures.commands += 1;
        self.recovering.retain(|&t| {
            if seen_ns > t && c.stamp.monotonic_ns >= t {
                let ms = (seen_ns - t) as f64 / 1e6;
                self.figures.max_recovery_ms = self.figures.max_recovery_ms.max(ms);
                false
            } else {
                true
            }
        });
        self.check_limits(c, seen_ns);
        let previous = self.last_command.filter(|(s, p)| {
            *s == sender
                && c.stamp.tick > p.stamp.tick
                && c.stamp.tick - p.stamp.tick <= MAX_COMMAND_GAP_TICKS
        });
        // After a gap, the robot (its guard's rule) takes a first command near where it is
        // measured or near the command it held, the sender's last.
        let held = self
            .last_command
            .filter(|(s, p)| previous.is_none() && *s == sender && c.stamp.tick > p.stamp.tick)
            .map(|(_, p)| p);
        for side in Side::BOTH {
            if c.arms & arm_bits::of(side) == 0 {
                continue;
            }
            let o = side.joint_offset();
            let l = &self.limits[side.index()];
            let near_held = |j: usize| {
                held.filter(|h| h.arms & arm_bits::of(side) != 0)
                    .map_or(f64::INFINITY, |h| {
                        (c.position[o + j] - h.position[o + j]).abs()
                    })
            };
            let (from, bound): ([f64; ARM_JOINTS], [f64; ARM_JOINTS]) = match previous {
                Some((_, p)) if p.arms & arm_bits::of(side) != 0 => {
                    let ticks = (c.stamp.tick - p.stamp.tick) as f64;
                    (
                        std::array::from_fn(|j| p.position[o + j]),
                        std::array::from_fn(|j| l.velocity[j] * ticks * TICK_S * LIMIT_SLACK),
                    )
                }
                // The first command of a run: the robot holds where it is measured.
                _ => match &self.last_sample {
                    Some(s) => (
                        s.arm_position(side),
                        [FIRST_COMMAND_RAD + 0.005; ARM_JOINTS],
                    ),
                    None => continue,
                },
            };
            for j in 0..ARM_JOINTS {
                let step = (c.position[o + j] - from[j]).abs().min(near_held(j));
                self.figures.max_step_rad = self.figures.max_step_rad.max(step);
                if step > bound[j] + 1e-9 {
                    self.figures.steps_beyond_bound += 1;
                    self.violation(
                        format!(
                            "tick {}: {}_{} command steps {step:.4} rad (bound {:.4})",
                            c.stamp.tick,
                            side.name(),
                            tactus_ipc::JOINT_SUFFIXES[j],
                            bound[j]
                        ),
                        o + j,
                        seen_ns,
                    );
                }
            }
        }
        if let Some((_, p)) = previous
            && c.stamp.tick == p.stamp.tick + 1
        {
            self.check_acceleration(&p, c, seen_ns);
        }
        self.last_command = Some((sender, *c));
        self.last_command_ns = Some(seen_ns);
    }

    fn check_limits(&mut self, c: &JointCommand, seen_ns: u64) {
        for side in Side::BOTH {
            if c.arms & arm_bits::of(side) == 0 {
                continue;
            }
            let o = side.joint_offset();
            let l = self.limits[side.index()];
            for j in 0..ARM_JOINTS {
                let (p, v, a) = (c.position[o + j], c.velocity[o + j], c.acceleration[o + j]);
                let why = if !(p.is_finite() && v.is_finite() && a.is_finite()) {
                    Some("is not finite".to_string())
                } else if p < l.lower[j] - 1e-9 || p > l.upper[j] + 1e-9 {
                    Some(format!(
                        "position {p:.4} outside [{:.4}, {:.4}]",
                        l.lower[j], l.upper[j]
                    ))
                } else if v.abs() > l.velocity[j] * LIMIT_SLACK {
                    Some(format!("velocity {v:.3} beyond {:.3}", l.velocity[j]))
                } else if a.abs() > l.acceleration[j] * LIMIT_SLACK {
                    Some(format!(
                        "acceleration {a:.2} beyond {:.2}",
                        l.acceleration[j]
                    ))
                } else {
                    None
                };
                if let Some(why) = why {
                    self.figures.limit_violations += 1;
                    self.violation(
                        format!(
                            "tick {}: {}_{} {why}",
                            c.stamp.tick,
                            side.name(),
                            tactus_ipc::JOINT_SUFFIXES[j]
                        ),
                        o + j,
                        seen_ns,
                    );
                }
            }
        }
    }

    /// The commanded velocity's change over one tick against the acceleration limit.
    fn check_acceleration(&mut self, p: &JointCommand, c: &JointCommand, seen_ns: u64) {
        for side in Side::BOTH {
            let bit = arm_bits::of(side);
            if c.arms & bit == 0 || p.arms & bit == 0 {
                continue;
            }
            let o = side.joint_offset();
            for j in 0..ARM_JOINTS {
                let a = (c.velocity[o + j] - p.velocity[o + j]) / TICK_S;
                let limit = self.limits[side.index()].acceleration[j];
                if a.abs() > limit * LIMIT_SLACK + 1e-6 {
                    self.figures.limit_violations += 1;
                    self.violation(
                        format!(
                            "tick {}: {}_{} velocity jumps at {a:.1} rad/s² (limit {limit:.1})",
                            c.stamp.tick,
                            side.name(),
                            tactus_ipc::JOINT_SUFFIXES[j]
                        ),
                        o + j,
                        seen_ns,
                    );
                }
            }
        }
    }

    /// The figures so far.
    pub fn figures(&self) -> &Figures {
        &self.figures
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_ipc::Stamp;

    fn limits() -> [ArmLimits; 2] {
        [ArmLimits {
            lower: [-2.0; 7],
            upper: [2.0; 7],
            velocity: [1.0; 7],
            acceleration: [10.0; 7],
            jerk: [100.0; 7],
        }; 2]
    }

    fn sample(tick: u64, q: f64, faults: u32) -> JointSample {
        let stamp = Stamp {
            tick,
            monotonic_ns: tick * 1_000_000,
        };
        let mut position = [0.0; tactus_ipc::NUM_JOINTS];
        position[0] = q;
        JointSample {
            robot: stamp,
            sampled: stamp,
            position,
            faults,
            ..JointSample::default()
        }
    }

    fn command(tick: u64, q: f64, v: f64) -> JointCommand {
        let mut c = JointCommand {
            arms: arm_bits::LEFT,
            ..JointCommand::default()
        };
        c.stamp = Stamp {
            tick,
            monotonic_ns: tick * 1_000_000,
        };
        c.position[0] = q;
        c.velocity[0] = v;
        c
    }

    #[test]
    fn a_smooth_run_passes_and_a_stall_that_jumps_is_a_step_beyond_its_bound() {
        let mut o = Observer::new(limits());
        o.sample(&sample(1, 0.0, 0));
        // 0.5 rad/s for 100 ticks: within the 1 rad/s limit.
        for t in 1..=100 {
            o.command(7, &command(t, 0.0005 * t as f64, 0.5), t * 1_000_000);
        }
        assert_eq!(o.figures().steps_beyond_bound, 0, "{:?}", o.figures());
        assert_eq!(o.figures().limit_violations, 0, "{:?}", o.figures());
        assert!((o.figures().max_step_rad - 0.0005).abs() < 1e-9);
        // Three ticks skipped, the motion sampled at the new tick: within the bound (1 rad/s
        // over 4 ticks); a naive resume 5 ticks on, 0.1 rad further: beyond.
        o.command(7, &command(104, 0.052, 0.5), 0);
        assert_eq!(o.figures().steps_beyond_bound, 0);
        o.command(7, &command(109, 0.152, 0.5), 0);
        assert_eq!(o.figures().steps_beyond_bound, 1);
        assert!((o.figures().max_step_rad - 0.1).abs() < 1e-9);
        assert!(o.figures().traces.is_empty(), "no traces unless asked");
    }

    #[test]
    fn a_violation_comes_with_the_messages_before_it_when_asked() {
        let mut o = Observer::new(limits());
        o.keep_traces(3);
        o.sample(&sample(1, 0.0, 0));
        for t in 1..=10 {
            o.command(7, &command(t, 0.0005 * t as f64, 0.5), t * 1_000_000);
        }
        o.command(7, &command(11, 0.2, 0.5), 11_000_000);
        let traces = &o.figures().traces;
        assert_eq!(traces.len(), 1, "{traces:?}");
        let lines: Vec<&str> = traces[0].lines().collect();
        assert!(lines[0].contains("left_s0 command steps"), "{}", traces[0]);
        assert_eq!(lines.len(), 4, "the violation and the 3 messages up to it");
        assert!(lines[3].contains("command tick       11") && lines[3].contains("+0.20000"));
        assert!(lines[1].contains("tick        9"), "{}", traces[0]);
    }

    #[test]
    fn a_new_sender_must_start_at_the_arm_and_limits_are_checked() {
        let mut o = Observer::new(limits());
        o.sample(&sample(1, 0.3, 0));
        o.command(1, &command(2, 0.3, 0.0), 0);
        o.command(2, &command(3, 0.31, 0.0), 0);
        assert_eq!(
            o.figures().steps_beyond_bound,
            0,
            "10 mm from the arm passes"
        );
        o.command(3, &command(4, 0.5, 0.0), 0);
        assert_eq!(
            o.figures().steps_beyond_bound,
            1,
            "a restart far from the arm"
        );
        o.command(3, &command(5, 2.5, 3.0), 0);
        assert!(o.figures().limit_violations >= 2, "{:?}", o.figures());
        assert!(o.figures().violations[0].ends_with("[before any fault]"));
        o.fault(FaultSpan {
            from_ns: 0,
            until_ns: 1_000_000,
            restarted_ns: None,
            robot: false,
            sampler: false,
            what: ("SIGSTOP", "interp"),
        });
        o.command(3, &command(6, 2.5, 3.0), 4_000_000);
        let last = o.figures().violations.last().unwrap();
        assert!(
            last.contains("the last: SIGSTOP interp, ended 3 ms before"),
            "{last}"
        );
    }

    #[test]
    fn lost_samples_count_outside_faults_only_and_holds_are_timed() {
        let mut o = Observer::new(limits());
        o.sample(&sample(1, 0.0, 0));
        o.sample(&sample(5, 0.0, 0));
        assert_eq!(o.figures().lost_samples_outside_faults, 3);
        o.fault(FaultSpan {
            from_ns: 10_000_000,
            until_ns: 20_000_000,
            restarted_ns: Some(20_000_000),
            robot: false,
            sampler: false,
            what: ("SIGKILL", "interp"),
        });
        o.sample(&sample(30, 0.0, 0));
        assert_eq!(o.figures().lost_samples_in_faults, 24);
        o.command(9, &command(31, 0.0, 0.0), 31_000_000);
        assert!((o.figures().max_recovery_ms - 11.0).abs() < 1e-9);
        o.sample(&sample(231, 0.0, fault::LEFT_HOLDING));
        assert!((o.figures().max_hold_ms - 200.0).abs() < 1e-9);
        // A hold the samples show late because the sampler was stopped is not timed.
        o.sample(&sample(232, 0.0, 0));
        o.command(9, &command(233, 0.0, 0.0), 233_000_000);
        o.fault(FaultSpan {
            from_ns: 300_000_000,
            until_ns: 900_000_000,
            restarted_ns: None,
            robot: false,
            sampler: true,
            what: ("SIGSTOP", "sampler"),
        });
        o.sample(&sample(1200, 0.0, fault::LEFT_HOLDING));
        assert!(
            (o.figures().max_hold_ms - 200.0).abs() < 1e-9,
            "{:?}",
            o.figures()
        );
        // A robot whose ticks begin again.
        o.sample(&sample(1, 0.0, 0));
        assert_eq!(o.figures().robot_restarts, 1);
        assert_eq!(o.figures().faults, 2);
    }
}
