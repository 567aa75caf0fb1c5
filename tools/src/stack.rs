//! The real-time stack as separate processes over iceoryx2: the simulated robot, the sampler,
//! the interpolator, their supervisor (`tactus up`) and a goal client (`tactus goal`).
//!
//! Each process runs its step function under one of two drivers:
//! - `--realtime`: its own absolute-deadline timer on the shared 1 ms grid, phase-offset
//!   (robot at 0 µs, sampler at +200 µs, interpolator at +400 µs), polling the newest input;
//! - `--lockstep`: the tick is the clock; each process waits for tick N of its input before
//!   producing tick N, so results are bit-identical whatever the machine does.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use tactus_ipc::bus::{
    ClockTopic, GoalTopic, RobotCommandTopic, RobotStateTopic, SampleTopic, StatusTopic,
};
use tactus_ipc::{
    ARM_JOINTS, ArmMode, Bus, GoalKind, GoalReason, GoalState, JointCommand, JointSample,
    MESSAGE_VERSION, Side, Stamp, TrajectoryGoal, arm_bits, fault,
};
use tactus_rt::driver::{WaitError, prepare_thread, run_realtime, wait_for};
use tactus_rt::histogram::Summary;
use tactus_rt::{
    ArmLimits, Flow, Histogram, InterpConfig, Interpolator, RtOptions, RtStats, Sampler, os,
};
use tactus_sim::{ArmCommand, BaxterModel, RobotCommand, RobotConfig, RobotState, SimBaxter};

use crate::ModelArgs;

/// Options every stack process shares.
#[derive(clap::Args, Debug, Clone)]
pub struct StackArgs {
    /// Name prefix of the stack's iceoryx2 services (several stacks can run side by side).
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Run on the wall clock: 1 kHz absolute deadlines.
    #[arg(long, conflicts_with = "lockstep")]
    pub realtime: bool,
    /// Run in lockstep: the tick is the clock, outputs are bit-identical run to run (default).
    #[arg(long)]
    pub lockstep: bool,
    /// Real time: SCHED_FIFO priority (warns and continues where not permitted).
    #[arg(long, value_name = "PRIO")]
    pub fifo: Option<i32>,
    /// Real time: pin the loop to this CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Real time: busy-wait this long before each deadline [µs] (200 gets p99 to a few µs
    /// on this kind of VM at ~20 % of a core).
    #[arg(long, value_name = "US", default_value_t = 0)]
    pub spin_us: u64,
    /// Write this process's timing statistics as JSON here on exit.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// Lockstep: give up when the input stops for this long [s] (a peer died).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub watchdog: f64,
}

impl StackArgs {
    fn rt_options(&self, phase_us: u64) -> RtOptions {
        RtOptions {
            period_ns: 1_000_000,
            phase_ns: phase_us * 1000,
            spin_ns: self.spin_us * 1000,
            fifo: self.fifo,
            cpu: self.cpu,
            lock_memory: true,
        }
    }

    fn watchdog(&self) -> Duration {
        Duration::from_secs_f64(self.watchdog.max(0.1))
    }

    /// Arguments that reproduce these options for a child process.
    fn child_args(&self) -> Vec<String> {
        let mut v = vec!["--prefix".to_string(), self.prefix.clone()];
        v.push(if self.realtime {
            "--realtime".into()
        } else {
            "--lockstep".into()
        });
        if let Some(p) = self.fifo {
            v.extend(["--fifo".into(), p.to_string()]);
        }
        if let Some(c) = self.cpu {
            v.extend(["--cpu".into(), c.to_string()]);
        }
        if self.spin_us > 0 {
            v.extend(["--spin-us".into(), self.spin_us.to_string()]);
        }
        v.extend(["--watchdog".into(), self.watchdog.to_string()]);
        v
    }
}

/// The first deadline of the shared 1 ms grid at least 20 ms from now: every real-time
/// process that starts within that window lands on the same grid.
fn grid_start() -> u64 {
    let now = os::monotonic_ns() + 20_000_000;
    now.div_ceil(1_000_000) * 1_000_000
}

/// The five latency figures of a summary as the JSON object scripts read.
pub(crate) fn summary_json(s: &Summary) -> serde_json::Value {
    serde_json::json!({"min_us": s.min_us, "p50_us": s.p50_us, "p99_us": s.p99_us, "p999_us": s.p999_us, "max_us": s.max_us})
}

fn write_stats(path: &Option<PathBuf>, value: serde_json::Value) -> Result<()> {
    if let Some(path) = path {
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, serde_json::to_string_pretty(&value)?)
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    }
    Ok(())
}

fn rt_json(stats: &RtStats) -> serde_json::Value {
    serde_json::json!({
        "cycles": stats.cycles,
        "overruns": stats.overruns,
        "lateness": summary_json(&stats.lateness.summary()),
        "step": summary_json(&stats.duration.summary()),
        "lateness_buckets": stats.lateness.buckets().collect::<Vec<_>>(),
    })
}

/// Runs `body` on the real-time grid from `start_ns` until it says stop, SIGINT/SIGTERM
/// arrives, or it fails; returns the loop's timing statistics or the failure.
fn run_until_error(
    opts: &RtOptions,
    start_ns: u64,
    mut body: impl FnMut(u64, u64) -> Result<Flow, tactus_ipc::IpcError>,
) -> Result<RtStats> {
    let mut stats = RtStats::default();
    let mut error = None;
    run_realtime(opts, start_ns, &mut stats, |cycle, deadline| {
        body(cycle, deadline).unwrap_or_else(|e| {
            error = Some(e);
            Flow::Stop
        })
    });
    match error {
        Some(e) => Err(e.into()),
        None => Ok(stats),
    }
}

fn warn_all(who: &str, warnings: Vec<String>) {
    for w in warnings {
        eprintln!("tactus {who}: warning: {w}");
    }
}

/// The robot state of the simulator as a message.
pub(crate) fn state_message(state: &RobotState, now_ns: u64) -> JointSample {
    let stamp = Stamp {
        tick: state.tick.0,
        monotonic_ns: now_ns,
    };
    let mut faults = 0;
    if state.holding[0] {
        faults |= fault::LEFT_HOLDING;
    }
    if state.holding[1] {
        faults |= fault::RIGHT_HOLDING;
    }
    JointSample {
        version: MESSAGE_VERSION,
        mode: [state.mode[0] as u8, state.mode[1] as u8],
        faults,
        sequence: 0,
        robot: stamp,
        sampled: stamp,
        position: state.position,
        velocity: state.velocity,
        effort: state.effort,
        gripper: state.gripper,
    }
}

/// A command message as the robot backend's command.
pub(crate) fn robot_command(cmd: &JointCommand) -> RobotCommand {
    let mut out = RobotCommand::default();
    for side in Side::BOTH {
        let o = side.joint_offset();
        if cmd.arms & arm_bits::of(side) != 0 {
            out.arms[side.index()] = Some(ArmCommand {
                position: std::array::from_fn(|j| cmd.position[o + j]),
                velocity: std::array::from_fn(|j| cmd.velocity[o + j]),
            });
        }
        if cmd.grippers & arm_bits::of(side) != 0 {
            out.grippers[side.index()] = Some(cmd.gripper[side.index()]);
        }
    }
    out
}

/// Interpolator limits: URDF positions and velocities, configured accelerations and jerks.
pub fn interp_config(model: &BaxterModel, robot: &RobotConfig) -> InterpConfig {
    let limits = |side: Side| {
        let arm = model.arm(side);
        ArmLimits {
            lower: arm.lower(),
            upper: arm.upper(),
            velocity: std::array::from_fn(|j| arm.joints[j].velocity),
            acceleration: robot.limits.acceleration,
            jerk: robot.limits.jerk,
        }
    };
    InterpConfig {
        limits: [limits(Side::Left), limits(Side::Right)],
        sample_timeout_ticks: 20,
    }
}

// ---------------------------------------------------------------------------------------------
// tactus sim --lockstep | --realtime

/// Options of the simulated-robot process.
#[derive(clap::Args, Debug, Clone)]
pub struct SimProcessArgs {
    #[command(flatten)]
    pub stack: StackArgs,
    #[command(flatten)]
    pub run: RobotRunArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// How the simulated robot runs; shared by `tactus sim` and `tactus up`.
#[derive(clap::Args, Debug, Clone)]
pub struct RobotRunArgs {
    /// Seed of the simulated robot's sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Stop after this many robot ticks (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Lockstep: the robot steps only as far as clock grants allow (a test or conductor
    /// drives time).
    #[arg(long)]
    pub paused: bool,
}

/// Runs the simulated robot as a process.
pub fn run_sim(args: &SimProcessArgs) -> Result<()> {
    os::install_termination_handler();
    let model = args.model.model()?;
    let config = args.model.config()?;
    let mut sim = SimBaxter::new(model, config, args.run.seed);
    let bus = Bus::new(&args.stack.prefix, "tactus-sim")?;
    let commands = bus.subscriber::<RobotCommandTopic>()?;
    let grants = bus.subscriber::<ClockTopic>()?;
    let states = bus.publisher::<RobotStateTopic>()?;
    let limit = args.run.ticks.unwrap_or(u64::MAX);
    let mut latency = Histogram::new();
    if args.stack.realtime {
        let opts = args.stack.rt_options(0);
        warn_all("sim", prepare_thread(&opts));
        let start = grid_start();
        let stats = run_until_error(&opts, start, |_, deadline| {
            let now = os::monotonic_ns();
            if let Some(cmd) = commands.latest()? {
                if cmd.sample.monotonic_ns > 0 {
                    latency.record(now.saturating_sub(cmd.sample.monotonic_ns));
                }
                // Commands are validated by the interpolator; the robot refuses NaN itself.
                let _ = sim.command(&robot_command(&cmd));
            }
            // Robot time follows the wall clock: after an overrun, catch up the lost steps.
            let target_tick = (deadline - start) / 1_000_000 + 1;
            while sim.tick().0 < target_tick.min(limit) {
                sim.step();
            }
            states.send(&state_message(sim.sensed(), os::monotonic_ns()))?;
            Ok(if sim.tick().0 >= limit {
                Flow::Stop
            } else {
                Flow::Continue
            })
        })?;
        write_stats(
            &args.stack.stats,
            serde_json::json!({"process": "sim", "rt": rt_json(&stats), "sampler_to_robot": summary_json(&latency.summary()), "latency_samples": latency.count()}),
        )?;
        return Ok(());
    }
    // Lockstep.
    states.send(&state_message(sim.sensed(), 0))?;
    let watchdog = args.stack.watchdog();
    let mut granted = if args.run.paused { 0 } else { u64::MAX };
    let mut saw_interp = false;
    let mut polls = 0u32;
    // On the first tick, give a starting interpolator 2 s to appear.
    let mut startup_grace = Some(os::monotonic_ns() + 2_000_000_000);
    while sim.tick().0 < limit && !os::termination_requested() {
        let n = sim.tick().0;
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
                Err(e) => return Err(stalled("clock grant")(e)),
            };
        }
        // Wait for the interpolator's command for tick n, unless no interpolator is there
        // (then the robot runs on and holds after its command timeout, as the real one would).
        let grace_until = startup_grace.take();
        let command = wait_for(
            watchdog,
            || -> Result<Option<Option<JointCommand>>, tactus_ipc::IpcError> {
                while let Some(cmd) = commands.next()? {
                    if cmd.stamp.tick == n {
                        return Ok(Some(Some(cmd)));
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
        .map_err(stalled("command"))?;
        if let Some(cmd) = command {
            let _ = sim.command(&robot_command(&cmd));
        }
        sim.step();
        states.send(&state_message(sim.sensed(), 0))?;
    }
    Ok(())
}

fn stalled<E: std::error::Error + Send + Sync + 'static>(
    what: &'static str,
) -> impl FnOnce(WaitError<E>) -> anyhow::Error {
    move |e| anyhow::Error::new(e).context(format!("waiting for the {what}"))
}

// ---------------------------------------------------------------------------------------------
// tactus sampler

/// Options of the sampler process.
#[derive(clap::Args, Debug, Clone)]
pub struct SamplerArgs {
    #[command(flatten)]
    pub stack: StackArgs,
}

/// Runs the sampler as a process.
pub fn run_sampler(args: &SamplerArgs) -> Result<()> {
    os::install_termination_handler();
    let bus = Bus::new(&args.stack.prefix, "tactus-sampler")?;
    let robot = bus.subscriber::<RobotStateTopic>()?;
    let samples = bus.publisher::<SampleTopic>()?;
    let mut sampler = Sampler::new();
    if args.stack.realtime {
        let opts = args.stack.rt_options(200);
        warn_all("sampler", prepare_thread(&opts));
        let stats = run_until_error(&opts, grid_start(), |_, _| {
            if let Some(s) = sampler.step(robot.latest()?.as_ref(), os::monotonic_ns()) {
                samples.send(&s)?;
            }
            Ok(Flow::Continue)
        })?;
        return write_stats(
            &args.stack.stats,
            serde_json::json!({"process": "sampler", "rt": rt_json(&stats), "produced": sampler.produced, "skipped_robot_ticks": sampler.skipped}),
        );
    }
    let watchdog = args.stack.watchdog();
    while !os::termination_requested() {
        let state = match wait_for(watchdog, || {
            samples.update_connections()?;
            robot.next()
        }) {
            Ok(s) => s,
            Err(WaitError::Terminated) => break,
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
    if sampler.skipped > 0 {
        eprintln!(
            "tactus sampler: {} robot ticks never reached the sampler",
            sampler.skipped
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// tactus interp

/// Options of the interpolator process.
#[derive(clap::Args, Debug, Clone)]
pub struct InterpArgs {
    #[command(flatten)]
    pub stack: StackArgs,
    /// Ticks without robot samples after which commanding stops (fault).
    #[arg(long, default_value_t = 20)]
    pub sample_timeout: u64,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Goals received this tick, in a fixed buffer (no allocation on the loop).
mod goal_batch {
    use tactus_ipc::TrajectoryGoal;

    /// Up to 16 goals per tick; more wait for the next tick in the subscriber's buffer.
    pub struct Batch {
        goals: [TrajectoryGoal; 16],
        len: usize,
    }

    impl Batch {
        pub fn new() -> Batch {
            Batch {
                goals: [TrajectoryGoal::empty(tactus_ipc::GoalKind::KeepAlive, 0); 16],
                len: 0,
            }
        }

        pub fn fill(
            &mut self,
            sub: &tactus_ipc::Sub<tactus_ipc::bus::GoalTopic>,
        ) -> Result<(), tactus_ipc::IpcError> {
            self.len = 0;
            while self.len < self.goals.len() {
                match sub.next()? {
                    Some(g) => {
                        self.goals[self.len] = g;
                        self.len += 1;
                    }
                    None => break,
                }
            }
            Ok(())
        }

        pub fn as_slice(&self) -> &[TrajectoryGoal] {
            &self.goals[..self.len]
        }
    }
}

/// Runs the interpolator as a process.
pub fn run_interp(args: &InterpArgs) -> Result<()> {
    os::install_termination_handler();
    let model = args.model.model()?;
    let robot = args.model.config()?;
    let mut config = interp_config(&model, &robot);
    config.sample_timeout_ticks = args.sample_timeout;
    let mut interp = Interpolator::new(config);
    let bus = Bus::new(&args.stack.prefix, "tactus-interp")?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let goals = bus.subscriber::<GoalTopic>()?;
    let commands = bus.publisher::<RobotCommandTopic>()?;
    let statuses = bus.publisher::<StatusTopic>()?;
    let mut batch = Box::new(goal_batch::Batch::new());
    let mut latency = Histogram::new();
    let publish = |interp: &mut Interpolator,
                   cmd: Option<JointCommand>,
                   now_ns: u64|
     -> Result<(), tactus_ipc::IpcError> {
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
    if args.stack.realtime {
        let opts = args.stack.rt_options(400);
        warn_all("interp", prepare_thread(&opts));
        let mut was_faulted = false;
        let stats = run_until_error(&opts, grid_start(), |_, _| {
            if interp.faulted() != was_faulted {
                // Rare (a transition), so reporting from the loop costs nothing in steady state.
                was_faulted = interp.faulted();
                if was_faulted {
                    eprintln!("tactus interp: fault: robot samples stopped; commanding stopped");
                } else {
                    eprintln!("tactus interp: samples are back; holding where the robot is");
                }
            }
            let sample = samples.latest()?;
            batch.fill(&goals)?;
            let now = os::monotonic_ns();
            if let Some(s) = &sample
                && s.sampled.monotonic_ns > 0
            {
                latency.record(now.saturating_sub(s.sampled.monotonic_ns));
            }
            let cmd = interp.step(sample.as_ref(), batch.as_slice());
            publish(&mut interp, cmd, now)?;
            Ok(Flow::Continue)
        })?;
        return write_stats(
            &args.stack.stats,
            serde_json::json!({"process": "interp", "rt": rt_json(&stats), "sampler_to_interp": summary_json(&latency.summary()), "dropped_statuses": interp.dropped_statuses(), "latency_samples": latency.count()}),
        );
    }
    let watchdog = args.stack.watchdog();
    while !os::termination_requested() {
        let sample = match wait_for(watchdog, || samples.next()) {
            Ok(s) => s,
            Err(WaitError::Terminated) => break,
            Err(WaitError::Timeout(_)) => {
                eprintln!("tactus interp: samples stopped for {watchdog:?}; exiting");
                break;
            }
            Err(WaitError::Poll(e)) => return Err(e.into()),
        };
        batch.fill(&goals)?;
        let cmd = interp.step(Some(&sample), batch.as_slice());
        publish(&mut interp, cmd, 0)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// tactus up

/// Options of the supervisor.
#[derive(clap::Args, Debug, Clone)]
pub struct UpArgs {
    #[command(flatten)]
    pub stack: StackArgs,
    #[command(flatten)]
    pub run: RobotRunArgs,
    /// Write each process's timing statistics as JSON into this folder on exit.
    #[arg(long, value_name = "DIR")]
    pub stats_dir: Option<PathBuf>,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Starts sim, sampler and interpolator as separate processes and supervises them.
pub fn run_up(args: &UpArgs) -> Result<()> {
    os::install_termination_handler();
    let exe = std::env::current_exe().context("locating the tactus binary")?;
    if let Some(dir) = &args.stats_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut model_args = Vec::new();
    if let Some(u) = &args.model.urdf {
        model_args.extend(["--urdf".to_string(), u.display().to_string()]);
    }
    if let Some(c) = &args.model.config {
        model_args.extend(["--config".to_string(), c.display().to_string()]);
    }
    let stats = |name: &str| -> Vec<String> {
        args.stats_dir
            .as_ref()
            .map(|d| {
                vec![
                    "--stats".to_string(),
                    d.join(format!("{name}.json")).display().to_string(),
                ]
            })
            .unwrap_or_default()
    };
    let mut sim_args = vec!["sim".to_string()];
    sim_args.extend(args.stack.child_args());
    sim_args.extend(["--seed".into(), args.run.seed.to_string()]);
    if let Some(t) = args.run.ticks {
        sim_args.extend(["--ticks".into(), t.to_string()]);
    }
    if args.run.paused {
        sim_args.push("--paused".into());
    }
    sim_args.extend(model_args.iter().cloned());
    sim_args.extend(stats("sim"));
    let mut sampler_args = vec!["sampler".to_string()];
    sampler_args.extend(args.stack.child_args());
    sampler_args.extend(stats("sampler"));
    let mut interp_args = vec!["interp".to_string()];
    interp_args.extend(args.stack.child_args());
    interp_args.extend(model_args.iter().cloned());
    interp_args.extend(stats("interp"));
    let mut children: Vec<(&str, std::process::Child)> = Vec::new();
    // Consumers first, so no tick is produced before its reader exists.
    for (name, a) in [
        ("interp", &interp_args),
        ("sampler", &sampler_args),
        ("sim", &sim_args),
    ] {
        let mut command = std::process::Command::new(&exe);
        command.args(a);
        stop_with_parent(&mut command);
        let child = command
            .spawn()
            .with_context(|| format!("starting the {name} process"))?;
        eprintln!("tactus up: started {name} (pid {})", child.id());
        children.push((name, child));
    }
    let mode = if args.stack.realtime {
        "real time"
    } else {
        "lockstep"
    };
    eprintln!(
        "tactus up: stack {:?} running in {mode}; Ctrl-C stops it",
        args.stack.prefix
    );
    let mut failed = false;
    loop {
        if os::termination_requested() {
            break;
        }
        let mut sim_done = false;
        for (name, child) in &mut children {
            if let Some(status) = child.try_wait()? {
                if *name == "sim" && status.success() {
                    sim_done = true;
                } else if !status.success() || *name != "sim" {
                    eprintln!(
                        "tactus up: {name} exited ({status}); the others keep running safely (the robot holds after its command timeout)"
                    );
                    failed |= !status.success();
                }
            }
        }
        children.retain_mut(|(_, c)| c.try_wait().ok().flatten().is_none());
        if sim_done || children.is_empty() || !children.iter().any(|(n, _)| *n == "sim") {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for (name, child) in &mut children {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        match child.wait() {
            Ok(status) if status.success() => {}
            Ok(status) => eprintln!("tactus up: {name} ended with {status}"),
            Err(e) => eprintln!("tactus up: waiting for {name}: {e}"),
        }
    }
    if failed {
        bail!("a stack process failed (see above)");
    }
    eprintln!("tactus up: stopped");
    Ok(())
}

/// Makes a child process receive SIGTERM when this process dies, however it dies (a stack
/// process never outlives its supervisor).
pub(crate) fn stop_with_parent(command: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl(2) only, between fork and exec.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
}

// ---------------------------------------------------------------------------------------------
// tactus goal

/// Options of the goal client.
#[derive(clap::Args, Debug, Clone)]
#[command(allow_negative_numbers = true)]
pub struct GoalArgs {
    /// Stack prefix.
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Which arm.
    #[arg(long, value_parser = crate::kin::parse_side)]
    pub arm: Side,
    /// A named pose (neutral, arms-up, arms-out, hands-forward, wave).
    #[arg(long, conflicts_with = "joints", required_unless_present = "joints")]
    pub pose: Option<String>,
    /// Seven joint angles s0..w2 [rad], comma separated.
    #[arg(long, value_delimiter = ',', num_args = 7)]
    pub joints: Option<Vec<f64>>,
    /// Arrival time after now, e.g. `+1.5s` or `1500ms`.
    #[arg(long, default_value = "+2s", value_parser = parse_offset)]
    pub at: f64,
    /// Goal id (default: derived from the clock).
    #[arg(long)]
    pub id: Option<u64>,
    /// Lease [ms]: if this client dies, the arm stops within that time; 0 = no lease.
    #[arg(long, default_value_t = 300)]
    pub lease_ms: u32,
    /// Give up waiting for the stack after this long [s].
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
}

fn parse_offset(s: &str) -> Result<f64, String> {
    let t = s.trim().trim_start_matches('+');
    let (num, scale) = if let Some(ms) = t.strip_suffix("ms") {
        (ms, 1e-3)
    } else if let Some(sec) = t.strip_suffix('s') {
        (sec, 1.0)
    } else {
        (t, 1.0)
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("{s:?} is not a time such as +1.5s or 800ms"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("{s:?} must be a time from now, not negative"));
    }
    Ok(v * scale)
}

/// Sends one goal and prints its statuses until it ends.
pub fn run_goal(args: &GoalArgs) -> Result<()> {
    os::install_termination_handler();
    let target: [f64; ARM_JOINTS] = match (&args.pose, &args.joints) {
        (Some(name), _) => tactus_sim::poses::named_pose(name, args.arm).with_context(|| {
            format!(
                "unknown pose {name:?}; known poses: {}",
                tactus_sim::poses::pose_names().join(", ")
            )
        })?,
        (None, Some(j)) => std::array::from_fn(|k| j[k]),
        (None, None) => bail!("give --pose NAME or --joints s0,s1,e0,e1,w0,w1,w2"),
    };
    let bus = Bus::new(&args.prefix, &format!("tactus-goal-{}", std::process::id()))?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let statuses = bus.subscriber::<StatusTopic>()?;
    let goals = bus.publisher::<GoalTopic>()?;
    let timeout = Duration::from_secs_f64(args.timeout.max(0.1));
    let latest = wait_for(timeout, || samples.latest()).map_err(|e| {
        anyhow::Error::new(e).context(format!(
            "no samples from stack {:?}: is `tactus up` running?",
            args.prefix
        ))
    })?;
    wait_for(timeout, || {
        bus.subscriber_count::<GoalTopic>()
            .map(|n| (n > 0).then_some(()))
    })
    .map_err(|e| {
        anyhow::Error::new(e).context("no interpolator listens for goals: is `tactus up` running?")
    })?;
    if latest.arm_mode(args.arm) == ArmMode::ZeroGravity {
        bail!("the {} arm is in zero-gravity mode", args.arm);
    }
    let now = latest.robot.tick;
    let arrival = now + (args.at * 1000.0).round() as u64;
    let id = args
        .id
        .unwrap_or_else(|| os::monotonic_ns() ^ u64::from(std::process::id()));
    let mut goal = TrajectoryGoal::target(id, args.arm, target, arrival);
    goal.lease_ticks = args.lease_ms;
    goal.stamp = Stamp {
        tick: now,
        monotonic_ns: os::monotonic_ns(),
    };
    goals.send(&goal)?;
    println!(
        "goal {id}: {} arm to {:?} at tick {arrival} ({:+.3} s from tick {now})",
        args.arm, target, args.at
    );
    let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, id);
    keep.arms = arm_bits::of(args.arm);
    let started = os::monotonic_ns();
    let mut last_keep = started;
    loop {
        while let Some(s) = statuses.next()? {
            if s.goal_id != id {
                continue;
            }
            let state = s.goal_state();
            match state {
                GoalState::Late => println!(
                    "goal {id}: late by {:.0} ms, arrives at tick {}: {}",
                    s.late_ms,
                    s.arrival_tick,
                    s.text()
                ),
                GoalState::Rejected | GoalState::Aborted => {
                    println!(
                        "goal {id}: {state:?} ({:?}): {}",
                        GoalReason::from_u16(s.reason),
                        s.text()
                    );
                    bail!(
                        "goal {id} {}: {}",
                        if state == GoalState::Rejected {
                            "rejected"
                        } else {
                            "aborted"
                        },
                        s.text()
                    );
                }
                GoalState::Reached => println!("goal {id}: Reached at tick {}", s.arrival_tick),
                _ => println!(
                    "goal {id}: {state:?} at tick {} ({})",
                    s.stamp.tick,
                    s.text()
                ),
            }
            if state == GoalState::Reached {
                return Ok(());
            }
        }
        let t = os::monotonic_ns();
        if os::termination_requested() {
            // Dying on purpose: stop the arm now instead of waiting out the lease.
            let mut cancel = TrajectoryGoal::empty(GoalKind::Cancel, id);
            cancel.arms = arm_bits::of(args.arm);
            goals.send(&cancel)?;
            bail!("interrupted: goal {id} cancelled");
        }
        if args.lease_ms > 0 && t - last_keep > u64::from(args.lease_ms) * 1_000_000 / 3 {
            goals.send(&keep)?;
            last_keep = t;
        }
        if t - started > timeout.as_nanos() as u64 + (args.at * 1e9) as u64 {
            bail!(
                "no final status for goal {id} within {:?} after its arrival time",
                timeout
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
