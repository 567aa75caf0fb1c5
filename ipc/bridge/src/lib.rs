//! `tactus-bridge`: a stack's chosen services over Zenoh, so that the listening, the robots
//! and the people watching can be on different machines. The RT loop never leaves its
//! machine: the bridge is a non-real-time process that subscribes and publishes on the
//! stack's iceoryx2 services like any other client.
//!
//! - [`route`]: which services go out or come in, at what rate (pure, checked up front; the
//!   robot's command and state services can never be routed);
//! - [`wire`]: the messages' wire form (their own `Pod` bytes with a schema naming type,
//!   version and byte order; anything else is refused by name);
//! - [`clock`]: the NTP-style clock offset between hosts, from request/response exchanges;
//! - [`sequence`]: every message out numbered, so an in-route counts what never arrived;
//! - [`identity`]: goals keep their sender's identity across bridges (wire ids for goals out,
//!   their statuses given back to their senders);
//! - [`bridge`]: the driver (one Zenoh session, the routes, the clock service).

pub mod bridge;
pub mod clock;
pub mod identity;
pub mod route;
pub mod sequence;
pub mod wire;

pub use bridge::{
    Bridge, BridgeConfig, BridgeError, BridgeEvent, BridgeStats, ZenohSettings, encoding, schema_of,
};
pub use clock::{ClockEstimate, ClockEstimator};
pub use route::{Direction, Route, RouteError, Service};
