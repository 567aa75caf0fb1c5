//! Between Baxter's ROS messages and tactus's joint order (left s0…w2, then right). Baxter
//! does not promise the order of `/robot/joint_states`, so joints are found by name; the
//! name lookup is cached for as long as the robot keeps sending the same names.

use tactus_ipc::{ARM_JOINTS, JOINT_SUFFIXES, NUM_JOINTS, Side};

use crate::RosError;
use crate::msg::{baxter_core_msgs, sensor_msgs};

/// Baxter's name of joint `j` of an arm (`left_s0`).
pub fn joint_name(side: Side, j: usize) -> String {
    format!("{side}_{}", JOINT_SUFFIXES[j])
}

/// The 14 arm joints of one `/robot/joint_states` message, in tactus's order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmJoints {
    /// Joint angles \[rad\].
    pub position: [f64; NUM_JOINTS],
    /// Joint velocities [rad/s] (zeros when the message has none).
    pub velocity: [f64; NUM_JOINTS],
    /// Joint efforts [N m] (zeros when the message has none).
    pub effort: [f64; NUM_JOINTS],
}

/// Finds the arm joints in joint-state messages by name.
#[derive(Debug, Default)]
pub struct JointStateReader {
    names: Vec<String>,
    index: [usize; NUM_JOINTS],
}

impl JointStateReader {
    /// A reader that has seen no message yet.
    pub fn new() -> JointStateReader {
        JointStateReader::default()
    }

    /// The arm joints of `msg`, or why it cannot be used (a joint missing, arrays of the
    /// wrong length, a value that is not finite).
    pub fn read(&mut self, msg: &sensor_msgs::JointState) -> Result<ArmJoints, RosError> {
        if msg.name != self.names {
            let mut index = [0; NUM_JOINTS];
            for side in Side::BOTH {
                for j in 0..ARM_JOINTS {
                    let name = joint_name(side, j);
                    index[side.joint_offset() + j] =
                        msg.name.iter().position(|n| *n == name).ok_or_else(|| {
                            RosError::BadMessage(format!(
                                "/robot/joint_states has no joint {name} (it names {:?})",
                                msg.name
                            ))
                        })?;
                }
            }
            self.index = index;
            self.names = msg.name.clone();
        }
        let n = msg.name.len();
        if msg.position.len() != n {
            return Err(RosError::BadMessage(format!(
                "/robot/joint_states has {n} names but {} positions",
                msg.position.len()
            )));
        }
        let optional = |values: &[f64], what: &str| -> Result<[f64; NUM_JOINTS], RosError> {
            if values.is_empty() {
                return Ok([0.0; NUM_JOINTS]);
            }
            if values.len() != n {
                return Err(RosError::BadMessage(format!(
                    "/robot/joint_states has {n} names but {} {what} values",
                    values.len()
                )));
            }
            Ok(std::array::from_fn(|i| values[self.index[i]]))
        };
        let position: [f64; NUM_JOINTS] = std::array::from_fn(|i| msg.position[self.index[i]]);
        let out = ArmJoints {
            position,
            velocity: optional(&msg.velocity, "velocity")?,
            effort: optional(&msg.effort, "effort")?,
        };
        for (what, values) in [
            ("position", &out.position),
            ("velocity", &out.velocity),
            ("effort", &out.effort),
        ] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(RosError::BadMessage(format!(
                    "/robot/joint_states: {what} of {} is {}",
                    joint_name(
                        if i < ARM_JOINTS {
                            Side::Left
                        } else {
                            Side::Right
                        },
                        i % ARM_JOINTS
                    ),
                    values[i]
                )));
            }
        }
        Ok(out)
    }
}

/// One arm's `joint_command` message.
pub fn joint_command(
    side: Side,
    mode: i32,
    position: &[f64; ARM_JOINTS],
) -> baxter_core_msgs::JointCommand {
    baxter_core_msgs::JointCommand {
        mode,
        command: position.to_vec(),
        names: (0..ARM_JOINTS).map(|j| joint_name(side, j)).collect(),
    }
}

/// The seven targets of a `joint_command` for `side`, in Baxter order, whatever order its
/// names come in; or why it cannot be used.
pub fn read_joint_command(
    side: Side,
    msg: &baxter_core_msgs::JointCommand,
    current: &[f64; ARM_JOINTS],
) -> Result<[f64; ARM_JOINTS], String> {
    if msg.names.len() != msg.command.len() {
        return Err(format!(
            "{} names but {} values",
            msg.names.len(),
            msg.command.len()
        ));
    }
    let mut out = *current;
    for (name, value) in msg.names.iter().zip(&msg.command) {
        let j = (0..ARM_JOINTS)
            .find(|&j| *name == joint_name(side, j))
            .ok_or_else(|| format!("{name} is not a joint of the {side} arm"))?;
        if !value.is_finite() {
            return Err(format!("{name} target is {value}"));
        }
        out[j] = *value;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(names: &[&str], position: Vec<f64>) -> sensor_msgs::JointState {
        sensor_msgs::JointState {
            name: names.iter().map(|s| s.to_string()).collect(),
            position,
            ..Default::default()
        }
    }

    fn baxter_names() -> Vec<String> {
        let mut names = vec!["head_pan".to_string()];
        for side in [Side::Right, Side::Left] {
            for j in (0..ARM_JOINTS).rev() {
                names.push(joint_name(side, j));
            }
        }
        names
    }

    #[test]
    fn joints_are_found_by_name_in_any_order() {
        let names = baxter_names();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        // Each joint's value encodes its tactus index.
        let position: Vec<f64> = names
            .iter()
            .map(|n| {
                (0..NUM_JOINTS)
                    .find(|&i| {
                        *n == joint_name(if i < 7 { Side::Left } else { Side::Right }, i % 7)
                    })
                    .map_or(-1.0, |i| i as f64)
            })
            .collect();
        let mut reader = JointStateReader::new();
        let joints = reader.read(&state(&refs, position.clone())).unwrap();
        assert_eq!(joints.position, std::array::from_fn(|i| i as f64));
        assert_eq!(joints.velocity, [0.0; NUM_JOINTS], "no velocities: zeros");
        // The cached index serves the next message with the same names.
        let again = reader.read(&state(&refs, position)).unwrap();
        assert_eq!(again.position, joints.position);
    }

    #[test]
    fn a_missing_joint_a_short_array_or_a_nan_is_an_error_that_names_it() {
        let names = baxter_names();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let mut reader = JointStateReader::new();
        let err = reader.read(&state(&refs[..10], vec![0.0; 10])).unwrap_err();
        assert!(err.to_string().contains("has no joint"), "{err}");
        let err = reader.read(&state(&refs, vec![0.0; 3])).unwrap_err();
        assert!(err.to_string().contains("3 positions"), "{err}");
        let mut position = vec![0.0; names.len()];
        position[1] = f64::NAN;
        let err = reader.read(&state(&refs, position)).unwrap_err();
        assert!(err.to_string().contains("right_w2"), "{err}");
    }

    #[test]
    fn a_joint_command_is_read_back_by_name() {
        let q = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
        let msg = joint_command(Side::Right, 1, &q);
        assert_eq!(msg.names[0], "right_s0");
        assert_eq!(read_joint_command(Side::Right, &msg, &[0.0; 7]).unwrap(), q);
        let err = read_joint_command(Side::Left, &msg, &[0.0; 7]).unwrap_err();
        assert!(err.contains("not a joint of the left arm"), "{err}");
        let partial = baxter_core_msgs::JointCommand {
            mode: 1,
            command: vec![1.0],
            names: vec!["left_e1".into()],
        };
        let out = read_joint_command(Side::Left, &partial, &[0.0; 7]).unwrap();
        assert_eq!(
            out,
            [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            "others keep their target"
        );
    }
}
