//! `tactus chaos`: the fault campaign. Runs a real-time stack (simulated robot, sampler,
//! interpolator as separate processes) with a motion always in progress, injects seeded
//! faults into a random process at random moments — SIGKILL and a restart after 50–300 ms,
//! SIGSTOP for 5–500 ms then SIGCONT, SIGTERM and a restart — and measures, from the
//! commands the robot gets and every sample, whether the arm ever jumped or left its limits.

use std::fs::File;
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use crossbeam_channel::{Receiver, Sender};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactus_ipc::bus::{GoalTopic, RobotCommandTopic, SampleTopic};
use tactus_ipc::{Bus, GoalKind, Side, TrajectoryGoal, arm_bits};
use tactus_rt::os;
use tactus_rt::stack::{Role, StackClock, StackConfig, Supervisor, stop_with_parent};
use tactus_sim::poses::named_pose;

use crate::args::ModelArgs;
pub use tactus_rt::observe::{FaultSpan, Figures, Observer};

/// Run a fault campaign against a real-time stack and measure that the arm never jumps.
///
/// Every fault goes to a process chosen at random (seeded): SIGKILL, then a restart 50–300 ms
/// later; SIGSTOP for 5–500 ms, then SIGCONT; or SIGTERM and a restart. Meanwhile both arms
/// move between two poses all the time (goals with a lease). Measured at the robot's command
/// topic and from every sample (read as `tactus capture` reads them): commands beyond a
/// limit, the largest command step (bound: the joint's velocity limit over the ticks between
/// two commands; 0.025 rad from the measured arm for the first command of a new run), the
/// longest time from the last command to the robot holding, samples lost outside the faults,
/// and the time to commands after a restart. Exits with an error if any command broke a
/// limit or a bound.
#[derive(clap::Args, Debug)]
#[command(after_help = "Examples:\n  \
    tactus chaos --faults 20 --seed 1\n  \
    tactus chaos --faults 1000 --seed 7 --json > chaos.json\n  \
    tactus chaos --robot ros --enable --faults 1000 --json   # a Baxter at ROS_MASTER_URI\n\n\
The JSON object has at least: faults, limit_violations, max_step_rad, steps_beyond_bound, \
max_hold_ms, lost_samples_outside_faults, max_recovery_ms.")]
pub struct ChaosCmd {
    /// Faults to inject.
    #[arg(long, default_value_t = 20)]
    pub faults: u64,
    /// Seed of the fault schedule (which process, which fault, when, how long).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// Shortest time between two faults [ms].
    #[arg(long, value_name = "MS", default_value_t = 300)]
    pub min_gap_ms: u64,
    /// Longest time between two faults [ms].
    #[arg(long, value_name = "MS", default_value_t = 1200)]
    pub max_gap_ms: u64,
    /// Stack prefix (default: a private one).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Append the stack processes' output to this file (default: a file in a private
    /// temporary folder, named on failure).
    #[arg(long, value_name = "FILE")]
    pub log: Option<PathBuf>,
    /// Write, for the first violations, the samples and commands just before each (the
    /// violating joint), to this file.
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    /// Which robot the stack drives: the built-in simulator, or a Baxter over ROS 1 (its
    /// robot process is faulted like the others; the Baxter, or `tactus sim --ros`, is not).
    #[command(flatten)]
    pub robot: crate::robots::RobotChoice,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Messages before a violation that `--trace` writes.
const TRACE_MESSAGES: usize = 80;

/// One kind of fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    /// SIGKILL, then a restart this long after.
    Kill { restart_after_ms: u64 },
    /// SIGSTOP for this long, then SIGCONT.
    Pause { ms: u64 },
    /// SIGTERM, then a restart.
    Terminate,
}

impl Fault {
    fn draw(rng: &mut ChaCha8Rng) -> Fault {
        match rng.random_range(0..3) {
            0 => Fault::Kill {
                restart_after_ms: rng.random_range(50..=300),
            },
            1 => Fault::Pause {
                ms: rng.random_range(5..=500),
            },
            _ => Fault::Terminate,
        }
    }

    /// The signal that starts it.
    fn signal_name(self) -> &'static str {
        match self {
            Fault::Kill { .. } => "SIGKILL",
            Fault::Pause { .. } => "SIGSTOP",
            Fault::Terminate => "SIGTERM",
        }
    }

    fn describe(self, role: Role) -> String {
        match self {
            Fault::Kill { restart_after_ms } => {
                format!("SIGKILL {role}, restart after {restart_after_ms} ms")
            }
            Fault::Pause { ms } => format!("SIGSTOP {role} for {ms} ms"),
            Fault::Terminate => format!("SIGTERM {role}, restart"),
        }
    }
}

/// The stack's processes, started and restarted by the campaign itself (a supervisor would
/// stop the stack after a few restarts).
struct Processes {
    exe: PathBuf,
    config: StackConfig,
    log: File,
    children: Vec<(Role, Child)>,
}

impl Processes {
    fn spawn(&mut self, role: Role) -> Result<()> {
        let mut command = Supervisor::command(&self.exe, role, &self.config);
        command
            .stdout(Stdio::null())
            .stderr(self.log.try_clone().context("the log file")?);
        stop_with_parent(&mut command);
        let child = command
            .spawn()
            .with_context(|| format!("starting the {role} process"))?;
        self.children.retain(|(r, _)| *r != role);
        self.children.push((role, child));
        Ok(())
    }

    fn pid(&self, role: Role) -> i32 {
        self.children
            .iter()
            .find(|(r, _)| *r == role)
            .map_or(0, |(_, c)| c.id() as i32)
    }

    fn signal(&self, role: Role, sig: i32) {
        let pid = self.pid(role);
        if pid > 0 {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(pid, sig) };
        }
    }

    /// Waits for `role`'s process to end (killing it after 5 s).
    fn reap(&mut self, role: Role) {
        if let Some((_, child)) = self.children.iter_mut().find(|(r, _)| *r == role) {
            let deadline = Instant::now() + Duration::from_secs(5);
            while child.try_wait().ok().flatten().is_none() {
                if Instant::now() > deadline {
                    let _ = child.kill();
                    let _ = child.wait();
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }

    fn stop_all(&mut self) {
        for (_, child) in &self.children {
            // SAFETY: kill(2) on our own children; a stopped one is continued to end.
            unsafe {
                libc::kill(child.id() as i32, libc::SIGCONT);
                libc::kill(child.id() as i32, libc::SIGTERM);
            }
        }
        for role in Role::START_ORDER {
            self.reap(role);
        }
        self.children.clear();
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// What the observer thread shares while it runs.
#[derive(Default)]
struct Seen {
    commands: AtomicU64,
    /// Monotonic time of the newest command.
    last_command_ns: AtomicU64,
    stop: AtomicBool,
}

/// Reads every sample and command until told to stop; returns the observer's figures.
fn observe(
    prefix: String,
    mut observer: Observer,
    faults: Receiver<FaultSpan>,
    seen: Arc<Seen>,
) -> Result<Figures> {
    let bus = Bus::new(&prefix, "tactus-chaos-observer")?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let commands = bus.subscriber::<RobotCommandTopic>()?;
    let mut last_poll = os::monotonic_ns();
    while !seen.stop.load(Ordering::Relaxed) {
        let now = os::monotonic_ns();
        if now - last_poll > Observer::max_lag_ns() {
            observer.lagged();
        }
        last_poll = now;
        for span in faults.try_iter() {
            observer.fault(span);
        }
        while let Some(s) = samples.next()? {
            observer.sample(&s);
        }
        while let Some((sender, c)) = commands.next_with_sender()? {
            let t = os::monotonic_ns();
            observer.command(sender, &c, t);
            seen.commands.fetch_add(1, Ordering::Relaxed);
            seen.last_command_ns.store(t, Ordering::Relaxed);
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    for span in faults.try_iter() {
        observer.fault(span);
    }
    Ok(observer.figures().clone())
}

/// Keeps both arms moving between two poses (a goal every 1.5 s, leased, renewed) until told
/// to stop.
fn keep_moving(prefix: String, stop: Arc<AtomicBool>) -> Result<()> {
    let bus = Bus::new(&prefix, "tactus-chaos-mover")?;
    let goals = bus.publisher::<GoalTopic>()?;
    let samples = bus.subscriber::<SampleTopic>()?;
    let poses = ["arms-up", "hands-forward"];
    let mut id = 0u64;
    let mut last_goal: Option<Instant> = None;
    let mut last_keep = Instant::now();
    let mut tick = 0;
    while !stop.load(Ordering::Relaxed) {
        if let Some(s) = samples.latest()? {
            tick = s.robot.tick;
        }
        if tick > 0 && last_goal.is_none_or(|t| t.elapsed() >= Duration::from_millis(1500)) {
            id += 1;
            let pose = poses[(id % 2) as usize];
            let mut g = TrajectoryGoal::empty(GoalKind::Target, id);
            for side in Side::BOTH {
                let q = named_pose(pose, side).context("a built-in pose")?;
                g.add_target(side, q, tick + 1200);
            }
            g.lease_ticks = 300;
            goals.send(&g)?;
            last_goal = Some(Instant::now());
        }
        if last_keep.elapsed() >= Duration::from_millis(100) && id > 0 {
            let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, id);
            keep.arms = arm_bits::BOTH;
            goals.send(&keep)?;
            last_keep = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

impl ChaosCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        if self.min_gap_ms > self.max_gap_ms {
            bail!(
                "--min-gap-ms {} is more than --max-gap-ms {}",
                self.min_gap_ms,
                self.max_gap_ms
            );
        }
        os::install_termination_handler();
        let scratch = tactus_rt::fsutil::private_temp_dir("tactus-chaos-")
            .context("creating a private folder for the stack's output")?;
        let log_path = self
            .log
            .clone()
            .unwrap_or_else(|| scratch.path().join("stack.log"));
        let log = File::options()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        let prefix = self
            .prefix
            .clone()
            .unwrap_or_else(|| format!("tactus-chaos-{}", std::process::id()));
        let limits = self.model.model()?.arm_limits(&self.model.config()?);
        let mut config = StackConfig {
            prefix: prefix.clone(),
            clock: StackClock::Realtime,
            ..StackConfig::default()
        };
        config.model = self.model.source();
        self.robot.apply(&mut config.robot);
        config.validate()?;
        let mut processes = Processes {
            exe: Supervisor::current_exe()?,
            config,
            log,
            children: Vec::new(),
        };
        let seen = Arc::new(Seen::default());
        let (fault_tx, fault_rx): (Sender<FaultSpan>, Receiver<FaultSpan>) =
            crossbeam_channel::unbounded();
        let mut judge = Observer::new(limits);
        if self.trace.is_some() {
            judge.keep_traces(TRACE_MESSAGES);
        }
        let observer = {
            let (prefix, seen) = (prefix.clone(), seen.clone());
            std::thread::Builder::new()
                .name("observe".into())
                .spawn(move || observe(prefix, judge, fault_rx, seen))?
        };
        for role in Role::START_ORDER {
            processes.spawn(role)?;
        }
        let stop_moving = Arc::new(AtomicBool::new(false));
        let mover = {
            let (prefix, stop) = (prefix.clone(), stop_moving.clone());
            std::thread::Builder::new()
                .name("move".into())
                .spawn(move || keep_moving(prefix, stop))?
        };
        let outcome = self.campaign(&mut processes, &seen, &fault_tx, &log_path);
        stop_moving.store(true, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(300));
        processes.stop_all();
        seen.stop.store(true, Ordering::Relaxed);
        let moved = mover
            .join()
            .map_err(|_| anyhow::anyhow!("the mover panicked"))?;
        let figures = observer
            .join()
            .map_err(|_| anyhow::anyhow!("the observer panicked"))??;
        outcome?;
        moved.context("keeping the arms moving")?;
        if let Some(path) = &self.trace {
            let mut text = figures.traces.join("\n\n");
            text.push('\n');
            std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        }
        let mut figures = figures;
        // The traces went to their file; the JSON and the summary stay short.
        figures.traces.clear();
        if self.json {
            println!("{}", serde_json::to_string(&figures)?);
        } else {
            print_figures(&figures);
        }
        if figures.limit_violations > 0 || figures.steps_beyond_bound > 0 {
            bail!(
                "the arm broke a limit or jumped (first: {}); the stack's output is in {}",
                figures.violations.first().map_or("?", String::as_str),
                log_path.display()
            );
        }
        if self.log.is_none() {
            // Nothing failed: the private folder goes with its log.
            drop(scratch);
        }
        Ok(())
    }

    /// Waits for the stack, then injects the faults, each after the stack recovered from the
    /// one before.
    fn campaign(
        &self,
        processes: &mut Processes,
        seen: &Seen,
        faults: &Sender<FaultSpan>,
        log_path: &std::path::Path,
    ) -> Result<()> {
        let flowing_after = |since_ns: u64, limit: Duration| -> Result<()> {
            let start = Instant::now();
            while seen.last_command_ns.load(Ordering::Relaxed) <= since_ns {
                if os::termination_requested() {
                    bail!("interrupted");
                }
                if start.elapsed() > limit {
                    bail!(
                        "no commands to the robot {limit:?} after the fault (the stack did not \
                         recover); its output is in {}",
                        log_path.display()
                    );
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            Ok(())
        };
        flowing_after(0, Duration::from_secs(30)).context("starting the stack")?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let bar = if self.json {
            ProgressBar::hidden()
        } else {
            ProgressBar::new(self.faults)
        };
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} faults, {elapsed} {msg}")
                .expect("a valid template"),
        );
        const ROLES: [Role; 3] = [Role::Robot, Role::Sampler, Role::Interp];
        for k in 0..self.faults {
            let gap = rng.random_range(self.min_gap_ms..=self.max_gap_ms);
            std::thread::sleep(Duration::from_millis(gap));
            let role = ROLES[rng.random_range(0..ROLES.len())];
            let fault = Fault::draw(&mut rng);
            bar.set_message(fault.describe(role));
            let from_ns = os::monotonic_ns();
            let span = match fault {
                Fault::Kill { .. } | Fault::Terminate => {
                    let (sig, after_ms) = match fault {
                        Fault::Kill { restart_after_ms } => (libc::SIGKILL, restart_after_ms),
                        _ => (libc::SIGTERM, 0),
                    };
                    processes.signal(role, sig);
                    processes.reap(role);
                    std::thread::sleep(Duration::from_millis(after_ms));
                    let t = os::monotonic_ns();
                    processes.spawn(role)?;
                    FaultSpan {
                        from_ns,
                        until_ns: t,
                        restarted_ns: Some(t),
                        robot: role == Role::Robot,
                        sampler: role == Role::Sampler,
                        what: (fault.signal_name(), role.subcommand()),
                    }
                }
                Fault::Pause { ms } => {
                    processes.signal(role, libc::SIGSTOP);
                    std::thread::sleep(Duration::from_millis(ms));
                    processes.signal(role, libc::SIGCONT);
                    FaultSpan {
                        from_ns,
                        until_ns: os::monotonic_ns(),
                        restarted_ns: None,
                        robot: role == Role::Robot,
                        sampler: role == Role::Sampler,
                        what: (fault.signal_name(), role.subcommand()),
                    }
                }
            };
            let _ = faults.send(span);
            flowing_after(span.until_ns, Duration::from_secs(30)).with_context(|| {
                format!(
                    "fault {} of {}: {}",
                    k + 1,
                    self.faults,
                    fault.describe(role)
                )
            })?;
            bar.inc(1);
        }
        bar.finish_and_clear();
        Ok(())
    }
}

fn print_figures(f: &Figures) {
    println!(
        "{} faults: {} limit violations, {} command steps beyond their bound (largest step {:.4} rad)",
        f.faults, f.limit_violations, f.steps_beyond_bound, f.max_step_rad
    );
    println!(
        "  longest time to hold {:.0} ms; longest recovery after a restart {:.0} ms",
        f.max_hold_ms, f.max_recovery_ms
    );
    println!(
        "  samples: {} seen, {} lost outside faults, {} lost during faults; {} commands; {} robot restarts",
        f.samples,
        f.lost_samples_outside_faults,
        f.lost_samples_in_faults,
        f.commands,
        f.robot_restarts
    );
    for v in &f.violations {
        println!("  violation: {v}");
    }
}
