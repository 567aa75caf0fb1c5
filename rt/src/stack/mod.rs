//! The stack as a library: the real-time processes' roles (robot, sampler, interpolator),
//! their lockstep protocol, the supervisor that starts them as separate processes, the goal
//! client, and the in-process lockstep stack. The binary (`tactus up`, `tactus sim`, `tactus
//! goal`, `tactus dance`, …), the tests and the examples call this; it parses no arguments.
//!
//! Each process runs its step function under one of two drivers ([`StackClock`]):
//! - real time: its own absolute-deadline timer on the shared 1 ms grid, phase-offset (robot
//!   at 0 µs, sampler at +200 µs, interpolator at +400 µs), polling the newest input;
//! - lockstep: the tick is the clock; each process waits for tick N of its input before
//!   producing tick N, so results are bit-identical whatever the machine does.
//!
//! The robot process drives any [`RobotBackend`](tactus_ipc::robot::RobotBackend): the
//! simulator is one implementation; [`RobotSettings::kind`] names the one to run.

mod client;
mod config;
mod lockstep;
mod roles;
mod stats;
mod supervisor;

use std::path::PathBuf;

pub use client::{GoalClient, GoalOutcome};
pub use config::{
    DEFAULT_ROBOT, ModelSource, RealtimeSettings, RobotSettings, StackClock, StackConfig,
};
pub use lockstep::LockstepStack;
pub use roles::{GoalBatch, run_interp, run_robot, run_sampler};
pub use stats::{LoopStats, ProcessStats};
pub use supervisor::{ChildOutput, OnExit, Supervisor, on_exit, stop_with_parent};

use crate::driver::WaitError;
use tactus_ipc::IpcError;
use tactus_ipc::robot::BackendError;

/// One of the stack's real-time processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// The robot (simulated or hardware): publishes states, takes commands.
    Robot,
    /// The sampler: stamps the robot's states into the stack's samples.
    Sampler,
    /// The trajectory interpolator: goals in, limited joint commands out.
    Interp,
}

impl Role {
    /// Every role, consumers first: the order the supervisor starts them in, so no tick is
    /// produced before its reader exists.
    pub const START_ORDER: [Role; 3] = [Role::Interp, Role::Sampler, Role::Robot];

    /// The `tactus` subcommand that runs this role as a process.
    pub const fn subcommand(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Sampler => "sampler",
            Role::Interp => "interp",
        }
    }

    /// The role's name in messages, statistics files (`<name>.json`) and node names.
    pub const fn stats_name(self) -> &'static str {
        match self {
            Role::Robot => "sim",
            Role::Sampler => "sampler",
            Role::Interp => "interp",
        }
    }
}

impl std::fmt::Display for Role {
    /// Its subcommand (`robot`, `sampler`, `interp`), whatever robot it drives.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.subcommand())
    }
}

/// What can go wrong running, supervising or talking to a stack.
#[derive(Debug, thiserror::Error)]
pub enum StackError {
    /// The iceoryx2 bus failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A wait for an input (a lockstep input, or the first robot sample) ended without it.
    #[error("waiting for the {what}: {source}")]
    Stalled {
        /// What was awaited.
        what: &'static str,
        /// Why the wait ended.
        source: WaitError<IpcError>,
    },
    /// The robot backend refused or failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// A stack description is invalid.
    #[error("stack description: {0}")]
    Config(String),
    /// This robot cannot run on this clock (hardware has its own time: no lockstep).
    #[error("{robot} cannot run in lockstep: its time runs by itself (use real time)")]
    NoLockstep {
        /// The robot's description.
        robot: String,
    },
    /// A stack process could not be started.
    #[error("starting the {role} process: {source}")]
    Spawn {
        /// Which process.
        role: Role,
        /// The failure.
        source: std::io::Error,
    },
    /// A stack process failed.
    #[error("the {role} process failed ({status})")]
    ChildFailed {
        /// Which process.
        role: Role,
        /// How it ended.
        status: std::process::ExitStatus,
    },
    /// Nothing of the stack answered.
    #[error("{0}")]
    NotRunning(String),
    /// The interpolator rejected or aborted a goal.
    #[error("goal {id} {verb}: {reason}")]
    GoalRefused {
        /// The goal.
        id: u64,
        /// "rejected" or "aborted".
        verb: &'static str,
        /// The interpolator's reason.
        reason: String,
    },
    /// SIGINT/SIGTERM arrived while a goal was under way; it was cancelled.
    #[error("interrupted: goal {id} cancelled")]
    Cancelled {
        /// The goal.
        id: u64,
    },
}

impl StackError {
    /// The error of a lockstep wait for `what`.
    pub(crate) fn stalled(what: &'static str) -> impl FnOnce(WaitError<IpcError>) -> StackError {
        move |source| StackError::Stalled { what, source }
    }

    /// The error of reading or writing `path`.
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> StackError + '_ {
        move |source| StackError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// The first deadline of the shared 1 ms grid at least 20 ms from now: every real-time
/// process that starts within that window lands on the same grid.
pub fn grid_start() -> u64 {
    let now = crate::os::monotonic_ns() + 20_000_000;
    now.div_ceil(1_000_000) * 1_000_000
}
