//! The channels a recording holds and the live view (`tactus view`) serves: one name and one
//! schema each, so one Foxglove layout opens a running stack and an MCAP file alike.
//!
//! Joint states and the robot description are ROS 2 messages in CDR (Foxglove's plots and its
//! URDF layer read them, and so does any ROS 2 tool); the tool frames are Foxglove's own
//! `foxglove.FrameTransforms` and log lines `foxglove.Log` (protobuf); tactus's own events
//! (beats, moves, loop timing) are JSON with a JSON schema.

use foxglove::schemas::{FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3};
use tactus_ipc::Side;

use crate::{Cdr, HandPose};

/// Joint states, `sensor_msgs/msg/JointState` (CDR): joint names as in the URDF, so
/// Foxglove's URDF layer moves the robot from them.
pub const JOINT_STATES_TOPIC: &str = "/joint_states";
/// Schema name of the joint states.
pub const JOINT_STATE_SCHEMA_NAME: &str = "sensor_msgs/msg/JointState";

/// The robot's URDF as `std_msgs/msg/String` (CDR), for the URDF layer's "topic" source.
pub const ROBOT_DESCRIPTION_TOPIC: &str = "/robot_description";
/// Schema name of the robot description.
pub const STRING_SCHEMA_NAME: &str = "std_msgs/msg/String";
/// `std_msgs/msg/String` in the `ros2msg` schema format.
pub const STRING_SCHEMA: &str = "string data\n";

/// Both hands' and grippers' poses in `base` (`foxglove.FrameTransforms`), from forward
/// kinematics of the sampled joints.
pub const TRANSFORMS_TOPIC: &str = "/tf";

/// Predicted beats (JSON, [`BEAT_SCHEMA`]).
pub const BEATS_TOPIC: &str = "/tactus/beats";
/// JSON schema of [`BEATS_TOPIC`]: the committed beat's time and when it was said \[s\], the
/// tempo and the tracker's confidence. A recorded dance counts seconds from the audio's start;
/// the live view counts them on the stack's clock.
pub const BEAT_SCHEMA: &str = r#"{"type":"object","properties":{"beat_s":{"type":"number"},"emit_s":{"type":"number"},"bpm":{"type":"number"},"confidence":{"type":"number"},"index":{"type":"integer"}}}"#;

/// Dance moves and other timed target goals (JSON, [`MOVE_SCHEMA`]).
pub const MOVES_TOPIC: &str = "/tactus/moves";
/// JSON schema of [`MOVES_TOPIC`]: the beat a move was aimed at, when it arrived, and the
/// landing error (arrival − beat) \[ms\]; a recorded dance names the poses (`from`, `to`), the
/// live view gives the goal and its target angles.
pub const MOVE_SCHEMA: &str = r#"{"type":"object","properties":{"from":{"type":"string"},"to":{"type":"string"},"goal_id":{"type":"integer"},"target":{"type":"array","items":{"type":"number"}},"beat_s":{"type":"number"},"bpm":{"type":"number"},"arrival_s":{"type":"number"},"landing_error_ms":{"type":"number"}}}"#;

/// Each process's loop timing over the last window (JSON, [`LOOP_SCHEMA`]).
pub const LOOP_TOPIC: &str = "/tactus/loop";
/// JSON schema of [`LOOP_TOPIC`]: the process (`robot`, `sampler`, `interp`), the ticks of
/// the window, the ticks it missed (overruns: a tick without its message), and its lateness
/// \[µs\] (p50, max) against its own best tick; lateness is absent in lockstep, where there
/// is no wall clock.
pub const LOOP_SCHEMA: &str = r#"{"type":"object","properties":{"process":{"type":"string"},"window_s":{"type":"number"},"ticks":{"type":"integer"},"missed_ticks":{"type":"integer"},"lateness_us_p50":{"type":"number"},"lateness_us_max":{"type":"number"}}}"#;

/// Faults and goal statuses as log lines (`foxglove.Log`), for the Log panel.
pub const LOG_TOPIC: &str = "/tactus/log";

/// The frame of a tool in [`TRANSFORMS_TOPIC`]: `tactus/left_hand`, `tactus/right_gripper`, …
/// (not the URDF's own link names, which the URDF layer places itself).
pub fn tool_frame(side: Side, tool: &str) -> String {
    format!("tactus/{}_{tool}", side.name())
}

/// One `std_msgs/msg/String` message (CDR).
pub fn string_cdr(text: &str) -> Vec<u8> {
    let mut c = Cdr::new();
    c.string(text);
    c.buf
}

/// A Foxglove timestamp of `time_ns` since the epoch.
pub fn timestamp(time_ns: u64) -> Timestamp {
    Timestamp::new(
        (time_ns / 1_000_000_000).min(u32::MAX as u64) as u32,
        (time_ns % 1_000_000_000) as u32,
    )
}

/// The transforms of `poses` (child frame, pose in `base`) at `time_ns`.
pub fn tool_transforms(poses: &[(String, HandPose)], time_ns: u64) -> FrameTransforms {
    FrameTransforms {
        transforms: poses
            .iter()
            .map(|(child, pose)| FrameTransform {
                timestamp: Some(timestamp(time_ns)),
                parent_frame_id: "base".into(),
                child_frame_id: child.clone(),
                translation: Some(Vector3 {
                    x: pose.position[0],
                    y: pose.position[1],
                    z: pose.position[2],
                }),
                rotation: Some(Quaternion {
                    x: pose.orientation[0],
                    y: pose.orientation[1],
                    z: pose.orientation[2],
                    w: pose.orientation[3],
                }),
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_is_cdr_with_its_length_and_terminating_zero() {
        let b = string_cdr("<robot/>");
        assert_eq!(&b[..4], &[0, 1, 0, 0], "little-endian CDR header");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 9);
        assert_eq!(&b[8..16], b"<robot/>");
        assert_eq!(b[16], 0);
        assert_eq!(b.len(), 17);
    }

    #[test]
    fn transforms_carry_each_pose_into_base() {
        let pose = HandPose {
            position: [0.5, -0.25, 1.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        let t = tool_transforms(&[(tool_frame(Side::Left, "hand"), pose)], 1_500_000_001);
        let f = &t.transforms[0];
        assert_eq!(f.child_frame_id, "tactus/left_hand");
        assert_eq!(f.parent_frame_id, "base");
        assert_eq!(f.translation.as_ref().unwrap().y, -0.25);
        assert_eq!(f.timestamp.unwrap().sec(), 1);
        assert_eq!(f.timestamp.unwrap().nsec(), 500_000_001);
    }

    #[test]
    fn every_json_schema_parses() {
        for s in [BEAT_SCHEMA, MOVE_SCHEMA, LOOP_SCHEMA] {
            let v: serde_json::Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["type"], "object");
        }
    }
}
