//! The simulated Baxter as a Baxter on ROS 1 (`tactus sim --ros`): the same simulator,
//! serving Baxter's topics with Baxter's behaviour, so Baxter users get a light simulator
//! for their own ROS 1 programs (Rethink's needs Gazebo) and tactus an honest test partner
//! for its ROS backend.
//!
//! [`behaviour`] is the pure model of what the robot does with each message;
//! [`server`] is the thin ROS node around it.

pub mod behaviour;
pub mod server;

pub use behaviour::{BaxterBehaviour, Event};
pub use server::{ServeError, ServeOptions, serve};
