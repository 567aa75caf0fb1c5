//! The three process roles' bodies: each joins the bus, then runs its step function on the
//! stack's clock until stopped, and writes its statistics.

use std::path::Path;
use std::time::Duration;

use tactus_ipc::bus::{
    ClockTopic, GoalTopic, RobotCommandTopic, RobotStateTopic, SampleTopic, StatusTopic,
};
use tactus_ipc::robot::{BackendError, RobotBackend, RobotClock, RobotState};
use tactus_ipc::{
    ArmLimits, Bus, GoalKind, GoalReason, GoalState, GoalStatus, IpcError, JointCommand, Stamp,
    Sub, Tick, TrajectoryGoal,
};

use crate::driver::{WaitError, prepare_thread, run_realtime, wait_for};
use crate::guard::RobotGuard;
use crate::stack::{ProcessStats, Role, StackConfig, StackError, grid_start};
use crate::{Flow, Histogram, InterpConfig, Interpolator, RtOptions, RtStats, Sampler, os};

fn warn_all(role: Role, warnings: Vec<String>) {
    for w in warnings {
        eprintln!("tactus {role}: warning: {w}");
    }
}

/// Runs `body` on the real-time grid from `start_ns` until it says stop, SIGINT/SIGTERM
/// arrives, or it fails; returns the loop's timing statistics or the failure.
fn run_on_grid(
    opts: &RtOptions,
    start_ns: u64,
    mut body: impl FnMut(u64, u64) -> Result<Flow, StackError>,
) -> Result<RtStats, StackError> {
    let mut stats = RtStats::default();
    let mut error = None;
    run_realtime(opts, start_ns, &mut stats, |cycle, deadline| {
        body(cycle, deadline).unwrap_or_else(|e| {
            error = Some(e);
            Flow::Stop
        })
    });
    match error {
        Some(e) => Err(e),
        None => Ok(stats),
    }
}

/// The interpolator's fault transitions, for the operator: each is printed, but a fault
/// that comes and goes faster than once a second is summarised instead of flooding.
#[derive(Default)]
struct FaultReports {
    last_ns: Option<u64>,
    suppressed: u64,
}

impl FaultReports {
    fn transition(&mut self, now_ns: u64, faulted: bool, robot_faults: u32) {
        if self.recent(now_ns) {
            self.suppressed += 1;
            return;
        }
        self.report(now_ns, faulted, robot_faults);
    }

    fn recent(&self, now_ns: u64) -> bool {
        self.last_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < 1_000_000_000)
    }

    /// Called every tick: once the quiet second is over, says where things stand now.
    fn flush(&mut self, now_ns: u64, faulted: bool, robot_faults: u32) {
        if self.suppressed > 0 && !self.recent(now_ns) {
            self.report(now_ns, faulted, robot_faults);
        }
    }

    fn report(&mut self, now_ns: u64, faulted: bool, robot_faults: u32) {
        self.last_ns = Some(now_ns);
        let more = std::mem::take(&mut self.suppressed);
        let more = if more > 0 {
            format!(" ({more} more fault changes in the second before)")
        } else {
            String::new()
        };
        if faulted && robot_faults != 0 {
            eprintln!(
                "tactus interp: fault: {}; commanding stopped{more}",
                tactus_ipc::fault::describe(robot_faults)
            );
        } else if faulted {
            eprintln!("tactus interp: fault: robot samples stopped; commanding stopped{more}");
        } else {
            eprintln!("tactus interp: samples are back; holding where the robot is{more}");
        }
    }
}

/// A paused lockstep stack's clock as the sampler and interpolator see it: while the robot has
/// run to its newest clock grant and waits for the next, no input is the conductor pausing,
/// not a dead peer, so the watchdog does not end the process.
struct PausedClock {
    grants: Option<Sub<ClockTopic>>,
    granted: Option<u64>,
}

impl PausedClock {
    /// Listens to the grants only when the stack is paused (`robot.paused`).
    fn new(bus: &Bus, config: &StackConfig) -> Result<PausedClock, IpcError> {
        Ok(PausedClock {
            grants: if config.robot.paused {
                Some(bus.subscriber::<ClockTopic>()?)
            } else {
                None
            },
            granted: None,
        })
    }

    /// Whether the robot, whose newest state seen is of tick `tick`, is waiting for a grant.
    fn waiting(&mut self, tick: Option<u64>) -> Result<bool, IpcError> {
        let Some(grants) = &self.grants else {
            return Ok(false);
        };
        if let Some(g) = grants.latest()? {
            self.granted = Some(g.run_until_tick);
        }
        Ok(match (self.granted, tick) {
            (None, _) => true,
            (Some(until), Some(t)) => t >= until,
            (Some(_), None) => false,
        })
    }
}

/// Samples the interpolator could not use: the first is said at once (it means a robot or
/// sampler speaking another protocol, or a broken one), the count at the end.
#[derive(Default)]
struct BadSamples {
    said: bool,
}

impl BadSamples {
    fn note(&mut self, interp: &Interpolator) {
        if let (n, Some(why)) = interp.bad_samples()
            && n > 0
            && !self.said
        {
            self.said = true;
            eprintln!(
                "tactus interp: a robot sample is not used: {why} (counted as a missing sample)"
            );
        }
    }

    fn summary(&self, interp: &Interpolator) {
        if let (n, Some(why)) = interp.bad_samples()
            && n > 0
        {
            eprintln!("tactus interp: {n} robot samples not used (the last: {why})");
        }
    }
}

/// The robot process's check of the interpolator's commands ([`RobotGuard`]) and the count
/// of what it or the backend refused.
struct Refusals {
    guard: RobotGuard,
    by_backend: u64,
}

impl Refusals {
    /// Passes `cmd` to the robot, less any arm the guard refuses; a refusal is counted, and
    /// the first one reported at once (rare: only a broken or stalled interpolator sends what
    /// the robot refuses).
    fn send(&mut self, backend: &mut dyn RobotBackend, cmd: &JointCommand, sender: u128) {
        let before = self.count();
        let (passed, refused) = self.guard.filter_message(cmd, sender);
        if let Some(e) = refused
            && before == 0
            && self.count() > 0
        {
            eprintln!("tactus robot: held an arm, its command refused: {e}");
        }
        if let Err(e) = backend.send_command(&passed) {
            if self.count() == 0 {
                eprintln!("tactus robot: refused a command: {e}");
            }
            self.by_backend += 1;
        }
    }

    /// The backend's newest state, checked by the guard, for publishing.
    fn state(&mut self, backend: &mut dyn RobotBackend) -> Result<RobotState, BackendError> {
        let mut state = backend.read_state()?;
        self.guard.observe(&mut state);
        Ok(state)
    }

    fn count(&self) -> u64 {
        self.guard.refusals() + self.by_backend
    }

    fn report(&self) {
        if self.count() > 0 {
            eprintln!(
                "tactus robot: refused {} commands in all ({} arm commands held by the robot process's guard)",
                self.count(),
                self.guard.refusals()
            );
        }
    }
}

/// Runs the robot role: publishes the backend's state every tick and passes it the
/// interpolator's commands. In lockstep the robot (which must step on request) waits for the
/// command of each tick, and with `robot.paused` for clock grants; in real time it follows
/// the wall clock, catching up lost steps after an overrun.
pub fn run_robot(
    config: &StackConfig,
    limits: [ArmLimits; 2],
    backend: &mut dyn RobotBackend,
    stats_path: Option<&Path>,
) -> Result<(), StackError> {
    os::install_termination_handler();
    let bus = Bus::new(&config.prefix, "tactus-sim")?;
    let commands = bus.subscriber::<RobotCommandTopic>()?;
    let grants = bus.subscriber::<ClockTopic>()?;
    let states = bus.publisher::<RobotStateTopic>()?;
    let limit = config.robot.ticks.unwrap_or(u64::MAX);
    let mut refusals = Refusals {
        guard: RobotGuard::new(limits, config.robot.max_step_rad),
        by_backend: 0,
    };
    let max_age_ns = config.max_state_age_ns();
    if config.realtime() {
        let mut latency = Histogram::new();
        let opts = config.rt_options(Role::Robot);
        warn_all(Role::Robot, prepare_thread(&opts));
        let start = grid_start();
        let stats = run_on_grid(&opts, start, |_, deadline| {
            let now = os::monotonic_ns();
            if let Some((sender, cmd)) = commands.latest_with_sender()? {
                if cmd.sample.monotonic_ns > 0 {
                    latency.record(now.saturating_sub(cmd.sample.monotonic_ns));
                }
                refusals.send(backend, &cmd, sender);
            }
            // Robot time follows the wall clock: after an overrun, catch up the lost steps.
            let target_tick = (deadline - start) / 1_000_000 + 1;
            backend.advance_to(Tick(target_tick.min(limit)))?;
            let mut state = refusals.state(backend)?;
            let now = os::monotonic_ns();
            state.mark_if_older_than(now, max_age_ns);
            states.send(&state.to_message(now))?;
            Ok(if backend.tick().0 >= limit {
                Flow::Stop
            } else {
                Flow::Continue
            })
        })?;
        refusals.report();
        if let Some(path) = stats_path {
            let mut s = ProcessStats::new(Role::Robot.stats_name(), &stats);
            s.sampler_to_robot = Some(latency.summary());
            s.latency_samples = Some(latency.count());
            s.refused_commands = Some(refusals.count());
            s.write(path)?;
        }
        return Ok(());
    }
    if backend.clock() != RobotClock::Stepped {
        return Err(StackError::NoLockstep {
            robot: backend.describe(),
        });
    }
    states.send(&refusals.state(backend)?.to_message(0))?;
    let watchdog = config.watchdog();
    let mut granted = if config.robot.paused { 0 } else { u64::MAX };
    let mut saw_interp = false;
    let mut polls = 0u32;
    // On the first tick, give a starting interpolator 2 s to appear.
    let mut startup_grace = Some(os::monotonic_ns() + 2_000_000_000);
    while backend.tick().0 < limit && !os::termination_requested() {
        let n = backend.tick().0;
        if granted <= n {
            granted = match wait_for(watchdog.max(Duration::from_secs(3600)), || {
                states.update_connections()?;
                grants
                    .latest()
                    .map(|g| g.map(|g| g.run_until_tick).filter(|&t| t > n))
            }) {
                Ok(t) => t,
                // Stopped while paused: a normal end.
                Err(WaitError::Terminated) => break,
                Err(e) => return Err(StackError::stalled("clock grant")(e)),
            };
        }
        // Wait for the interpolator's command for tick n, unless no interpolator is there
        // (then the robot runs on and holds after its command timeout, as the real one would).
        let grace_until = startup_grace.take();
        let command = wait_for(
            watchdog,
            || -> Result<Option<Option<(u128, JointCommand)>>, IpcError> {
                while let Some((sender, cmd)) = commands.next_with_sender()? {
                    if cmd.stamp.tick == n {
                        return Ok(Some(Some((sender, cmd))));
                    }
                }
                states.update_connections()?;
                if commands.publishers() > 0 {
                    saw_interp = true;
                    polls += 1;
                    if polls.is_multiple_of(5000) {
                        // A crashed interpolator stays listed until its node is cleaned up.
                        bus.cleanup_dead_nodes();
                    }
                    return Ok(None);
                }
                let waiting_for_start =
                    !saw_interp && grace_until.is_some_and(|t| os::monotonic_ns() < t);
                Ok(if waiting_for_start { None } else { Some(None) })
            },
        )
        .map_err(StackError::stalled("command"))?;
        if let Some((sender, cmd)) = command {
            refusals.send(backend, &cmd, sender);
        }
        backend.advance_to(Tick(n + 1))?;
        states.send(&refusals.state(backend)?.to_message(0))?;
    }
    refusals.report();
    Ok(())
}

/// Runs the sampler role: stamps each new robot state and publishes it as a sample.
pub fn run_sampler(config: &StackConfig, stats_path: Option<&Path>) -> Result<(), StackError> {
    os::install_termination_handler();
    let bus = Bus::new(&config.prefix, "tactus-sampler")?;
    let robot = bus.subscriber::<RobotStateTopic>()?;
    let samples = bus.publisher::<SampleTopic>()?;
    let mut sampler = Sampler::new();
    if config.realtime() {
        let opts = config.rt_options(Role::Sampler);
        warn_all(Role::Sampler, prepare_thread(&opts));
        let stats = run_on_grid(&opts, grid_start(), |_, _| {
            if let Some(s) = sampler.step(robot.latest()?.as_ref(), os::monotonic_ns()) {
                samples.send(&s)?;
            }
            Ok(Flow::Continue)
        })?;
        if let Some(path) = stats_path {
            let mut s = ProcessStats::new(Role::Sampler.stats_name(), &stats);
            s.produced = Some(sampler.produced);
            s.skipped_robot_ticks = Some(sampler.skipped);
            s.write(path)?;
        }
        if sampler.restarts > 0 {
            eprintln!(
                "tactus sampler: the robot started again {} times (its ticks went back after a silence)",
                sampler.restarts
            );
        }
        return Ok(());
    }
    let watchdog = config.watchdog();
    let mut paused = PausedClock::new(&bus, config)?;
    while !os::termination_requested() {
        let state = match wait_for(watchdog, || {
            samples.update_connections()?;
            robot.next()
        }) {
            Ok(s) => s,
            Err(WaitError::Terminated) => break,
            Err(WaitError::Timeout(_)) if paused.waiting(sampler.last_robot_tick())? => continue,
            Err(WaitError::Timeout(_)) => {
                eprintln!("tactus sampler: robot state stopped for {watchdog:?}; exiting");
                break;
            }
            Err(WaitError::Poll(e)) => return Err(e.into()),
        };
        if let Some(s) = sampler.step(Some(&state), 0) {
            samples.send(&s)?;
        }
    }
    if sampler.restarts > 0 {
        eprintln!(
            "tactus sampler: the robot started again {} times (its ticks went back after a silence)",
            sampler.restarts
        );
    }
    if sampler.skipped > 0 {
        eprintln!(
            "tactus sampler: {} robot ticks never reached the sampler",
            sampler.skipped
        );
    }
    Ok(())
}

/// Goals received this tick, in a fixed buffer (no allocation on the loop): at most
/// [`GoalBatch::CAPACITY`] per tick, the rest wait in the subscriber's buffer for the next.
pub struct GoalBatch {
    goals: [TrajectoryGoal; GoalBatch::CAPACITY],
    len: usize,
}

impl Default for GoalBatch {
    fn default() -> Self {
        GoalBatch::new()
    }
}

impl GoalBatch {
    /// Goals the interpolator can take in one tick (its intake): this bounds one tick's
    /// reading; its solve budget bounds the planning.
    pub const CAPACITY: usize = crate::interp::GOAL_INTAKE;

    /// An empty batch.
    pub fn new() -> GoalBatch {
        GoalBatch {
            goals: [TrajectoryGoal::empty(GoalKind::KeepAlive, 0); GoalBatch::CAPACITY],
            len: 0,
        }
    }

    /// Takes up to `room` (at most [`GoalBatch::CAPACITY`]) waiting goals from `sub`, each
    /// marked with its sender as iceoryx2 knows it (what the sender wrote there is replaced);
    /// the rest stay queued in the subscriber for a later tick.
    pub fn fill(&mut self, sub: &Sub<GoalTopic>, room: usize) -> Result<(), IpcError> {
        self.len = 0;
        let room = room.min(self.goals.len());
        while self.len < room {
            match sub.next_with_sender()? {
                Some((sender, mut g)) => {
                    g.sender = sender;
                    self.goals[self.len] = g;
                    self.len += 1;
                }
                None => break,
            }
        }
        Ok(())
    }

    /// The goals taken.
    pub fn as_slice(&self) -> &[TrajectoryGoal] {
        &self.goals[..self.len]
    }
}

/// Runs the interpolator role: takes goals, commands the robot within `limits` (left,
/// right), reports goal statuses.
pub fn run_interp(
    config: &StackConfig,
    limits: [ArmLimits; 2],
    stats_path: Option<&Path>,
) -> Result<(), StackError> {
    os::install_termination_handler();
    let mut interp = Interpolator::new(InterpConfig {
        sample_timeout_ticks: config.sample_timeout_ticks,
        ..InterpConfig::new(limits)
    });
    let bus = Bus::new(&config.prefix, "tactus-interp")?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let commands = bus.publisher::<RobotCommandTopic>().map_err(|e| {
        // The topic admits one publisher: a live one means another interpolator.
        if bus.publisher_count::<RobotCommandTopic>().unwrap_or(0) > 0 {
            StackError::Config(format!(
                "another process already commands the robot of stack {:?} (one interpolator \
                 per robot): stop it first ({e})",
                config.prefix
            ))
        } else {
            e.into()
        }
    })?;
    let statuses = bus.publisher::<StatusTopic>()?;
    // Before listening for goals: every client hears that goals sent until now are unknown
    // here (this interpolator may be a restarted one).
    statuses.send(&GoalStatus::new(
        0,
        GoalState::Aborted,
        GoalReason::Restarted,
        Stamp {
            tick: 0,
            monotonic_ns: os::monotonic_ns(),
        },
        "the interpolator started: goals sent before are unknown to it",
    ))?;
    // In real time a client sends its goal once someone listens for goals; an interpolator
    // that had no robot sample by then would refuse it. So it listens only once a sample is
    // here, and takes that sample on its first tick. (In lockstep it steps only on samples.)
    let mut first_sample = if config.realtime() {
        match wait_for(Duration::from_secs(3600), || samples.latest()) {
            Ok(s) => Some(s),
            Err(WaitError::Terminated) => return Ok(()),
            Err(e) => return Err(StackError::stalled("first robot sample")(e)),
        }
    } else {
        None
    };
    let goals = bus.subscriber::<GoalTopic>()?;
    let mut batch = Box::new(GoalBatch::new());
    let mut latency = Histogram::new();
    let publish = |interp: &mut Interpolator,
                   cmd: Option<JointCommand>,
                   now_ns: u64|
     -> Result<(), IpcError> {
        if let Some(mut c) = cmd {
            c.stamp.monotonic_ns = now_ns;
            commands.send(&c)?;
        }
        while let Some(mut s) = interp.pop_status() {
            s.stamp.monotonic_ns = now_ns;
            statuses.send(&s)?;
        }
        Ok(())
    };
    if config.realtime() {
        let opts = config.rt_options(Role::Interp);
        warn_all(Role::Interp, prepare_thread(&opts));
        let mut was = (false, 0);
        let mut reports = FaultReports::default();
        let mut bad = BadSamples::default();
        let stats = run_on_grid(&opts, grid_start(), |_, _| {
            let now_state = (interp.faulted(), interp.robot_faults());
            if now_state != was {
                // Rare (a transition), so reporting from the loop costs nothing in steady
                // state; a flapping fault is reported at most once a second.
                was = now_state;
                reports.transition(os::monotonic_ns(), was.0, was.1);
            } else {
                reports.flush(os::monotonic_ns(), was.0, was.1);
            }
            // `take` empties it on the first tick, whether a newer sample came or not.
            let sample = samples.latest()?.or(first_sample.take());
            batch.fill(&goals, interp.goal_room())?;
            let now = os::monotonic_ns();
            if let Some(s) = &sample
                && s.sampled.monotonic_ns > 0
            {
                latency.record(now.saturating_sub(s.sampled.monotonic_ns));
            }
            let cmd = interp.step(sample.as_ref(), batch.as_slice());
            bad.note(&interp);
            publish(&mut interp, cmd, now)?;
            Ok(Flow::Continue)
        })?;
        bad.summary(&interp);
        if let Some(path) = stats_path {
            let mut s = ProcessStats::new(Role::Interp.stats_name(), &stats);
            s.sampler_to_interp = Some(latency.summary());
            s.dropped_statuses = Some(interp.dropped_statuses());
            s.latency_samples = Some(latency.count());
            s.write(path)?;
        }
        return Ok(());
    }
    let watchdog = config.watchdog();
    let mut bad = BadSamples::default();
    let mut paused = PausedClock::new(&bus, config)?;
    while !os::termination_requested() {
        let sample = match wait_for(watchdog, || samples.next()) {
            Ok(s) => s,
            Err(WaitError::Terminated) => break,
            Err(WaitError::Timeout(_)) if paused.waiting(interp.last_robot_tick())? => continue,
            Err(WaitError::Timeout(_)) => {
                eprintln!("tactus interp: samples stopped for {watchdog:?}; exiting");
                break;
            }
            Err(WaitError::Poll(e)) => return Err(e.into()),
        };
        batch.fill(&goals, interp.goal_room())?;
        let cmd = interp.step(Some(&sample), batch.as_slice());
        bad.note(&interp);
        publish(&mut interp, cmd, 0)?;
    }
    bad.summary(&interp);
    Ok(())
}
