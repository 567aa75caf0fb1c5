//! Real-time side of tactus: the real-time and lockstep drivers of the 1 kHz loops, their
//! latency histograms, the step functions of the sampler and the trajectory interpolator, the
//! move planner, the fault campaign's judge of commands ([`observe`]), and [`stack`] — the stack as a library (process roles, lockstep protocol,
//! supervisor, goal client, in-process lockstep stack).
//!
//! Step functions are pure: no I/O, no allocation, no locks, no system calls; the roles in
//! [`stack`] wire them to iceoryx2 and to a driver, and the `tactus` binary only parses its
//! arguments and calls them. The beat tracker (audio analysis, not the 1 kHz loop) is the
//! `tactus-beat` crate beside this one; MCAP recording is `tactus-record`.

// Lets test helpers shared with the integration tests name this crate the same way.
#[cfg(test)]
extern crate self as tactus_rt;
/// Robot samples for the unit tests, the same file the bench includes.
#[cfg(test)]
#[path = "../tests/common/samples.rs"]
mod test_samples;

pub mod driver;
pub mod fsutil;
pub mod guard;
pub mod histogram;
pub mod interp;
pub mod observe;
pub mod os;
pub mod plan;
pub mod sampler;
pub mod stack;

pub use driver::{Flow, RtOptions, RtStats};
pub use guard::{CommandGuard, RobotGuard};
pub use histogram::Histogram;
pub use interp::{
    ArmLimits, GOAL_INTAKE, GOAL_SOLVE_BUDGET, InterpConfig, Interpolator, MAX_SOLVES_PER_GOAL,
    MAX_SOLVES_PER_TICK,
};
pub use plan::{ArmState, MovePlanner, PlanError};
pub use sampler::Sampler;
