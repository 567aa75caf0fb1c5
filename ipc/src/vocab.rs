//! Plain, fixed-size vocabulary shared by every tactus process: the arms, the canonical joint
//! order, the control tick and the robot modes.
//!
//! Everything here is `Copy`, heap-free and free of host-local handles, so it can sit inside
//! shared-memory messages unchanged. The crate depends on nothing else of tactus.

use std::fmt;
use std::str::FromStr;

/// Joints per arm (s0 s1 e0 e1 w0 w1 w2).
pub const ARM_JOINTS: usize = 7;
/// Arm joints of the whole robot: left arm first, then right.
pub const NUM_JOINTS: usize = 2 * ARM_JOINTS;
/// Length of one control tick in nanoseconds (the loops run at 1 kHz).
pub const TICK_NS: u64 = 1_000_000;
/// Length of one control tick in seconds.
pub const TICK_S: f64 = TICK_NS as f64 * 1e-9;

/// The most ticks between two commands that still continue one motion. A longer gap means
/// the commander (or the robot's loop) stalled and the robot held the arm meanwhile: the
/// interpolator then carries the motion on from the last command, shifted by the stall, and
/// the robot's guard takes the next command as the first of a new run (near the measured
/// position), so a stall never turns into a jump. At 5 ms the step a shorter gap can carry is
/// a few mrad at Baxter's speeds.
pub const MAX_COMMAND_GAP_TICKS: u64 = 5;

/// The largest tick a robot sample may carry: 2^53 ticks is 285 000 years at 1 kHz, so a tick
/// plus any duration the stack can plan never overflows, and every tick converts to `f64`
/// exactly. A sample beyond it is not used.
pub const MAX_TICK: u64 = 1 << 53;

/// How far ahead of now a goal may be timed \[ticks\]: a day. A goal for later is refused with
/// the reason (a typo, or a client flooding the queue with far-future goals), and tick
/// arithmetic stays far from overflow.
pub const MAX_GOAL_HORIZON_TICKS: u64 = 86_400_000;

/// Joint suffixes in Baxter's order; a joint's full name is `<side>_<suffix>`.
pub const JOINT_SUFFIXES: [&str; ARM_JOINTS] = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"];

/// One of Baxter's two arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Side {
    /// The robot's left arm (positive y in `base`).
    Left = 0,
    /// The robot's right arm (negative y in `base`).
    Right = 1,
}

impl Side {
    /// Both arms, in canonical order.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// The lower-case name used in joint and frame names (`left`, `right`).
    pub const fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// Index of this arm (0 left, 1 right).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Offset of this arm's first joint in a 14-joint vector.
    pub const fn joint_offset(self) -> usize {
        self.index() * ARM_JOINTS
    }

    /// Full joint name, e.g. `left_e1`, for joint `j` (0..7) of this arm.
    pub fn joint_name(self, j: usize) -> String {
        format!("{}_{}", self.name(), JOINT_SUFFIXES[j])
    }
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A string that names no arm.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown arm {0:?}: expected \"left\" or \"right\"")]
pub struct UnknownSide(pub String);

impl FromStr for Side {
    type Err = UnknownSide;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "left" | "l" => Ok(Side::Left),
            "right" | "r" => Ok(Side::Right),
            _ => Err(UnknownSide(s.to_string())),
        }
    }
}

/// All 14 joint names in canonical order (left s0..w2, then right s0..w2).
pub fn joint_names() -> [String; NUM_JOINTS] {
    std::array::from_fn(|i| Side::BOTH[i / ARM_JOINTS].joint_name(i % ARM_JOINTS))
}

/// A control tick: the count of 1 ms periods since the robot (or the lockstep run) started.
/// In lockstep runs it is the only clock; in real time it maps to `CLOCK_MONOTONIC`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
#[repr(transparent)]
pub struct Tick(pub u64);

impl Tick {
    /// Seconds since tick 0.
    pub fn seconds(self) -> f64 {
        self.0 as f64 * TICK_S
    }

    /// The tick after this one.
    #[must_use]
    pub const fn next(self) -> Tick {
        Tick(self.0 + 1)
    }
}

/// How an arm's joints are driven, as on the real robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum ArmMode {
    /// The joint position controller tracks the commanded angles (gravity compensated).
    #[default]
    Position = 0,
    /// Only gravity is compensated: the arm moves freely under external forces
    /// (kinesthetic teaching).
    ZeroGravity = 1,
}

impl fmt::Display for ArmMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ArmMode::Position => "position",
            ArmMode::ZeroGravity => "zero-gravity",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_order_is_left_then_right_in_baxter_order() {
        let names = joint_names();
        assert_eq!(names[0], "left_s0");
        assert_eq!(names[6], "left_w2");
        assert_eq!(names[7], "right_s0");
        assert_eq!(names[13], "right_w2");
        assert_eq!(Side::Right.joint_offset(), 7);
    }

    #[test]
    fn side_parses_and_rejects() {
        assert_eq!("Left".parse::<Side>(), Ok(Side::Left));
        assert_eq!("r".parse::<Side>(), Ok(Side::Right));
        let err = "middle".parse::<Side>().unwrap_err();
        assert!(err.to_string().contains("middle"));
    }

    #[test]
    fn tick_seconds() {
        assert_eq!(Tick(1500).seconds(), 1.5);
        assert_eq!(Tick(1).next(), Tick(2));
    }
}
