//! `tactus`: the one command-line program of the tactus control stack for Rethink Baxter.
//! One subcommand per process and job; `tactus help SUBCOMMAND` explains each.

// The doc comments of this program are mostly its `--help` text, written for a terminal (clap
// prints them as they are): units in brackets, `samples[@HZ]`, `<side>` are not Markdown.
#![allow(
    rustdoc::broken_intra_doc_links,
    rustdoc::invalid_html_tags,
    rustdoc::bare_urls
)]

mod args;
mod beats;
mod bench;
mod bench_bridge;
mod bench_ros;
mod bridge;
mod capture;
mod chaos;
mod dance;
mod demo;
mod jitter;
mod kin;
mod learn;
mod listen;
mod mic;
mod model_cmd;
mod pacing;
mod plot;
mod replay;
mod robots;
mod stack;
mod teach;
mod teach_sim;
mod troupe;
mod view;
mod zenoh_link;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Real-time, deterministic control of a dual-arm Baxter: a simulated robot on a 1 kHz stack,
/// kinematics, beat tracking, dancing to live music, and learning tasks from demonstrations.
#[derive(Parser, Debug)]
#[command(name = "tactus", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print Baxter's joint table: order, limits, damping, masses, tool frames.
    Model(model_cmd::ModelCmd),
    /// Forward kinematics of every row of a CSV of joint angles; prints a CSV of poses.
    Fk(kin::FkCmd),
    /// Inverse kinematics: joint angles that put one arm's hand at a pose.
    Ik(kin::IkCmd),
    /// The simulated Baxter: the stack's robot process, or `tactus sim demo`.
    Sim(demo::SimCmd),
    /// The 1 kHz robot process: publishes the robot's state, passes it the interpolator's
    /// commands (`--robot` picks the robot).
    Robot(stack::RobotProcessArgs),
    /// Record demonstrations from the simulated kinesthetic teacher.
    TeachSim(teach_sim::TeachSimCmd),
    /// The 1 kHz sampler process: stamps the robot's state and publishes it as samples.
    Sampler(stack::SamplerArgs),
    /// The 1 kHz trajectory interpolator process: goals in, limited joint commands out.
    Interp(stack::InterpArgs),
    /// Start sim, sampler and interpolator as separate processes and supervise them.
    Up(stack::UpArgs),
    /// Send a trajectory goal to a running stack and print its status until it ends.
    Goal(stack::GoalArgs),
    /// Measure wake-up jitter and IPC latency of 1 kHz loops (like cyclictest, for this stack).
    Jitter(jitter::JitterCmd),
    /// Track the beats of an audio file (or raw PCM on stdin) with the streaming tracker.
    Beats(beats::BeatsCmd),
    /// Live beat tracking from the microphone: prints and publishes beats ahead of time.
    Listen(listen::ListenCmd),
    /// Record every sample of the running stack (or the simulated teacher) to MCAP.
    Capture(capture::CaptureCmd),
    /// Check a recording (MCAP): samples, lost samples, damage.
    Inspect(capture::InspectCmd),
    /// Dance to music on the simulated robot, landing each move on a beat.
    Dance(Box<dance::run::DanceCmd>),
    /// Learn dance moves for a tempo or a song by Q-learning (writes a policy).
    LearnDance(dance::learn::LearnDanceCmd),
    /// Learn a task from recorded demonstrations (or a LASA shape) into a model folder.
    Learn(learn::LearnCmd),
    /// Execute a learned task (a `tactus learn` model folder) on the simulated robot.
    Replay(replay::ReplayCmd),
    /// BLInK: record, list, delete, learn, preview and replay demonstrations in a terminal UI.
    Teach(teach::TeachCmd),
    /// Benchmarks that take too long for the test suite.
    Bench(bench::BenchCmd),
    /// Fault campaign: kill, pause and restart the stack's processes under a moving arm and
    /// measure that the arm never jumps or leaves its limits.
    Chaos(chaos::ChaosCmd),
    /// Watch the running stack live in Foxglove (WebSocket server), robot model included.
    View(view::ViewCmd),
    /// Forward chosen services of the stack over Zenoh, to and from other machines.
    Bridge(bridge::BridgeCmd),
    /// Rehearse a troupe on this machine: one tracker and N robots dancing over Zenoh.
    Troupe(troupe::TroupeCmd),
}

fn main() -> ExitCode {
    // Like any Unix filter: a reader that closes early (`tactus fk … | head`) ends us quietly.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Model(cmd) => cmd.run(),
        Command::Fk(cmd) => cmd.run(),
        Command::Ik(cmd) => cmd.run(),
        Command::Sim(cmd) => cmd.run(),
        Command::Robot(args) => stack::run_robot(&args),
        Command::TeachSim(cmd) => cmd.run(),
        Command::Sampler(args) => stack::run_sampler(&args),
        Command::Interp(args) => stack::run_interp(&args),
        Command::Up(args) => stack::run_up(&args),
        Command::Goal(args) => stack::run_goal(&args),
        Command::Jitter(cmd) => cmd.run(),
        Command::Beats(cmd) => cmd.run(),
        Command::Listen(cmd) => cmd.run(),
        Command::Capture(cmd) => cmd.run(),
        Command::Inspect(cmd) => cmd.run(),
        Command::Dance(cmd) => cmd.run(),
        Command::LearnDance(cmd) => cmd.run(),
        Command::Learn(cmd) => cmd.run(),
        Command::Replay(cmd) => cmd.run(),
        Command::Teach(cmd) => cmd.run(),
        Command::Bench(cmd) => cmd.run(),
        Command::Chaos(cmd) => cmd.run(),
        Command::View(cmd) => cmd.run(),
        Command::Bridge(cmd) => cmd.run(),
        Command::Troupe(cmd) => cmd.run(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("tactus: error: {}", error_report(err.as_ref()));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line, `outer: inner: ...`, each said once: many of the
/// libraries' errors already end with their source's message (so that they read whole on their
/// own) and also return it as their source, and anyhow's `{:#}` would print it twice
/// ("cannot open x.wav: No such file or directory (os error 2): No such file or directory
/// (os error 2)"). A cause whose text is already in the report is left out.
pub(crate) fn error_report(err: &(dyn std::error::Error + 'static)) -> String {
    let mut report = String::new();
    for cause in std::iter::successors(Some(err), |e| e.source()) {
        let text = cause.to_string();
        if text.is_empty() || report.contains(&text) {
            continue;
        }
        if !report.is_empty() {
            report.push_str(": ");
        }
        report.push_str(&text);
    }
    report
}

#[cfg(test)]
mod tests {
    use super::error_report;
    use anyhow::Context;

    /// A library error that says its source in its message and returns it as its source too.
    #[derive(Debug, thiserror::Error)]
    #[error("cannot open {path}: {source}")]
    struct OpenError {
        path: String,
        source: std::io::Error,
    }

    #[test]
    fn each_cause_is_said_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let err = Err::<(), _>(OpenError {
            path: "song.wav".into(),
            source: io,
        })
        .context("tracking the beats")
        .unwrap_err();
        assert_eq!(
            error_report(err.as_ref()),
            "tracking the beats: cannot open song.wav: no such file"
        );
    }

    #[test]
    fn causes_not_in_the_message_are_all_kept() {
        let io = std::io::Error::new(std::io::ErrorKind::PermissionDenied, "permission denied");
        let err = anyhow::Error::new(io)
            .context("writing run.mcap")
            .context("capture");
        assert_eq!(
            error_report(err.as_ref()),
            "capture: writing run.mcap: permission denied"
        );
    }
}
