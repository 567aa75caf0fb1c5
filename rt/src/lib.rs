//! Real-time side of tactus: the real-time and lockstep drivers of the 1 kHz loops, their
//! latency histograms, and the step functions of the sampler and the trajectory interpolator.
//!
//! Step functions are pure: no I/O, no allocation, no locks, no system calls; the processes in
//! the `tactus` binary wire them to iceoryx2 and to a driver.

// Lets test helpers shared with the integration tests name this crate the same way.
#[cfg(test)]
extern crate self as tactus_rt;

pub mod beat;
pub mod driver;
pub mod histogram;
pub mod interp;
pub mod os;
pub mod plan;
pub mod sampler;

pub use driver::{Flow, RtOptions, RtStats};
pub use histogram::Histogram;
pub use interp::{ArmLimits, InterpConfig, Interpolator};
pub use plan::{ArmState, MovePlanner, PlanError};
pub use sampler::Sampler;
