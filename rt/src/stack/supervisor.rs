//! The supervisor: starts the stack's three processes from one [`StackConfig`] and watches
//! them. `tactus up` waits on it; `tactus dance` holds one for the length of a dance. Either
//! way the children stop with their parent, however it dies.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::os;
use crate::stack::{Role, StackConfig, StackError};

/// Where the children's standard output and error go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChildOutput {
    /// To the supervisor's own (a `tactus up` in a terminal).
    Inherit,
    /// Nowhere (a stack inside another job, such as a dance).
    Null,
}

/// Makes a child process receive SIGTERM when this process dies, however it dies (a stack
/// process never outlives its supervisor).
pub fn stop_with_parent(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl(2) only, between fork and exec.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
}

/// What the supervisor does when a process of the stack ends without being asked to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnExit {
    /// Start it again (at most `MAX_RESTARTS` times within `RESTART_WINDOW`, waiting
    /// longer before each: 0.25 s, 0.5 s, 1 s), then stop the stack.
    Restart,
    /// Stop the whole stack (the arm holds by itself after the robot's command timeout).
    StopStack,
}

/// The policy per role, and why: the supervisor says it when it applies it.
pub const fn on_exit(role: Role) -> (OnExit, &'static str) {
    match role {
        Role::Robot => (
            OnExit::StopStack,
            "the robot process owns the robot's clock and state: a new one would start a new \
             world (or connection) under the others' goals and samples",
        ),
        Role::Sampler => (
            OnExit::Restart,
            "it keeps no state: meanwhile the interpolator holds the arms, then goes on from \
             the measured state",
        ),
        Role::Interp => (
            OnExit::Restart,
            "a new one starts from the measured state (the robot takes its first command only \
             at the arm); clients are told their goals were lost",
        ),
    }
}

/// Restarts of one role allowed within [`RESTART_WINDOW`].
pub const MAX_RESTARTS: usize = 3;
/// The window in which restarts of a role are counted.
pub const RESTART_WINDOW: Duration = Duration::from_secs(60);
/// How long a process may take to stop after SIGTERM before it is killed.
pub const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// One process of the stack, and the restarts of its role.
struct Process {
    role: Role,
    child: Option<Child>,
    /// When its restarts happened (within the window).
    restarts: Vec<std::time::Instant>,
    /// When it is to be started again.
    restart_at: Option<std::time::Instant>,
}

/// The three processes of one stack, running.
pub struct Supervisor {
    processes: Vec<Process>,
    output: ChildOutput,
    exe: PathBuf,
    description: String,
    /// Whether the robot ends by itself (a tick limit): then its exit 0 is the end of the run.
    robot_ends: bool,
}

impl Supervisor {
    /// The command that runs `role` of `config` with the program `exe` (the `tactus`
    /// binary): its subcommand, and the whole description as TOML (`--stack-toml`), so the
    /// child reads exactly the typed configuration the parent holds. This is the only place
    /// a stack process's command line is made.
    pub fn command(exe: &Path, role: Role, config: &StackConfig) -> Command {
        Supervisor::command_with(exe, role, &config.to_toml())
    }

    fn command_with(exe: &Path, role: Role, description: &str) -> Command {
        let mut command = Command::new(exe);
        command
            .arg(role.subcommand())
            .arg("--stack-toml")
            .arg(description);
        command
    }

    /// Starts the stack's processes, consumers first, so no tick is produced before its
    /// reader exists. `exe` is the `tactus` binary.
    pub fn start(
        exe: &Path,
        config: &StackConfig,
        output: ChildOutput,
    ) -> Result<Supervisor, StackError> {
        config.validate()?;
        if let Some(dir) = &config.stats_dir {
            std::fs::create_dir_all(dir).map_err(StackError::io(dir))?;
        }
        let mut supervisor = Supervisor {
            processes: Vec::new(),
            output,
            exe: exe.to_path_buf(),
            description: config.to_toml(),
            robot_ends: config.robot.ticks.is_some(),
        };
        for role in Role::START_ORDER {
            // On an error the processes already started are stopped by the supervisor's Drop.
            let child = supervisor.spawn(role)?;
            supervisor.processes.push(Process {
                role,
                child: Some(child),
                restarts: Vec::new(),
                restart_at: None,
            });
        }
        Ok(supervisor)
    }

    fn spawn(&self, role: Role) -> Result<Child, StackError> {
        let mut command = Supervisor::command_with(&self.exe, role, &self.description);
        if self.output == ChildOutput::Null {
            command.stdout(Stdio::null()).stderr(Stdio::null());
        }
        stop_with_parent(&mut command);
        let child = command
            .spawn()
            .map_err(|source| StackError::Spawn { role, source })?;
        self.say(&format!("started {role} (pid {})", child.id()));
        Ok(child)
    }

    /// The pid of `role`'s process, while it runs.
    pub fn pid(&self, role: Role) -> Option<u32> {
        self.processes
            .iter()
            .find(|p| p.role == role)
            .and_then(|p| p.child.as_ref())
            .map(Child::id)
    }

    /// The `tactus` binary this process runs from (children are started from it).
    pub fn current_exe() -> Result<PathBuf, StackError> {
        std::env::current_exe().map_err(|source| StackError::Io {
            path: PathBuf::from("/proc/self/exe"),
            source,
        })
    }

    /// The `tactus` binary for a program that is not it (an example, a test, another tool):
    /// `$TACTUS_BIN` when set, else `tactus` beside this program or one folder up (cargo puts
    /// examples in `target/<profile>/examples/`, the binary in `target/<profile>/`).
    pub fn locate_tactus() -> Result<PathBuf, StackError> {
        if let Some(path) = std::env::var_os("TACTUS_BIN") {
            return Ok(path.into());
        }
        let exe = Supervisor::current_exe()?;
        exe.ancestors()
            .skip(1)
            .take(2)
            .map(|dir| dir.join("tactus"))
            .find(|bin| bin.is_file())
            .ok_or_else(|| {
                StackError::NotRunning(format!(
                    "no tactus binary beside {} (build it: cargo build -p tactus, or set TACTUS_BIN)",
                    exe.display()
                ))
            })
    }

    fn say(&self, text: &str) {
        if self.output == ChildOutput::Inherit {
            eprintln!("tactus up: {text}");
        }
    }

    /// Waits until the robot process ends its run (its tick limit), the stack must stop, or
    /// SIGINT/SIGTERM arrives; then stops the rest. A process that ends without being asked
    /// to — also with exit status 0 — is a failure, handled by its role's policy
    /// ([`on_exit`]): restarted within bounds, or the stack stopped. A run that had a failure
    /// is an error, also when restarts saved it.
    pub fn wait(mut self) -> Result<(), StackError> {
        let mut failure: Option<StackError> = None;
        'watch: while !os::termination_requested() {
            let now = std::time::Instant::now();
            for k in 0..self.processes.len() {
                if self.processes[k].restart_at.is_some_and(|at| now >= at) {
                    let role = self.processes[k].role;
                    self.processes[k].restart_at = None;
                    self.processes[k].child = Some(self.spawn(role)?);
                    continue;
                }
                let process = &mut self.processes[k];
                let Some(child) = process.child.as_mut() else {
                    continue;
                };
                let status = child.try_wait().map_err(|source| StackError::Io {
                    path: PathBuf::from(format!("/proc/{}", child.id())),
                    source,
                })?;
                let Some(status) = status else { continue };
                process.child = None;
                let role = process.role;
                if role == Role::Robot && status.success() && self.robot_ends {
                    break 'watch;
                }
                failure.get_or_insert(StackError::ChildFailed { role, status });
                let (policy, why) = on_exit(role);
                process
                    .restarts
                    .retain(|t| now.duration_since(*t) < RESTART_WINDOW);
                let n = process.restarts.len();
                if policy == OnExit::StopStack || n >= MAX_RESTARTS {
                    let why = if policy == OnExit::StopStack {
                        why.to_string()
                    } else {
                        format!(
                            "it ended {} times within {} s",
                            n + 1,
                            RESTART_WINDOW.as_secs()
                        )
                    };
                    self.say(&format!(
                        "{role} exited ({status}); stopping the stack: {why}"
                    ));
                    failure = Some(StackError::ChildFailed { role, status });
                    break 'watch;
                }
                process.restarts.push(now);
                let delay = Duration::from_millis(250 << n);
                process.restart_at = Some(now + delay);
                self.say(&format!(
                    "{role} exited ({status}); restarting it in {:.2} s (restart {} of at most \
                     {MAX_RESTARTS} a minute): {why}",
                    delay.as_secs_f64(),
                    n + 1
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.stop();
        match failure {
            Some(e) => Err(e),
            None => {
                self.say("stopped");
                Ok(())
            }
        }
    }

    /// Stops every process still running: SIGTERM, then, for one that has not ended within
    /// `STOP_TIMEOUT` (stopped with SIGSTOP, or hung), SIGKILL.
    pub fn stop(&mut self) {
        for p in &mut self.processes {
            p.restart_at = None;
            if let Some(child) = &p.child {
                // SAFETY: plain kill(2) on our own child's pid.
                unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            }
        }
        let deadline = std::time::Instant::now() + STOP_TIMEOUT;
        let inherit = self.output == ChildOutput::Inherit;
        for p in &mut self.processes {
            let Some(mut child) = p.child.take() else {
                continue;
            };
            let role = p.role;
            let status = loop {
                match child.try_wait() {
                    Ok(Some(status)) => break Ok(status),
                    Ok(None) if std::time::Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    Ok(None) => {
                        if inherit {
                            eprintln!(
                                "tactus up: {role} did not stop within {} s of SIGTERM: killing it",
                                STOP_TIMEOUT.as_secs()
                            );
                        }
                        let _ = child.kill();
                        break child.wait();
                    }
                    Err(e) => break Err(e),
                }
            };
            match status {
                Ok(status) if status.success() => {}
                Ok(status) if inherit => eprintln!("tactus up: {role} ended with {status}"),
                Ok(_) => {}
                Err(e) => eprintln!("tactus up: waiting for {role}: {e}"),
            }
        }
    }
}

impl Drop for Supervisor {
    /// Stops the stack on every way out, errors included.
    fn drop(&mut self) {
        self.stop();
    }
}
