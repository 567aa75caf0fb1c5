//! `tactus view`: the running stack live in Foxglove (WebSocket), robot model included; and
//! the `--view` option of `up`, `dance`, `teach` and `replay`, which start it beside a stack.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use tactus_rt::os;
use tactus_view::{View, ViewConfig};

use tactus_rt::stack::ModelSource;

use crate::args::ModelArgs;

/// Where a view listens unless told otherwise: this machine only.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";

/// Serve a running stack to Foxglove over its WebSocket protocol.
///
/// A non-real-time subscriber, like `tactus capture`: the stack does not wait for it, and a
/// viewer that stops reading loses its own oldest messages, never the stack's time. Channels
/// (the same names and schemas as the MCAP recordings, so one layout opens both):
/// /joint_states (sensor_msgs/msg/JointState), /robot_description (the URDF, std_msgs/msg/String),
/// /tf (both hands' and grippers' frames, foxglove.FrameTransforms), /tactus/beats,
/// /tactus/moves (landing error), /tactus/loop (each process's lateness and missed ticks),
/// /tactus/log (faults and goal statuses, foxglove.Log).
#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "Examples:\n  \
    tactus up --realtime &  tactus view\n  \
    tactus view --prefix lab --rate 1000          # every sample\n  \
    tactus view --listen 0.0.0.0:8765             # other machines too (no authentication!)\n\n\
    Then in Foxglove: Open connection → Foxglove WebSocket → ws://localhost:8765, and \
    Layouts → Import from file → tools/assets/foxglove-layout.json. The 3-D panel's URDF layer \
    reads /robot_description and moves with /joint_states; Baxter's meshes are served from \
    ROS_PACKAGE_PATH when it holds baxter_description, else the layout draws the URDF's \
    collision shapes.")]
pub struct ViewCmd {
    /// Name prefix of the stack's iceoryx2 services.
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Address to listen on. Only this machine by default; any other address lets every
    /// machine that reaches it watch (Foxglove's protocol has no authentication).
    #[arg(long, value_name = "ADDR", default_value = DEFAULT_LISTEN)]
    pub listen: SocketAddr,
    /// Joint states and tool frames per second (1 to 1000; 1000 is every sample; sent every
    /// round(1000 / HZ) robot ticks).
    #[arg(long, value_name = "HZ", default_value_t = 100,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rate: u32,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S", value_parser = crate::args::seconds)]
    pub duration: Option<f64>,
    /// Print what was sent each second.
    #[arg(long)]
    pub verbose: bool,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Says loudly when a view is reachable from other machines.
fn warn_if_public(listen: &SocketAddr) {
    if !listen.ip().is_loopback() {
        eprintln!(
            "tactus view: WARNING: listening on {listen}, not on this machine only: anyone who \
             can reach it can watch the robot (Foxglove's WebSocket protocol has no \
             authentication). Use --listen 127.0.0.1:8765 to keep it local."
        );
    }
}

impl ViewCmd {
    /// Runs the view until Ctrl-C or `--duration`.
    pub fn run(&self) -> Result<()> {
        os::install_termination_handler();
        let urdf = self.model.urdf_text()?;
        let model = self.model.model()?;
        warn_if_public(&self.listen);
        let package_path = std::env::var_os("ROS_PACKAGE_PATH")
            .map(|v| std::env::split_paths(&v).collect::<Vec<PathBuf>>())
            .unwrap_or_default();
        let mut view = View::start(ViewConfig {
            prefix: self.prefix.clone(),
            listen: self.listen,
            joint_every_ticks: (1000.0 / f64::from(self.rate)).round() as u64,
            urdf,
            model,
            package_path,
        })?;
        // The port on stdout alone, so a script that asked for port 0 can read it.
        println!("listening on ws://{}:{}", self.listen.ip(), view.port());
        eprintln!(
            "tactus view: stack {:?} at ws://{}:{} ({} Hz joint states); Ctrl-C stops it",
            self.prefix,
            self.listen.ip(),
            view.port(),
            self.rate
        );
        let end = self
            .duration
            .map(|s| std::time::Instant::now() + Duration::from_secs_f64(s));
        let verbose = self.verbose;
        view.run(
            || os::termination_requested() || end.is_some_and(|e| std::time::Instant::now() >= e),
            Duration::from_micros(250),
            |c| {
                if verbose {
                    eprintln!(
                        "tactus view: {} samples ({} missed), {} clients, sent {:?}",
                        c.samples, c.lost, c.clients, c.sent
                    );
                }
            },
        )?;
        let c = view.counts();
        eprintln!(
            "tactus view: done: {} samples read, {} missed, sent {:?}",
            c.samples, c.lost, c.sent
        );
        Ok(())
    }
}

/// The `--view [ADDR]` option of the commands that run a stack.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ViewOption {
    /// Serve the stack live to Foxglove while it runs (a `tactus view` beside it), on ADDR
    /// (default 127.0.0.1:8765, this machine only).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_LISTEN)]
    pub view: Option<SocketAddr>,
}

/// How long a `--view` waits for its view to say where it listens (it takes well under a
/// second: the URDF read and a socket bound).
const VIEW_START_TIMEOUT: Duration = Duration::from_secs(30);

/// What a child process printed first.
#[derive(Debug, PartialEq)]
enum FirstLine {
    /// Its first line.
    Line(String),
    /// It closed its output (ended) before a whole line.
    Ended,
    /// Nothing within the time allowed.
    Silent,
}

/// The first line `out` gives within `timeout` (read on a thread of its own, which a silent
/// writer leaves blocked until the writer ends: the caller then stops the writer).
fn first_line_within(out: impl std::io::Read + Send + 'static, timeout: Duration) -> FirstLine {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let read = BufReader::new(out).read_line(&mut line);
        let _ = tx.send(match read {
            Ok(n) if n > 0 && line.ends_with('\n') => FirstLine::Line(line),
            _ => FirstLine::Ended,
        });
    });
    rx.recv_timeout(timeout).unwrap_or(FirstLine::Silent)
}

/// A `tactus view` process beside a stack; stopped (SIGTERM, then waited for) when dropped.
pub struct ViewProcess(Child);

impl ViewOption {
    /// Starts the view of stack `prefix` when asked for; `quiet`: its messages are not shown
    /// (under a terminal UI), only its failure to start.
    pub fn start(
        &self,
        prefix: &str,
        model: &ModelSource,
        quiet: bool,
    ) -> Result<Option<ViewProcess>> {
        let Some(listen) = self.view else {
            return Ok(None);
        };
        let exe = std::env::current_exe().context("finding the tactus binary for --view")?;
        let mut cmd = Command::new(exe);
        cmd.args(["view", "--prefix", prefix, "--listen", &listen.to_string()]);
        if let Some(urdf) = &model.urdf {
            cmd.arg("--urdf").arg(urdf);
        }
        if let Some(config) = &model.config {
            cmd.arg("--config").arg(config);
        }
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(if quiet {
                Stdio::null()
            } else {
                Stdio::inherit()
            })
            .spawn()
            .context("starting tactus view for --view")?;
        // It prints its address once the server listens; a view that cannot listen (the
        // port is taken) ends instead, having said why.
        let stdout = child.stdout.take().expect("stdout is piped");
        let line = match first_line_within(stdout, VIEW_START_TIMEOUT) {
            FirstLine::Line(line) => line,
            FirstLine::Ended => {
                let status = child.wait()?;
                bail!(
                    "tactus view for --view {listen} did not start ({status}): is the port in \
                     use? (`tactus view --listen {listen}` says why)"
                );
            }
            FirstLine::Silent => {
                let _ = child.kill();
                let _ = child.wait();
                bail!(
                    "tactus view for --view {listen} said nothing in {} s (it prints its \
                     address once it listens): stopped it; is the machine overloaded?",
                    VIEW_START_TIMEOUT.as_secs()
                );
            }
        };
        if !quiet {
            eprintln!(
                "tactus: live view of stack {prefix:?} at {} (Foxglove: open connection)",
                line.trim().trim_start_matches("listening on ")
            );
        }
        Ok(Some(ViewProcess(child)))
    }
}

impl Drop for ViewProcess {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let _ = self.0.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn a_views_first_line_its_end_or_its_silence() {
        let (reader, mut writer) = std::io::pipe().unwrap();
        writer
            .write_all(b"listening on ws://127.0.0.1:8765\nmore\n")
            .unwrap();
        assert_eq!(
            first_line_within(reader, Duration::from_secs(10)),
            FirstLine::Line("listening on ws://127.0.0.1:8765\n".into())
        );

        let (reader, writer) = std::io::pipe().unwrap();
        drop(writer);
        assert_eq!(
            first_line_within(reader, Duration::from_secs(10)),
            FirstLine::Ended
        );

        // Half a line and the end: not an address.
        let (reader, mut writer) = std::io::pipe().unwrap();
        writer.write_all(b"listen").unwrap();
        drop(writer);
        assert_eq!(
            first_line_within(reader, Duration::from_secs(10)),
            FirstLine::Ended
        );

        // A writer that holds its end open and says nothing.
        let (reader, writer) = std::io::pipe().unwrap();
        assert_eq!(
            first_line_within(reader, Duration::from_millis(50)),
            FirstLine::Silent
        );
        drop(writer);
    }
}
