//! `tactus up` keeps its stack alive: a dead sampler or interpolator is restarted within
//! bounds, a dead robot or a process that keeps dying stops the stack, a child that exits 0
//! unasked counts as a failure, and one that ignores SIGTERM is killed.

mod common;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use tactus_ipc::Bus;
use tactus_ipc::bus::{RobotCommandTopic, SampleTopic, StatusTopic};

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

const SIGKILL: i32 = 9;
const SIGTERM: i32 = 15;
const SIGSTOP: i32 = 19;

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a process of this test's stack.
    assert_eq!(unsafe { libc_kill(pid as i32, sig) }, 0, "kill {pid} {sig}");
}

/// Whether process `pid` catches SIGTERM (its handler is installed: bit 15 of `SigCgt` in
/// /proc/PID/status). Before that, a stopped process dies of SIGTERM at once, so a test that
/// stops a child just after `tactus up` said it was running would race its start-up.
fn catches_sigterm(pid: u32) -> bool {
    common::proc_status_field(pid, "SigCgt")
        .and_then(|mask| u64::from_str_radix(&mask, 16).ok())
        .is_some_and(|mask| mask & (1 << (SIGTERM - 1)) != 0)
}

/// `tactus up --realtime` on its own prefix, its output in a file the test reads.
struct Up {
    child: Option<Child>,
    log: PathBuf,
    prefix: String,
}

impl Up {
    fn start(name: &str) -> Up {
        let prefix = format!("tactus-sup-{}-{name}", std::process::id());
        let log = std::env::temp_dir().join(format!("{prefix}.log"));
        let child = Command::new(env!("CARGO_BIN_EXE_tactus"))
            .args(["up", "--realtime", "--prefix", &prefix])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("tactus up starts");
        Up {
            child: Some(child),
            log,
            prefix,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The pid of the newest process of `role` ("interp", "sampler", "robot") the log names.
    fn pid(&self, role: &str) -> Option<u32> {
        let needle = format!("started {role} (pid ");
        let log = self.log();
        let at = log.rfind(&needle)? + needle.len();
        log[at..].split(')').next()?.parse().ok()
    }

    fn wait_log(&self, what: &str, limit: Duration) {
        let start = Instant::now();
        while !self.log().contains(what) {
            assert!(
                start.elapsed() < limit,
                "no {what:?} in {limit:?}:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// A new process of `role`, other than `old`, named in the log.
    fn new_pid(&self, role: &str, old: u32) -> u32 {
        let start = Instant::now();
        loop {
            if let Some(pid) = self.pid(role).filter(|&p| p != old) {
                return pid;
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "{role} was not restarted:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits (at most `limit`) for `tactus up` to end; whether it succeeded.
    fn ended(&mut self, limit: Duration) -> Option<bool> {
        let start = Instant::now();
        let child = self.child.as_mut()?;
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                self.child = None;
                return Some(status.success());
            }
            if start.elapsed() > limit {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            signal(child.id(), SIGTERM);
            let _ = child.wait();
        }
        if !std::thread::panicking() {
            let _ = std::fs::remove_file(&self.log);
        }
    }
}

/// Waits until `done` holds, at most `limit`.
fn wait_until(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn a_dead_interpolator_is_restarted_and_clients_hear_their_goals_were_lost() {
    let _turn = common::real_time_turn();
    let up = Up::start("interp");
    let bus = Bus::new(&up.prefix, "test-sup").unwrap();
    let commands = bus.subscriber::<RobotCommandTopic>().unwrap();
    let samples = bus.subscriber::<SampleTopic>().unwrap();
    let statuses = bus.subscriber::<StatusTopic>().unwrap();
    let mut first = None;
    wait_until(
        "the interpolator's commands",
        Duration::from_secs(20),
        || {
            first = commands.next_with_sender().unwrap().map(|(s, _)| s);
            first.is_some()
        },
    );
    let old = up.pid("interp").expect("the interpolator's pid");
    let killed_ns = tactus_rt::os::monotonic_ns();
    signal(old, SIGKILL);
    up.wait_log("restarting it in 0.25 s", Duration::from_secs(10));
    up.new_pid("interp", old);
    // The new interpolator commands again under a new sender id, starting where the arm is
    // (the robot's guard would refuse anything else, and say so).
    let mut next = None;
    wait_until(
        "the new interpolator's commands",
        Duration::from_secs(20),
        || {
            while let Some((sender, cmd)) = commands.next_with_sender().unwrap() {
                if Some(sender) != first {
                    next = Some(cmd);
                }
            }
            next.is_some()
        },
    );
    let at = samples.latest().unwrap().expect("samples flow");
    let cmd = next.unwrap();
    for j in 0..14 {
        assert!(
            (cmd.position[j] - at.position[j]).abs() < 0.02,
            "joint {j}: command {} vs measured {}",
            cmd.position[j],
            at.position[j]
        );
    }
    // Every client heard that goals sent before the restart are unknown to the new one.
    let mut heard = false;
    wait_until("the restart status", Duration::from_secs(5), || {
        while let Some(s) = statuses.next().unwrap() {
            heard |= s.is_restart() && s.stamp.monotonic_ns > killed_ns;
        }
        heard
    });
    assert!(!up.log().contains("refused"), "{}", up.log());
}

#[test]
fn a_child_that_exits_0_unasked_is_a_failure_and_one_that_keeps_dying_stops_the_stack() {
    let _turn = common::real_time_turn();
    let mut up = Up::start("sampler");
    // Once the sampler runs its loop (it samples), its SIGTERM handler is in place.
    let bus = Bus::new(&up.prefix, "test-sup").unwrap();
    let samples = bus.subscriber::<SampleTopic>().unwrap();
    wait_until("samples", Duration::from_secs(20), || {
        samples.latest().unwrap().is_some()
    });
    let mut pid = up.pid("sampler").unwrap();
    // SIGTERM makes the sampler end cleanly, exit status 0: unasked, that is a failure too.
    signal(pid, SIGTERM);
    up.wait_log(
        "sampler exited (exit status: 0); restarting it",
        Duration::from_secs(10),
    );
    for _ in 0..3 {
        pid = up.new_pid("sampler", pid);
        signal(pid, SIGKILL);
    }
    assert_eq!(
        up.ended(Duration::from_secs(20)),
        Some(false),
        "tactus up went on or succeeded:\n{}",
        up.log()
    );
    let log = up.log();
    assert!(log.contains("restart 3 of at most 3"), "{log}");
    assert!(
        log.contains("stopping the stack: it ended 4 times within 60 s"),
        "{log}"
    );
}

#[test]
fn a_dead_robot_stops_the_stack() {
    let _turn = common::real_time_turn();
    let mut up = Up::start("robot");
    up.wait_log("running in real time", Duration::from_secs(20));
    signal(up.pid("robot").unwrap(), SIGKILL);
    assert_eq!(
        up.ended(Duration::from_secs(20)),
        Some(false),
        "{}",
        up.log()
    );
    let log = up.log();
    assert!(
        log.contains(
            "robot exited (signal: 9 (SIGKILL)); stopping the stack: the robot process owns"
        ),
        "{log}"
    );
    assert!(!log.contains("restarting"), "{log}");
}

#[test]
fn a_child_that_does_not_stop_on_sigterm_is_killed() {
    let _turn = common::real_time_turn();
    let mut up = Up::start("stopped");
    up.wait_log("running in real time", Duration::from_secs(20));
    let sampler = up.pid("sampler").unwrap();
    wait_until(
        "the sampler's SIGTERM handler",
        Duration::from_secs(20),
        || catches_sigterm(sampler),
    );
    signal(sampler, SIGSTOP);
    let child = up.child.as_ref().unwrap().id();
    let asked = Instant::now();
    signal(child, SIGTERM);
    let ended = up.ended(Duration::from_secs(30));
    assert!(
        ended.is_some(),
        "tactus up hangs on a stopped child:\n{}",
        up.log()
    );
    assert!(
        up.log()
            .contains("sampler did not stop within 5 s of SIGTERM: killing it"),
        "{}",
        up.log()
    );
    assert!(asked.elapsed() < Duration::from_secs(15));
}

/// The fault campaign, short: seeded faults into every process while both arms move; the
/// figures scripts read are there, and no command broke a limit or jumped.
#[test]
fn a_short_fault_campaign_finds_no_jump_and_no_limit_broken() {
    let _turn = common::real_time_turn();
    let dir = tactus_rt::fsutil::private_temp_dir("tactus-chaos-test-").unwrap();
    let trace = dir.path().join("trace.txt");
    let out = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(["chaos", "--faults", "6", "--seed", "3", "--json", "--trace"])
        .arg(&trace)
        .output()
        .unwrap();
    // On a failure, what the stack did before each violation.
    let text = format!(
        "{}{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
        std::fs::read_to_string(&trace).unwrap_or_default()
    );
    assert!(out.status.success(), "{text}");
    let figures: serde_json::Value = serde_json::from_slice(&out.stdout).expect(&text);
    assert_eq!(figures["faults"], 6, "{figures}");
    assert_eq!(figures["limit_violations"], 0, "{figures}");
    assert_eq!(figures["steps_beyond_bound"], 0, "{figures}");
    // Within the bound of a new run's first command (a step within a run is bounded by its
    // joint's velocity limit over the ticks between two commands: `steps_beyond_bound`).
    assert!(
        figures["max_step_rad"].as_f64().unwrap() <= 0.025,
        "{figures}"
    );
    for name in [
        "max_hold_ms",
        "lost_samples_outside_faults",
        "max_recovery_ms",
    ] {
        assert!(figures[name].is_number(), "{name}: {figures}");
    }
    assert!(figures["commands"].as_u64().unwrap() > 1000, "{figures}");
}
