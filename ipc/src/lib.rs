//! What tactus processes share: the vocabulary (arms, joint order, ticks, modes), the
//! fixed-size messages they exchange, and the iceoryx2 services those travel on.
//!
//! Messages are `#[repr(C)]`, heap-free and free of host-local handles, so they sit in shared
//! memory unchanged and could cross a bridge to another host. This crate depends on nothing
//! else of tactus.

pub mod bus;
pub mod clock;
pub mod limits;
pub mod messages;
pub mod robot;
mod vocab;

pub use bus::{Bus, IpcError, Pub, Sub, Topic};
pub use limits::ArmLimits;
pub use messages::*;
pub use vocab::*;
