//! BLInK (`tactus teach`) driven the way a person drives it, through a real terminal: a tmux
//! session on a private server gets the key presses (send-keys) and the test reads the screen
//! (capture-pane). The simulated teacher at 20× real time supplies the demonstrations.
//! Needs tmux (`apt-get install tmux`; `.ci/run` installs it).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

mod common;

/// A tmux server of our own, killed when dropped.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn start(dir: &Path, name: &str, command: &str) -> Tmux {
        let socket = format!("tactus-teach-{}-{name}", std::process::id());
        let t = Tmux { socket };
        let status = Command::new("tmux")
            .args([
                "-L",
                &t.socket,
                "new-session",
                "-d",
                "-s",
                "blink",
                "-x",
                "160",
                "-y",
                "45",
            ])
            .arg(command)
            .current_dir(dir)
            .status()
            .expect("tmux runs (install it: apt-get install tmux)");
        assert!(status.success(), "tmux could not start the session");
        t
    }

    fn keys(&self, keys: &[&str]) {
        let status = Command::new("tmux")
            .args(["-L", &self.socket, "send-keys", "-t", "blink"])
            .args(keys)
            .status()
            .unwrap();
        assert!(status.success());
    }

    fn screen(&self) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.socket, "capture-pane", "-p", "-t", "blink"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// Polls the screen until it shows `text` (a state, not a time, is awaited; the deadline
    /// only turns a hang into a failure).
    fn wait_for(&self, text: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let s = self.screen();
            if s.contains(text) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "the screen never showed {text:?}:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// A tmux format of the pane (`#{pane_pid}`, `#{pane_dead}`, `#{alternate_on}`).
    fn pane(&self, format: &str) -> String {
        let out = Command::new("tmux")
            .args([
                "-L",
                &self.socket,
                "display-message",
                "-p",
                "-t",
                "blink",
                format,
            ])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }

    fn alive(&self) -> bool {
        Command::new("tmux")
            .args(["-L", &self.socket, "has-session", "-t", "blink"])
            .status()
            .is_ok_and(|s| s.success())
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .status();
    }
}

#[test]
fn blink_records_lists_deletes_learns_previews_and_replays() {
    let _turn = common::shared_turn();
    let dir = common::scratch("teach", "blink");
    let command = format!(
        "{} teach --teacher pick-and-place --speed 20 --dir demos",
        env!("CARGO_BIN_EXE_tactus")
    );
    let tmux = Tmux::start(&dir, "blink", &command);
    let first = tmux.wait_for("samples/s");
    assert!(
        first.contains("left_s0") && first.contains("right_w2"),
        "{first}"
    );
    assert!(first.contains("demonstrations (0)"), "{first}");

    // Learning with fewer than two demonstrations is refused, with the reason.
    tmux.keys(&["l"]);
    tmux.wait_for("learning needs at least 2 demonstrations");

    for n in 1..=3 {
        tmux.keys(&["r"]);
        tmux.wait_for(&format!("recorded demos/demo_0{n}.mcap"));
    }
    let s = tmux.wait_for("demonstrations (3)");
    assert!(s.contains("demo_03.mcap"), "{s}");

    // Delete the second: select it, d, then confirm.
    tmux.keys(&["Up", "d"]);
    tmux.wait_for("delete demo_02.mcap?");
    tmux.keys(&["y"]);
    tmux.wait_for("deleted demos/demo_02.mcap");
    tmux.wait_for("demonstrations (2)");
    assert!(!dir.join("demos/demo_02.mcap").exists());

    tmux.keys(&["l"]);
    let s = tmux.wait_for("learned demos/model");
    assert!(s.contains("2 demonstrations"), "{s}");
    assert!(dir.join("demos/model/model.json").exists());
    assert!(dir.join("demos/model/trajectory.csv").exists());

    tmux.keys(&["v"]);
    tmux.wait_for("preview: learned hand path");
    tmux.keys(&["v"]);
    tmux.wait_for("live joints");

    tmux.keys(&["p"]);
    let s = tmux.wait_for("replayed ");
    assert!(s.contains("from the learned path"), "{s}");

    tmux.keys(&["q"]);
    let deadline = Instant::now() + Duration::from_secs(20);
    while tmux.alive() {
        assert!(Instant::now() < deadline, "tactus teach did not quit on q");
        std::thread::sleep(Duration::from_millis(50));
    }
    // The recordings are complete MCAP files.
    let out = common::tactus_in(&dir, &["inspect", "demos/demo_01.mcap"]);
    assert!(
        common::text(&out).contains("0 lost"),
        "{}",
        common::text(&out)
    );
}

/// SIGTERM, or SIGHUP (the terminal closed), mid-recording: BLInK finishes the recording
/// (a complete MCAP under its own name, no `.partial` left) and gives the terminal back (the
/// alternate screen left).
#[test]
fn a_signal_mid_recording_finishes_the_recording_and_restores_the_terminal() {
    let _turn = common::shared_turn();
    for signal in ["TERM", "HUP"] {
        let dir = common::scratch("teach", &format!("signal-{signal}"));
        let command = format!(
            "exec {} teach --teacher pick-and-place --speed 1 --dir demos",
            env!("CARGO_BIN_EXE_tactus")
        );
        let tmux = Tmux::start(&dir, &format!("sig{signal}"), &command);
        let status = Command::new("tmux")
            .args([
                "-L",
                &tmux.socket,
                "set-option",
                "-t",
                "blink",
                "remain-on-exit",
                "on",
            ])
            .status()
            .unwrap();
        assert!(status.success());
        tmux.wait_for("samples/s");
        assert_eq!(
            tmux.pane("#{alternate_on}"),
            "1",
            "the UI is on the alternate screen"
        );
        tmux.keys(&["r"]);
        tmux.wait_for("recording demos/demo_01.mcap");
        // Samples are being written (the teacher has begun its demonstration).
        let deadline = Instant::now() + Duration::from_secs(30);
        while !tmux
            .screen()
            .split("REC ")
            .nth(1)
            .is_some_and(|rest| rest.starts_with(|c: char| ('1'..='9').contains(&c)))
        {
            assert!(Instant::now() < deadline, "{}", tmux.screen());
            std::thread::sleep(Duration::from_millis(50));
        }
        let pid = tmux.pane("#{pane_pid}");
        let killed = Command::new("kill")
            .args([&format!("-{signal}"), &pid])
            .status()
            .unwrap();
        assert!(killed.success());
        let deadline = Instant::now() + Duration::from_secs(20);
        while tmux.pane("#{pane_dead}") != "1" {
            assert!(
                Instant::now() < deadline,
                "SIG{signal}: tactus teach did not end:\n{}",
                tmux.screen()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(
            tmux.pane("#{alternate_on}"),
            "0",
            "SIG{signal}: the terminal is given back"
        );
        // (Killed by the signal, it would have left the partial file and the screen.)
        assert_eq!(
            tmux.pane("#{pane_dead_signal}"),
            "",
            "SIG{signal}: it ended by itself, not by the signal"
        );
        assert!(
            !dir.join("demos/demo_01.mcap.partial").exists(),
            "SIG{signal}: no partial file left"
        );
        let out = common::tactus_in(&dir, &["inspect", "demos/demo_01.mcap"]);
        assert!(
            out.status.success() && common::text(&out).contains("0 lost"),
            "SIG{signal}: {}",
            common::text(&out)
        );
    }
}

#[test]
fn blink_records_from_a_running_stack() {
    let _turn = common::real_time_turn();
    let dir = common::scratch("teach", "stack");
    let prefix = format!("blink{}", std::process::id());
    let _stack = common::Stack::start(&["--realtime"], &prefix);
    let command = format!(
        "{} teach --prefix {prefix} --dir demos",
        env!("CARGO_BIN_EXE_tactus")
    );
    let tmux = Tmux::start(&dir, "stack", &command);
    tmux.wait_for("samples/s");
    tmux.keys(&["r"]);
    // Record until the screen has counted a few hundred samples, then stop.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let s = tmux.screen();
        let count = s
            .split("REC ")
            .nth(1)
            .and_then(|t| t.split_whitespace().next())
            .and_then(|n| n.parse::<u64>().ok());
        if count.is_some_and(|c| c >= 300) {
            break;
        }
        assert!(Instant::now() < deadline, "the recording never grew:\n{s}");
        std::thread::sleep(Duration::from_millis(50));
    }
    tmux.keys(&["s"]);
    tmux.wait_for("recorded demos/demo_01.mcap");
    tmux.keys(&["q"]);
    let out = common::tactus_in(&dir, &["inspect", "demos/demo_01.mcap"]);
    let text = common::text(&out);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("source: stack (tactus teach)"), "{text}");
    // Every sample the screen counted is in the file (whether the machine let the sampler keep
    // up is the stack's business, measured elsewhere).
    let samples: u64 = text
        .split(": ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(samples >= 300, "{text}");
}
