//! A lockstep stack driven from a test: real `tactus` processes over iceoryx2, advanced tick by
//! tick through clock grants, so every run is deterministic.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use tactus_ipc::bus::{ClockTopic, GoalTopic, RobotCommandTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    Bus, ClockGrant, GoalStatus, JointCommand, JointSample, MESSAGE_VERSION, TrajectoryGoal,
};

pub fn unique_prefix(name: &str) -> String {
    format!("tactus-it-{}-{name}", std::process::id())
}

pub fn spawn(args: &[&str]) -> Proc {
    Proc(Some(
        Command::new(env!("CARGO_BIN_EXE_tactus"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("tactus starts"),
    ))
}

/// A child process that is stopped (SIGTERM, then waited for) when dropped, so a failing
/// test leaves no process behind.
pub struct Proc(pub Option<Child>);

impl Proc {
    pub fn kill_now(&mut self) {
        if let Some(mut c) = self.0.take() {
            c.kill().unwrap();
            c.wait().unwrap();
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            // SAFETY: kill(2) on our own child.
            unsafe { libc_kill(child.id() as i32, 15) };
            let _ = child.wait();
        }
    }
}

pub fn stop(child: Proc) {
    drop(child);
}

unsafe extern "C" {
    #[link_name = "kill"]
    pub fn libc_kill(pid: i32, sig: i32) -> i32;
}

/// What a lockstep run produced.
pub struct Run {
    /// Commands to the robot.
    pub commands: Vec<JointCommand>,
    /// The sampler's samples.
    pub samples: Vec<JointSample>,
    /// Goal statuses.
    pub statuses: Vec<GoalStatus>,
}

/// The test's side of a paused lockstep stack: it injects goals and grants ticks.
pub struct Driver {
    pub bus: Bus,
    pub grants: tactus_ipc::Pub<ClockTopic>,
    pub goals: tactus_ipc::Pub<GoalTopic>,
    pub commands: tactus_ipc::Sub<RobotCommandTopic>,
    pub samples: tactus_ipc::Sub<SampleTopic>,
    pub statuses: tactus_ipc::Sub<StatusTopic>,
    pub run: Run,
}

impl Driver {
    pub fn new(prefix: &str) -> Driver {
        let bus = Bus::new(prefix, "test-driver").unwrap();
        Driver {
            grants: bus.publisher::<ClockTopic>().unwrap(),
            goals: bus.publisher::<GoalTopic>().unwrap(),
            commands: bus.subscriber::<RobotCommandTopic>().unwrap(),
            samples: bus.subscriber::<SampleTopic>().unwrap(),
            statuses: bus.subscriber::<StatusTopic>().unwrap(),
            bus,
            run: Run {
                commands: Vec::new(),
                samples: Vec::new(),
                statuses: Vec::new(),
            },
        }
    }

    pub fn drain(&mut self) {
        while let Some(c) = self.commands.next().unwrap() {
            self.run.commands.push(c);
        }
        while let Some(s) = self.samples.next().unwrap() {
            self.run.samples.push(s);
        }
        while let Some(s) = self.statuses.next().unwrap() {
            self.run.statuses.push(s);
        }
    }

    /// Waits until the interpolator's command for tick `tick` has arrived.
    pub fn wait_command(&mut self, tick: u64) {
        let start = Instant::now();
        loop {
            self.drain();
            if self
                .run
                .commands
                .last()
                .is_some_and(|c| c.stamp.tick >= tick)
            {
                return;
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "no command for tick {tick}"
            );
            std::thread::sleep(Duration::from_micros(50));
        }
    }

    /// Lets the robot step to tick `until`, `chunk` ticks at a time (the command topic keeps
    /// only a few messages), sending each goal when the stack stands at its tick.
    pub fn advance(&mut self, until: u64, goals: &mut Vec<(u64, TrajectoryGoal)>) {
        let chunk = 4;
        let mut at = self.run.commands.last().map_or(0, |c| c.stamp.tick);
        while at < until {
            let next = (at + chunk).min(until);
            for (_, g) in goals.extract_if(.., |(t, _)| *t <= at) {
                let mut g = g;
                // The stack stands at tick `at`; applying at `at + 1` makes the outcome
                // independent of whether the interpolator has already taken tick `at`.
                g.apply_tick = at + 1;
                self.goals.send(&g).unwrap();
            }
            self.grants
                .send(&ClockGrant {
                    version: MESSAGE_VERSION,
                    reserved: [0; 3],
                    run_until_tick: next,
                })
                .unwrap();
            self.wait_command(next);
            at = next;
        }
    }
}

/// Starts a paused lockstep stack (`tactus up --lockstep --paused`, then `extra`) of `ticks`
/// on its own prefix, with a driver; returns once its first command has arrived.
pub fn paused_stack(name: &str, ticks: u64, extra: &[&str]) -> (Driver, Proc) {
    let prefix = unique_prefix(name);
    let mut driver = Driver::new(&prefix);
    let up = start_paused(&prefix, ticks, extra);
    driver.wait_command(0);
    (driver, up)
}

/// Starts `tactus up --lockstep --paused` of `ticks` on `prefix`, then `extra`, for a driver
/// of the test's choosing (a `Driver`, or `tactus capture --lockstep`).
pub fn start_paused(prefix: &str, ticks: u64, extra: &[&str]) -> Proc {
    let ticks = ticks.to_string();
    let mut args = vec![
        "up",
        "--lockstep",
        "--paused",
        "--prefix",
        prefix,
        "--ticks",
        &ticks,
    ];
    args.extend_from_slice(extra);
    spawn(&args)
}
