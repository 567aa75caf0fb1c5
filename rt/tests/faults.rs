//! The fault campaign (`tactus chaos`) in one process, deterministic: the simulated Baxter
//! behind the robot process's guard, the sampler and the interpolator each step on the wall
//! clock as their processes do (the robot catching up its ticks after a stall, the others
//! skipping to the next deadline), joined by inboxes that behave like their iceoryx2 topics
//! (the robot and the interpolator read the newest message, a restarted process starts with
//! an empty one). A robot stopped between measuring and publishing sends its old state
//! first when it continues; one stopped otherwise marks its first state old (`STATE_OLD`, as
//! the ROS backend does). Seeded faults stop a process for a while (SIGSTOP/SIGCONT) or kill it and
//! start a new one (a new simulator counts its ticks from 0 again, a new interpolator is a
//! new sender), while both arms move between two poses on leased goals. The campaign's own
//! observer judges every command the robot gets: no limit broken, no step beyond its bound.
//!
//! A failure prints the schedule and the first violations, each with the fault before it.

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactus_ipc::robot::RobotBackend;
use tactus_ipc::{GoalKind, JointCommand, JointSample, Side, Tick, TrajectoryGoal, arm_bits};
use tactus_rt::observe::{FaultSpan, Figures, Observer};
use tactus_rt::{InterpConfig, Interpolator, RobotGuard, Sampler};
use tactus_sim::poses::named_pose;
use tactus_sim::{BaxterModel, RobotConfig, SimBaxter};

const MS: u64 = 1_000_000;
/// The goals' sender (the campaign's mover).
const MOVER: u128 = 7;

/// The three processes of a stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Robot,
    Sampler,
    Interp,
}

impl Role {
    const ALL: [Role; 3] = [Role::Robot, Role::Sampler, Role::Interp];

    fn name(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Sampler => "sampler",
            Role::Interp => "interp",
        }
    }
}

/// A fault: `role` (every process, with `None`: the machine paused) stopped at wall tick
/// `at` for `ticks`, then continued (`kill: false`) or started anew (`kill: true`).
#[derive(Debug, Clone, Copy)]
struct Fault {
    role: Option<Role>,
    at: u64,
    ticks: u64,
    kill: bool,
    /// For a robot stopped (not killed): stopped between stepping and publishing, so its
    /// first state after the stall is the one from before it.
    mid_step: bool,
}

/// The robot process: the simulator behind its guard, its clock started at `start`.
struct Robot {
    sim: SimBaxter,
    guard: RobotGuard,
    start: u64,
}

/// A topic as a reader that takes the newest message sees it: messages delivered in order,
/// each some ticks after it was sent (0 on an idle machine).
struct Inbox<T> {
    queue: std::collections::VecDeque<(u64, T)>,
}

impl<T> Inbox<T> {
    fn new() -> Inbox<T> {
        Inbox {
            queue: std::collections::VecDeque::new(),
        }
    }

    /// Sends `message` at wall tick `t`, delivered `latency` ticks later (never before the
    /// message sent before it).
    fn send(&mut self, t: u64, latency: u64, message: T) {
        let at = self.queue.back().map_or(0, |(at, _)| *at).max(t + latency);
        self.queue.push_back((at, message));
    }

    /// The newest message delivered by wall tick `t` (older ones are dropped).
    fn latest(&mut self, t: u64) -> Option<T> {
        let mut newest = None;
        while self.queue.front().is_some_and(|(at, _)| *at <= t) {
            newest = self.queue.pop_front().map(|(_, m)| m);
        }
        newest
    }

    fn clear(&mut self) {
        self.queue.clear();
    }
}

/// The stack, its inboxes and the observer.
struct Stack {
    limits: [tactus_ipc::ArmLimits; 2],
    robot: Robot,
    sampler: Sampler,
    interp: Box<Interpolator>,
    /// The interpolator's sender id (a new one per process).
    interp_id: u128,
    /// The newest command for the robot, with its sender (the robot drains to the newest).
    to_robot: Inbox<(u128, JointCommand)>,
    /// The newest robot state for the sampler.
    to_sampler: Inbox<JointSample>,
    /// The newest sample for the interpolator, and the goals sent to it.
    to_interp: Inbox<JointSample>,
    goals: Vec<TrajectoryGoal>,
    observer: Observer,
    /// Per role: stopped until this wall tick, and whether it restarts then.
    down: [Option<(u64, bool)>; 3],
    /// The mover: its newest goal id and the newest robot tick it read.
    goal_id: u64,
    seen_tick: u64,
    /// A loaded machine's timing: now and then a process overruns and skips a tick, or the
    /// interpolator runs before the sampler has published (its sample a tick late).
    jitter: Option<ChaCha8Rng>,
    /// The state a robot stopped between stepping and publishing sends when it continues,
    /// a stall late (its next step catches up a tick later).
    unsent: Option<JointSample>,
    robot_busy: bool,
    /// A robot with its own clock (Baxter over ROS) continuing after a stall: its first state
    /// is old (STATE_OLD), the next fresh.
    state_old_next: bool,
}

impl Stack {
    fn new() -> Stack {
        let limits = BaxterModel::builtin().arm_limits(&RobotConfig::default());
        Stack {
            limits,
            robot: Stack::new_robot(limits, 0),
            sampler: Sampler::new(),
            interp: Interpolator::new(InterpConfig::new(limits)),
            interp_id: 100,
            to_robot: Inbox::new(),
            to_sampler: Inbox::new(),
            to_interp: Inbox::new(),
            goals: Vec::new(),
            observer: Observer::new(limits),
            down: [None; 3],
            goal_id: 0,
            seen_tick: 0,
            jitter: None,
            unsent: None,
            robot_busy: false,
            state_old_next: false,
        }
    }

    /// Ticks a message takes to its reader: 0, with jitter now and then 1 or 2.
    fn latency(&mut self) -> u64 {
        self.jitter
            .as_mut()
            .map_or(0, |r| match r.random_range(0..100) {
                0..=89 => 0,
                90..=97 => 1,
                _ => 2,
            })
    }

    /// Whether a process overruns this tick (skips its step), with jitter.
    fn overruns(&mut self) -> bool {
        self.jitter.as_mut().is_some_and(|r| r.random_bool(0.005))
    }

    fn new_robot(limits: [tactus_ipc::ArmLimits; 2], start: u64) -> Robot {
        Robot {
            sim: SimBaxter::new(BaxterModel::builtin(), RobotConfig::default(), 1),
            guard: RobotGuard::new(limits, 0.25),
            start,
        }
    }

    fn up(&self, role: Role) -> bool {
        self.down[role as usize].is_none()
    }

    /// Starts a process again (a new one after a kill) when its fault is over.
    fn recover(&mut self, t: u64) {
        for role in Role::ALL {
            let Some((until, kill)) = self.down[role as usize] else {
                continue;
            };
            if t < until {
                continue;
            }
            self.down[role as usize] = None;
            if !kill {
                if role == Role::Robot {
                    match self.unsent.take() {
                        Some(state) => {
                            self.to_sampler.send(t, 0, state);
                            // This tick went to publishing; the next step catches up.
                            self.robot_busy = true;
                        }
                        // A robot with its own clock (Baxter over ROS): its first state
                        // after the stall is old.
                        None => self.state_old_next = true,
                    }
                }
                continue;
            }
            match role {
                Role::Robot => {
                    self.robot = Stack::new_robot(self.limits, t);
                    self.to_robot.clear();
                }
                Role::Sampler => {
                    self.sampler = Sampler::new();
                    self.to_sampler.clear();
                }
                Role::Interp => {
                    self.interp = Interpolator::new(InterpConfig::new(self.limits));
                    self.interp_id += 1;
                    self.to_interp.clear();
                    self.goals.clear();
                }
            }
        }
    }

    /// The mover: a goal for both arms every 1.5 s (alternating poses, leased), a keep-alive
    /// every 100 ms.
    fn move_arms(&mut self, t: u64) {
        if self.seen_tick > 0 && t.is_multiple_of(1500) {
            self.goal_id += 1;
            let pose = ["arms-up", "hands-forward"][(self.goal_id % 2) as usize];
            let mut g = TrajectoryGoal::empty(GoalKind::Target, self.goal_id);
            for side in Side::BOTH {
                g.add_target(side, named_pose(pose, side).unwrap(), self.seen_tick + 1200);
            }
            g.lease_ticks = 300;
            g.sender = MOVER;
            self.goals.push(g);
        }
        if self.goal_id > 0 && t.is_multiple_of(100) {
            let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, self.goal_id);
            keep.arms = arm_bits::BOTH;
            keep.sender = MOVER;
            self.goals.push(keep);
        }
    }

    /// One millisecond of wall time `t`: each running process steps once, in the order the
    /// messages flow (robot, sampler, interpolator; the robot gets the command next tick).
    fn tick(&mut self, t: u64) {
        self.recover(t);
        let now_ns = t * MS;
        let interp_first = self.jitter.as_mut().is_some_and(|r| r.random_bool(0.02));
        if interp_first {
            self.step_interp(t);
        }
        if self.up(Role::Robot) && !std::mem::take(&mut self.robot_busy) && !self.overruns() {
            self.tick_robot(t);
        }
        if self.up(Role::Sampler)
            && !self.overruns()
            && let Some(s) = self
                .sampler
                .step(self.to_sampler.latest(t).as_ref(), now_ns)
        {
            self.observer.sample(&s);
            self.seen_tick = s.robot.tick;
            let latency = self.latency();
            self.to_interp.send(t, latency, s);
        }
        self.move_arms(t);
        if !interp_first {
            self.step_interp(t);
        }
    }

    /// The robot's step at wall tick `t`: the newest command through its guard, its clock
    /// caught up to the wall's, its state published.
    fn tick_robot(&mut self, t: u64) {
        let now_ns = t * MS;
        let r = &mut self.robot;
        if let Some((sender, cmd)) = self.to_robot.latest(t) {
            let (passed, _) = r.guard.filter_message(&cmd, sender);
            r.sim.send_command(&passed).unwrap();
        }
        // Robot time follows the wall clock: after a stall it catches up.
        r.sim.advance_to(Tick(t - r.start + 1)).unwrap();
        let mut state = r.sim.read_state().unwrap();
        r.guard.observe(&mut state);
        if std::mem::take(&mut self.state_old_next) {
            state.faults |= tactus_ipc::fault::STATE_OLD;
        }
        let mut message = state.to_message(now_ns);
        message.robot.monotonic_ns = now_ns;
        let latency = self.latency();
        self.to_sampler.send(t, latency, message);
    }

    fn step_interp(&mut self, t: u64) {
        let now_ns = t * MS;
        if self.up(Role::Interp) && !self.overruns() {
            let goals = std::mem::take(&mut self.goals);
            let sample = self.to_interp.latest(t);
            if let Some(mut cmd) = self.interp.step(sample.as_ref(), &goals) {
                cmd.stamp.monotonic_ns = now_ns;
                self.observer.command(self.interp_id, &cmd, now_ns);
                let latency = self.latency();
                self.to_robot.send(t, latency, (self.interp_id, cmd));
            }
            while self.interp.pop_status().is_some() {}
        }
    }

    fn inject(&mut self, f: &Fault) {
        let roles = match f.role {
            Some(role) => vec![role],
            None => Role::ALL.to_vec(),
        };
        if f.mid_step && !f.kill && f.role.is_none_or(|r| r == Role::Robot) {
            // It steps this tick, but what it computed goes out only when it continues.
            self.tick_robot(f.at);
            self.unsent = self.to_sampler.queue.pop_back().map(|(_, m)| m);
        }
        for role in roles {
            self.down[role as usize] = Some((f.at + f.ticks, f.kill));
        }
        self.observer.fault(FaultSpan {
            from_ns: f.at * MS,
            until_ns: (f.at + f.ticks) * MS,
            restarted_ns: f.kill.then_some((f.at + f.ticks) * MS),
            robot: f.role.is_none_or(|r| r == Role::Robot),
            sampler: f.role.is_none_or(|r| r == Role::Sampler),
            what: (
                if f.kill { "SIGKILL" } else { "SIGSTOP" },
                f.role.map_or("every process (a VM pause)", Role::name),
            ),
        });
    }
}

/// Runs the stack under `faults` (sorted by time, not overlapping) and 3 s beyond the last,
/// with the timing of a loaded machine if `jitter` has a seed.
fn campaign(faults: &[Fault], jitter: Option<u64>) -> Figures {
    let mut stack = Stack::new();
    stack.observer.keep_traces(24);
    stack.jitter = jitter.map(ChaCha8Rng::seed_from_u64);
    let end = faults.last().map_or(0, |f| f.at + f.ticks) + 3000;
    let mut next = 0;
    for t in 0..end {
        while next < faults.len() && faults[next].at == t {
            stack.inject(&faults[next]);
            next += 1;
        }
        stack.tick(t);
    }
    stack.observer.figures().clone()
}

/// A schedule like the campaign's: after 2 s of motion, a fault every 200–600 ms, each to a
/// random process: a pause of 5–500 ms, or a kill and a restart 50–300 ms later; one in ten
/// pauses the whole machine (a VM stall) instead.
fn schedule(seed: u64, count: usize) -> Vec<Fault> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut at = 2000;
    (0..count)
        .map(|_| {
            let role = (!rng.random_bool(0.1)).then(|| Role::ALL[rng.random_range(0..3)]);
            let kill = role.is_some() && rng.random_bool(0.4);
            let ticks = if kill {
                rng.random_range(50..=300)
            } else {
                rng.random_range(5..=500)
            };
            let f = Fault {
                role,
                at,
                ticks,
                kill,
                mid_step: rng.random_bool(0.5),
            };
            at += ticks + rng.random_range(200..=600);
            f
        })
        .collect()
}

fn assert_no_jump(figures: &Figures, faults: &[Fault]) {
    assert!(
        figures.limit_violations == 0 && figures.steps_beyond_bound == 0,
        "{} limit violations, {} steps beyond bound (largest step {:.4} rad):\n{}\nfaults: {faults:?}\n{}",
        figures.limit_violations,
        figures.steps_beyond_bound,
        figures.max_step_rad,
        figures.violations.join("\n"),
        figures.traces.join("\n\n"),
    );
    assert!(figures.commands > 1000, "{figures:?}");
}

/// Each kind of fault alone, in each process, at two lengths: around the guard's gap and the
/// sample timeout (tens of ms), and past the robot's command timeout (hundreds).
#[test]
fn no_single_fault_makes_a_command_jump() {
    for role in [
        Some(Role::Robot),
        Some(Role::Sampler),
        Some(Role::Interp),
        None,
    ] {
        for kill in [false, true] {
            if kill && role.is_none() {
                continue;
            }
            for (ticks, mid_step) in [3, 6, 7, 25, 120, 450]
                .into_iter()
                .flat_map(|t| [(t, false), (t, true)])
            {
                let faults = [Fault {
                    role,
                    at: 2600,
                    ticks,
                    kill,
                    mid_step,
                }];
                let figures = campaign(&faults, None);
                assert_no_jump(&figures, &faults);
                // On an idle machine's timing nothing is lost but in the fault.
                assert_eq!(figures.lost_samples_outside_faults, 0, "{figures:?}");
            }
        }
    }
}

/// A seeded campaign of 40 faults (`FAULTS_N` sets another count), as `tactus chaos` runs
/// them, on a loaded machine's timing.
#[test]
fn a_seeded_campaign_of_40_faults_makes_no_command_jump() {
    let count = std::env::var("FAULTS_N").map_or(40, |n| n.parse().expect("FAULTS_N: a count"));
    let faults = schedule(3, count);
    let figures = campaign(&faults, Some(3));
    assert_no_jump(&figures, &faults);
    assert_eq!(figures.faults, count as u64);
    assert!(figures.robot_restarts > 0, "{figures:?}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    /// Random schedules of 6 faults: none makes a command jump.
    #[test]
    fn no_fault_schedule_makes_a_command_jump(seed in any::<u64>(), jitter in any::<bool>()) {
        let faults = schedule(seed, 6);
        let figures = campaign(&faults, jitter.then_some(seed));
        assert_no_jump(&figures, &faults);
    }
}
