//! The stack's command line: `tactus robot` / `tactus sim`, `tactus sampler`, `tactus interp`
//! (one process each), `tactus up` (all three, supervised) and `tactus goal`. The processes,
//! their protocol and the supervisor are `tactus_rt::stack`; this module only turns flags
//! into a [`StackConfig`] and prints.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use tactus_ipc::{ARM_JOINTS, ArmMode, GoalReason, GoalState, Side, Stamp, TrajectoryGoal};
use tactus_rt::os;
use tactus_rt::stack::{
    ChildOutput, GoalClient, GoalOutcome, Role, StackClock, StackConfig, Supervisor,
};

use crate::args::{ModelArgs, load_model, load_robot_config};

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
    /// Lockstep: give up when the input stops for this long [s] (a peer died).
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = crate::args::seconds)]
    pub watchdog: f64,
}

impl StackArgs {
    /// Writes these options into a stack description.
    fn apply(&self, config: &mut StackConfig) {
        config.prefix = self.prefix.clone();
        config.clock = if self.realtime {
            StackClock::Realtime
        } else {
            StackClock::Lockstep
        };
        config.realtime.fifo = self.fifo;
        config.realtime.cpu = self.cpu;
        config.realtime.spin_us = self.spin_us;
        config.watchdog_s = self.watchdog;
    }
}

/// What a single stack process is given: flags, or (from the supervisor) the whole
/// description.
#[derive(clap::Args, Debug, Clone)]
pub struct RoleArgs {
    #[command(flatten)]
    pub stack: StackArgs,
    /// Write this process's timing statistics as JSON here on exit.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// The whole stack description as TOML (how `tactus up` starts its processes; the
    /// other options are then ignored).
    #[arg(long, value_name = "TOML", hide = true)]
    pub stack_toml: Option<String>,
}

impl RoleArgs {
    /// The stack description and the statistics file of `role`; `more` adds the
    /// role's own flags when no description was handed over.
    fn resolve(
        &self,
        role: Role,
        more: impl FnOnce(&mut StackConfig),
    ) -> Result<(StackConfig, Option<PathBuf>)> {
        if let Some(text) = &self.stack_toml {
            let config = StackConfig::from_toml(text).context("reading the stack description")?;
            let stats = config.stats_file(role);
            return Ok((config, stats));
        }
        let mut config = StackConfig::default();
        self.stack.apply(&mut config);
        more(&mut config);
        config.validate()?;
        Ok((config, self.stats.clone()))
    }
}

/// How the robot runs; shared by `tactus robot`, `tactus sim` and `tactus up`.
#[derive(clap::Args, Debug, Clone)]
pub struct RobotRunArgs {
    #[command(flatten)]
    pub choice: crate::robots::RobotChoice,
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

impl RobotRunArgs {
    /// Writes the robot's options into a stack description. A hardware robot has its own
    /// clock, so `--robot ros` runs in real time unless `--lockstep` was asked for (which
    /// then fails, saying why).
    fn apply(&self, config: &mut StackConfig, stack: &StackArgs) {
        self.choice.apply(&mut config.robot);
        config.robot.seed = self.seed;
        config.robot.ticks = self.ticks;
        config.robot.paused = self.paused;
        if self.choice.has_own_clock() && !stack.lockstep {
            config.clock = StackClock::Realtime;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// tactus robot | tactus sim

/// Options of the robot process.
#[derive(clap::Args, Debug, Clone)]
pub struct RobotProcessArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    #[command(flatten)]
    pub run: RobotRunArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Runs the robot process.
pub fn run_robot(args: &RobotProcessArgs) -> Result<()> {
    let (config, stats) = args.role.resolve(Role::Robot, |c| {
        args.run.apply(c, &args.role.stack);
        c.model = args.model.source();
    })?;
    let mut backend = crate::robots::open_backend(&config)?;
    let limits = load_model(&config.model)?.arm_limits(&load_robot_config(&config.model)?);
    tactus_rt::stack::run_robot(&config, limits, backend.as_mut(), stats.as_deref())?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// tactus sampler

/// Options of the sampler process.
#[derive(clap::Args, Debug, Clone)]
pub struct SamplerArgs {
    #[command(flatten)]
    pub role: RoleArgs,
}

/// Runs the sampler process.
pub fn run_sampler(args: &SamplerArgs) -> Result<()> {
    let (config, stats) = args.role.resolve(Role::Sampler, |_| {})?;
    tactus_rt::stack::run_sampler(&config, stats.as_deref())?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// tactus interp

/// Options of the interpolator process.
#[derive(clap::Args, Debug, Clone)]
pub struct InterpArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    /// Ticks without robot samples after which commanding stops (fault).
    #[arg(long, default_value_t = 20)]
    pub sample_timeout: u64,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Runs the interpolator process.
pub fn run_interp(args: &InterpArgs) -> Result<()> {
    let (config, stats) = args.role.resolve(Role::Interp, |c| {
        c.sample_timeout_ticks = args.sample_timeout;
        c.model = args.model.source();
    })?;
    let limits = load_model(&config.model)?.arm_limits(&load_robot_config(&config.model)?);
    tactus_rt::stack::run_interp(&config, limits, stats.as_deref())?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// tactus up

/// Options of the supervisor.
#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "Examples:\n  \
    tactus up --realtime                       # simulated robot, sampler, interpolator at 1 kHz\n  \
    tactus up --lockstep --paused --prefix t1  # a stack whose time a test or conductor grants\n  \
    tactus up --print-stack-config > s.toml && tactus up --stack-config s.toml")]
pub struct UpArgs {
    #[command(flatten)]
    pub stack: StackArgs,
    #[command(flatten)]
    pub run: RobotRunArgs,
    /// Write each process's timing statistics as JSON into this folder on exit.
    #[arg(long, value_name = "DIR")]
    pub stats_dir: Option<PathBuf>,
    /// Read the whole stack description from this TOML file instead of the options
    /// (`--print-stack-config` shows every field).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["realtime", "lockstep", "fifo", "cpu", "paused", "ticks", "stats_dir"])]
    pub stack_config: Option<PathBuf>,
    /// Print the stack description these options make (TOML) and exit.
    #[arg(long)]
    pub print_stack_config: bool,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub view: crate::view::ViewOption,
}

impl UpArgs {
    /// The stack these options describe.
    pub fn stack_config(&self) -> Result<StackConfig> {
        if let Some(path) = &self.stack_config {
            let config = StackConfig::from_file(path)?;
            crate::robots::parse_robot(&config.robot.kind)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            return Ok(config);
        }
        let mut config = StackConfig::default();
        self.stack.apply(&mut config);
        self.run.apply(&mut config, &self.stack);
        config.model = self.model.source();
        config.stats_dir = self.stats_dir.clone();
        config.validate()?;
        Ok(config)
    }
}

/// Starts robot, sampler and interpolator as separate processes and supervises them.
pub fn run_up(args: &UpArgs) -> Result<()> {
    let config = args.stack_config()?;
    if args.print_stack_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    os::install_termination_handler();
    let supervisor = Supervisor::start(&Supervisor::current_exe()?, &config, ChildOutput::Inherit)?;
    let _view = args.view.start(&config.prefix, &config.model, false)?;
    let mode = if config.realtime() {
        "real time"
    } else {
        "lockstep"
    };
    eprintln!(
        "tactus up: stack {:?} running in {mode}; Ctrl-C stops it",
        config.prefix
    );
    supervisor.wait()?;
    Ok(())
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
    #[arg(long, value_name = "S", default_value_t = 30.0, value_parser = crate::args::seconds)]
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
    let timeout = Duration::from_secs_f64(args.timeout.clamp(0.1, 86_400.0));
    let (client, latest) = GoalClient::connect(&args.prefix, timeout)?;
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
    println!(
        "goal {id}: {} arm to {:?} at tick {arrival} ({:+.3} s from tick {now})",
        args.arm, target, args.at
    );
    let outcome = client.follow(&goal, args.at, timeout, |s| {
        let state = s.goal_state();
        match state {
            GoalState::Late => println!(
                "goal {id}: late by {:.0} ms, arrives at tick {}: {}",
                s.late_ms,
                s.arrival_tick,
                s.text()
            ),
            GoalState::Rejected | GoalState::Aborted => println!(
                "goal {id}: {state:?} ({:?}): {}",
                GoalReason::from_u16(s.reason),
                s.text()
            ),
            GoalState::Reached => {}
            _ => println!(
                "goal {id}: {state:?} at tick {} ({})",
                s.stamp.tick,
                s.text()
            ),
        }
    })?;
    let GoalOutcome::Reached { tick } = outcome;
    println!("goal {id}: Reached at tick {tick}");
    Ok(())
}
