//! Watching a running tactus stack live in Foxglove.
//!
//! `tactus view` (and `--view` on `up`, `dance`, `teach`, `replay`) runs [`server::View`]: a
//! non-real-time process that subscribes to the stack's services like `tactus capture` does and
//! serves them on Foxglove's WebSocket protocol with Foxglove's SDK. The channels are the ones
//! the MCAP recordings hold ([`tactus_record::channels`]), so one saved layout
//! (`tools/assets/foxglove-layout.json`) opens both: joint states (which drive the URDF layer),
//! the robot description, both hands' and grippers' frames, beats, moves with their landing
//! error, each loop's lateness and missed ticks, and faults and goal statuses as log lines.
//!
//! [`state`] is the pure part (what each message of the stack becomes), tested alone;
//! [`server`] is the thin driver.

pub mod server;
pub mod state;

pub use server::{View, ViewConfig, ViewCounts, ViewError, time_base_now};
pub use state::{Outgoing, RECORDED_FRAME_EVERY_TICKS, TimeBase, ViewState, tool_frames};
