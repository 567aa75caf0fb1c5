//! Helpers shared by the end-to-end tests of the binary.
#![allow(dead_code)]

pub mod lockstep;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Who may run now, among the tests of one file (one test binary; cargo runs the binaries one
/// after another): a test that runs a real-time stack runs alone, since on a 2-core machine a
/// second stack beside one, real-time or lockstep, makes it miss its deadlines (a capture once
/// saw its robot fall 27 ms behind in 3 s while lockstep tests ran beside it); the others run
/// side by side. Every test of a file that has real-time tests takes one of the two turns.
static TURN: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// A real-time test's turn: no other test of its file runs meanwhile.
pub fn real_time_turn() -> std::sync::RwLockWriteGuard<'static, ()> {
    TURN.write().unwrap_or_else(|e| e.into_inner())
}

/// A lockstep test's turn: beside other lockstep tests, never beside a real-time one.
pub fn shared_turn() -> std::sync::RwLockReadGuard<'static, ()> {
    TURN.read().unwrap_or_else(|e| e.into_inner())
}

/// The value of field `key` (e.g. `VmRSS`) in /proc/PID/status, trimmed; `None` when the
/// process is gone or has no such field.
pub fn proc_status_field(pid: u32, key: &str) -> Option<String> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status.lines().find_map(|line| {
        let (name, value) = line.split_once(':')?;
        (name == key).then(|| value.trim().to_string())
    })
}

/// A loopback TCP port nobody listens on now (for a server a test starts).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Runs `tactus ARGS` in `dir` and waits for it.
pub fn tactus_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the tactus binary runs")
}

/// Its stdout and stderr, for assertion messages and searches.
pub fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A fresh scratch folder for one test of `suite`.
pub fn scratch(suite: &str, name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("tactus-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

/// A test's scratch directory: removed when the test passes, kept (its path in the failure
/// message) when it fails, for a look at what the commands wrote.
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A `tactus up` stack started with `args` (e.g. `["--realtime"]`) on its own prefix,
/// stopped (SIGTERM) and reaped when dropped.
pub struct Stack(std::process::Child);

impl Stack {
    /// Starts `tactus up ARGS --prefix PREFIX`, its output discarded.
    pub fn start(args: &[&str], prefix: &str) -> Stack {
        Stack(
            Command::new(env!("CARGO_BIN_EXE_tactus"))
                .arg("up")
                .args(args)
                .args(["--prefix", prefix])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()
                .expect("tactus up starts"),
        )
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        unsafe extern "C" {
            fn kill(pid: i32, sig: i32) -> i32;
        }
        // SAFETY: kill(2) on our own child.
        unsafe { kill(self.0.id() as i32, 15) };
        let _ = self.0.wait();
    }
}

/// The `tactus` arguments that record two 3 s pick-and-place demonstrations of the simulated
/// teacher into `demos/`.
pub const SHORT_DEMOS: [&str; 9] = [
    "capture",
    "--teacher",
    "pick-and-place",
    "--demos",
    "2",
    "--demo-seconds",
    "3",
    "--out",
    "demos",
];

/// Two 3 s pick-and-place demonstrations of the simulated teacher in `dir/demos`, learned
/// into `dir/model`.
pub fn short_model(dir: &Path) {
    for args in [&SHORT_DEMOS[..], &["learn", "demos", "--out", "model"]] {
        let out = tactus_in(dir, args);
        assert!(out.status.success(), "{}", text(&out));
    }
}

/// The bound on a replay's hand path RMSE from the learned path [m] on a real-time stack:
/// 10 mm (measured 2–4 mm), or 25 mm when the stack reports it had to take a motion up again
/// (a VM pause of a loaded CI machine bends the path where it stopped: 10.1 mm once over
/// ROS). The report's `disturbances` say which.
#[allow(dead_code)]
pub fn replay_path_bound(report: &serde_json::Value) -> f64 {
    let disturbed = report["disturbances"]
        .as_array()
        .is_some_and(|d| !d.is_empty());
    if disturbed { 0.025 } else { 0.01 }
}

/// Waits until `child` has written `min_bytes` into `partial` (a recording under way), then
/// stops it with SIGTERM and waits for it; the recording must then be finished: no partial
/// file left, and `tactus inspect` of `finished` finds no damage.
#[allow(dead_code)]
pub fn stop_while_recording(
    mut child: std::process::Child,
    dir: &Path,
    partial: &str,
    finished: &str,
    min_bytes: u64,
) -> std::process::ExitStatus {
    let partial = dir.join(partial);
    let started = std::time::Instant::now();
    while std::fs::metadata(&partial).map_or(0, |m| m.len()) < min_bytes {
        assert!(started.elapsed().as_secs() < 60, "nothing recorded");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    unsafe extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: kill(2) on the test's own child.
    unsafe { kill(child.id() as i32, 15) };
    let status = child.wait().unwrap();
    assert!(!partial.exists(), "left partial");
    let out = tactus_in(dir, &["inspect", finished]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!text(&out).contains("damaged"), "{}", text(&out));
    status
}
