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
fn stop_with_parent(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl(2) only, between fork and exec.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
}

/// The three processes of one stack, running.
pub struct Supervisor {
    children: Vec<(Role, Child)>,
    output: ChildOutput,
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
            children: Vec::new(),
            output,
        };
        let description = config.to_toml();
        for role in Role::START_ORDER {
            let mut command = Supervisor::command_with(exe, role, &description);
            if output == ChildOutput::Null {
                command.stdout(Stdio::null()).stderr(Stdio::null());
            }
            stop_with_parent(&mut command);
            // On an error the processes already started are stopped by the supervisor's Drop.
            let child = command
                .spawn()
                .map_err(|source| StackError::Spawn { role, source })?;
            supervisor.say(&format!("started {role} (pid {})", child.id()));
            supervisor.children.push((role, child));
        }
        Ok(supervisor)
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

    /// Waits until the robot process ends (its tick limit), every process has ended, or
    /// SIGINT/SIGTERM arrives; then stops the rest. A sampler or interpolator that dies is
    /// reported and the others keep running safely (the robot holds after its command
    /// timeout); any process that failed makes the whole run an error.
    pub fn wait(mut self) -> Result<(), StackError> {
        let mut failure: Option<StackError> = None;
        loop {
            if os::termination_requested() {
                break;
            }
            let mut robot_done = false;
            let mut ended = Vec::new();
            for (k, (role, child)) in self.children.iter_mut().enumerate() {
                let status = child.try_wait().map_err(|source| StackError::Io {
                    path: PathBuf::from(format!("/proc/{}", child.id())),
                    source,
                })?;
                let Some(status) = status else { continue };
                ended.push(k);
                if *role == Role::Robot && status.success() {
                    robot_done = true;
                    continue;
                }
                if self.output == ChildOutput::Inherit {
                    eprintln!(
                        "tactus up: {role} exited ({status}); the others keep running safely \
                         (the robot holds after its command timeout)"
                    );
                }
                if !status.success() && failure.is_none() {
                    failure = Some(StackError::ChildFailed {
                        role: *role,
                        status,
                    });
                }
            }
            for k in ended.into_iter().rev() {
                self.children.remove(k);
            }
            let robot_alive = self.children.iter().any(|(r, _)| *r == Role::Robot);
            if robot_done || !robot_alive {
                break;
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

    /// Stops every process still running (SIGTERM, then waits for it).
    pub fn stop(&mut self) {
        for (role, child) in &mut self.children {
            // SAFETY: plain kill(2) on our own child's pid.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            match child.wait() {
                Ok(status) if status.success() => {}
                Ok(status) if self.output == ChildOutput::Inherit => {
                    eprintln!("tactus up: {role} ended with {status}")
                }
                Ok(_) => {}
                Err(e) => eprintln!("tactus up: waiting for {role}: {e}"),
            }
        }
        self.children.clear();
    }
}

impl Drop for Supervisor {
    /// Stops the stack on every way out, errors included.
    fn drop(&mut self) {
        self.stop();
    }
}
